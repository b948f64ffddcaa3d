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
Magnetic Earth-pointing controller: the projected PD law, saturation, and a closed loop.

The closed loop uses its own circular Keplerian orbit and a tilted centred dipole field (both
written here), so it does not depend on the orbit or IGRF modules.
"""

from __future__ import annotations

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import (
    euler321_from_dcm,
    normalize,
    orbit_frame_dcm,
    quat_multiply,
    quat_to_dcm,
    rotvec_to_quat,
)
from ipss_ros.core.sim import control as ctl
from ipss_ros.core.world import dynamics as dyn
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

MU = dyn.MU_EARTH_M3_S2
R_EARTH_M = 6371.2e3  # IGRF reference radius
OMEGA_EARTH_RAD_S = 7.2921159e-5
# IGRF-13 dipole coefficients at 2020.0 [T]: g11, h11, g10 (dipole moment vector in ECEF)
DIPOLE_E_T = np.array([-1450.9, 4652.5, -29404.8]) * 1e-9
A_M = R_EARTH_M + 500e3
N_RAD_S = np.sqrt(MU / A_M**3)
ORBIT_ROT = Rotation.from_euler('ZX', [np.radians(30.0), np.radians(97.5)]).as_matrix()
CONFIG = ctl.qsat_controller_config()
QSAT = dyn.qsat_inertia()


def _orbit(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Circular 500 km, 97.5° orbit (RAAN 30°): position [m] and velocity [m/s], inertial."""
    u = N_RAD_S * t_s
    c, s = np.cos(u), np.sin(u)
    return A_M * (ORBIT_ROT @ np.array([c, s, 0.0])), A_M * N_RAD_S * (
        ORBIT_ROT @ np.array([-s, c, 0.0])
    )


def _field_i(r_i_m: np.ndarray, t_s: float) -> np.ndarray:
    """Tilted centred dipole B = (a/r)³ [3 (m·r̂) r̂ − m], fixed in the Earth (GMST = ω_E t)."""
    c, s = np.cos(OMEGA_EARTH_RAD_S * t_s), np.sin(OMEGA_EARTH_RAD_S * t_s)
    rot_ie = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    r_e = rot_ie.T @ r_i_m
    rho = np.linalg.norm(r_e)
    u = r_e / rho
    return rot_ie @ ((R_EARTH_M / rho) ** 3 * (3.0 * (DIPOLE_E_T @ u) * u - DIPOLE_E_T))


def test_test_environment_is_physical() -> None:
    # the test's own orbit and field: 94.5 min period (a = 6871 km), |B| 23–47 µT at 500 km
    assert 2 * np.pi / N_RAD_S / 60.0 == pytest.approx(94.47, abs=0.01)
    mags = [np.linalg.norm(_field_i(_orbit(t)[0], t)) for t in np.arange(0.0, 5700.0, 60.0)]
    assert 20e-6 < min(mags) and max(mags) < 50e-6


# --- the law -------------------------------------------------------------------------------


def _lvlh(t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r, v = _orbit(t_s)
    q, w = dyn.ideal_lvlh_attitude(r, v)
    return r, v, q, w


def test_zero_error_gives_zero_dipole() -> None:
    r, v, q, w = _lvlh(300.0)
    b_b = quat_to_dcm(q).T @ _field_i(r, 300.0)
    cmd = ctl.magnetic_control(
        q_ib=q, omega_b_rad_s=w, r_i_m=r, v_i_m_s=v, mag_b_t=b_b, config=CONFIG
    )
    # residuals are round-off of the orbit frame (1e-16 rad) times the gains over |B|
    assert np.linalg.norm(cmd.dipole_b_am2) < 1e-9
    assert (
        np.linalg.norm(cmd.attitude_error_b_rad) < 1e-14
        and np.linalg.norm(cmd.rate_error_b_rad_s) < 1e-17
    )
    assert not cmd.saturated


def test_errors_and_projected_torque() -> None:
    r, v, q_o, w_o = _lvlh(1000.0)
    phi = np.radians([2.0, -1.0, 3.0])
    q = quat_multiply(
        q_o, rotvec_to_quat(phi)
    )  # body rotated by φ (body axes) from the orbit frame
    dw = np.array([1e-4, -2e-4, 5e-5])
    b_b = quat_to_dcm(q).T @ _field_i(r, 1000.0)
    # ω_ref in the rotated body axes is R(φ)ᵀ ω_o, so pass that plus dw
    w_b = quat_to_dcm(rotvec_to_quat(phi)).T @ w_o + dw
    cmd = ctl.magnetic_control(
        q_ib=q, omega_b_rad_s=w_b, r_i_m=r, v_i_m_s=v, mag_b_t=b_b, config=CONFIG
    )
    angle = np.linalg.norm(phi)
    assert np.allclose(cmd.attitude_error_b_rad, 2 * np.sin(angle / 2) * phi / angle, rtol=1e-12)
    assert np.allclose(cmd.rate_error_b_rad_s, dw, rtol=0.0, atol=1e-15)
    tau_d = -CONFIG.kp_nm_per_rad * cmd.attitude_error_b_rad - CONFIG.kd_nms_per_rad * dw
    b_hat = b_b / np.linalg.norm(b_b)
    # unsaturated: the torque is the part of τ_d normal to B, and m × B reproduces it
    assert not cmd.saturated
    assert np.allclose(cmd.torque_b_nm, tau_d - (tau_d @ b_hat) * b_hat, rtol=1e-12, atol=1e-20)
    assert np.allclose(cmd.torque_b_nm, np.cross(cmd.dipole_b_am2, b_b), rtol=1e-12, atol=1e-20)
    assert abs(cmd.dipole_b_am2 @ b_b) < 1e-12 * np.linalg.norm(cmd.dipole_b_am2) * np.linalg.norm(
        b_b
    )
    assert cmd.torque_b_nm @ tau_d >= 0.0


def test_dipole_saturation_respected_and_direction_kept() -> None:
    rng = np.random.default_rng(11)
    r, v, q_o, w_o = _lvlh(0.0)
    n_sat = 0
    for _ in range(200):
        q = quat_multiply(q_o, rotvec_to_quat(rng.normal(scale=1.0, size=3)))
        w = w_o + rng.normal(scale=0.01, size=3)
        b_b = normalize(rng.normal(size=3)) * rng.uniform(20e-6, 50e-6)
        cmd = ctl.magnetic_control(
            q_ib=q, omega_b_rad_s=w, r_i_m=r, v_i_m_s=v, mag_b_t=b_b, config=CONFIG
        )
        assert np.max(np.abs(cmd.dipole_b_am2)) <= 3.4 * (1 + 1e-12)
        loose = ctl.MagneticControlConfig(
            kp_nm_per_rad=CONFIG.kp_nm_per_rad,
            kd_nms_per_rad=CONFIG.kd_nms_per_rad,
            dipole_max_am2=1e9,
        )
        free = ctl.magnetic_control(
            q_ib=q, omega_b_rad_s=w, r_i_m=r, v_i_m_s=v, mag_b_t=b_b, config=loose
        )
        assert cmd.saturated == (np.max(np.abs(free.dipole_b_am2)) > 3.4)
        if cmd.saturated:
            n_sat += 1
            assert np.max(np.abs(cmd.dipole_b_am2)) == pytest.approx(3.4, rel=1e-12)
            assert np.allclose(
                normalize(cmd.dipole_b_am2), normalize(free.dipole_b_am2), atol=1e-12
            )
    assert (
        n_sat > 20
    )  # 0.01 rad/s rate errors ask K_d·0.01/|B| ≈ 10–25 A·m²: saturation is exercised


def test_bad_inputs_and_config() -> None:
    r, v, q, w = _lvlh(0.0)
    with pytest.raises(InputError) as info:
        ctl.magnetic_control(
            q_ib=q, omega_b_rad_s=w, r_i_m=r, v_i_m_s=v, mag_b_t=[1e-8, 0.0, 0.0], config=CONFIG
        )
    assert info.value.reason == 'weak_field'
    with pytest.raises(InputError) as info:
        ctl.magnetic_control(
            q_ib=q,
            omega_b_rad_s=[np.nan, 0.0, 0.0],
            r_i_m=r,
            v_i_m_s=v,
            mag_b_t=[3e-5, 0.0, 0.0],
            config=CONFIG,
        )
    assert info.value.reason == 'non_finite'
    with pytest.raises(ConfigError):
        ctl.MagneticControlConfig(kp_nm_per_rad=-1.0, kd_nms_per_rad=0.1)
    with pytest.raises(ConfigError):
        ctl.MagneticControlConfig(kp_nm_per_rad=1e-4, kd_nms_per_rad=[0.1, 0.1])
    with pytest.raises(ConfigError):
        ctl.MagneticControlConfig(kp_nm_per_rad=1e-4, kd_nms_per_rad=0.1, dipole_max_am2=0.0)
    assert CONFIG.dipole_max_am2 == 3.4 and CONFIG.control_period_s == 1.0  # Table 3


# --- closed loop ---------------------------------------------------------------------------


def test_closed_loop_holds_earth_pointing() -> None:
    """
    10° initial error, gravity gradient + wheel + rotating tilted dipole + a residual dipole.

    The residual dipole (0.05 A·m² per axis, |m| = 0.087 A·m², a typical small-satellite value)
    is the dominant disturbance at 500 km (~2e-6 N·m; aerodynamic and solar-pressure torques on a
    0.51 m sphere are < 1e-7 N·m). The control runs at 1 Hz (Table 3) with the dipole held over
    each 1 s RK4 step. Errors are the 3-2-1 Euler angles of the body w.r.t. the orbit frame, as in
    Fig. 19, after 1.5 orbits of acquisition and over the next orbit.
    """
    residual_dipole_b = np.array([0.05, -0.05, 0.05])
    period_s = 2 * np.pi / N_RAD_S
    n_steps = int(2.5 * period_s)
    settle = int(1.5 * period_s)
    r, v, q_o, w_o = _lvlh(0.0)
    axis = normalize(np.random.default_rng(1).normal(size=3))
    state = dyn.AttitudeState(
        q_ib=quat_multiply(q_o, rotvec_to_quat(np.radians(10.0) * axis)), omega_b_rad_s=w_o
    )
    rpy_deg = np.empty((n_steps - settle, 3))
    omega_y = np.empty(n_steps - settle)
    torque_nm = np.empty(n_steps)
    dipole_peak = 0.0
    for k in range(n_steps):
        t = float(k) * CONFIG.control_period_s
        r, v = _orbit(t)
        b_i = _field_i(r, t)
        b_b = quat_to_dcm(state.q_ib).T @ b_i
        cmd = ctl.magnetic_control(
            q_ib=state.q_ib,
            omega_b_rad_s=state.omega_b_rad_s,
            r_i_m=r,
            v_i_m_s=v,
            mag_b_t=b_b,
            config=CONFIG,
        )
        dipole_peak = max(dipole_peak, float(np.max(np.abs(cmd.dipole_b_am2))))
        torque_nm[k] = np.linalg.norm(cmd.torque_b_nm)
        torque_fn = dyn.environment_torque_fn(
            inertia=QSAT, r_i_m=r, mag_i_t=b_i, dipole_b_am2=cmd.dipole_b_am2 + residual_dipole_b
        )
        state = dyn.propagate(state, torque_fn, dt_s=CONFIG.control_period_s, inertia=QSAT)
        if k >= settle:
            r1, v1 = _orbit(t + CONFIG.control_period_s)
            dcm_bo = quat_to_dcm(state.q_ib).T @ orbit_frame_dcm(r1, v1).T
            rpy_deg[k - settle] = np.degrees(euler321_from_dcm(dcm_bo))
            omega_y[k - settle] = state.omega_b_rad_s[1]
    peak = np.max(np.abs(rpy_deg), axis=0)
    # measured (roll, pitch, yaw) peaks 1.05°, 0.38°, 0.30°; Fig. 19: pitch < 0.5°, roll/yaw ~3°
    assert peak[1] < 0.5
    assert peak[0] < 3.0 and peak[2] < 3.0
    # the body Y rate averages to the orbital rate −n (Fig. 19b); measured within 0.02 % of n
    # (peak-to-peak excursions 1.3 % of n from the nutation and precession)
    assert abs(np.mean(omega_y) + N_RAD_S) < 0.002 * N_RAD_S
    # torque: acquisition peak 6e-5 N·m, inside the ~1.5e-4 N·m authority of Sec. 4.3; in steady
    # state it mostly cancels the ~2e-6 N·m residual-dipole torque
    assert 1e-5 < torque_nm.max() < 1.6e-4
    assert 5e-7 < np.mean(torque_nm[settle:]) < 1e-5
    assert dipole_peak <= 3.4
