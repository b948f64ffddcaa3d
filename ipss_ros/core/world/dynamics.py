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
Rigid-body attitude dynamics of Q-SAT with its bias momentum wheel (numpy only).

Shared by the simulator (truth propagation) and the gyro-free attitude filter (prediction
step and its Jacobian), so both integrate the same equations.

Model
-----
The spacecraft is a rigid body of inertia ``I`` (whole spacecraft, wheel included, about
the centre of mass, body axes; Table 3 of the paper) carrying a bias momentum wheel on
body Y that a motor holds at a constant speed relative to the body (Table 3:
1.067e-4 kg·m² at 2000 rpm, i.e. |h_w| = 0.02235 N·m·s). With ``h_w`` the wheel's
angular momentum relative to the body (constant in the body frame), the total angular
momentum is ``H_b = I ω_b + h_w`` and Euler's equations read::

    I ω̇_b = τ_b − ω_b × (I ω_b + h_w)                                   (1)
    q̇_ib  = ½ q_ib ⊗ [ω_b, 0]                                            (2)

with ``ω_b`` the body rate with respect to the inertial frame expressed in the body frame,
``q_ib`` the scalar-last quaternion of the body w.r.t. the inertial frame
(``v_i = R(q_ib) v_b``, see :mod:`ipss_ros.core.frames`) and ``τ_b`` the external torque.

Conserved quantities of the torque-free motion (τ = 0): the inertial angular momentum
``H_i = R(q_ib) (I ω_b + h_w)``, hence also ``|I ω_b + h_w|``, and the *body* kinetic energy
``½ ω_bᵀ I ω_b`` (from (1), ``d/dt ½ωᵀIω = ωᵀ(−ω × H) = 0``). The total kinetic energy
including the spinning rotor, ``½ωᵀIω + ω·h_w + ½|h_w|²/J_w``, is *not* conserved: the
motor that holds the relative wheel speed does work ``ω̇·h_w``.

Sign of the wheel momentum
--------------------------
In the nominal Earth-pointing attitude the body rotates with the orbit frame at
``ω_b = (0, −n, 0)`` (Y_o is the negative orbit normal). The linearised roll/yaw equations of a
momentum-bias spacecraft (Wie, *Space Vehicle Dynamics and Control*, 2nd ed., §7.4; Sidi,
*Spacecraft Dynamics and Control*, §7.2) have roll stiffness ``4n²(Iy − Iz) + n h`` and yaw
stiffness ``n²(Iy − Ix) + n h`` with ``h`` the wheel momentum along ``−Y_b``, i.e. parallel to
the orbit angular momentum. With ``h > 0`` both stiffnesses are positive and the magnetic
damping converges; with the opposite spin both are negative and the attitude is only
gyroscopically stable, which any damping destroys (Kelvin–Tait–Chetaev). The paper does not
print the spin direction, so :func:`qsat_inertia` spins the wheel about ``−Y_b``.

Products of inertia
-------------------
Table 3 lists ``I_xy = 0.0023, I_yz = 0.0019, I_zx = −0.0086 kg·m²`` under "satellite inertial
matrix". We read them as the entries of the inertia matrix (``I[0, 1] = I_xy`` …), which is how
attitude papers of this kind print the matrix; the alternative reading (products of inertia
``∫xy dm`` entering the tensor with a minus sign) is available through
:func:`inertia_matrix_from_moments` with ``products_are_tensor_entries=False``. Both readings
give a positive-definite matrix (the products are ≤ 1.4 % of the moments).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Union

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.frames import (
    dcm_to_quat,
    normalize,
    orbit_frame_dcm,
    quat_multiply,
    quat_normalize,
    quat_to_dcm,
    skew,
)
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Earth's gravitational parameter [m³/s²] (WGS-84 / EGM-96 value).
MU_EARTH_M3_S2 = 3.986004418e14

#: Bias wheel of Table 3: rotor inertia [kg·m²] and speed 2000 rpm [rad/s].
QSAT_WHEEL_INERTIA_KG_M2 = 1.067e-4
QSAT_WHEEL_SPEED_RAD_S = 2000.0 * 2.0 * np.pi / 60.0

#: Torque model accepted by :func:`propagate`: a constant body torque [N·m] or a callable
#: ``torque_fn(t_s, q_ib, omega_b_rad_s) -> torque_b_nm`` with ``t_s`` the time since the
#: start of the step [s].
TorqueFn = Callable[[float, FloatArray, FloatArray], ArrayLike]
TorqueInput = Union[TorqueFn, ArrayLike]


def cross3(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """
    Return ``a × b`` over the last axis (broadcasts).

    ``numpy.cross`` costs ~10× more on 3-vectors.
    """
    u = np.asarray(a, dtype=float)
    v = np.asarray(b, dtype=float)
    if u.ndim == 1 and v.ndim == 1:
        # single vectors (the per-step path of the integrator): Python floats, no stacking
        x1, y1, z1 = u.tolist()
        x2, y2, z2 = v.tolist()
        return np.array([y1 * z2 - z1 * y2, z1 * x2 - x1 * z2, x1 * y2 - y1 * x2])
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0], axis=-1)


def rotate_to_body(q_ib: ArrayLike, v_i: ArrayLike) -> FloatArray:
    """
    ``v_b = R(q_ib)ᵀ v_i`` for one quaternion and one vector, without forming the DCM.

    Same result as ``frames.quat_to_dcm(q_ib).T @ v_i`` (the test checks it) at a quarter of
    the cost, for the torque model evaluated at every RK4 stage:
    ``t = 2 v × u``, ``v_b = v + s t + t × u`` with ``q_ib = (u, s)`` of unit norm (the
    rotation by the conjugate quaternion).
    """
    q = np.asarray(q_ib, dtype=float)
    q = q / np.sqrt(q @ q)
    u = q[:3]
    v = np.asarray(v_i, dtype=float)
    t = 2.0 * cross3(v, u)
    return v + q[3] * t + cross3(t, u)


def inertia_matrix_from_moments(
    *,
    ixx_kg_m2: float,
    iyy_kg_m2: float,
    izz_kg_m2: float,
    ixy_kg_m2: float = 0.0,
    iyz_kg_m2: float = 0.0,
    izx_kg_m2: float = 0.0,
    products_are_tensor_entries: bool = True,
) -> FloatArray:
    """
    Symmetric 3×3 inertia matrix from moments and products of inertia (Table 3).

    :param products_are_tensor_entries: ``True`` puts ``I_xy`` etc. in the matrix as printed
        (``I[0, 1] = I_xy``); ``False`` treats them as products of inertia ``∫xy dm`` and puts
        ``−I_xy`` in the matrix.
    :returns: the matrix [kg·m²] (not yet checked for positive definiteness, see
        :class:`SpacecraftInertia`).
    """
    s = 1.0 if products_are_tensor_entries else -1.0
    return np.array(
        [
            [ixx_kg_m2, s * ixy_kg_m2, s * izx_kg_m2],
            [s * ixy_kg_m2, iyy_kg_m2, s * iyz_kg_m2],
            [s * izx_kg_m2, s * iyz_kg_m2, izz_kg_m2],
        ],
        dtype=float,
    )


@dataclass(frozen=True, eq=False)
class SpacecraftInertia:
    """
    Mass properties used by Euler's equations (1).

    :param inertia_b_kg_m2: 3×3 symmetric positive-definite inertia of the whole spacecraft
        (wheel included) in the body frame [kg·m²].
    :param wheel_inertia_kg_m2: axial inertia of the bias wheel rotor [kg·m²] (Table 3).
    :param wheel_speed_rad_s: rotor speed relative to the body [rad/s], signed about
        ``wheel_axis_b`` (Table 3: 2000 rpm); held constant by the wheel's motor.
    :param wheel_axis_b: unit spin axis of the wheel in the body frame; the default ``−Y_b``
        puts the Q-SAT wheel momentum parallel to the orbit angular momentum (module docstring:
        the spin direction that the Earth-pointing attitude needs).
    :raises ConfigError: non-symmetric, non-positive-definite or non-finite inertia, a wheel
        axis that is not a unit vector, a negative rotor inertia.
    """

    inertia_b_kg_m2: FloatArray
    wheel_inertia_kg_m2: float = QSAT_WHEEL_INERTIA_KG_M2
    wheel_speed_rad_s: float = QSAT_WHEEL_SPEED_RAD_S
    wheel_axis_b: FloatArray = field(default_factory=lambda: np.array([0.0, -1.0, 0.0]))
    inverse_b: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        m = np.array(self.inertia_b_kg_m2, dtype=float)
        if m.shape != (3, 3) or not np.all(np.isfinite(m)):
            raise ConfigError(
                'inertia_b_kg_m2', f'expected a finite 3x3 matrix, got shape {m.shape}'
            )
        scale = float(np.max(np.abs(np.diag(m)))) if np.any(m) else 1.0
        if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * scale):
            raise ConfigError(
                'inertia_b_kg_m2',
                f'must be symmetric, max |I - I^T| = {np.max(np.abs(m - m.T)):.3e}',
            )
        m = 0.5 * (m + m.T)
        eig = np.linalg.eigvalsh(m)
        if eig[0] <= 0.0:
            raise ConfigError(
                'inertia_b_kg_m2', f'must be positive definite, eigenvalues {eig.tolist()}'
            )
        # Physical rigid bodies satisfy the triangle inequality on principal moments.
        if eig[2] > eig[0] + eig[1] + 1e-9 * eig[2]:
            raise ConfigError(
                'inertia_b_kg_m2', f'principal moments {eig.tolist()} violate I3 <= I1 + I2'
            )
        if not (np.isfinite(self.wheel_inertia_kg_m2) and self.wheel_inertia_kg_m2 >= 0.0):
            raise ConfigError(
                'wheel_inertia_kg_m2', f'must be finite and >= 0, got {self.wheel_inertia_kg_m2}'
            )
        if not np.isfinite(self.wheel_speed_rad_s):
            raise ConfigError('wheel_speed_rad_s', 'must be finite')
        axis = np.array(self.wheel_axis_b, dtype=float)
        if (
            axis.shape != (3,)
            or not np.all(np.isfinite(axis))
            or abs(np.linalg.norm(axis) - 1.0) > 1e-6
        ):
            raise ConfigError('wheel_axis_b', f'must be a unit 3-vector, got {axis.tolist()}')
        axis = axis / np.linalg.norm(axis)
        inv = np.linalg.inv(m)
        for name, value in (('inertia_b_kg_m2', m), ('wheel_axis_b', axis), ('inverse_b', inv)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, 'wheel_inertia_kg_m2', float(self.wheel_inertia_kg_m2))
        object.__setattr__(self, 'wheel_speed_rad_s', float(self.wheel_speed_rad_s))

    @property
    def wheel_momentum_b_nms(self) -> FloatArray:
        """Wheel angular momentum relative to the body, ``h_w = J_w Ω a_w`` [N·m·s], body frame."""
        return self.wheel_inertia_kg_m2 * self.wheel_speed_rad_s * self.wheel_axis_b

    def scaled(self, factor: float) -> SpacecraftInertia:
        """
        Return the same spacecraft with the inertia matrix multiplied by ``factor``.

        The filter of Section 4.2 runs with a 10 % inertia error (Table 3): ``scaled(1.1)``.
        The wheel is unchanged.
        """
        return SpacecraftInertia(
            inertia_b_kg_m2=self.inertia_b_kg_m2 * float(factor),
            wheel_inertia_kg_m2=self.wheel_inertia_kg_m2,
            wheel_speed_rad_s=self.wheel_speed_rad_s,
            wheel_axis_b=self.wheel_axis_b,
        )


def qsat_inertia(*, products_are_tensor_entries: bool = True) -> SpacecraftInertia:
    """
    Q-SAT mass properties of Table 3 with the bias wheel spinning about ``−Y_b``.

    Moments 0.6349 / 0.7960 / 0.6238 kg·m², products 0.0023 / 0.0019 / −0.0086 kg·m²
    (see the module docstring for the sign reading), wheel 1.067e-4 kg·m² at 2000 rpm with its
    momentum along ``−Y_b`` (parallel to the orbit angular momentum in the Earth-pointing
    attitude; module docstring).
    """
    inertia = inertia_matrix_from_moments(
        ixx_kg_m2=0.6349,
        iyy_kg_m2=0.7960,
        izz_kg_m2=0.6238,
        ixy_kg_m2=0.0023,
        iyz_kg_m2=0.0019,
        izx_kg_m2=-0.0086,
        products_are_tensor_entries=products_are_tensor_entries,
    )
    return SpacecraftInertia(
        inertia_b_kg_m2=inertia,
        wheel_inertia_kg_m2=QSAT_WHEEL_INERTIA_KG_M2,
        wheel_speed_rad_s=QSAT_WHEEL_SPEED_RAD_S,
        wheel_axis_b=np.array([0.0, -1.0, 0.0]),
    )


@dataclass(frozen=True, eq=False)
class AttitudeState:
    """
    Attitude and body rate.

    :param q_ib: unit quaternion (x, y, z, w) of the body w.r.t. the inertial frame.
    :param omega_b_rad_s: body rate w.r.t. the inertial frame, body axes [rad/s].
    """

    q_ib: FloatArray
    omega_b_rad_s: FloatArray

    def __post_init__(self) -> None:
        q = np.array(self.q_ib, dtype=float)
        w = np.array(self.omega_b_rad_s, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
            raise ConfigError('q_ib', f'expected a finite non-zero 4-vector, got {q.tolist()}')
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            raise ConfigError('omega_b_rad_s', f'expected a finite 3-vector, got {w.tolist()}')
        q = quat_normalize(q)
        q.setflags(write=False)
        w.setflags(write=False)
        object.__setattr__(self, 'q_ib', q)
        object.__setattr__(self, 'omega_b_rad_s', w)


def angular_acceleration_b(
    omega_b_rad_s: ArrayLike, *, torque_b_nm: ArrayLike, inertia: SpacecraftInertia
) -> FloatArray:
    """
    Euler's equations (1): ``ω̇ = I⁻¹ (τ − ω × (I ω + h_w))`` [rad/s²].

    Broadcasts over leading axes of ``omega_b_rad_s`` / ``torque_b_nm``.
    """
    w = np.asarray(omega_b_rad_s, dtype=float)
    h_b = w @ inertia.inertia_b_kg_m2.T + inertia.wheel_momentum_b_nms
    return (np.asarray(torque_b_nm, dtype=float) - cross3(w, h_b)) @ inertia.inverse_b.T


def quaternion_derivative(q_ib: ArrayLike, omega_b_rad_s: ArrayLike) -> FloatArray:
    """Kinematics (2): ``q̇_ib = ½ q_ib ⊗ [ω_b, 0]`` (scalar last; broadcasts)."""
    q = np.asarray(q_ib, dtype=float)
    w = np.asarray(omega_b_rad_s, dtype=float)
    if q.ndim == 1 and w.ndim == 1:
        # q ⊗ [ω, 0] written out for one state (the integrator's hot path; same as below)
        x, y, z, s = q.tolist()
        p, r, t = w.tolist()
        return 0.5 * np.array(
            [
                s * p + y * t - z * r,
                s * r - x * t + z * p,
                s * t + x * r - y * p,
                -x * p - y * r - z * t,
            ]
        )
    w_quat = np.concatenate([w, np.zeros(w.shape[:-1] + (1,))], axis=-1)
    return 0.5 * quat_multiply(q, w_quat)


def euler_jacobian(omega_b_rad_s: ArrayLike, *, inertia: SpacecraftInertia) -> FloatArray:
    """
    ``∂ω̇/∂ω`` of (1): ``I⁻¹ ([I ω + h_w]× − [ω]× I)`` (3×3, constant wheel speed).

    The torque is taken as independent of ω. This is the rate block of the MEKF's
    linearised dynamics (see :func:`attitude_error_jacobian`).
    """
    w = np.asarray(omega_b_rad_s, dtype=float)
    i_mat = inertia.inertia_b_kg_m2
    return inertia.inverse_b @ (skew(i_mat @ w + inertia.wheel_momentum_b_nms) - skew(w) @ i_mat)


def attitude_error_jacobian(omega_b_rad_s: ArrayLike, *, inertia: SpacecraftInertia) -> FloatArray:
    """
    6×6 continuous-time Jacobian ``F`` of the error state ``[δθ_b, δω_b]``.

    Multiplicative error in the body frame, ``q_true = q̂ ⊗ δq(δθ)`` (Markley & Crassidis,
    *Fundamentals of Spacecraft Attitude Determination and Control*, §6.2)::

        δθ̇ = −[ω̂]× δθ + δω
        δω̇ = euler_jacobian(ω̂) δω
    """
    w = np.asarray(omega_b_rad_s, dtype=float)
    f = np.zeros((6, 6))
    f[:3, :3] = -skew(w)
    f[:3, 3:] = np.eye(3)
    f[3:, 3:] = euler_jacobian(w, inertia=inertia)
    return f


def gravity_gradient_torque_b(
    *,
    inertia: SpacecraftInertia,
    r_b_m: ArrayLike | None = None,
    nadir_b: ArrayLike | None = None,
    orbit_radius_m: float | None = None,
    mu_m3_s2: float = MU_EARTH_M3_S2,
) -> FloatArray:
    """
    Gravity-gradient torque ``τ = 3μ/r³ · r̂_b × (I r̂_b)`` [N·m] (Wie §6.3, Hughes §8.1).

    Give either the position of the spacecraft expressed in the body frame ``r_b_m`` [m]
    (``dcm_bi @ r_i_m``), or the nadir unit vector in the body frame with the orbit radius
    [m]; the torque is even in r̂ so either sign of the direction gives the same result.
    Broadcasts over leading axes.
    """
    if r_b_m is not None:
        if nadir_b is not None or orbit_radius_m is not None:
            raise ConfigError(
                'gravity_gradient_torque_b', 'give r_b_m or (nadir_b, orbit_radius_m), not both'
            )
        r = np.asarray(r_b_m, dtype=float)
        radius = np.linalg.norm(r, axis=-1, keepdims=True)
        u = r / radius
    else:
        if nadir_b is None or orbit_radius_m is None:
            raise ConfigError(
                'gravity_gradient_torque_b', 'needs r_b_m, or nadir_b and orbit_radius_m'
            )
        u = normalize(nadir_b)
        radius = (
            np.asarray(orbit_radius_m, dtype=float)[..., None]
            if np.ndim(orbit_radius_m)
            else float(orbit_radius_m)
        )
    return 3.0 * mu_m3_s2 / radius**3 * cross3(u, u @ inertia.inertia_b_kg_m2.T)


def environment_torque_fn(
    *,
    inertia: SpacecraftInertia,
    r_i_m: ArrayLike,
    mag_i_t: ArrayLike | None = None,
    dipole_b_am2: ArrayLike | None = None,
    extra_torque_b_nm: ArrayLike | None = None,
    mu_m3_s2: float = MU_EARTH_M3_S2,
) -> TorqueFn:
    """
    Torque model for one :func:`propagate` step: gravity gradient + held dipole + a constant.

    ``τ_b(q) = 3μ/r³ r̂_b × I r̂_b + m_b × (R(q)ᵀ B_i) + τ_extra`` with the position ``r_i_m`` [m]
    and the field ``mag_i_t`` [T] (inertial frame) held over the step, and the dipole
    ``dipole_b_am2`` [A·m²] held in body axes (a magnetorquer command under a zero-order hold,
    plus any residual dipole). Only the attitude varies inside the step, so each RK4 stage sees
    the field and the orbit direction rotated into its own body axes. Holding r and B is exact
    to ``n·dt ≈ 1e-3`` rad per 1 s step.
    """
    r = np.array(r_i_m, dtype=float)
    if r.shape != (3,) or not np.all(np.isfinite(r)) or r @ r <= 0.0:
        raise ConfigError('r_i_m', f'expected a finite non-zero 3-vector, got {r.tolist()}')
    gg_gain = 3.0 * mu_m3_s2 / float(np.sqrt(r @ r)) ** 3
    r_hat_i = r / np.sqrt(r @ r)
    i_mat = inertia.inertia_b_kg_m2
    has_dipole = mag_i_t is not None and dipole_b_am2 is not None
    if (mag_i_t is None) != (dipole_b_am2 is None):
        raise ConfigError('environment_torque_fn', 'mag_i_t and dipole_b_am2 go together')
    b_i = np.asarray(mag_i_t, dtype=float) if has_dipole else np.zeros(3)
    m_b = np.asarray(dipole_b_am2, dtype=float) if has_dipole else np.zeros(3)
    extra = (
        np.zeros(3) if extra_torque_b_nm is None else np.asarray(extra_torque_b_nm, dtype=float)
    )

    def torque_fn(t_s: float, q_ib: FloatArray, omega_b: FloatArray) -> FloatArray:
        u_b = rotate_to_body(q_ib, r_hat_i)
        tau = gg_gain * cross3(u_b, i_mat @ u_b) + extra
        if has_dipole:
            tau = tau + cross3(m_b, rotate_to_body(q_ib, b_i))
        return tau

    return torque_fn


def _derivative(
    q: FloatArray, w: FloatArray, tau: FloatArray, inertia: SpacecraftInertia
) -> tuple[FloatArray, FloatArray]:
    return quaternion_derivative(q, w), angular_acceleration_b(w, torque_b_nm=tau, inertia=inertia)


def propagate(
    state: AttitudeState,
    torque: TorqueInput,
    *,
    dt_s: float,
    inertia: SpacecraftInertia,
    substeps: int = 1,
) -> AttitudeState:
    """
    Integrate (1)–(2) over ``dt_s`` with classical RK4 and quaternion renormalisation.

    :param state: attitude and rate at the start of the step.
    :param torque: constant body torque [N·m] (3-vector), or a callable
        ``torque_fn(t_s, q_ib, omega_b_rad_s) -> torque_b_nm`` evaluated at each RK4 stage
        with ``t_s`` the time since the start of this call [s] (use it for gravity gradient
        or a held dipole ``m × B_b(q)``).
    :param dt_s: step [s] (> 0).
    :param inertia: mass properties (the filter passes its own, possibly erroneous, copy).
    :param substeps: number of equal RK4 steps within ``dt_s``; the quaternion is
        renormalised after each.
    :returns: the state at ``dt_s``.
    """
    if not (np.isfinite(dt_s) and dt_s > 0.0):
        raise ConfigError('dt_s', f'must be finite and > 0, got {dt_s}')
    if int(substeps) < 1:
        raise ConfigError('substeps', f'must be >= 1, got {substeps}')
    n = int(substeps)
    h = float(dt_s) / n
    if callable(torque):
        torque_fn = torque
    else:
        tau_const = np.asarray(torque, dtype=float)
        if tau_const.shape != (3,) or not np.all(np.isfinite(tau_const)):
            raise ConfigError(
                'torque_b_nm', f'expected a finite 3-vector, got {tau_const.tolist()}'
            )

        def torque_fn(t_s: float, q_ib: FloatArray, omega_b: FloatArray) -> FloatArray:
            return tau_const

    q = np.array(state.q_ib, dtype=float)
    w = np.array(state.omega_b_rad_s, dtype=float)
    t = 0.0
    for _ in range(n):
        tau1 = np.asarray(torque_fn(t, q, w), dtype=float)
        dq1, dw1 = _derivative(q, w, tau1, inertia)
        q2, w2 = q + 0.5 * h * dq1, w + 0.5 * h * dw1
        dq2, dw2 = _derivative(
            q2, w2, np.asarray(torque_fn(t + 0.5 * h, q2, w2), dtype=float), inertia
        )
        q3, w3 = q + 0.5 * h * dq2, w + 0.5 * h * dw2
        dq3, dw3 = _derivative(
            q3, w3, np.asarray(torque_fn(t + 0.5 * h, q3, w3), dtype=float), inertia
        )
        q4, w4 = q + h * dq3, w + h * dw3
        dq4, dw4 = _derivative(q4, w4, np.asarray(torque_fn(t + h, q4, w4), dtype=float), inertia)
        q = q + (h / 6.0) * (dq1 + 2.0 * dq2 + 2.0 * dq3 + dq4)
        w = w + (h / 6.0) * (dw1 + 2.0 * dw2 + 2.0 * dw3 + dw4)
        q = q / np.sqrt(q @ q)
        t += h
    return AttitudeState(q_ib=q, omega_b_rad_s=w)


# --- prescribed attitude profiles --------------------------------------------------------


def orbit_frame_rate_o(
    r_i_m: ArrayLike, v_i_m_s: ArrayLike, *, a_i_m_s2: ArrayLike | None = None
) -> FloatArray:
    """
    Angular velocity of the orbit frame w.r.t. the inertial frame, in orbit axes [rad/s].

    For the frame of :func:`ipss_ros.core.frames.orbit_frame_dcm` (Z_o = −r̂, Y_o = −ĥ)::

        ω_o = (0, −|r × v| / r², −r (a·ĥ) / |r × v|)

    The first term is the in-plane rotation (the orbital rate ``n`` on a circular orbit); the
    second, the rotation of the orbit plane about r̂, needs the non-Keplerian acceleration
    ``a_i_m_s2`` (its out-of-plane part, e.g. J2) and is zero when it is not given.
    Broadcasts over leading axes.
    """
    r = np.asarray(r_i_m, dtype=float)
    v = np.asarray(v_i_m_s, dtype=float)
    h = cross3(r, v)
    h_norm = np.linalg.norm(h, axis=-1)
    r_norm = np.linalg.norm(r, axis=-1)
    w_y = -h_norm / r_norm**2
    if a_i_m_s2 is None:
        w_z = np.zeros_like(w_y)
    else:
        a_h = np.sum(np.asarray(a_i_m_s2, dtype=float) * h, axis=-1) / h_norm
        w_z = -r_norm * a_h / h_norm
    return np.stack([np.zeros_like(w_y), w_y, w_z], axis=-1)


def ideal_lvlh_attitude(
    r_i_m: ArrayLike, v_i_m_s: ArrayLike, *, a_i_m_s2: ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]:
    """
    Ideal Earth-pointing attitude: body = orbit frame (Z_b nadir, X_b forward).

    :returns: ``(q_ib, omega_b_rad_s)``; the rate is :func:`orbit_frame_rate_o` (on a circular
        orbit ``(0, −n, 0)`` with ``n = 2π / period``). Broadcasts over leading axes.
    """
    dcm_oi = orbit_frame_dcm(r_i_m, v_i_m_s)
    q_ib = dcm_to_quat(np.swapaxes(dcm_oi, -1, -2))
    return q_ib, orbit_frame_rate_o(r_i_m, v_i_m_s, a_i_m_s2=a_i_m_s2)


def inertial_hold(q_ib: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Inertially fixed attitude: ``(q_ib, 0 rad/s)`` (normalised)."""
    q = quat_normalize(q_ib)
    return q, np.zeros(q.shape[:-1] + (3,))


def tumble(
    q0_ib: ArrayLike,
    omega0_b_rad_s: ArrayLike,
    *,
    t_s: ArrayLike,
    inertia: SpacecraftInertia,
    max_step_s: float = 0.1,
) -> tuple[FloatArray, FloatArray]:
    """
    Propagate a torque-free motion (with the wheel) from ``(q0, ω0)`` at ``t = 0`` to ``t_s``.

    :param t_s: non-decreasing sample times ≥ 0 [s].
    :param max_step_s: largest RK4 step [s]; 0.1 s keeps the momentum drift of a 0.1 rad/s
        tumble below 1e-10 relative per 1000 s.
    :returns: ``(q_ib (N, 4), omega_b_rad_s (N, 3))``.
    """
    times = np.atleast_1d(np.asarray(t_s, dtype=float))
    if (
        times.ndim != 1
        or np.any(~np.isfinite(times))
        or np.any(times < 0.0)
        or np.any(np.diff(times) < 0.0)
    ):
        raise ConfigError('t_s', 'must be finite, >= 0 and non-decreasing')
    if not (np.isfinite(max_step_s) and max_step_s > 0.0):
        raise ConfigError('max_step_s', f'must be > 0, got {max_step_s}')
    state = AttitudeState(
        q_ib=np.asarray(q0_ib, dtype=float), omega_b_rad_s=np.asarray(omega0_b_rad_s, dtype=float)
    )
    zero = np.zeros(3)
    q_out = np.empty((times.size, 4))
    w_out = np.empty((times.size, 3))
    t_now = 0.0
    for k, t_next in enumerate(times):
        span = t_next - t_now
        if span > 0.0:
            state = propagate(
                state, zero, dt_s=span, inertia=inertia, substeps=int(np.ceil(span / max_step_s))
            )
            t_now = t_next
        q_out[k] = state.q_ib
        w_out[k] = state.omega_b_rad_s
    return q_out, w_out


def inertial_momentum_i(state: AttitudeState, *, inertia: SpacecraftInertia) -> FloatArray:
    """Total angular momentum in the inertial frame ``R(q_ib)(I ω_b + h_w)`` [N·m·s]."""
    h_b = inertia.inertia_b_kg_m2 @ state.omega_b_rad_s + inertia.wheel_momentum_b_nms
    return quat_to_dcm(state.q_ib) @ h_b
