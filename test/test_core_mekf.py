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
Gyro-free MEKF (ipss_ros.core.attitude.mekf).

Jacobians, convergence, eclipse, consistency, geometry, gating.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from ipss_ros.core.attitude import mekf
from ipss_ros.core.attitude.quest import quest, weights_from_sigma
from ipss_ros.core.errors import ConfigError, InputError, IpssError
from ipss_ros.core.frames import (
    normalize,
    quat_conjugate,
    quat_multiply,
    quat_to_dcm,
    quat_to_rotvec,
    rotvec_to_quat,
)
from ipss_ros.core.world import dynamics as dyn
import numpy as np
import pytest
from scipy.stats import chi2

TRUE_INERTIA = dyn.qsat_inertia()
#: Section 4.2 / Table 3: the filter runs with a 10 % inertia error.
FILTER_INERTIA = TRUE_INERTIA.scaled(1.1)

SUN_SIGMA_RAD = math.radians(1.0)
MAG_NOISE_T = 250e-9  # Table 3, per axis

# --- truth scenario: circular sun-synchronous-like orbit, inertial sun, tilted dipole field ------

ORBIT_RADIUS_M = 6871e3
INCLINATION_RAD = math.radians(97.4)
MEAN_MOTION_RAD_S = math.sqrt(dyn.MU_EARTH_M3_S2 / ORBIT_RADIUS_M**3)
EARTH_RATE_RAD_S = 7.2921159e-5
#: Earth's dipole moment [A·m²] (IGRF-13 g10, g11, h11 at 2020: 29 404 nT at the surface → 7.7e22
#: A·m²)
DIPOLE_AM2 = 7.7e22
DIPOLE_TILT_RAD = math.radians(9.6)
MU0_4PI = 1e-7


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


_ORBIT_DCM = _rot_z(math.radians(40.0)) @ _rot_x(INCLINATION_RAD)


def orbit_rv(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and velocity [m/s] on the circular test orbit (inertial frame)."""
    u = MEAN_MOTION_RAD_S * t_s
    r = ORBIT_RADIUS_M * (_ORBIT_DCM @ np.array([math.cos(u), math.sin(u), 0.0]))
    v = (
        ORBIT_RADIUS_M
        * MEAN_MOTION_RAD_S
        * (_ORBIT_DCM @ np.array([-math.sin(u), math.cos(u), 0.0]))
    )
    return r, v


def dipole_field_i(r_i_m: np.ndarray, t_s: float) -> np.ndarray:
    """Tilted centred dipole [T] (moment towards geographic south, turning with the Earth)."""
    m = DIPOLE_AM2 * (
        _rot_z(EARTH_RATE_RAD_S * t_s + 1.0)
        @ np.array([math.sin(DIPOLE_TILT_RAD), 0.0, -math.cos(DIPOLE_TILT_RAD)])
    )
    r = float(np.linalg.norm(r_i_m))
    u = r_i_m / r
    return MU0_4PI / r**3 * (3.0 * (m @ u) * u - m)


SUN_I = normalize([0.3, -0.85, 0.35])
NS_PER_S = 1_000_000_000


@dataclass
class Truth:
    t_s: np.ndarray  # (N,)
    q_ib: np.ndarray  # (N, 4)
    omega_b: np.ndarray  # (N, 3)
    sun_b: np.ndarray  # (N, 3) noisy unit
    mag_b: np.ndarray  # (N, 3) noisy unit
    mag_sigma: np.ndarray  # (N,)
    mag_ref_i: np.ndarray  # (N, 3) unit
    r_i: np.ndarray  # (N, 3)
    mag_t: np.ndarray  # (N, 3) the reading [T]: (I + D) B_b + b_m + noise
    mag_ref_t: np.ndarray  # (N, 3) the reference field [T], inertial


def _tangent_noise(rng: np.random.Generator, v: np.ndarray, sigma: float) -> np.ndarray:
    """Return the unit vector v perturbed by isotropic tangent-plane noise of σ per axis [rad]."""
    e = np.cross(v, rng.normal(size=3))
    e1 = e / np.linalg.norm(e)
    e2 = np.cross(v, e1)
    return normalize(v + sigma * (rng.normal() * e1 + rng.normal() * e2))


def simulate(
    duration_s: float,
    *,
    seed: int,
    torque_noise_nm_rt_hz: float = 0.0,
    disturbance_rw_nm_rt_s: float = 0.0,
    residual_dipole_am2: tuple[float, float, float] = (0.0, 0.0, 0.0),
    constant_torque_b_nm: tuple[float, float, float] = (0.0, 0.0, 0.0),
    inertia: dyn.SpacecraftInertia = TRUE_INERTIA,
    mag_ref_fn=None,
    mag_bias_t: tuple[float, float, float] = (0.0, 0.0, 0.0),
    mag_scale: np.ndarray | None = None,
) -> Truth:
    """
    1 Hz truth: Earth-pointing start (3° off, small nutation), gravity gradient.

    (true inertia), optional residual dipole, constant body torque, white torque noise (ZOH per 1 s
    step, std q_τ/√1 s) and random-walk disturbance (std q_d √1 s per step); sun and magnetometer
    (with an optional bias ``mag_bias_t`` [T] and scale matrix ``mag_scale`` D: ``(I + D) B_b +
    b_m``).
    """
    rng = np.random.default_rng(seed)
    n = int(duration_s) + 1
    r0, v0 = orbit_rv(0.0)
    q0, w0 = dyn.ideal_lvlh_attitude(r0, v0)
    q = quat_multiply(q0, rotvec_to_quat(np.radians([2.0, 1.0, -2.0])))
    state = dyn.AttitudeState(q_ib=q, omega_b_rad_s=w0 + np.array([2e-4, 0.0, -1.5e-4]))
    out = Truth(
        *(
            np.empty(s)
            for s in [(n,), (n, 4), (n, 3), (n, 3), (n, 3), (n,), (n, 3), (n, 3), (n, 3), (n, 3)]
        )
    )
    calib = np.eye(3) + (
        np.zeros((3, 3)) if mag_scale is None else np.asarray(mag_scale, dtype=float)
    )
    mag_bias = np.asarray(mag_bias_t, dtype=float)
    tau_rw = np.array(constant_torque_b_nm, dtype=float)
    m_res = np.asarray(residual_dipole_am2, dtype=float)
    for k in range(n):
        t = float(k)
        r, _ = orbit_rv(t)
        b_i = dipole_field_i(r, t)
        out.t_s[k] = t
        out.q_ib[k] = state.q_ib
        out.omega_b[k] = state.omega_b_rad_s
        out.r_i[k] = r
        dcm_bi = quat_to_dcm(state.q_ib).T
        out.sun_b[k] = _tangent_noise(rng, dcm_bi @ SUN_I, SUN_SIGMA_RAD)
        out.mag_ref_t[k] = b_i
        if mag_ref_fn is None:
            b_b = calib @ (dcm_bi @ b_i) + mag_bias + rng.normal(scale=MAG_NOISE_T, size=3)
            out.mag_t[k] = b_b
            out.mag_b[k] = normalize(b_b)
            out.mag_ref_i[k] = normalize(b_i)
            out.mag_sigma[k] = MAG_NOISE_T / np.linalg.norm(b_i)
        else:
            ref = normalize(mag_ref_fn(t))
            sig = MAG_NOISE_T / np.linalg.norm(b_i)
            out.mag_b[k] = _tangent_noise(rng, dcm_bi @ ref, sig)
            out.mag_t[k] = out.mag_b[k] * np.linalg.norm(b_i)
            out.mag_ref_t[k] = ref * np.linalg.norm(b_i)
            out.mag_ref_i[k] = ref
            out.mag_sigma[k] = sig
        if k == n - 1:
            break
        r_mid, _ = orbit_rv(t + 0.5)
        extra = tau_rw + (
            rng.normal(scale=torque_noise_nm_rt_hz, size=3) if torque_noise_nm_rt_hz > 0 else 0.0
        )
        torque = dyn.environment_torque_fn(
            inertia=inertia,
            r_i_m=r_mid,
            mag_i_t=dipole_field_i(r_mid, t + 0.5),
            dipole_b_am2=m_res,
            extra_torque_b_nm=extra,
        )
        state = dyn.propagate(state, torque, dt_s=1.0, inertia=inertia, substeps=2)
        if disturbance_rw_nm_rt_s > 0:
            tau_rw = tau_rw + rng.normal(scale=disturbance_rw_nm_rt_s, size=3)
    return out


def attitude_error_b(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """δθ_b with q_true = q_est ⊗ δq(δθ_b) [rad]."""
    return quat_to_rotvec(quat_multiply(quat_conjugate(q_est), q_true))


@dataclass
class RunLog:
    err_theta: np.ndarray  # (N, 3) body-frame attitude error [rad]
    err_omega: np.ndarray  # (N, 3) [rad/s]
    cov: np.ndarray  # (N, n, n)
    q_est: np.ndarray  # (N, 4)
    nis: list
    results: list


def run_filter(
    truth: Truth,
    cfg: mekf.MekfConfig,
    *,
    q0: np.ndarray,
    p_theta: np.ndarray,
    w0: np.ndarray,
    p_omega: np.ndarray,
    sun_available=lambda t: True,
    with_field: bool = False,
) -> RunLog:
    """
    Filter at 1 Hz.

    Predict to each stamp (gravity gradient with the known orbit; with ``with_field`` also the
    dipole field for a magnetic torque model), sun then mag.
    """
    f = mekf.Mekf(cfg)
    f.initialise(t_ns=0, q_ib=q0, p_theta_rad2=p_theta, omega_b_rad_s=w0, p_omega_rad2_s2=p_omega)
    n = truth.t_s.size
    log = RunLog(
        np.empty((n, 3)),
        np.empty((n, 3)),
        np.empty((n, cfg.n_error, cfg.n_error)),
        np.empty((n, 4)),
        [],
        [],
    )
    for k in range(n):
        t_ns = int(round(truth.t_s[k] * 1e9))
        if k > 0:
            field = None
            if with_field:  # held over the step, at its middle (as the truth's propagation)
                t_mid = truth.t_s[k] - 0.5
                field = dipole_field_i(orbit_rv(t_mid)[0], t_mid)
            f.predict(t_ns, r_i_m=lambda tn: orbit_rv(tn * 1e-9)[0], mag_i_t=field)
        if sun_available(truth.t_s[k]):
            res = f.update_vector(
                b_meas_b=truth.sun_b[k], r_ref_i=SUN_I, sigma_rad=SUN_SIGMA_RAD, label='sun'
            )
            log.results.append(res)
        res = f.update_vector(
            b_meas_b=truth.mag_b[k],
            r_ref_i=truth.mag_ref_i[k],
            sigma_rad=truth.mag_sigma[k],
            label='mag',
        )
        log.results.append(res)
        st = f.state
        log.err_theta[k] = attitude_error_b(st.q_ib, truth.q_ib[k])
        log.err_omega[k] = truth.omega_b[k] - st.omega_b_rad_s
        log.cov[k] = st.cov
        log.q_est[k] = st.q_ib
    log.nis = [r.nis for r in log.results if r.accepted]
    return log


def nees(log: RunLog, dims: slice = slice(0, 6)) -> np.ndarray:
    e = np.concatenate([log.err_theta, log.err_omega], axis=1)[:, dims]
    p = log.cov[:, dims, dims]
    return np.einsum('ni,ni->n', e, np.linalg.solve(p, e[..., None])[..., 0])


def initial_error(
    truth: Truth, *, seed: int, angle_rad: float, rate_rad_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Initialize estimate ``angle_rad`` and ``rate_rad_s`` off the truth along random axes."""
    rng = np.random.default_rng(seed)
    q0 = quat_multiply(truth.q_ib[0], rotvec_to_quat(normalize(rng.normal(size=3)) * angle_rad))
    w0 = truth.omega_b[0] + normalize(rng.normal(size=3)) * rate_rad_s
    return q0, w0


def sigma_axes(cov: np.ndarray) -> np.ndarray:
    """Per-axis 1σ of the attitude error [rad], (N, 3)."""
    return np.sqrt(np.diagonal(cov[:, :3, :3], axis1=1, axis2=2))


# ================================================================== Jacobians and discretisation


def test_measurement_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = normalize(rng.normal(size=4))
        r = normalize(rng.normal(size=3))
        h, h_theta = mekf.vector_measurement_jacobian(q, r)
        assert np.allclose(h, quat_to_dcm(q).T @ r, atol=1e-15)
        eps = 1e-6
        fd = np.empty((3, 3))
        for j in range(3):
            d = np.zeros(3)
            d[j] = eps
            hp = quat_to_dcm(quat_multiply(q, rotvec_to_quat(d))).T @ r
            hm = quat_to_dcm(quat_multiply(q, rotvec_to_quat(-d))).T @ r
            fd[:, j] = (hp - hm) / (2 * eps)
        # central differences: truncation O(ε²) ≈ 1e-12, round-off ≈ 1e-16/ε = 1e-10
        assert np.allclose(h_theta, fd, atol=1e-9)


def test_reset_jacobian_matches_finite_differences() -> None:
    a = np.array([0.03, -0.04, 0.02])  # a 3° correction
    q_reset_inv = rotvec_to_quat(-a)
    eps = 1e-6
    fd = np.empty((3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        plus = quat_to_rotvec(quat_multiply(q_reset_inv, rotvec_to_quat(a + d)))
        minus = quat_to_rotvec(quat_multiply(q_reset_inv, rotvec_to_quat(a - d)))
        fd[:, j] = (plus - minus) / (2 * eps)
    # exact: exp(a + ε) = exp(a) exp(J_r(a) ε), J_r = I − (1 − cos θ)/θ² [a×] + (θ − sin θ)/θ³
    # [a×]²
    th = float(np.linalg.norm(a))
    ax = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    j_r = np.eye(3) - (1 - math.cos(th)) / th**2 * ax + (th - math.sin(th)) / th**3 * ax @ ax
    assert np.allclose(fd, j_r, atol=1e-9)  # FD truncation O(ε²), round-off 1e-16/ε
    g = mekf.reset_jacobian(a)
    # first order in a: the neglected [a×]²/6 term is at most |a|²/6 = 4.8e-4 here
    assert np.max(np.abs(g - fd)) <= np.dot(a, a) / 6
    # and the correction is real: I alone is off by ½|a|
    assert np.max(np.abs(np.eye(3) - fd)) > 0.01


def _error_between(
    q_a: np.ndarray, w_a: np.ndarray, q_b: np.ndarray, w_b: np.ndarray
) -> np.ndarray:
    return np.concatenate([quat_to_rotvec(quat_multiply(quat_conjugate(q_a), q_b)), w_b - w_a])


def _fd_transition(
    q: np.ndarray,
    w: np.ndarray,
    tau: np.ndarray,
    r_i: np.ndarray,
    m_b: np.ndarray,
    b_i: np.ndarray,
    dt: float,
    substeps: int,
) -> np.ndarray:
    """9×9 transition of [δθ, δω, δτ] by central differences of dynamics.propagate."""
    scales = np.array([1e-6] * 3 + [1e-8] * 3 + [1e-9] * 3)

    def run(dx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        st = dyn.AttitudeState(
            q_ib=quat_multiply(q, rotvec_to_quat(dx[:3])), omega_b_rad_s=w + dx[3:6]
        )
        torque = dyn.environment_torque_fn(
            inertia=FILTER_INERTIA,
            r_i_m=r_i,
            mag_i_t=b_i,
            dipole_b_am2=m_b,
            extra_torque_b_nm=tau + dx[6:9],
        )
        out = dyn.propagate(st, torque, dt_s=dt, inertia=FILTER_INERTIA, substeps=substeps)
        return out.q_ib, out.omega_b_rad_s

    q0, w0 = run(np.zeros(9))
    phi = np.zeros((9, 9))
    phi[6:, 6:] = np.eye(3)
    for j in range(9):
        d = np.zeros(9)
        d[j] = scales[j]
        qp, wp = run(d)
        qm, wm = run(-d)
        phi[:6, j] = (_error_between(q0, w0, qp, wp) - _error_between(q0, w0, qm, wm)) / (
            2 * scales[j]
        )
    return phi


@pytest.mark.parametrize(
    'omega_b', [np.array([2e-4, -1.1e-3, -1.5e-4]), np.array([0.02, -0.05, 0.03])]
)
def test_error_state_jacobian_matches_finite_differences(omega_b: np.ndarray) -> None:
    """
    Check F against the nonlinear dynamics.

    Gravity gradient, dipole torque and disturbance column included: over 1 ms, Φ ≈ I + F dt up
    to ½F²dt² (≤ 1e-3 relative for |F| ≤ 1).
    """
    q = normalize([0.2, -0.4, 0.1, 0.85])
    r_i, _ = orbit_rv(700.0)
    b_i = dipole_field_i(r_i, 700.0)
    m_b = np.array([1.0, -2.0, 0.5])  # a strong magnetorquer command: τ ≈ 1e-4 N·m
    tau = np.array([1e-6, -2e-6, 5e-7])
    dt = 1e-3
    f = mekf.error_state_jacobian(
        q,
        omega_b,
        inertia=FILTER_INERTIA,
        estimate_disturbance_torque=True,
        r_i_m=r_i,
        dipole_b_am2=m_b,
        mag_i_t=b_i,
    )
    phi_fd = _fd_transition(q, omega_b, tau, r_i, m_b, b_i, dt, substeps=1)
    # compare (Φ − I)/dt with the exact exponential of the frozen F (so the ½F²dt term cancels);
    # what remains is the frozen-F error ½Ḟdt (Ḟ ≲ 1e-3 here → 5e-7) and the FD round-off,
    # ~1e-16·|x| / (scale · dt): 1e-16 / (1e-9 · 1e-3) = 1e-4 on the δτ columns, 1e-7 elsewhere
    phi_exact, _ = mekf.discretise(f, np.zeros((9, 9)), dt_s=dt)
    diff = np.abs((phi_fd - phi_exact) / dt)[:6]
    assert np.all(diff[:, :6] < 1e-5), diff[:, :6].max()
    assert np.all(diff[:, 6:] < 1e-3), diff[:, 6:].max()
    # ... against entries of order 1 (δθ̇/δω), |ω| and 0.035 (gyroscopic), 1.5 (I⁻¹) and the torque
    # partials, which are not negligible here (they are part of what is tested)
    assert np.max(np.abs(f[3:6, :3])) > 1e-5
    assert np.allclose(f[3:6, 6:9], FILTER_INERTIA.inverse_b)
    assert mekf.error_state_jacobian(
        q, omega_b, inertia=FILTER_INERTIA, estimate_disturbance_torque=False
    ).shape == (6, 6)


def test_discretisation_matches_scipy_and_one_second_propagation() -> None:
    from scipy.linalg import expm

    q = normalize([0.2, -0.4, 0.1, 0.85])
    w = np.array([2e-4, -1.1e-3, -1.5e-4])
    r_i, _ = orbit_rv(700.0)
    b_i = dipole_field_i(r_i, 700.0)
    m_b = np.array([0.5, -0.3, 0.2])
    f = mekf.error_state_jacobian(
        q,
        w,
        inertia=FILTER_INERTIA,
        estimate_disturbance_torque=True,
        r_i_m=r_i,
        dipole_b_am2=m_b,
        mag_i_t=b_i,
    )
    filt = mekf.Mekf(mekf.MekfConfig(inertia=FILTER_INERTIA))
    qc = filt.process_noise_density  # torque noise through I⁻¹, disturbance random walk
    phi, qd = mekf.discretise(f, qc, dt_s=1.0)
    # Van Loan with scipy's Padé exponential: the same to round-off
    n = 9
    vl = np.block([[-f, qc], [np.zeros((n, n)), f.T]])
    e = expm(vl)
    assert np.allclose(phi, e[n:, n:].T, rtol=0, atol=1e-13)
    assert np.allclose(qd, e[n:, n:].T @ e[:n, n:], rtol=1e-9, atol=1e-30)
    # Q_d = ∫ Φ(s) Qc Φ(s)ᵀ ds by Simpson's rule on 201 nodes (error ~ |F|⁴ h⁴ ≈ 1e-12 relative)
    s = np.linspace(0.0, 1.0, 201)
    vals = np.array([expm(f * si) @ qc @ expm(f * si).T for si in s])
    wts = np.ones(s.size)
    wts[1:-1:2], wts[2:-1:2] = 4.0, 2.0
    simpson = np.tensordot(wts, vals, axes=1) * (s[1] - s[0]) / 3.0
    assert np.allclose(qd, simpson, rtol=1e-7, atol=1e-30)
    # Φ over a 1 s step against the nonlinear propagation: the frozen-F error is ½ Ḟ dt², with
    # |Ḟ| ≈ |∂F/∂ω| |ω̇| ≲ 1e-5 at these rates → 1e-5 absolute
    phi_fd = _fd_transition(q, w, np.zeros(3), r_i, m_b, b_i, 1.0, substeps=20)
    assert np.max(np.abs(phi - phi_fd)[:6]) < 1e-4


# ================================================================== filter behaviour

CONVERGE_S = 30
RATE_CONVERGE_S = 60


@pytest.mark.parametrize('estimate_disturbance', [True, False])
def test_converges_from_30_degrees(estimate_disturbance: bool) -> None:
    """
    30° and 0.01 rad/s initial error, sun (1°) + magnetometer.

    (250 nT) at 1 Hz, Earth-pointing start with the wheel, gravity gradient and a 0.04 A·m²
    residual dipole in the truth, filter with the 10 % inertia error.

    N = 30 s for attitude < 1°: two non-parallel vectors fix the attitude at every epoch (QUEST
    alone is good to ~1.2° here), so the attitude error collapses within a few updates; the margin
    covers the linearisation of the first 30° update. The rate needs a few more epochs of
    attitude differences: < 0.05°/s after 60 s.
    Without the disturbance state the white torque noise must cover the residual-dipole torque
    (~1e-6 N·m), hence q_τ = 1e-5 N·m/√Hz for that variant.
    """
    truth = simulate(600, seed=21, residual_dipole_am2=(0.02, 0.03, -0.02))
    kw = {} if estimate_disturbance else {'torque_noise_nm_rt_hz': 1e-5}
    cfg = mekf.MekfConfig(
        inertia=FILTER_INERTIA, estimate_disturbance_torque=estimate_disturbance, **kw
    )
    q0, w0 = initial_error(truth, seed=22, angle_rad=math.radians(30.0), rate_rad_s=0.01)
    assert math.degrees(np.linalg.norm(attitude_error_b(q0, truth.q_ib[0]))) == pytest.approx(30.0)
    log = run_filter(
        truth,
        cfg,
        q0=q0,
        p_theta=np.eye(3) * math.radians(30.0) ** 2,
        w0=w0,
        p_omega=np.eye(3) * 0.01**2,
    )
    err_deg = np.degrees(np.linalg.norm(log.err_theta, axis=1))
    rate_err_deg_s = np.degrees(np.linalg.norm(log.err_omega, axis=1))
    assert np.all(err_deg[CONVERGE_S:] < 1.0), (
        np.argmax(err_deg < 1.0),
        err_deg[CONVERGE_S:].max(),
    )
    assert np.all(rate_err_deg_s[RATE_CONVERGE_S:] < 0.05), rate_err_deg_s[RATE_CONVERGE_S:].max()
    # steady state (200–600 s): each axis within 3σ of the filter's covariance at ≥ 99 % of the
    # epochs (a Gaussian leaves 0.27 % outside; the margin absorbs the inertia-error mismatch and
    # the ~100 s correlation of the errors, i.e. only ~4 independent samples per axis)
    outside = np.abs(log.err_theta[200:]) > 3.0 * sigma_axes(log.cov[200:])
    assert outside.mean() <= 0.01, outside.mean()
    assert all(r.accepted for r in log.results[:10])  # the large first innovations are not gated
    # the iterated update of the first epoch: from 30° to QUEST-level error in one sun + mag pair
    # (a one-step EKF leaves up to ~25° here, its linearisation residual of the 30° rotation)
    assert log.results[0].iterations > 1 and err_deg[0] < 5.0, (
        log.results[0].iterations,
        err_deg[0],
    )
    assert all(
        r.iterations == 1 for r in log.results[400:] if r.accepted
    )  # steady-state corrections < 1°


def test_disturbance_torque_is_estimated() -> None:
    """
    Check that a constant body torque (2.7 µN·m) in the truth.

    Τ̂ within 3σ after 600 s, σ < 30 % of |τ|.
    """
    tau = np.array([2e-6, -1.5e-6, 1e-6])
    truth = simulate(600, seed=31, constant_torque_b_nm=tuple(tau))
    cfg = mekf.MekfConfig(inertia=TRUE_INERTIA)
    f = mekf.Mekf(cfg)
    f.initialise(
        t_ns=0,
        q_ib=truth.q_ib[0],
        p_theta_rad2=np.eye(3) * math.radians(1.0) ** 2,
        omega_b_rad_s=truth.omega_b[0],
        p_omega_rad2_s2=np.eye(3) * 1e-8,
    )
    for k in range(truth.t_s.size):
        if k:
            f.predict(k * 10**9, r_i_m=lambda tn: orbit_rv(tn * 1e-9)[0])
        f.update_vector(
            b_meas_b=truth.sun_b[k], r_ref_i=SUN_I, sigma_rad=SUN_SIGMA_RAD, label='sun'
        )
        f.update_vector(
            b_meas_b=truth.mag_b[k],
            r_ref_i=truth.mag_ref_i[k],
            sigma_rad=truth.mag_sigma[k],
            label='mag',
        )
    st = f.state
    sig = np.sqrt(np.diag(st.cov)[6:9])
    assert np.all(np.abs(st.disturbance_b_nm - tau) <= 3.0 * sig), (st.disturbance_b_nm, sig)
    assert np.all(sig < 0.3 * np.linalg.norm(tau))
    assert st.cov.shape == (9, 9)


ECLIPSE_START_S = 200
ECLIPSE_S = 2100  # 35 min, the eclipse of a 500 km orbit (not a stand-in)
AFTER_S = 300


def test_eclipse_magnetometer_only_stays_consistent_and_recovers() -> None:
    """
    35 min without sun updates (10 % inertia error, residual dipole in the truth).

    With the field alone the rotation about B is unobserved at each instant; it becomes observable
    again only as B turns in the inertial frame (twice per orbit) through the dynamics, so the
    error grows — but within the covariance: each axis within 3σ at ≥ 99 % of the eclipse epochs,
    and no epoch beyond χ²₃(99.99 %) = 21.1. After the sun returns, < 0.5° within 60 s and σ back
    to within 1.5× of its pre-eclipse value.
    """
    duration = ECLIPSE_START_S + ECLIPSE_S + AFTER_S
    truth = simulate(duration, seed=41, residual_dipole_am2=(0.02, 0.03, -0.02))
    cfg = mekf.MekfConfig(inertia=FILTER_INERTIA)
    in_eclipse = lambda t: ECLIPSE_START_S <= t < ECLIPSE_START_S + ECLIPSE_S  # noqa: E731
    log = run_filter(
        truth,
        cfg,
        q0=truth.q_ib[0],
        p_theta=np.eye(3) * math.radians(1.0) ** 2,
        w0=truth.omega_b[0],
        p_omega=np.eye(3) * 1e-8,
        sun_available=lambda t: not in_eclipse(t),
    )
    ecl = slice(ECLIPSE_START_S, ECLIPSE_START_S + ECLIPSE_S)
    sig = sigma_axes(log.cov)
    sig_max = np.sqrt(np.linalg.eigvalsh(log.cov[:, :3, :3])[:, -1])
    assert sig_max[ecl].max() > 3.0 * sig_max[ECLIPSE_START_S - 1]  # the covariance does open up
    outside = np.abs(log.err_theta[ecl]) > 3.0 * sig[ecl]
    assert outside.mean() <= 0.01, outside.mean()
    n3 = nees(log, slice(0, 3))
    assert n3[ecl].max() < chi2.ppf(0.9999, 3), n3[ecl].max()
    end = ECLIPSE_START_S + ECLIPSE_S
    err_deg = np.degrees(np.linalg.norm(log.err_theta, axis=1))
    assert np.all(err_deg[end + 60:] < 0.5), err_deg[end + 60:].max()
    assert sig_max[-1] < 1.5 * sig_max[ECLIPSE_START_S - 1]
    assert sum(not r.accepted for r in log.results) <= 0.005 * len(log.results)


@pytest.mark.parametrize('variant', ['plain', 'residual_dipole', 'sun_bias'])
def test_consistency_nees_and_nis_over_3000_s(variant: str) -> None:
    """
    Match model.

    (filter inertia = truth, truth driven by the filter's own torque noise and disturbance random
    walk; ``residual_dipole``: also a 0.087 A·m² residual dipole that the filter estimates, told
    the field; ``sun_bias``: the sun vector also carries a first-order Gauss–Markov bias, 1°/600 s,
    drawn exactly as the filter models it): the definitional check of the covariance.

    NEES of [δθ, δω] (6 DOF) sampled every 100 s after a 200 s burn-in — the whitened errors'
    autocorrelation is ≈ 0.1 at 60 s and ≈ 0 at 100 s, so the 29 samples are independent — has
    a mean whose 95 % band is χ²(6·29)/29 ∈ [4.81, 7.32]. The NIS of the 2-DOF vector updates is
    white for a consistent filter, so the mean over the N ≈ 6000 accepted updates is normal to
    within the CLT: the accepted values follow χ²₂ (exponential, mean 2) truncated at the gate c,
    mean 2 − c e^(−c/2)/(1 − e^(−c/2)) = 1.986, variance 4 − c² e^(−c/2)/(1 − e^(−c/2))² = 3.81,
    95 % band ±1.96 √(3.81/N) ≈ ±0.05. The gate rejects 0.1 % of a consistent filter's updates:
    at most 15 of 6000 (the binomial's 99.9 % quantile).
    """
    residual_dipole = variant == 'residual_dipole'
    bias_sigma, bias_tau = (math.radians(1.0), 600.0) if variant == 'sun_bias' else (0.0, 600.0)
    cfg = mekf.MekfConfig(
        inertia=TRUE_INERTIA,
        estimate_residual_dipole=residual_dipole,
        observation_bias_sigma_rad=bias_sigma,
        observation_bias_time_constant_s=bias_tau,
    )
    truth = simulate(
        3000,
        seed=51,
        torque_noise_nm_rt_hz=cfg.torque_noise_nm_rt_hz,
        disturbance_rw_nm_rt_s=cfg.disturbance_noise_nm_rt_s,
        residual_dipole_am2=(0.05, 0.05, 0.05) if residual_dipole else (0.0, 0.0, 0.0),
    )
    if bias_sigma > 0.0:
        rng = np.random.default_rng(53)
        a = math.exp(-1.0 / bias_tau)
        beta = rng.normal(scale=bias_sigma, size=3)  # stationary start, as the filter's prior
        sun = np.empty_like(truth.sun_b)
        for k in range(sun.shape[0]):
            sun[k] = normalize(truth.sun_b[k] + beta)
            beta = a * beta + rng.normal(scale=bias_sigma * math.sqrt(1.0 - a * a), size=3)
        truth = Truth(**{**truth.__dict__, 'sun_b': sun})
    q0, w0 = initial_error(truth, seed=52, angle_rad=math.radians(2.0), rate_rad_s=3e-4)
    log = run_filter(
        truth,
        cfg,
        q0=q0,
        p_theta=np.eye(3) * math.radians(2.0) ** 2,
        w0=w0,
        p_omega=np.eye(3) * (3e-4) ** 2,
        with_field=residual_dipole,
    )
    n6 = nees(log)
    samples = n6[200::100]
    k = samples.size
    lo, hi = chi2.ppf([0.025, 0.975], 6 * k) / k
    assert lo <= samples.mean() <= hi, (samples.mean(), lo, hi)
    nis = np.asarray(log.nis)
    c = cfg.gate_nis
    tail = math.exp(-c / 2)
    mean_t = 2.0 - c * tail / (1.0 - tail)
    var_t = 4.0 - c**2 * tail / (1.0 - tail) ** 2
    half = 1.96 * math.sqrt(var_t / nis.size)
    assert abs(nis.mean() - mean_t) <= half, (nis.mean(), mean_t, half)
    assert sum(not r.accepted for r in log.results) <= 15


NEAR_START_S, NEAR_END_S, RAMP_S = 250.0, 850.0, 120.0
_NEAR_AXIS_I = normalize(np.cross(SUN_I, [0.0, 0.0, 1.0]))


def _near_parallel_field(t_s: float) -> np.ndarray:
    """Return a field direction 60° from the sun, closing to 3° over [250, 850] s (120 s ramps)."""
    lo, hi = math.radians(3.0), math.radians(60.0)
    if t_s < NEAR_START_S - RAMP_S or t_s > NEAR_END_S + RAMP_S:
        a = hi
    elif NEAR_START_S <= t_s <= NEAR_END_S:
        a = lo
    else:
        x = (NEAR_START_S - t_s) / RAMP_S if t_s < NEAR_START_S else (t_s - NEAR_END_S) / RAMP_S
        a = lo + (hi - lo) * 0.5 * (1.0 - math.cos(math.pi * x))
    return quat_to_dcm(rotvec_to_quat(_NEAR_AXIS_I * a)) @ SUN_I


def _step_deg(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Per-epoch change of the estimate beyond the true motion [deg]."""
    d_est = quat_multiply(quat_conjugate(q_est[:-1]), q_est[1:])
    d_true = quat_multiply(quat_conjugate(q_true[:-1]), q_true[1:])
    return np.degrees(
        np.linalg.norm(quat_to_rotvec(quat_multiply(quat_conjugate(d_est), d_true)), axis=1)
    )


def test_near_parallel_sun_and_field_no_jump() -> None:
    """
    Sun and field 3° apart for 600 s.

    The filter coasts on its dynamics with the covariance opening along the common line, and no
    epoch-to-epoch jump.

    Bounds: a step of the estimate beyond the true motion ≤ 1° (one sun-measurement σ) at every
    epoch after the first 10 s, while QUEST on the same vectors is off by tens of degrees
    (σ/sin 3° ≈ 19°); σ about the sun line at the end of the segment ≥ 3× its value before it; the
    error about that line within 4σ at every epoch of the segment (a consistent filter exceeds 4σ
    with probability 6e-5 per independent sample, and the 600 s hold has ~6 of them at the
    ~100 s error correlation time).
    """
    truth = simulate(
        1100, seed=61, residual_dipole_am2=(0.02, 0.03, -0.02), mag_ref_fn=_near_parallel_field
    )
    cfg = mekf.MekfConfig(inertia=FILTER_INERTIA)
    log = run_filter(
        truth,
        cfg,
        q0=truth.q_ib[0],
        p_theta=np.eye(3) * math.radians(1.0) ** 2,
        w0=truth.omega_b[0],
        p_omega=np.eye(3) * 1e-8,
    )
    step = _step_deg(log.q_est, truth.q_ib)
    assert step[10:].max() <= 1.0, step[10:].max()
    sun_b = np.einsum('nji,j->ni', quat_to_dcm(log.q_est), SUN_I)
    sig_axis = np.sqrt(np.einsum('ni,nij,nj->n', sun_b, log.cov[:, :3, :3], sun_b))
    err_axis = np.einsum('ni,ni->n', sun_b, log.err_theta)
    before, end = int(NEAR_START_S - RAMP_S) - 1, int(NEAR_END_S)
    assert sig_axis[end] >= 3.0 * sig_axis[before], (
        np.degrees(sig_axis[before]),
        np.degrees(sig_axis[end]),
    )
    seg = slice(int(NEAR_START_S), int(NEAR_END_S))
    assert np.max(np.abs(err_axis[seg]) / sig_axis[seg]) <= 4.0
    # the single-frame solution on the same data does jump
    # (QUEST declares some epochs degenerate outright: the noisy vectors come within 1°)
    quest_err, quest_q, quest_k = [], [], []
    for k in range(int(NEAR_START_S), int(NEAR_END_S)):
        sol = quest(
            obs_b=np.stack([truth.sun_b[k], truth.mag_b[k]]),
            ref_i=np.stack([SUN_I, truth.mag_ref_i[k]]),
            weights=weights_from_sigma(sigma_rad=np.array([SUN_SIGMA_RAD, truth.mag_sigma[k]])),
        )
        if sol.ok:
            quest_err.append(
                math.degrees(np.linalg.norm(attitude_error_b(sol.q_ib, truth.q_ib[k])))
            )
            quest_q.append(sol.q_ib)
            quest_k.append(k)
    assert np.mean(quest_err) > 5.0
    quest_steps = _step_deg(np.array(quest_q), truth.q_ib[quest_k])
    assert np.median(quest_steps) > 10.0 * step[seg].max()
    err_deg = np.degrees(np.linalg.norm(log.err_theta, axis=1))
    assert err_deg[int(NEAR_START_S): int(NEAR_END_S)].max() < 4.0  # vs QUEST's tens of degrees


def _steady_filter(seconds: int, seed: int) -> tuple[mekf.Mekf, Truth]:
    truth = simulate(seconds, seed=seed)
    f = mekf.Mekf(mekf.MekfConfig(inertia=FILTER_INERTIA))
    f.initialise(
        t_ns=0,
        q_ib=truth.q_ib[0],
        p_theta_rad2=np.eye(3) * math.radians(1.0) ** 2,
        omega_b_rad_s=truth.omega_b[0],
        p_omega_rad2_s2=np.eye(3) * 1e-8,
    )
    return f, truth


def _feed(f: mekf.Mekf, truth: Truth, k: int) -> None:
    if k:
        f.predict(k * 10**9, r_i_m=truth.r_i[k])
    f.update_vector(b_meas_b=truth.sun_b[k], r_ref_i=SUN_I, sigma_rad=SUN_SIGMA_RAD, label='sun')
    f.update_vector(
        b_meas_b=truth.mag_b[k],
        r_ref_i=truth.mag_ref_i[k],
        sigma_rad=truth.mag_sigma[k],
        label='mag',
    )


def _same_state(a: mekf.FilterState, b: mekf.FilterState) -> bool:
    return (
        a.t_ns == b.t_ns
        and np.array_equal(a.q_ib, b.q_ib)
        and np.array_equal(a.omega_b_rad_s, b.omega_b_rad_s)
        and np.array_equal(a.cov, b.cov)
        and np.array_equal(a.disturbance_b_nm, b.disturbance_b_nm)
    )


def test_outlier_is_gated_counted_and_has_no_effect() -> None:
    import copy

    f, truth = _steady_filter(200, seed=71)
    for k in range(150):
        _feed(f, truth, k)
    stats0 = f.stats
    twin = copy.deepcopy(f)
    f.predict(150 * 10**9, r_i_m=truth.r_i[150])
    twin.predict(150 * 10**9, r_i_m=truth.r_i[150])
    before = f.state
    perp = normalize(np.cross(truth.sun_b[150], [0.0, 0.0, 1.0]))
    outlier = quat_to_dcm(rotvec_to_quat(perp * math.radians(30.0))) @ truth.sun_b[150]
    res = f.update_vector(b_meas_b=outlier, r_ref_i=SUN_I, sigma_rad=SUN_SIGMA_RAD, label='sun')
    assert not res.accepted and res.reason == 'gated' and res.dof == 2
    # 30° against an innovation σ of ~1° (sun noise ⊕ the prior): NIS ≈ (30/1)² ≈ 900
    assert res.nis > 30 * res.gate_nis
    assert math.degrees(res.innovation_angle_rad) == pytest.approx(
        30.0, abs=2.0
    )  # ± the noise of b and q̂
    assert res.gate_nis == pytest.approx(chi2.ppf(0.999, 2), rel=1e-12)
    assert _same_state(f.state, before)
    assert f.stats.rejected.get('sun', 0) == stats0.rejected.get('sun', 0) + 1
    for k in range(150, 200):
        if k > 150:
            f.predict(k * 10**9, r_i_m=truth.r_i[k])
            twin.predict(k * 10**9, r_i_m=truth.r_i[k])
        for filt in (f, twin):
            filt.update_vector(
                b_meas_b=truth.sun_b[k], r_ref_i=SUN_I, sigma_rad=SUN_SIGMA_RAD, label='sun'
            )
            filt.update_vector(
                b_meas_b=truth.mag_b[k],
                r_ref_i=truth.mag_ref_i[k],
                sigma_rad=truth.mag_sigma[k],
                label='mag',
            )
    # the run with the rejected outlier is bit-identical to the one that never saw it
    assert _same_state(f.state, twin.state)
    assert f.stats.accepted == twin.stats.accepted
    # an outlier on the magnetometer as well
    bad_mag = quat_to_dcm(rotvec_to_quat(np.radians([0.0, 30.0, 0.0]))) @ truth.mag_b[199]
    res = f.update_vector(
        b_meas_b=bad_mag, r_ref_i=truth.mag_ref_i[199], sigma_rad=truth.mag_sigma[199], label='mag'
    )
    assert not res.accepted and f.stats.rejected['mag'] >= 1
    # a filter that rejects everything asks for re-initialisation
    assert f.stats.consecutive_rejections == 1 and not f.needs_reinit(f.t_ns)
    for _ in range(f.config.max_consecutive_rejections - 1):
        f.update_vector(
            b_meas_b=bad_mag,
            r_ref_i=truth.mag_ref_i[199],
            sigma_rad=truth.mag_sigma[199],
            label='mag',
        )
    assert f.needs_reinit(f.t_ns)
    assert f.update_vector(
        b_meas_b=truth.mag_b[199], r_ref_i=truth.mag_ref_i[199], sigma_rad=truth.mag_sigma[199]
    ).accepted
    assert f.stats.consecutive_rejections == 0 and not f.needs_reinit(f.t_ns)


@pytest.mark.parametrize(
    'b, r, sigma, reason',
    [
        ([np.nan, 0.0, 1.0], [1.0, 0.0, 0.0], 0.01, 'invalid_vector'),
        ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.01, 'invalid_vector'),
        ([1.0, 0.0, 0.0], [np.inf, 0.0, 0.0], 0.01, 'invalid_vector'),
        ([1.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.01, 'invalid_vector'),
        ([1.0, 0.0], [1.0, 0.0, 0.0], 0.01, 'invalid_vector'),
        ([1.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.0, 'invalid_weight'),
        ([1.0, 0.0, 0.0], [1.0, 0.0, 0.0], np.nan, 'invalid_weight'),
        ([1.0, 0.0, 0.0], [1.0, 0.0, 0.0], -1.0, 'invalid_weight'),
    ],
)
def test_bad_vector_input_raises_and_leaves_state(
    b: list, r: list, sigma: float, reason: str
) -> None:
    f, truth = _steady_filter(3, seed=81)
    for k in range(3):
        _feed(f, truth, k)
    before = f.state
    with pytest.raises(InputError) as info:
        f.update_vector(b_meas_b=b, r_ref_i=r, sigma_rad=sigma)
    assert info.value.reason == reason
    assert _same_state(f.state, before)


def test_bad_predict_input_raises_and_leaves_state() -> None:
    f, truth = _steady_filter(3, seed=82)
    for k in range(3):
        _feed(f, truth, k)
    before = f.state
    t = f.t_ns
    cases = [
        (lambda: f.predict(t - 1), 'stale_measurement'),
        (lambda: f.predict(float(t + 10**9)), 'invalid_stamp'),
        (lambda: f.predict(t + 10**9, r_i_m=[np.nan, 0.0, 7e6]), 'invalid_orbit'),
        (lambda: f.predict(t + 10**9, r_i_m=[0.0, 0.0, 0.0]), 'invalid_orbit'),
        (
            lambda: f.predict(
                t + 3 * 10**9,
                r_i_m=lambda tn: [np.nan] * 3 if tn > t + 2 * 10**9 else truth.r_i[2],
            ),
            'invalid_orbit',
        ),
        (lambda: f.predict(t + 10**9, control_torque_b_nm=[np.inf, 0.0, 0.0]), 'invalid_torque'),
        (lambda: f.predict(t + 10**9, dipole_b_am2=[1.0, 0.0, 0.0]), 'invalid_torque'),
        (
            lambda: f.predict(t + 10**9, dipole_b_am2=[1.0, 0.0, 0.0], mag_i_t=[np.nan, 0.0, 0.0]),
            'invalid_field',
        ),
    ]
    for call, reason in cases:
        with pytest.raises(InputError) as info:
            call()
        assert info.value.reason == reason
        assert _same_state(f.state, before)
    # equal stamp: no change
    assert _same_state(f.predict(t), before)


def test_mixed_bad_inputs_never_produce_nan_or_non_unit_quaternion() -> None:
    """
    Check that a 300 s run where a third of the vectors are NaN, zero or infinite.

    Every bad call is rejected with InputError, the state stays finite and unit, and the run still
    tracks.
    """
    f, truth = _steady_filter(300, seed=83)
    rng = np.random.default_rng(84)
    bad_vectors = [np.array([np.nan, 0.0, 0.0]), np.zeros(3), np.array([0.0, np.inf, 1.0])]
    n_bad = 0
    for k in range(300):
        if k:
            f.predict(k * 10**9, r_i_m=truth.r_i[k])
        for b, r, s in (
            (truth.sun_b[k], SUN_I, SUN_SIGMA_RAD),
            (truth.mag_b[k], truth.mag_ref_i[k], truth.mag_sigma[k]),
        ):
            if rng.random() < 1 / 3:
                b = bad_vectors[rng.integers(3)]
                with pytest.raises(InputError):
                    f.update_vector(b_meas_b=b, r_ref_i=r, sigma_rad=s)
                n_bad += 1
            else:
                f.update_vector(b_meas_b=b, r_ref_i=r, sigma_rad=s)
            st = f.state
            assert np.all(np.isfinite(st.q_ib)) and abs(np.linalg.norm(st.q_ib) - 1.0) < 1e-12
            assert np.all(np.isfinite(st.cov)) and np.all(np.isfinite(st.omega_b_rad_s))
    assert n_bad > 150
    assert math.degrees(np.linalg.norm(attitude_error_b(f.state.q_ib, truth.q_ib[-1]))) < 1.0


def test_numeric_failure_raises_filter_diverged_and_keeps_state() -> None:
    f = mekf.Mekf(mekf.MekfConfig(inertia=FILTER_INERTIA))
    f.initialise(
        t_ns=0,
        q_ib=[0.0, 0.0, 0.0, 1.0],
        p_theta_rad2=np.eye(3) * 1e-4,
        omega_b_rad_s=[1e150, 0.0, 0.0],
        p_omega_rad2_s2=np.eye(3) * 1e-8,
    )
    before = f.state
    with pytest.raises(mekf.FilterDiverged) as info:
        f.predict(10**9)
    assert isinstance(info.value, IpssError)
    assert _same_state(f.state, before)
    # the node's remedy: re-initialise
    f.initialise(
        t_ns=0,
        q_ib=[0.0, 0.0, 0.0, 1.0],
        p_theta_rad2=np.eye(3) * 1e-4,
        omega_b_rad_s=[0.0, -1e-3, 0.0],
        p_omega_rad2_s2=np.eye(3) * 1e-8,
    )
    assert np.all(np.isfinite(f.predict(10**9).q_ib))


def test_initialise_from_quest_outputs_and_reinit_policy() -> None:
    truth = simulate(5, seed=91)
    w = weights_from_sigma(sigma_rad=np.array([SUN_SIGMA_RAD, truth.mag_sigma[0]]))
    sol = quest(
        obs_b=np.stack([truth.sun_b[0], truth.mag_b[0]]),
        ref_i=np.stack([SUN_I, truth.mag_ref_i[0]]),
        weights=w,
    )
    assert sol.ok
    cfg = mekf.MekfConfig(inertia=FILTER_INERTIA, max_outage_s=100.0)
    f = mekf.Mekf(cfg)
    assert not f.initialised and f.needs_reinit(0)
    with pytest.raises(InputError) as info:
        f.predict(0)
    assert info.value.reason == 'not_initialised'
    n = -MEAN_MOTION_RAD_S
    st = f.initialise(
        t_ns=5,
        q_ib=sol.q_ib,
        p_theta_rad2=sol.cov_rad2,
        omega_b_rad_s=[0.0, n, 0.0],
        p_omega_rad2_s2=np.eye(3) * (1e-3) ** 2,
    )
    assert np.allclose(st.attitude_cov_rad2(), sol.cov_rad2) and np.allclose(
        st.rate_cov_rad2_s2(), np.eye(3) * 1e-6
    )
    att, rate = f.covariances()
    assert np.allclose(att, sol.cov_rad2) and np.allclose(rate, np.eye(3) * 1e-6)
    r = quat_to_dcm(st.q_ib)
    assert np.allclose(st.attitude_cov_i_rad2(), r @ sol.cov_rad2 @ r.T)
    assert st.disturbance_b_nm is not None and np.all(st.disturbance_b_nm == 0.0)
    assert np.allclose(np.diag(st.cov)[6:], cfg.initial_disturbance_sigma_nm**2)
    assert not st.q_ib.flags.writeable
    assert not f.needs_reinit(5 + 50 * 10**9)
    assert f.needs_reinit(5 + 101 * 10**9)  # outage longer than max_outage_s
    # the attitude σ criterion: coasting 30 min without updates opens the covariance beyond 20°
    f2 = mekf.Mekf(mekf.MekfConfig(inertia=FILTER_INERTIA, torque_noise_nm_rt_hz=1e-4))
    f2.initialise(
        t_ns=0,
        q_ib=sol.q_ib,
        p_theta_rad2=sol.cov_rad2,
        omega_b_rad_s=[0.0, n, 0.0],
        p_omega_rad2_s2=np.eye(3) * (1e-3) ** 2,
    )
    f2.predict(1800 * 10**9, r_i_m=truth.r_i[0])
    assert f2.needs_reinit(1800 * 10**9)
    assert f2.stats.predictions == 1 and f2.stats.last_update_ns == 0
    f6 = mekf.Mekf(mekf.MekfConfig(inertia=FILTER_INERTIA, estimate_disturbance_torque=False))
    st6 = f6.initialise(
        t_ns=0,
        q_ib=sol.q_ib,
        p_theta_rad2=sol.cov_rad2,
        omega_b_rad_s=[0.0, n, 0.0],
        p_omega_rad2_s2=np.eye(3) * 1e-6,
    )
    assert st6.cov.shape == (6, 6) and st6.disturbance_b_nm is None
    with pytest.raises(InputError) as info:
        f6.initialise(
            t_ns=0,
            q_ib=sol.q_ib,
            p_theta_rad2=-np.eye(3),
            omega_b_rad_s=[0.0, n, 0.0],
            p_omega_rad2_s2=np.eye(3) * 1e-6,
        )
    assert info.value.reason == 'invalid_covariance'
    assert _same_state(f6.state, st6)


def test_prediction_substeps_and_split_intervals_agree() -> None:
    """
    Predicting 0 → 2.5 s in one call.

    (three ≤ 1 s substeps) or as 0 → 1.2 → 2.5 s gives the same state to the RK4 error (|ω|⁵ dt⁵ ≈
    1e-15) and the same covariance to 1e-6 in correlation.
    """
    truth = simulate(3, seed=92)
    kw = {
        'q_ib': truth.q_ib[0],
        'p_theta_rad2': np.eye(3) * 1e-4,
        'omega_b_rad_s': truth.omega_b[0],
        'p_omega_rad2_s2': np.eye(3) * 1e-8,
    }
    a = mekf.Mekf(mekf.MekfConfig(inertia=FILTER_INERTIA))
    b = mekf.Mekf(mekf.MekfConfig(inertia=FILTER_INERTIA))
    a.initialise(t_ns=0, **kw)
    b.initialise(t_ns=0, **kw)
    pos = lambda tn: orbit_rv(tn * 1e-9)[0]  # noqa: E731
    sa = a.predict(2_500_000_000, r_i_m=pos)
    b.predict(1_200_000_000, r_i_m=pos)
    sb = b.predict(2_500_000_000, r_i_m=pos)
    assert np.linalg.norm(attitude_error_b(sa.q_ib, sb.q_ib)) < 1e-10
    assert np.allclose(sa.omega_b_rad_s, sb.omega_b_rad_s, rtol=0, atol=1e-12)
    # covariance: the frozen-F substeps differ (0.83 s vs 0.6/0.65 s), an O(Ḟ dt²) change;
    # compared as correlations, |ΔP_ij| / √(P_ii P_jj)
    d = np.sqrt(np.diag(sa.cov))
    assert np.max(np.abs(sa.cov - sb.cov) / np.outer(d, d)) < 1e-6


def test_config_validation() -> None:
    with pytest.raises(ConfigError) as info:
        mekf.MekfConfig(inertia=FILTER_INERTIA, torque_noise_nm_rt_hz=0.0)
    assert info.value.key == 'torque_noise_nm_rt_hz'
    with pytest.raises(ConfigError):
        mekf.MekfConfig(inertia=FILTER_INERTIA, gate_nis=float('nan'))
    with pytest.raises(ConfigError):
        mekf.MekfConfig(inertia='qsat')  # type: ignore[arg-type]
    # the disturbance densities are only needed when the state is estimated
    mekf.MekfConfig(
        inertia=FILTER_INERTIA, estimate_disturbance_torque=False, disturbance_noise_nm_rt_s=0.0
    )
    assert mekf.DEFAULT_GATE_NIS == pytest.approx(chi2.ppf(0.999, 2), rel=1e-12)


def test_sun_bias_state_estimates_a_constant_sensor_bias() -> None:
    """
    Check that a sun sensor whose vector is off by a constant 1.5° body-frame bias β.

    (besides its 1° white noise): with the Gauss–Markov bias state (σ_β 2°, τ_β 10⁵ s ≈ a constant)
    the filter separates β from the attitude — the magnetometer (white, unbiased) and the dynamics
    fix the attitude over the orbit while β stays put — and the attitude error after 2000 s is less
    than half of the white-noise filter's, which follows the bias. The estimated β matches the true
    one normal to the current sun direction to 0.3° (its 1σ there is ~0.1° by then; the component
    along the sun is not observable and not compared).
    """
    truth = simulate(3000, seed=61)
    beta_true = np.radians([1.0, -0.8, 0.7])  # |β| = 1.5°
    biased = Truth(**{**truth.__dict__, 'sun_b': normalize(truth.sun_b + beta_true)})
    q0, w0 = initial_error(truth, seed=62, angle_rad=math.radians(2.0), rate_rad_s=3e-4)
    start = {
        'q0': q0,
        'p_theta': np.eye(3) * math.radians(2.0) ** 2,
        'w0': w0,
        'p_omega': np.eye(3) * (3e-4) ** 2,
    }
    plain = mekf.MekfConfig(inertia=FILTER_INERTIA)
    with_bias = mekf.MekfConfig(
        inertia=FILTER_INERTIA,
        observation_bias_sigma_rad=math.radians(2.0),
        observation_bias_time_constant_s=1e5,
    )
    assert with_bias.n_error == 12 and with_bias.bias_slice == slice(9, 12)
    err_plain = np.linalg.norm(run_filter(biased, plain, **start).err_theta[2000:], axis=1).mean()
    f = mekf.Mekf(with_bias)
    f.initialise(
        t_ns=0,
        q_ib=q0,
        p_theta_rad2=start['p_theta'],
        omega_b_rad_s=w0,
        p_omega_rad2_s2=start['p_omega'],
    )
    errs = []
    for k in range(truth.t_s.size):
        t_ns = int(round(truth.t_s[k] * 1e9))
        if k > 0:
            f.predict(t_ns, r_i_m=lambda tn: orbit_rv(tn * 1e-9)[0])
        f.update_vector(
            b_meas_b=biased.sun_b[k], r_ref_i=SUN_I, sigma_rad=SUN_SIGMA_RAD, label='sun'
        )
        f.update_vector(
            b_meas_b=truth.mag_b[k],
            r_ref_i=truth.mag_ref_i[k],
            sigma_rad=truth.mag_sigma[k],
            label='mag',
        )
        errs.append(np.linalg.norm(attitude_error_b(f.state.q_ib, truth.q_ib[k])))
    err_bias = float(np.mean(errs[2000:]))
    assert err_bias < 0.5 * err_plain, (math.degrees(err_bias), math.degrees(err_plain))
    st = f.state
    assert st.observation_bias_b is not None
    sun_b = quat_to_dcm(truth.q_ib[-1]).T @ SUN_I
    normal = np.eye(3) - np.outer(sun_b, sun_b)
    assert np.linalg.norm(normal @ (st.observation_bias_b - beta_true)) < math.radians(0.3)
    # the magnetometer (another label) is not biased
    assert mekf.MekfConfig(inertia=FILTER_INERTIA).estimate_observation_bias is False


def test_observation_bias_config_validation() -> None:
    for bad in (-0.01, float('nan'), 0.6):
        with pytest.raises(ConfigError) as info:
            mekf.MekfConfig(inertia=FILTER_INERTIA, observation_bias_sigma_rad=bad)
        assert info.value.key == 'observation_bias_sigma_rad'
    with pytest.raises(ConfigError) as info:
        mekf.MekfConfig(
            inertia=FILTER_INERTIA,
            observation_bias_sigma_rad=0.01,
            observation_bias_time_constant_s=0.0,
        )
    assert info.value.key == 'observation_bias_time_constant_s'


def test_residual_dipole_is_estimated() -> None:
    """
    Check that a residual dipole of 0.087 A·m².

    (0.05 per axis; a torque m × B of ~2e-6 N·m, 20× the gravity gradient) acting on the truth. The
    filter told the field (``mag_i_t``) and estimating ``m_r`` recovers it — the component along B
    is unobservable at any instant but the field turns over the orbit — to within 0.01 A·m² per
    axis (its own 3σ is below that by 2500 s) and tracks the rate to within half the error of the
    same filter without the dipole state (tiny disturbance random walk, so the torque is
    mismodelled).
    """
    m_true = np.array([0.05, 0.05, 0.05])
    truth = simulate(3000, seed=71, residual_dipole_am2=tuple(m_true))
    q0, w0 = initial_error(truth, seed=72, angle_rad=math.radians(2.0), rate_rad_s=3e-4)
    start = {
        'q0': q0,
        'p_theta': np.eye(3) * math.radians(2.0) ** 2,
        'w0': w0,
        'p_omega': np.eye(3) * (3e-4) ** 2,
    }
    base = {
        'inertia': TRUE_INERTIA,
        'torque_noise_nm_rt_hz': 1e-7,
        'disturbance_noise_nm_rt_s': 1e-9,
    }
    cfg = mekf.MekfConfig(**base, estimate_residual_dipole=True)
    assert cfg.n_error == 12 and cfg.dipole_slice == slice(9, 12)
    log = run_filter(truth, cfg, **start, with_field=True)
    plain = run_filter(truth, mekf.MekfConfig(**base), **start)
    rate_with = np.linalg.norm(log.err_omega[2000:], axis=1).mean()
    rate_plain = np.linalg.norm(plain.err_omega[2000:], axis=1).mean()
    assert rate_with < 0.5 * rate_plain, (rate_with, rate_plain)
    f = mekf.Mekf(cfg)
    f.initialise(
        t_ns=0,
        q_ib=q0,
        p_theta_rad2=start['p_theta'],
        omega_b_rad_s=w0,
        p_omega_rad2_s2=start['p_omega'],
    )
    for k in range(1, truth.t_s.size):
        t_mid = truth.t_s[k] - 0.5
        f.predict(
            int(truth.t_s[k] * 1e9),
            r_i_m=lambda tn: orbit_rv(tn * 1e-9)[0],
            mag_i_t=dipole_field_i(orbit_rv(t_mid)[0], t_mid),
        )
        f.update_vector(
            b_meas_b=truth.sun_b[k], r_ref_i=SUN_I, sigma_rad=SUN_SIGMA_RAD, label='sun'
        )
        f.update_vector(
            b_meas_b=truth.mag_b[k],
            r_ref_i=truth.mag_ref_i[k],
            sigma_rad=truth.mag_sigma[k],
            label='mag',
        )
    st = f.state
    assert st.residual_dipole_b_am2 is not None
    sigma = np.sqrt(np.diag(st.cov[cfg.dipole_slice, cfg.dipole_slice]))
    assert np.all(3.0 * sigma < 0.01), sigma
    np.testing.assert_allclose(st.residual_dipole_b_am2, m_true, atol=0.01)
    # the model needs the field: predicting without it is an input error, the state unchanged
    with pytest.raises(InputError) as info:
        f.predict(int(truth.t_s[-1] * 1e9) + NS_PER_S, r_i_m=truth.r_i[-1])
    assert info.value.reason == 'invalid_field'
    assert f.state.t_ns == st.t_ns


def test_disturbance_noise_override_widens_the_rate_covariance() -> None:
    """
    ``predict(..., disturbance_noise_nm_rt_s=q)`` uses q for that interval only.

    The disturbance-torque variance grows by q² t (random walk) instead of the configured
    density's, and the filter's configured process noise is not changed by it.
    """
    cfg = mekf.MekfConfig(inertia=TRUE_INERTIA, disturbance_noise_nm_rt_s=1e-9)
    dist = cfg.disturbance_slice
    for q in (None, 3e-8):
        f = mekf.Mekf(cfg)
        f.initialise(
            t_ns=0,
            q_ib=[0.0, 0.0, 0.0, 1.0],
            p_theta_rad2=np.eye(3) * 1e-6,
            omega_b_rad_s=[0.0, -1e-3, 0.0],
            p_omega_rad2_s2=np.eye(3) * 1e-12,
            p_disturbance_nm2=np.eye(3) * 1e-24,
        )
        qc = f.process_noise_density
        f.predict(60 * NS_PER_S, disturbance_noise_nm_rt_s=q)
        density = cfg.disturbance_noise_nm_rt_s if q is None else q
        # the block is a pure random walk (no dynamics on τ_d): exactly q² t per axis, to round-off
        np.testing.assert_allclose(
            np.diag(f.state.cov[dist, dist]), 1e-24 + density**2 * 60.0, rtol=1e-9
        )
        np.testing.assert_array_equal(f.process_noise_density, qc)
    with pytest.raises(InputError) as info:
        f.predict(61 * NS_PER_S, disturbance_noise_nm_rt_s=-1.0)
    assert info.value.reason == 'invalid_noise'
