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
A small numpy MEKF, the test oracle of the compiled filter (ipss_ros.core.attitude.mekf_kernel).

The same equations (module docstring of :mod:`ipss_ros.core.attitude.mekf`) written the plain
way and computed by other code: ``F`` as dense numpy blocks, ``Φ`` and ``Q_d`` from scipy's
matrix exponential of Van Loan's block matrix, the reference state by the simulator's RK4
(:func:`ipss_ros.core.world.dynamics.propagate` with its torque models), the update with numpy
solves and an explicit Joseph form. One RK4 / covariance step per call (``dt`` ≤ the filter's
``max_step_s``). The state is the kernel's layout ``x`` (31) and ``P`` (n × n), so the two can be
compared step by step. The magnetometer's field update (:func:`update_field`) is the 3-D model
``m = (I + D) dcm_bi B_i + b_m + v`` with numpy's solves.
"""

from __future__ import annotations

import math

from ipss_ros.core.attitude.mekf import MekfConfig
from ipss_ros.core.frames import quat_multiply, quat_normalize, rotvec_to_quat
from ipss_ros.core.world import dynamics as dyn
import numpy as np
from scipy.linalg import expm

Q, W, TAU, M, BETA, MAG_BIAS, MAG_SCALE, FIELD_ERR = (
    0,
    4,
    7,
    10,
    13,
    16,
    19,
    28,
)  # the kernel's layout of x


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def jacobian(
    cfg: MekfConfig,
    x: np.ndarray,
    r_i: np.ndarray | None,
    dipole: np.ndarray | None,
    field_i: np.ndarray | None,
) -> np.ndarray:
    """``F`` of the error state; ``dipole`` is the total (command + estimated residual)."""
    n = cfg.n_error
    q, w = x[Q: Q + 4], x[W: W + 3]
    inertia, inv = cfg.inertia.inertia_b_kg_m2, cfg.inertia.inverse_b
    f = np.zeros((n, n))
    f[:6, :6] = dyn.attitude_error_jacobian(w, inertia=cfg.inertia)
    dtau = np.zeros((3, 3))
    if r_i is not None:
        radius = float(np.linalg.norm(r_i))
        u = dyn.rotate_to_body(q, r_i / radius)
        dtau += 3.0 * cfg.mu_m3_s2 / radius**3 * (skew(u) @ inertia - skew(inertia @ u)) @ skew(u)
    field_b = None if field_i is None else dyn.rotate_to_body(q, field_i)
    if dipole is not None and field_b is not None:
        dtau += skew(dipole) @ skew(field_b)
    f[3:6, :3] = inv @ dtau
    if cfg.estimate_disturbance_torque:
        f[3:6, cfg.disturbance_slice] = inv
    if cfg.estimate_residual_dipole:
        f[3:6, cfg.dipole_slice] = -inv @ skew(field_b)
        if cfg.residual_dipole_time_constant_s > 0.0:
            f[cfg.dipole_slice, cfg.dipole_slice] = (
                -np.eye(3) / cfg.residual_dipole_time_constant_s
            )
    if cfg.estimate_observation_bias:
        f[cfg.bias_slice, cfg.bias_slice] = -np.eye(3) / cfg.observation_bias_time_constant_s
    if cfg.estimate_field_error:
        f[cfg.field_error_slice, cfg.field_error_slice] = (
            -np.eye(3) / cfg.field_error_time_constant_s
        )
    return f


def van_loan(f: np.ndarray, qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``Φ = exp(F dt)``, ``Q_d = ∫ Φ Q_c Φᵀ`` from scipy's ``expm([[−F, Q_c], [0, Fᵀ]] dt)``."""
    n = f.shape[0]
    e = expm(np.block([[-f, qc], [np.zeros((n, n)), f.T]]) * dt)
    phi = e[n:, n:].T
    return phi, phi @ e[:n, n:]


def predict(
    cfg: MekfConfig,
    x: np.ndarray,
    p: np.ndarray,
    qc: np.ndarray,
    dt: float,
    *,
    r_i: np.ndarray | None,
    dipole_cmd: np.ndarray | None,
    field_i: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """
    One step of ``dt`` [s] (≤ ``max_step_s``).

    Mid-step position ``r_i``, held command and field.
    """
    x = x.copy()
    dipole = None
    if field_i is not None:
        dipole = (np.zeros(3) if dipole_cmd is None else dipole_cmd) + (
            x[M: M + 3] if cfg.estimate_residual_dipole else 0.0
        )
    phi, qd = van_loan(jacobian(cfg, x, r_i, dipole, field_i), qc, dt)
    extra = x[TAU: TAU + 3].copy()
    if r_i is not None:
        torque = dyn.environment_torque_fn(
            inertia=cfg.inertia,
            r_i_m=r_i,
            mag_i_t=field_i,
            dipole_b_am2=dipole,
            extra_torque_b_nm=extra,
            mu_m3_s2=cfg.mu_m3_s2,
        )
    elif dipole is not None:

        def torque(t: float, q: np.ndarray, w: np.ndarray) -> np.ndarray:
            return extra + np.cross(dipole, dyn.rotate_to_body(q, field_i))

    else:
        torque = extra
    st = dyn.propagate(
        dyn.AttitudeState(q_ib=x[Q: Q + 4], omega_b_rad_s=x[W: W + 3]),
        torque,
        dt_s=dt,
        inertia=cfg.inertia,
        substeps=1,
    )
    x[Q: Q + 4], x[W: W + 3] = quat_normalize(st.q_ib), st.omega_b_rad_s
    x[BETA: BETA + 3] *= math.exp(-dt / cfg.observation_bias_time_constant_s)
    if cfg.residual_dipole_time_constant_s > 0.0:
        x[M: M + 3] *= math.exp(-dt / cfg.residual_dipole_time_constant_s)
    x[FIELD_ERR: FIELD_ERR + 3] *= math.exp(-dt / cfg.field_error_time_constant_s)
    p = phi @ p @ phi.T + qd
    return x, 0.5 * (p + p.T)


def _right_jacobian(phi: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(phi))
    k = skew(phi)
    if th < 1e-6:
        return np.eye(3) - 0.5 * k + k @ k / 6.0
    return np.eye(3) - (1.0 - math.cos(th)) / th**2 * k + (th - math.sin(th)) / th**3 * (k @ k)


def _linearise(
    cfg: MekfConfig, x: np.ndarray, b: np.ndarray, r: np.ndarray, dx: np.ndarray, biased: bool
) -> tuple[np.ndarray, np.ndarray]:
    """
    Tangent-plane residual and 2×n sensitivity at ``x ⊞ δx``.

    (the same basis rule as the kernel).
    """
    q = quat_multiply(x[Q: Q + 4], rotvec_to_quat(dx[:3])) if np.any(dx[:3]) else x[Q: Q + 4]
    h = dyn.rotate_to_body(q, r)
    h = h / np.linalg.norm(h)
    a = np.zeros(3)
    a[int(np.argmin(np.abs(h)))] = 1.0
    e1 = np.cross(h, a)
    e1 /= np.linalg.norm(e1)
    e = np.stack([e1, np.cross(h, e1)])  # 2×3
    hm = np.zeros((2, cfg.n_error))
    hm[:, :3] = e @ skew(h) @ _right_jacobian(dx[:3])
    res = b - h
    if biased:
        hm[:, cfg.bias_slice] = e
        res = res - x[BETA: BETA + 3] - dx[cfg.bias_slice]
    return e @ res, hm


def update(
    cfg: MekfConfig,
    x: np.ndarray,
    p: np.ndarray,
    b: np.ndarray,
    r: np.ndarray,
    sigma: float,
    biased: bool,
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """
    Apply one vector measurement (gate, iterated EKF, Joseph form, reset).

    Returns ``(x, P, NIS, accepted)``.
    """
    n = cfg.n_error
    rr = sigma**2 * np.eye(2)
    dx = np.zeros(n)
    z, hm = _linearise(cfg, x, b, r, dx, biased)
    s = hm @ p @ hm.T + rr
    nis = float(z @ np.linalg.solve(s, z))
    if (
        nis > cfg.gate_nis
        and math.sqrt(np.linalg.eigvalsh(p[:3, :3])[-1]) <= cfg.gate_max_sigma_rad
    ):
        return x, p, nis, False
    k = p @ hm.T @ np.linalg.inv(s)
    dx = k @ z
    if np.linalg.norm(dx[:3]) > cfg.relinearise_above_rad:
        for _ in range(9):
            z_j, hm = _linearise(cfg, x, b, r, dx, biased)
            k = p @ hm.T @ np.linalg.inv(hm @ p @ hm.T + rr)
            dx_new = k @ (z_j + hm @ dx)
            step = float(np.max(np.abs(dx_new[:3] - dx[:3])))
            dx = dx_new
            if step < 1e-9:
                break
    a = np.eye(n) - k @ hm
    p = a @ p @ a.T + k @ rr @ k.T
    g = np.eye(n)
    g[:3, :3] = np.eye(3) - 0.5 * skew(dx[:3])
    p = g @ p @ g.T
    x = x.copy()
    x[Q: Q + 4] = quat_normalize(quat_multiply(x[Q: Q + 4], rotvec_to_quat(dx[:3])))
    x[W: W + 3] += dx[3:6]
    for block, at in (
        (cfg.disturbance_slice, TAU),
        (cfg.dipole_slice, M),
        (cfg.bias_slice, BETA),
        (cfg.magnetometer_bias_slice, MAG_BIAS),
        (cfg.magnetometer_scale_slice, MAG_SCALE),
        (cfg.field_error_slice, FIELD_ERR),
    ):
        if block.stop > block.start:
            x[at: at + block.stop - block.start] += dx[block]
    return x, 0.5 * (p + p.T), nis, True


def _linearise_field(
    cfg: MekfConfig, x: np.ndarray, m: np.ndarray, ref: np.ndarray, dx: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Residual ``m − h`` and 3×n sensitivity of the field model at ``x ⊞ δx``."""
    q = quat_multiply(x[Q: Q + 4], rotvec_to_quat(dx[:3])) if np.any(dx[:3]) else x[Q: Q + 4]
    b_b = dyn.rotate_to_body(q, ref)
    a = np.eye(3)
    bias = np.zeros(3)
    hm = np.zeros((3, cfg.n_error))
    if cfg.estimate_magnetometer_scale:
        s = cfg.magnetometer_scale_slice
        a = a + (x[MAG_SCALE: MAG_SCALE + 9] + dx[s]).reshape(3, 3)
        hm[:, s] = np.kron(np.eye(3), b_b[None, :])  # ∂(D B)_i / ∂D_ij = B_j
    if cfg.estimate_magnetometer_bias:
        s = cfg.magnetometer_bias_slice
        bias = x[MAG_BIAS: MAG_BIAS + 3] + dx[s]
        hm[:, s] = np.eye(3)
    if cfg.estimate_field_error:
        s = cfg.field_error_slice
        bias = bias + x[FIELD_ERR: FIELD_ERR + 3] + dx[s]
        hm[:, s] = np.eye(3)
    hm[:, :3] = a @ skew(b_b) @ _right_jacobian(dx[:3])
    return m - (a @ b_b + bias), hm


def update_field(
    cfg: MekfConfig, x: np.ndarray, p: np.ndarray, m: np.ndarray, ref: np.ndarray, sigma_t: float
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """
    One magnetometer update on the reading [T].

    (3-DOF gate, iterated EKF, Joseph form, reset).
    """
    n = cfg.n_error
    rr = sigma_t**2 * np.eye(3)
    dx = np.zeros(n)
    z, hm = _linearise_field(cfg, x, m, ref, dx)
    s = hm @ p @ hm.T + rr
    nis = float(z @ np.linalg.solve(s, z))
    if (
        nis > cfg.gate_nis_field
        and math.sqrt(np.linalg.eigvalsh(p[:3, :3])[-1]) <= cfg.gate_max_sigma_rad
    ):
        return x, p, nis, False
    k = p @ hm.T @ np.linalg.inv(s)
    dx = k @ z
    if np.linalg.norm(dx[:3]) > cfg.relinearise_above_rad:
        for _ in range(9):
            z_j, hm = _linearise_field(cfg, x, m, ref, dx)
            k = p @ hm.T @ np.linalg.inv(hm @ p @ hm.T + rr)
            dx_new = k @ (z_j + hm @ dx)
            step = float(np.max(np.abs(dx_new[:3] - dx[:3])))
            dx = dx_new
            if step < 1e-9:
                break
    return _finish(cfg, x, p, dx, k, hm, rr, nis)


def _finish(
    cfg: MekfConfig,
    x: np.ndarray,
    p: np.ndarray,
    dx: np.ndarray,
    k: np.ndarray,
    hm: np.ndarray,
    rr: np.ndarray,
    nis: float,
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    n = cfg.n_error
    a = np.eye(n) - k @ hm
    p = a @ p @ a.T + k @ rr @ k.T
    g = np.eye(n)
    g[:3, :3] = np.eye(3) - 0.5 * skew(dx[:3])
    p = g @ p @ g.T
    x = x.copy()
    x[Q: Q + 4] = quat_normalize(quat_multiply(x[Q: Q + 4], rotvec_to_quat(dx[:3])))
    x[W: W + 3] += dx[3:6]
    for block, at in (
        (cfg.disturbance_slice, TAU),
        (cfg.dipole_slice, M),
        (cfg.bias_slice, BETA),
        (cfg.magnetometer_bias_slice, MAG_BIAS),
        (cfg.magnetometer_scale_slice, MAG_SCALE),
        (cfg.field_error_slice, FIELD_ERR),
    ):
        if block.stop > block.start:
            x[at: at + block.stop - block.start] += dx[block]
    return x, 0.5 * (p + p.T), nis, True
