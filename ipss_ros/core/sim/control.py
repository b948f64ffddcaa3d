# Copyright 2026 The ipss_ros Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Magnetic attitude controller of the Earth-pointing bias-momentum Q-SAT (numpy only).

Q-SAT holds Z_b to nadir and X_b forward with three orthogonal magnetorquers (3.4 A·m², Table 3)
and a constant-speed bias wheel on body Y (Section 2), at a 1 Hz control rate (Table 3). The wheel
gives the roll/yaw axes their gyroscopic stiffness ``n h`` (see
:mod:`ipss_ros.core.world.dynamics`); the magnetorquers add attitude stiffness, mainly in pitch,
and damp the nutation and precession.

Control law (the projected PD "cross-product" law of magnetic attitude control: Wiśniewski,
*Satellite Attitude Control Using Only Electromagnetic Actuation*, PhD thesis, Aalborg 1996,
§5; Lovera & Astolfi, "Spacecraft attitude control using magnetic actuators", Automatica 40,
2004; Silani & Lovera, "Magnetic spacecraft attitude control: a survey and some new results",
Control Eng. Practice 13, 2005)::

    e      = 2 sgn(q_w) q_ob,xyz                    attitude error, body w.r.t. orbit frame
    ω_err  = ω_b − dcm_bo ω_oi,o                     rate w.r.t. the orbit frame, body axes
    τ_d    = −K_p e − K_d ω_err                      desired torque (diagonal gains)
    m      = B_b × τ_d / |B_b|²                      dipole command
    τ      = m × B_b = τ_d − (τ_d·B̂) B̂             the part of τ_d normal to B

The dipole is then scaled down as a whole (direction kept) so that no axis exceeds the
magnetorquer limit. The component of τ_d along B is lost at each instant, but B turns twice
per orbit in the orbit frame of a near-polar orbit, so every axis is controllable on average
(the time-varying-system argument of Lovera & Astolfi).

Default gains (:func:`qsat_controller_config`), for Iy = 0.796, Ix ≈ Iz ≈ 0.63 kg·m²,
h = 0.0223 N·m·s along −Y_b, n = 1.11e-3 rad/s and |B| = 23–47 µT at 500 km:

* pitch (Y_b): ``K_p = 4e-4 N·m/rad``, ``K_d = 0.05 N·m·s/rad``. Pitch has no gyroscopic and
  almost no gravity-gradient stiffness (``3n²(Ix − Iz) = 4e-8 N·m/rad``), so its loop is the
  magnetic PD alone: ω_n = √(K_p/Iy) = 0.022 rad/s (period 4.7 min), ζ = K_d / (2 √(K_p Iy)) = 1.4.
  In a near-polar orbit the field lies close to the orbit plane, so the pitch torque (normal
  to that plane) is nearly always available. The stiffness is set by the disturbance: a
  residual dipole of ~0.1 A·m² (a few 1e-6 N·m) then leaves a static pitch error
  τ/K_p ≈ 0.3–0.6°, the "< 0.5°" of Fig. 19.
* roll / yaw (X_b, Z_b): ``K_p = 1e-4 N·m/rad``, ``K_d = 0.05 N·m·s/rad``. The wheel already gives
  ``n h = 2.5e-5 N·m/rad`` of stiffness; together 1.25e-4 N·m/rad hold the orbital-rate
  precession driven by ~1e-6 N·m disturbances to about 1°, and the derivative term damps the
  nutation (ω_nut = h/√(IxIz) = 0.035 rad/s, decay rate ≈ K_d/(2I) ≈ 0.04 1/s before projection).

A 10° error asks ~7e-5 N·m, inside the 0.8–1.6e-4 N·m authority of 3.4 A·m² in 23–47 µT (the
"about 1.5e-4 N·m" that Section 4.3 quotes is this authority at high latitude). The 1 Hz
zero-order hold is harmless: the fastest mode (nutation) has a 3-minute period.

The law relies on the wheel momentum pointing along −Y_b (see :mod:`ipss_ros.core.world.dynamics`):
with the wheel spun the other way the roll/yaw stiffness ``n h`` turns negative and the same
gains lose Earth pointing within an orbit.
"""

from __future__ import annotations

from dataclasses import dataclass

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import dcm_to_quat, orbit_frame_dcm, quat_multiply
from ipss_ros.core.world.dynamics import cross3, orbit_frame_rate_o, rotate_to_body
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Magnetorquer dipole limit per axis [A·m²] (Table 3).
QSAT_DIPOLE_MAX_AM2 = 3.4
#: Control period [s] (Table 3: 1 Hz).
QSAT_CONTROL_PERIOD_S = 1.0


def _gain3(name: str, value: ArrayLike) -> FloatArray:
    raw = np.asarray(value, dtype=float)
    if raw.shape not in ((), (3,)):
        raise ConfigError(name, f'expected a scalar or 3 values, got shape {raw.shape}')
    g = np.broadcast_to(raw, (3,)).copy()
    if not np.all(np.isfinite(g)) or np.any(g < 0.0):
        raise ConfigError(name, f'must be three finite values >= 0, got {g.tolist()}')
    g.setflags(write=False)
    return g


@dataclass(frozen=True, eq=False)
class MagneticControlConfig:
    """
    Gains and limits of the magnetic controller.

    :param kp_nm_per_rad: proportional gains on the body (x, y, z) attitude error [N·m/rad]
        (scalar or 3 values, ≥ 0).
    :param kd_nms_per_rad: derivative gains on the rate w.r.t. the orbit frame [N·m·s/rad].
    :param dipole_max_am2: magnetorquer limit per axis [A·m²] (Table 3: 3.4).
    :param control_period_s: period at which the caller evaluates the law and holds the dipole
        [s] (Table 3: 1 Hz).
    :param min_field_t: smallest |B| accepted [T]; below it the command is refused
        (:class:`InputError`) rather than divided by a near-zero field.
    """

    kp_nm_per_rad: FloatArray
    kd_nms_per_rad: FloatArray
    dipole_max_am2: float = QSAT_DIPOLE_MAX_AM2
    control_period_s: float = QSAT_CONTROL_PERIOD_S
    min_field_t: float = 1e-6

    def __post_init__(self) -> None:
        object.__setattr__(self, 'kp_nm_per_rad', _gain3('kp_nm_per_rad', self.kp_nm_per_rad))
        object.__setattr__(self, 'kd_nms_per_rad', _gain3('kd_nms_per_rad', self.kd_nms_per_rad))
        for name in ('dipole_max_am2', 'control_period_s', 'min_field_t'):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0.0):
                raise ConfigError(name, f'must be finite and > 0, got {value}')
            object.__setattr__(self, name, value)


def qsat_controller_config() -> MagneticControlConfig:
    """Return the default Q-SAT gains (justified in the module docstring), 3.4 A·m², 1 Hz."""
    return MagneticControlConfig(
        kp_nm_per_rad=np.array([1e-4, 4e-4, 1e-4]),
        kd_nms_per_rad=np.array([0.05, 0.05, 0.05]),
    )


@dataclass(frozen=True, eq=False)
class MagneticCommand:
    """
    Output of :func:`magnetic_control`.

    :param dipole_b_am2: commanded magnetorquer dipole, body axes [A·m²].
    :param torque_b_nm: torque ``m × B_b`` it produces in the measured field [N·m].
    :param attitude_error_b_rad: ``e`` (≈ rotation vector of body w.r.t. orbit frame) [rad].
    :param rate_error_b_rad_s: ``ω_err`` (body rate w.r.t. the orbit frame) [rad/s].
    :param saturated: the dipole was scaled down to respect ``dipole_max_am2``.
    """

    dipole_b_am2: FloatArray
    torque_b_nm: FloatArray
    attitude_error_b_rad: FloatArray
    rate_error_b_rad_s: FloatArray
    saturated: bool


def earth_pointing_errors(
    *, q_ib: ArrayLike, omega_b_rad_s: ArrayLike, r_i_m: ArrayLike, v_i_m_s: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """
    Attitude error ``e = 2 sgn(w) q_ob,xyz`` [rad] and rate error w.r.t. the orbit frame [rad/s].

    ``q_ob = q_io* ⊗ q_ib`` with the orbit frame of :func:`ipss_ros.core.frames.orbit_frame_dcm`;
    ``e`` equals the rotation vector of the body w.r.t. the orbit frame to first order.
    """
    dcm_oi = orbit_frame_dcm(r_i_m, v_i_m_s)
    q_oi = dcm_to_quat(dcm_oi)
    q_ob = quat_multiply(q_oi, np.asarray(q_ib, dtype=float))
    e = 2.0 * np.sign(q_ob[3] if q_ob[3] != 0.0 else 1.0) * q_ob[:3]
    w_ref_b = rotate_to_body(q_ob, orbit_frame_rate_o(r_i_m, v_i_m_s))
    return e, np.asarray(omega_b_rad_s, dtype=float) - w_ref_b


def magnetic_control(
    *,
    q_ib: ArrayLike,
    omega_b_rad_s: ArrayLike,
    r_i_m: ArrayLike,
    v_i_m_s: ArrayLike,
    mag_b_t: ArrayLike,
    config: MagneticControlConfig,
) -> MagneticCommand:
    """
    Dipole command of the projected PD law (module docstring) for Earth pointing.

    :param q_ib: attitude estimate, body w.r.t. inertial (x, y, z, w).
    :param omega_b_rad_s: body rate estimate w.r.t. inertial, body axes [rad/s].
    :param r_i_m: position, inertial frame [m].
    :param v_i_m_s: velocity, inertial frame [m/s].
    :param mag_b_t: measured geomagnetic field, body frame [T].
    :param config: gains and limits.
    :raises InputError: non-finite inputs, or ``|B| < config.min_field_t``.
    """
    b = np.asarray(mag_b_t, dtype=float)
    for name, value in (
        ('q_ib', q_ib),
        ('omega_b_rad_s', omega_b_rad_s),
        ('r_i_m', r_i_m),
        ('v_i_m_s', v_i_m_s),
        ('mag_b_t', b),
    ):
        if not np.all(np.isfinite(np.asarray(value, dtype=float))):
            raise InputError('non_finite', f'{name} contains NaN or Inf')
    b2 = float(b @ b)
    if b2 < config.min_field_t**2:
        raise InputError(
            'weak_field', f'|B| = {np.sqrt(b2):.3e} T below {config.min_field_t:.1e} T'
        )
    e, w_err = earth_pointing_errors(
        q_ib=q_ib, omega_b_rad_s=omega_b_rad_s, r_i_m=r_i_m, v_i_m_s=v_i_m_s
    )
    tau_d = -config.kp_nm_per_rad * e - config.kd_nms_per_rad * w_err
    m = cross3(b, tau_d) / b2
    peak = float(np.max(np.abs(m)))
    saturated = peak > config.dipole_max_am2
    if saturated:
        m = m * (config.dipole_max_am2 / peak)
    return MagneticCommand(
        dipole_b_am2=m,
        torque_b_nm=cross3(m, b),
        attitude_error_b_rad=e,
        rate_error_b_rad_s=w_err,
        saturated=saturated,
    )
