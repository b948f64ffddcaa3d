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
Attitude dynamics.

Euler's equations with the bias wheel, kinematics, gravity gradient, profiles.
"""

from __future__ import annotations

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.frames import (
    normalize,
    orbit_frame_dcm,
    quat_conjugate,
    quat_multiply,
    quat_to_dcm,
    quat_to_rotvec,
    rotvec_to_quat,
)
from ipss_ros.core.world import dynamics as dyn
import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

MU = dyn.MU_EARTH_M3_S2
QSAT = dyn.qsat_inertia()


def _isotropic(i_kg_m2: float = 0.7, wheel_rad_s: float = 0.0) -> dyn.SpacecraftInertia:
    return dyn.SpacecraftInertia(
        inertia_b_kg_m2=np.eye(3) * i_kg_m2, wheel_speed_rad_s=wheel_rad_s
    )


def _angle_rad(q1: np.ndarray, q2: np.ndarray) -> float:
    """
    Rotation angle between two attitudes, accurate down to round-off.

    (atan2 form; ``frames.quat_angle_rad`` uses arccos, which cannot resolve angles below ~3e-8
    rad).
    """
    return float(np.linalg.norm(quat_to_rotvec(quat_multiply(quat_conjugate(q1), q2))))


def _body_energy(state: dyn.AttitudeState, inertia: dyn.SpacecraftInertia) -> float:
    w = state.omega_b_rad_s
    return 0.5 * float(w @ inertia.inertia_b_kg_m2 @ w)


# --- mass properties -----------------------------------------------------------------------


def test_qsat_inertia_is_table3_with_wheel_on_minus_y() -> None:
    m = QSAT.inertia_b_kg_m2
    assert np.allclose(np.diag(m), [0.6349, 0.7960, 0.6238], atol=0.0)
    # products read as matrix entries (module docstring)
    assert (m[0, 1], m[1, 2], m[0, 2]) == (0.0023, 0.0019, -0.0086)
    assert np.array_equal(m, m.T)
    assert np.all(np.linalg.eigvalsh(m) > 0.6)
    alt = dyn.qsat_inertia(products_are_tensor_entries=False).inertia_b_kg_m2
    assert (alt[0, 1], alt[1, 2], alt[0, 2]) == (-0.0023, -0.0019, 0.0086)
    assert np.all(np.linalg.eigvalsh(alt) > 0.6)
    # Table 3: 1.067e-4 kg·m² × 2000 rpm = 0.022347 N·m·s, along −Y_b
    h = QSAT.wheel_momentum_b_nms
    assert h[1] == pytest.approx(-1.067e-4 * 2000.0 * 2.0 * np.pi / 60.0, rel=1e-12)
    assert h[0] == 0.0 and h[2] == 0.0
    assert np.allclose(QSAT.inverse_b @ m, np.eye(3), atol=1e-12)
    assert np.allclose(QSAT.scaled(1.1).inertia_b_kg_m2, 1.1 * m)


@pytest.mark.parametrize(
    'kwargs, key',
    [
        (
            {'inertia_b_kg_m2': [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]},
            'inertia_b_kg_m2',
        ),  # not symmetric
        (
            {'inertia_b_kg_m2': np.diag([1.0, -1.0, 1.0])},
            'inertia_b_kg_m2',
        ),  # not positive definite
        (
            {'inertia_b_kg_m2': np.diag([1.0, 1.0, 3.0])},
            'inertia_b_kg_m2',
        ),  # violates I3 <= I1 + I2
        ({'inertia_b_kg_m2': np.eye(2)}, 'inertia_b_kg_m2'),
        ({'inertia_b_kg_m2': np.eye(3), 'wheel_axis_b': [0.0, 2.0, 0.0]}, 'wheel_axis_b'),
        ({'inertia_b_kg_m2': np.eye(3), 'wheel_inertia_kg_m2': -1.0}, 'wheel_inertia_kg_m2'),
        ({'inertia_b_kg_m2': np.eye(3), 'wheel_speed_rad_s': float('nan')}, 'wheel_speed_rad_s'),
    ],
)
def test_bad_mass_properties_raise_config_error(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        dyn.SpacecraftInertia(**kwargs)
    assert info.value.key == key


# --- torque-free motion --------------------------------------------------------------------


def _tumble_run(dt_s: float, duration_s: float) -> tuple[dyn.AttitudeState, float, float, float]:
    """
    Torque-free Q-SAT tumble.

    Returns the final state, max relative drift of H_i and of ½ωᵀIω, and the peak-to-peak of the
    wheel work term ω·h_w.
    """
    state = dyn.AttitudeState(
        q_ib=normalize([0.1, -0.2, 0.3, 0.9]), omega_b_rad_s=np.array([0.05, -0.03, 0.08])
    )
    h0 = dyn.inertial_momentum_i(state, inertia=QSAT)
    e0 = _body_energy(state, QSAT)
    dh, de, work = 0.0, 0.0, []
    for _ in range(int(round(duration_s / dt_s))):
        state = dyn.propagate(state, np.zeros(3), dt_s=dt_s, inertia=QSAT)
        dh = max(
            dh,
            float(
                np.linalg.norm(dyn.inertial_momentum_i(state, inertia=QSAT) - h0)
                / np.linalg.norm(h0)
            ),
        )
        de = max(de, abs(_body_energy(state, QSAT) - e0) / e0)
        work.append(float(state.omega_b_rad_s @ QSAT.wheel_momentum_b_nms))
    return state, dh, de, float(np.ptp(work)) / e0


def test_torque_free_conserves_inertial_momentum_and_body_energy() -> None:
    # 1000 s of a 0.1 rad/s tumble (≈ 16 revolutions) with the 0.022 N·m·s wheel, dt = 0.5 s.
    # RK4's global error is O(dt⁴): measured drifts are 1.9e-8 (momentum) and 2.5e-9 (energy);
    # the bounds leave a factor ~5 and would be missed by any O(dt) or O(dt²) slip.
    _, dh, de, work = _tumble_run(0.5, 1000.0)
    assert dh < 1e-7
    assert de < 1e-8
    # what is *not* conserved: the rotor's share ω·h_w of the total kinetic energy changes by
    # 2.5 % of ½ωᵀIω (the wheel motor does work to hold the relative speed); 100× above noise.
    assert work > 1e-2


def test_rk4_is_fourth_order() -> None:
    # errors against a dt = 1/32 s reference after 200 s; halving dt must divide them by ~2⁴
    # (measured log2 ratios 4.06 and 4.09)
    ref, *_ = _tumble_run(1.0 / 32.0, 200.0)
    errs = []
    for dt in (2.0, 1.0, 0.5):
        s, *_ = _tumble_run(dt, 200.0)
        errs.append(
            np.linalg.norm(s.omega_b_rad_s - ref.omega_b_rad_s) + _angle_rad(s.q_ib, ref.q_ib)
        )
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 3.7) & (orders < 4.4)), orders


def test_constant_rate_kinematics_matches_scipy() -> None:
    # isotropic body without wheel: ω × Iω = 0 so ω stays constant and q(t) = q0 ⊗ exp(ω t)
    inertia = _isotropic()
    w = np.array([0.02, -0.05, 0.03])
    q0 = normalize([0.3, 0.1, -0.4, 0.8])
    state = dyn.AttitudeState(q_ib=q0, omega_b_rad_s=w)
    t_total = 0.0
    for _ in range(12):
        state = dyn.propagate(state, np.zeros(3), dt_s=10.0, inertia=inertia, substeps=100)
        t_total += 10.0
        expected = Rotation.from_quat(q0) * Rotation.from_rotvec(w * t_total)
        # RK4 on the linear kinematics: phase error ≈ 2 (|ω|h/2)⁵/120 = 2e-15 rad per 0.1 s step,
        # so round-off (1e-16 per step, 1200 steps) dominates; 1e-11 rad leaves a margin
        assert _angle_rad(expected.as_quat(), state.q_ib) < 1e-11
        relative = Rotation.from_quat(q0).inv() * Rotation.from_quat(state.q_ib)
        angle = (np.linalg.norm(w) * t_total + np.pi) % (2 * np.pi) - np.pi
        assert relative.magnitude() == pytest.approx(abs(angle), abs=1e-11)
    assert np.allclose(state.omega_b_rad_s, w, atol=1e-15)


def test_constant_torque_spin_up_closed_form() -> None:
    # isotropic, no wheel, from rest: ω = τ t / I and angle = ½ |τ| t² / I about the torque axis
    inertia = _isotropic(0.5)
    tau = np.array([1e-4, -2e-4, 0.5e-4])
    state = dyn.AttitudeState(q_ib=[0.0, 0.0, 0.0, 1.0], omega_b_rad_s=np.zeros(3))
    state = dyn.propagate(state, tau, dt_s=100.0, inertia=inertia, substeps=100)
    assert np.allclose(state.omega_b_rad_s, tau * 100.0 / 0.5, rtol=1e-12)
    # the angle is quadratic in t: RK4 integrates it exactly up to round-off
    assert np.allclose(quat_to_rotvec(state.q_ib), 0.5 * tau / 0.5 * 100.0**2, rtol=1e-9)


def test_callable_torque_equals_constant_torque() -> None:
    tau = np.array([1e-5, 2e-5, -3e-5])
    s0 = dyn.AttitudeState(
        q_ib=normalize([0.1, 0.2, 0.3, 0.9]), omega_b_rad_s=np.array([0.01, -0.001, 0.002])
    )
    a = dyn.propagate(s0, tau, dt_s=5.0, inertia=QSAT, substeps=5)
    b = dyn.propagate(s0, lambda t, q, w: tau, dt_s=5.0, inertia=QSAT, substeps=5)
    assert np.array_equal(a.q_ib, b.q_ib) and np.array_equal(a.omega_b_rad_s, b.omega_b_rad_s)
    assert np.linalg.norm(a.q_ib) == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize(
    'kwargs', [{'dt_s': 0.0}, {'dt_s': float('nan')}, {'dt_s': 1.0, 'substeps': 0}]
)
def test_propagate_rejects_bad_step(kwargs: dict) -> None:
    s0 = dyn.AttitudeState(q_ib=[0.0, 0.0, 0.0, 1.0], omega_b_rad_s=np.zeros(3))
    with pytest.raises(ConfigError):
        dyn.propagate(s0, np.zeros(3), inertia=QSAT, **kwargs)


def test_attitude_state_validates_and_normalises() -> None:
    s = dyn.AttitudeState(q_ib=[0.0, 0.0, 0.0, -2.0], omega_b_rad_s=[0.0, 0.0, 0.0])
    assert np.array_equal(s.q_ib, [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(ConfigError):
        dyn.AttitudeState(q_ib=[0.0, 0.0, 0.0, 0.0], omega_b_rad_s=np.zeros(3))
    with pytest.raises(ConfigError):
        dyn.AttitudeState(q_ib=[0.0, 0.0, 0.0, 1.0], omega_b_rad_s=[np.nan, 0.0, 0.0])


# --- Jacobians -----------------------------------------------------------------------------


def test_euler_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(7)
    for _ in range(5):
        w = rng.normal(scale=0.05, size=3)
        jac = dyn.euler_jacobian(w, inertia=QSAT)
        num = np.empty((3, 3))
        eps = 1e-6
        for k in range(3):
            d = np.zeros(3)
            d[k] = eps
            num[:, k] = (
                dyn.angular_acceleration_b(w + d, torque_b_nm=np.zeros(3), inertia=QSAT)
                - dyn.angular_acceleration_b(w - d, torque_b_nm=np.zeros(3), inertia=QSAT)
            ) / (2 * eps)
        # ω̇ is quadratic in ω, so central differences are exact up to round-off (~1e-10 here)
        assert np.allclose(jac, num, rtol=0.0, atol=1e-9)


def test_error_state_jacobian_predicts_perturbed_propagation() -> None:
    # q_true = q̂ ⊗ δq(δθ), ω_true = ω̂ + δω: the error [δθ, δω] of two propagated states must
    # follow Φ = Π expm(F(ω̂_k) h) along the nominal trajectory (F of attitude_error_jacobian)
    w_hat = np.array([0.01, -0.02, 0.015])
    a = dyn.AttitudeState(q_ib=normalize([0.2, -0.1, 0.4, 0.9]), omega_b_rad_s=w_hat)
    x0 = np.array([2e-5, -1e-5, 3e-5, -1e-6, 2e-6, 1.5e-6])
    b = dyn.AttitudeState(
        q_ib=quat_multiply(a.q_ib, rotvec_to_quat(x0[:3])), omega_b_rad_s=w_hat + x0[3:]
    )
    phi = np.eye(6)
    h = 0.1
    for _ in range(100):
        a_next = dyn.propagate(a, np.zeros(3), dt_s=h, inertia=QSAT)
        w_mid = 0.5 * (a.omega_b_rad_s + a_next.omega_b_rad_s)
        phi = expm(dyn.attitude_error_jacobian(w_mid, inertia=QSAT) * h) @ phi
        a, b = a_next, dyn.propagate(b, np.zeros(3), dt_s=h, inertia=QSAT)
    err = np.concatenate(
        [
            quat_to_rotvec(quat_multiply(quat_conjugate(a.q_ib), b.q_ib)),
            b.omega_b_rad_s - a.omega_b_rad_s,
        ]
    )
    pred = phi @ x0
    # measured mismatch 1.2e-5 of |δ| (second-order terms ~|δ| = 3e-5 relative, midpoint
    # quadrature O(h²)); a wrong sign or block in F shows up at the 0.1–0.5 level (the error
    # moves by 52 % of |δ| over these 10 s)
    assert np.linalg.norm(err - pred) < 1e-4 * np.linalg.norm(pred)
    assert np.linalg.norm(err - x0) > 0.1 * np.linalg.norm(pred)


# --- gravity gradient ----------------------------------------------------------------------


def test_gravity_gradient_zero_along_principal_axes() -> None:
    diag = dyn.SpacecraftInertia(inertia_b_kg_m2=np.diag([0.6, 0.8, 0.7]))
    r = 6871e3
    for axis in np.eye(3):
        for sign in (1.0, -1.0):
            tau = dyn.gravity_gradient_torque_b(
                nadir_b=sign * axis, orbit_radius_m=r, inertia=diag
            )
            assert np.array_equal(tau, np.zeros(3))
    # the full Q-SAT matrix: zero along its eigenvectors, non-zero along the body axes
    _, vecs = np.linalg.eigh(QSAT.inertia_b_kg_m2)
    for k in range(3):
        tau = dyn.gravity_gradient_torque_b(nadir_b=vecs[:, k], orbit_radius_m=r, inertia=QSAT)
        assert np.linalg.norm(tau) < 1e-20
    tau_nominal = dyn.gravity_gradient_torque_b(
        nadir_b=[0.0, 0.0, 1.0], orbit_radius_m=r, inertia=QSAT
    )
    # with Z_b to nadir: τ = 3n² (−I_yz, I_xz, 0), ~4e-8 N·m from the products of inertia
    n2 = MU / r**3
    assert np.allclose(tau_nominal, 3 * n2 * np.array([-0.0019, -0.0086, 0.0]), rtol=1e-12)


def test_gravity_gradient_45_degree_closed_form() -> None:
    # nadir tilted by θ from Z_b towards Y_b: τ_x = 3n² (I_z − I_y) sinθ cosθ, maximal at 45°
    ix, iy, iz = 0.6349, 0.7960, 0.6238
    diag = dyn.SpacecraftInertia(inertia_b_kg_m2=np.diag([ix, iy, iz]))
    r = 6871e3
    theta = np.radians(45.0)
    nadir = np.array([0.0, np.sin(theta), np.cos(theta)])
    tau = dyn.gravity_gradient_torque_b(nadir_b=nadir, orbit_radius_m=r, inertia=diag)
    expected = 1.5 * MU / r**3 * (iz - iy)
    assert tau[0] == pytest.approx(expected, rel=1e-12)
    assert tau[1] == 0.0 and tau[2] == 0.0
    assert abs(expected) == pytest.approx(3.17e-7, rel=0.01)  # 1.5 n² ΔI with n = 1.11e-3 rad/s
    # the position form gives the same torque, for either sign of the direction
    tau_r = dyn.gravity_gradient_torque_b(r_b_m=-r * nadir, inertia=diag)
    assert np.allclose(tau_r, tau, rtol=1e-12)


def test_gravity_gradient_argument_errors() -> None:
    with pytest.raises(ConfigError):
        dyn.gravity_gradient_torque_b(inertia=QSAT, nadir_b=[0.0, 0.0, 1.0])
    with pytest.raises(ConfigError):
        dyn.gravity_gradient_torque_b(inertia=QSAT, r_b_m=[7e6, 0.0, 0.0], nadir_b=[0.0, 0.0, 1.0])


def test_environment_torque_fn_matches_direct_computation() -> None:
    rng = np.random.default_rng(3)
    r_i = rng.normal(size=3) * 4e6
    b_i = rng.normal(size=3) * 2e-5
    m_b = np.array([1.0, -2.0, 0.5])
    extra = np.array([1e-7, 0.0, -1e-7])
    fn = dyn.environment_torque_fn(
        inertia=QSAT, r_i_m=r_i, mag_i_t=b_i, dipole_b_am2=m_b, extra_torque_b_nm=extra
    )
    for _ in range(3):
        q = normalize(rng.normal(size=4))
        dcm_bi = quat_to_dcm(q).T
        assert np.allclose(dyn.rotate_to_body(q, b_i), dcm_bi @ b_i, rtol=0.0, atol=1e-20)
        direct = (
            dyn.gravity_gradient_torque_b(r_b_m=dcm_bi @ r_i, inertia=QSAT)
            + np.cross(m_b, dcm_bi @ b_i)
            + extra
        )
        assert np.allclose(fn(0.0, q, np.zeros(3)), direct, rtol=1e-12, atol=1e-22)


# --- prescribed profiles -------------------------------------------------------------------


def _circular_orbit(
    t_s: float, *, a_m: float, inc_rad: float, raan_rad: float
) -> tuple[np.ndarray, np.ndarray]:
    n = np.sqrt(MU / a_m**3)
    rot = Rotation.from_euler('ZX', [raan_rad, inc_rad]).as_matrix()
    u = n * t_s
    return a_m * rot @ [np.cos(u), np.sin(u), 0.0], a_m * n * rot @ [-np.sin(u), np.cos(u), 0.0]


def test_ideal_lvlh_rate_is_minus_orbital_rate_on_y() -> None:
    # Table 1: a = 6871 km.  T = 2π √(a³/μ) = 5668 s = 94.5 min (Table 1's "84.5 min" cannot be
    # a 6871 km orbit), so n = 1.1085e-3 rad/s = 0.0635 °/s; Sec. 4.3's "−0.61 °/s … (−0.67 °/s)"
    # are ten times the ~−0.06 °/s that a body-Y rate of a 500 km Earth-pointer can be.
    a = 6871e3
    period = 2 * np.pi * np.sqrt(a**3 / MU)
    assert period / 60.0 == pytest.approx(94.47, abs=0.01)
    for t in (0.0, 1234.0, 4000.0):
        r, v = _circular_orbit(t, a_m=a, inc_rad=np.radians(97.5), raan_rad=0.7)
        q_ib, w_b = dyn.ideal_lvlh_attitude(r, v)
        assert np.allclose(w_b, [0.0, -2 * np.pi / period, 0.0], rtol=1e-12, atol=1e-18)
        assert np.degrees(w_b[1]) == pytest.approx(-0.0635, abs=1e-4)
        dcm_ib = quat_to_dcm(q_ib)
        assert np.allclose(dcm_ib[:, 2], -r / np.linalg.norm(r), atol=1e-12)  # Z_b to nadir
        assert np.allclose(dcm_ib[:, 0], v / np.linalg.norm(v), atol=1e-12)  # X_b forward
    # kinematic consistency: the profile's attitude after dt is q(t) ⊗ exp(ω dt)
    r0, v0 = _circular_orbit(100.0, a_m=a, inc_rad=np.radians(97.5), raan_rad=0.7)
    r1, v1 = _circular_orbit(110.0, a_m=a, inc_rad=np.radians(97.5), raan_rad=0.7)
    q0, w0 = dyn.ideal_lvlh_attitude(r0, v0)
    q1, _ = dyn.ideal_lvlh_attitude(r1, v1)
    assert _angle_rad(quat_multiply(q0, rotvec_to_quat(w0 * 10.0)), q1) < 1e-12


def test_orbit_frame_rate_with_out_of_plane_acceleration() -> None:
    # circular orbit whose plane regresses about Z at Ω̇ (a J2-like motion, exaggerated 100×):
    # compare ω_o with the rate from the time derivative of dcm_oi, [ω_o]× = −(d/dt dcm_oi) dcm_oiᵀ
    a, inc, n, raan_dot = 6871e3, np.radians(97.5), np.sqrt(MU / 6871e3**3), 2e-5

    def pos(t: float) -> np.ndarray:
        return Rotation.from_euler('ZX', [raan_dot * t, inc]).as_matrix() @ (
            a * np.array([np.cos(n * t), np.sin(n * t), 0.0])
        )

    t, h = 500.0, 1.0
    r = pos(t)
    v = (pos(t + h) - pos(t - h)) / (2 * h) - (
        pos(t + 2 * h) - 2 * pos(t + h) + 2 * pos(t - h) - pos(t - 2 * h)
    ) / (12 * h)
    acc = (pos(t + h) - 2 * r + pos(t - h)) / h**2
    w_o = dyn.orbit_frame_rate_o(r, v, a_i_m_s2=acc)
    dcm = [
        orbit_frame_dcm(pos(t + k * h), (pos(t + k * h + 1e-3) - pos(t + k * h - 1e-3)) / 2e-3)
        for k in (-1, 1)
    ]
    dcm_dot = (dcm[1] - dcm[0]) / (2 * h)
    w_skew = -dcm_dot @ orbit_frame_dcm(r, v).T
    w_num = np.array([w_skew[2, 1], w_skew[0, 2], w_skew[1, 0]])
    # the out-of-plane term (ω_z ≈ Ω̇ sin i cos u ~ 1e-5 rad/s) is captured; finite differences
    # with h = 1 s leave errors ~ (n h)² n ≈ 1e-9 rad/s
    assert abs(w_o[2]) > 1e-6
    assert np.allclose(w_o, w_num, rtol=0.0, atol=1e-8)
    # without the acceleration the rate of the orbit plane is missing
    assert abs(dyn.orbit_frame_rate_o(r, v)[2]) == 0.0


def test_inertial_hold_and_tumble() -> None:
    q, w = dyn.inertial_hold([0.0, 0.0, 1.0, 1.0])
    assert np.allclose(q, [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)]) and np.array_equal(
        w, np.zeros(3)
    )
    q0 = normalize([0.1, 0.2, -0.3, 0.9])
    w0 = np.array([0.02, 0.05, -0.01])
    times = np.array([0.0, 0.0, 3.7, 50.0, 120.0])
    qs, ws = dyn.tumble(q0, w0, t_s=times, inertia=QSAT, max_step_s=0.1)
    assert qs.shape == (5, 4) and ws.shape == (5, 3)
    assert np.allclose(qs[0], q0) and np.allclose(ws[1], w0)
    # the same as one direct propagation to 120 s with the same step
    ref = dyn.propagate(
        dyn.AttitudeState(q_ib=q0, omega_b_rad_s=w0),
        np.zeros(3),
        dt_s=120.0,
        inertia=QSAT,
        substeps=1200,
    )
    # the tumble splits the span at the sample times (steps ≤ 0.1 s either way): RK4 O(dt⁴) ~ 1e-10
    assert _angle_rad(qs[-1], ref.q_ib) < 1e-9
    h = [
        dyn.inertial_momentum_i(dyn.AttitudeState(q_ib=qq, omega_b_rad_s=ww), inertia=QSAT)
        for qq, ww in zip(qs, ws)
    ]
    assert np.allclose(h, h[0], rtol=0.0, atol=1e-12)
    with pytest.raises(ConfigError):
        dyn.tumble(q0, w0, t_s=[5.0, 1.0], inertia=QSAT)
