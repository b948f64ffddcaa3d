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
The MEKF's steps, compiled (numba): the one implementation the live node and the offline batch run.

The equations are in :mod:`ipss_ros.core.attitude.mekf`, whose
:class:`~ipss_ros.core.attitude.mekf.Mekf` checks the inputs, holds the state in the arrays below
and turns the status codes into exceptions. Here, on plain float64 arrays: :func:`predict_piece`
(the Jacobian :func:`jacobian`, :func:`discretise`, one RK4 step per substep, the covariance step,
the commit checks) and :func:`update_vector` (tangent-plane linearisation, gating, iterated update,
Joseph form, reset), and :func:`run_epochs`, the pipeline's step over a table of epochs
(:class:`~ipss_ros.core.attitude.mekf.EpochTable`):
:class:`~ipss_ros.core.attitude.pipeline.AttitudePipeline` runs it for each epoch of the
``sun_mag_attitude`` node, the offline batch (:mod:`ipss_ros.core.attitude.batch`) for a day of
epochs at once (a few tens of µs per epoch; interpreted numpy took ~2.4 ms). numba caches the
machine code beside this module; the node loads it at start-up (``pipeline.warm_up``).
``test/mekf_oracle.py`` is a small numpy implementation the tests hold these steps to.

``Φ`` and ``Q_d`` of a substep come from their Taylor series ``Φ = Σ (F dt)ᵏ/k!`` and
``Q_d = Σ dtᵏ⁺¹/(k+1)! Lᵏ(Q_c)`` with ``L(X) = F X + X Fᵀ`` (the blocks of Van Loan's
exponential), summed until a term falls below 1e-17 of the sum. ``F`` of this filter is nearly
nilpotent (attitude ← rate ← torque/dipole, with small rate terms), so a handful of terms
suffices; the products skip the rows of ``F`` that are zero. The tests hold both to scipy's
Padé exponential at 1e-12.

State layout: defined once, below (:data:`Q` … :data:`OPTIONAL_BLOCKS`, :func:`error_columns`);
``MekfConfig`` derives its slices from it. Error-state columns: ``δθ`` 0–2, ``δω`` 3–5, then
``δτ``, ``δm_r``, ``δβ``, ``δb_m``, ``δD`` where estimated (``cols`` gives their first column or
−1). The magnetometer blocks are static (identity transition, :func:`_sandwich_static`).

:func:`run_epochs`' bookkeeping lives in two int64 vectors: ``ist`` (:data:`T0`,
:data:`LAST_UPDATE`, :data:`LIVE`, :data:`LAST_MAG`, :data:`LAST_SUN`: the filter time and the
last accepted update [ns], whether the filter is initialised, the latest table epochs with a
field and a sun vector) and ``cnt`` (:data:`ACC_MAG` … :data:`DIVERGENCES`: counts, plus the
filter's consecutive rejections and predictions); ``Mekf`` holds both.

Every function returns a status instead of raising (numba cannot raise the package's
exceptions): :data:`ST_OK`, :data:`ST_GATED`, :data:`ST_DIVERGED`; a diverged step leaves the
state as it was.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

ST_OK, ST_GATED, ST_DIVERGED = 0, 1, 2
#: The state layout, defined here only. ``x`` (the reference state): ``q_ib`` at ``Q`` (4, scalar
#: last), ``ω_b`` at ``W`` (3), then the optional blocks of :data:`OPTIONAL_BLOCKS` (3 each, zero
#: while not estimated). The error state: ``δθ`` (columns 0–2), ``δω`` (3–5), then the optional
#: blocks that are estimated, in the same order (:func:`error_columns`).
Q, W, TAU, M, BETA, MAG_BIAS, MAG_SCALE, FIELD_ERR = 0, 4, 7, 10, 13, 16, 19, 28
STATE_SIZE = 31
#: The optional state blocks in their order (and their index in ``x``): the disturbance torque
#: ``τ_d``, the residual dipole ``m_r``, the observation bias ``β``, the reference field's
#: error ``e_f`` [T] (body axes, Gauss–Markov), the magnetometer bias ``b_m`` [T] and the
#: magnetometer scale / non-orthogonality / misalignment matrix ``D`` (9, row-major; the reading
#: is ``(I + D) B_b + e_f + b_m``).
OPTIONAL_BLOCKS = (
    ('disturbance_torque', TAU),
    ('residual_dipole', M),
    ('observation_bias', BETA),
    ('field_error', FIELD_ERR),
    ('magnetometer_bias', MAG_BIAS),
    ('magnetometer_scale', MAG_SCALE),
)
#: Length of each optional block, in :data:`OPTIONAL_BLOCKS` order.
BLOCK_SIZES = (3, 3, 3, 3, 3, 9)
#: Blocks from this index of :data:`OPTIONAL_BLOCKS` on are static: they do not enter the
#: dynamics and have no dynamics of their own (random walks), so their transition is the
#: identity and the covariance prediction skips them (:func:`_sandwich_static`).
FIRST_STATIC_BLOCK = 4
_BLOCK_AT = (TAU, M, BETA, FIELD_ERR, MAG_BIAS, MAG_SCALE)
#: Indices into the integer state ``ist`` of :func:`run_epochs`.
T0, LAST_UPDATE, LIVE, LAST_MAG, LAST_SUN = range(5)
INT_STATE = 5
#: Indices into the counter vector ``cnt`` of :func:`run_epochs`.
ACC_MAG, ACC_SUN, REJ_MAG, REJ_SUN, CONSECUTIVE, PREDICTIONS, STALE, DIVERGENCES = range(8)
COUNTERS = 8
#: Bits of :func:`run_epochs`' ``updated`` output: the measurements an epoch's output used.
UPDATED_MAG, UPDATED_SUN = 1, 2
#: Bits of the smoother's record flags (:func:`run_epochs`): the epoch was run and recorded;
#: it was predicted from the recorded filtered state of the epoch before (a continuous segment).
REC_OK, REC_LINKED = 1, 2
#: Taylor terms are summed until they fall below this fraction of the sum.
_TERM_TOL = 1e-17
_MAX_TERMS = 60
_QUAT_NORM_TOL = 1e-6
_MAX_ITERATIONS = 10
_ITERATION_TOL_RAD = 1e-9

_jit = numba.njit(cache=True, error_model='numpy', nogil=True)


def error_columns(*estimated: bool) -> NDArray[np.int64]:
    """
    First error-state column of each block of :data:`OPTIONAL_BLOCKS` (−1 where not estimated).

    The ``cols`` argument of the steps below.

    :param estimated: whether each optional block is in the state, in :data:`OPTIONAL_BLOCKS`
        order.
    """
    if len(estimated) != len(OPTIONAL_BLOCKS):
        raise ValueError(f'expected {len(OPTIONAL_BLOCKS)} flags, got {len(estimated)}')
    cols = np.full(len(OPTIONAL_BLOCKS), -1, dtype=np.int64)
    col = 6
    for i, on in enumerate(estimated):
        if on:
            cols[i] = col
            col += BLOCK_SIZES[i]
    return cols


@_jit
def static_column(cols: NDArray[np.int64], n: int) -> int:
    """First error-state column of the static blocks (``n`` when none is estimated)."""
    for i in range(FIRST_STATIC_BLOCK, cols.shape[0]):
        if cols[i] >= 0:
            return cols[i]
    return n


@_jit
def dense_columns(cols: NDArray[np.int64], n: int) -> int:
    """
    Columns ``0 … dense − 1`` are the only ones rows 0–5 of ``F`` can couple to.

    Up to the observation bias, the field error or the static blocks, whichever comes first.
    """
    for i in range(2, FIRST_STATIC_BLOCK):
        if cols[i] >= 0:
            return cols[i]
    return static_column(cols, n)


@_jit
def _cross(
    ax: float, ay: float, az: float, bx: float, by: float, bz: float
) -> tuple[float, float, float]:
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@_jit
def _to_body(
    q: NDArray[np.float64], vx: float, vy: float, vz: float
) -> tuple[float, float, float]:
    """``R(q)ᵀ v`` (``dynamics.rotate_to_body``: normalises ``q`` first)."""
    nq = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    ux, uy, uz, s = q[0] / nq, q[1] / nq, q[2] / nq, q[3] / nq
    tx, ty, tz = _cross(vx, vy, vz, ux, uy, uz)
    tx, ty, tz = 2.0 * tx, 2.0 * ty, 2.0 * tz
    cx, cy, cz = _cross(tx, ty, tz, ux, uy, uz)
    return vx + s * tx + cx, vy + s * ty + cy, vz + s * tz + cz


@_jit
def _skew(out: NDArray[np.float64], x: float, y: float, z: float) -> None:
    out[0, 0], out[0, 1], out[0, 2] = 0.0, -z, y
    out[1, 0], out[1, 1], out[1, 2] = z, 0.0, -x
    out[2, 0], out[2, 1], out[2, 2] = -y, x, 0.0


@_jit
def _matmul(a: NDArray[np.float64], b: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    n, k = a.shape
    m = b.shape[1]
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for c in range(k):
                acc += a[i, c] * b[c, j]
            out[i, j] = acc


@_jit
def _matmul_t(a: NDArray[np.float64], b: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """``out = A Bᵀ``."""
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            acc = 0.0
            for c in range(a.shape[1]):
                acc += a[i, c] * b[j, c]
            out[i, j] = acc


@_jit
def pack_lower(p: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """Write the packed row-major lower triangle of a symmetric ``p`` to ``out``."""
    c = 0
    for i in range(p.shape[0]):
        for j in range(i + 1):
            out[c] = p[i, j]
            c += 1


@_jit
def unpack_lower(v: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """Write the symmetric matrix whose :func:`pack_lower` is ``v`` into ``out``."""
    c = 0
    for i in range(out.shape[0]):
        for j in range(i + 1):
            out[i, j] = v[c]
            out[j, i] = v[c]
            c += 1


@_jit
def _sandwich(
    a: NDArray[np.float64],
    p: NDArray[np.float64],
    tmp: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    """``out = A P Aᵀ`` (``out`` may be ``p``: ``A P`` is formed in ``tmp`` first)."""
    _matmul(a, p, tmp)
    _matmul_t(tmp, a, out)


@_jit
def _torque(
    q: NDArray[np.float64],
    inertia: NDArray[np.float64],
    gg_gain: float,
    rh: NDArray[np.float64],
    has_r: bool,
    dip: NDArray[np.float64],
    field_i: NDArray[np.float64],
    has_dip: bool,
    extra: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    """Gravity gradient + held dipole × field + constant (``dynamics.environment_torque_fn``)."""
    out[0], out[1], out[2] = extra[0], extra[1], extra[2]
    if has_r:
        ux, uy, uz = _to_body(q, rh[0], rh[1], rh[2])
        ix = inertia[0, 0] * ux + inertia[0, 1] * uy + inertia[0, 2] * uz
        iy = inertia[1, 0] * ux + inertia[1, 1] * uy + inertia[1, 2] * uz
        iz = inertia[2, 0] * ux + inertia[2, 1] * uy + inertia[2, 2] * uz
        cx, cy, cz = _cross(ux, uy, uz, ix, iy, iz)
        out[0], out[1], out[2] = (
            gg_gain * cx + extra[0],
            gg_gain * cy + extra[1],
            gg_gain * cz + extra[2],
        )
    if has_dip:
        bx, by, bz = _to_body(q, field_i[0], field_i[1], field_i[2])
        cx, cy, cz = _cross(dip[0], dip[1], dip[2], bx, by, bz)
        out[0] += cx
        out[1] += cy
        out[2] += cz


@_jit
def _derivative(
    q: NDArray[np.float64],
    w: NDArray[np.float64],
    tau: NDArray[np.float64],
    inertia: NDArray[np.float64],
    inv: NDArray[np.float64],
    hw: NDArray[np.float64],
    dq: NDArray[np.float64],
    dw: NDArray[np.float64],
) -> None:
    """Kinematics (2) and Euler's equations (1) (``dynamics._derivative``)."""
    x, y, z, s = q[0], q[1], q[2], q[3]
    p, r, t = w[0], w[1], w[2]
    dq[0] = 0.5 * (s * p + y * t - z * r)
    dq[1] = 0.5 * (s * r - x * t + z * p)
    dq[2] = 0.5 * (s * t + x * r - y * p)
    dq[3] = 0.5 * (-x * p - y * r - z * t)
    hx = inertia[0, 0] * p + inertia[0, 1] * r + inertia[0, 2] * t + hw[0]
    hy = inertia[1, 0] * p + inertia[1, 1] * r + inertia[1, 2] * t + hw[1]
    hz = inertia[2, 0] * p + inertia[2, 1] * r + inertia[2, 2] * t + hw[2]
    cx, cy, cz = _cross(p, r, t, hx, hy, hz)
    ax, ay, az = tau[0] - cx, tau[1] - cy, tau[2] - cz
    for i in range(3):
        dw[i] = inv[i, 0] * ax + inv[i, 1] * ay + inv[i, 2] * az


@_jit
def _rk4(
    q: NDArray[np.float64],
    w: NDArray[np.float64],
    h: float,
    inertia: NDArray[np.float64],
    inv: NDArray[np.float64],
    hw: NDArray[np.float64],
    gg_gain: float,
    rh: NDArray[np.float64],
    has_r: bool,
    dip: NDArray[np.float64],
    field_i: NDArray[np.float64],
    has_dip: bool,
    extra: NDArray[np.float64],
) -> None:
    """
    One classical RK4 step of (1)–(2) in place, quaternion renormalised.

    (``dynamics.propagate``).
    """
    dq = np.empty((4, 4))
    dw = np.empty((4, 3))
    qs = np.empty(4)
    ws = np.empty(3)
    tau = np.empty(3)
    for j in range(4):
        qs[j] = q[j]
    for j in range(3):
        ws[j] = w[j]
    for stage in range(4):
        if stage > 0:
            f = 0.5 * h if stage < 3 else h
            for j in range(4):
                qs[j] = q[j] + f * dq[stage - 1, j]
            for j in range(3):
                ws[j] = w[j] + f * dw[stage - 1, j]
        _torque(qs, inertia, gg_gain, rh, has_r, dip, field_i, has_dip, extra, tau)
        _derivative(qs, ws, tau, inertia, inv, hw, dq[stage], dw[stage])
    for j in range(4):
        q[j] = q[j] + (h / 6.0) * (dq[0, j] + 2.0 * dq[1, j] + 2.0 * dq[2, j] + dq[3, j])
    for j in range(3):
        w[j] = w[j] + (h / 6.0) * (dw[0, j] + 2.0 * dw[1, j] + 2.0 * dw[2, j] + dw[3, j])
    nq = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for j in range(4):
        q[j] /= nq


@_jit
def jacobian(
    q: NDArray[np.float64],
    w: NDArray[np.float64],
    inertia: NDArray[np.float64],
    inv: NDArray[np.float64],
    hw: NDArray[np.float64],
    gg_gain: float,
    rh: NDArray[np.float64],
    has_r: bool,
    dip: NDArray[np.float64],
    field_i: NDArray[np.float64],
    has_field: bool,
    has_dip: bool,
    cols: NDArray[np.int64],
    inv_tau: NDArray[np.float64],
    f: NDArray[np.float64],
) -> None:
    """
    Return the error-state Jacobian ``F``.

    (module docstring of :mod:`.mekf`, "Propagation") into ``f`` (n × n, or its dynamic corner: the
    static blocks have no entries).
    """
    f[:, :] = 0.0
    s = np.empty((3, 3))
    t = np.empty((3, 3))
    _skew(s, w[0], w[1], w[2])
    for i in range(3):
        for j in range(3):
            f[i, j] = -s[i, j]
        f[i, 3 + i] = 1.0
    # euler_jacobian: I⁻¹ ([I ω + h_w]× − [ω]× I)
    iw = np.empty(3)
    for i in range(3):
        iw[i] = inertia[i, 0] * w[0] + inertia[i, 1] * w[1] + inertia[i, 2] * w[2] + hw[i]
    _skew(t, iw[0], iw[1], iw[2])
    a = np.empty((3, 3))
    _matmul(s, inertia, a)
    for i in range(3):
        for j in range(3):
            a[i, j] = t[i, j] - a[i, j]
    je = np.empty((3, 3))
    _matmul(inv, a, je)
    dtau = np.zeros((3, 3))
    if has_r:
        ux, uy, uz = _to_body(q, rh[0], rh[1], rh[2])
        su = np.empty((3, 3))
        _skew(su, ux, uy, uz)
        _skew(
            t,
            inertia[0, 0] * ux + inertia[0, 1] * uy + inertia[0, 2] * uz,
            inertia[1, 0] * ux + inertia[1, 1] * uy + inertia[1, 2] * uz,
            inertia[2, 0] * ux + inertia[2, 1] * uy + inertia[2, 2] * uz,
        )
        _matmul(su, inertia, a)
        for i in range(3):
            for j in range(3):
                a[i, j] -= t[i, j]
        _matmul(a, su, t)
        for i in range(3):
            for j in range(3):
                dtau[i, j] += gg_gain * t[i, j]
    sb = np.empty((3, 3))
    if has_field:
        bx, by, bz = _to_body(q, field_i[0], field_i[1], field_i[2])
        _skew(sb, bx, by, bz)
        if has_dip:
            _skew(s, dip[0], dip[1], dip[2])
            _matmul(s, sb, t)
            for i in range(3):
                for j in range(3):
                    dtau[i, j] += t[i, j]
    _matmul(inv, dtau, a)
    for i in range(3):
        for j in range(3):
            f[3 + i, j] = a[i, j]
            f[3 + i, 3 + j] = je[i, j]
    if cols[0] >= 0:
        for i in range(3):
            for j in range(3):
                f[3 + i, cols[0] + j] = inv[i, j]
    if cols[1] >= 0:
        _matmul(inv, sb, a)
        for i in range(3):
            for j in range(3):
                f[3 + i, cols[1] + j] = -a[i, j]
    # the first-order Gauss–Markov blocks (the observation bias; the residual dipole with a time
    # constant): −I/τ on their diagonal; ``inv_tau`` is 0 for a random walk
    for b in range(FIRST_STATIC_BLOCK):
        if cols[b] >= 0 and inv_tau[b] != 0.0:
            for i in range(3):
                f[cols[b] + i, cols[b] + i] = -inv_tau[b]


@_jit
def _f_times(
    f: NDArray[np.float64], x: NDArray[np.float64], out: NDArray[np.float64], dense_cols: int
) -> None:
    """
    ``out = F x`` using the zero pattern of ``F``.

    Rows 0–5 have entries in the first ``dense_cols`` columns, the rows from 6 on at most their
    diagonal (Gauss–Markov blocks).
    """
    n = x.shape[0]
    m = x.shape[1]
    for i in range(n):
        for j in range(m):
            out[i, j] = 0.0
    for i in range(6):
        for c in range(dense_cols):
            fic = f[i, c]
            if fic != 0.0:
                for j in range(m):
                    out[i, j] += fic * x[c, j]
    for i in range(6, n):
        fii = f[i, i]
        if fii != 0.0:
            for j in range(m):
                out[i, j] = fii * x[i, j]


@_jit
def discretise(
    f: NDArray[np.float64],
    qc: NDArray[np.float64],
    dt: float,
    dense_cols: int,
    phi: NDArray[np.float64],
    qd: NDArray[np.float64],
) -> bool:
    """
    ``Φ = exp(F dt)`` and ``Q_d = ∫ Φ Q_c Φᵀ`` by their Taylor series (module docstring).

    False when a series does not settle (a non-finite or unphysical ``F``).
    """
    n = f.shape[0]
    term = np.eye(n)
    tmp = np.empty((n, n))
    sk = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            phi[i, j] = term[i, j]
            sk[i, j] = dt * qc[i, j]
            qd[i, j] = sk[i, j]
    phi_done = False
    qd_done = False
    for k in range(1, _MAX_TERMS):
        if not phi_done:
            _f_times(f, term, tmp, dense_cols)
            big_t = 0.0
            big_s = 0.0
            for i in range(n):
                for j in range(n):
                    term[i, j] = tmp[i, j] * (dt / k)
                    phi[i, j] += term[i, j]
                    big_t = max(big_t, abs(term[i, j]))
                    big_s = max(big_s, abs(phi[i, j]))
            phi_done = big_t <= _TERM_TOL * big_s
        if not qd_done:
            _f_times(f, sk, tmp, dense_cols)
            big_t = 0.0
            big_s = 0.0
            c = dt / (k + 1)
            for i in range(n):
                for j in range(i + 1):
                    v = c * (tmp[i, j] + tmp[j, i])
                    sk[i, j] = v
                    sk[j, i] = v
                    qd[i, j] += v
                    if i != j:
                        qd[j, i] += v
                    big_t = max(big_t, abs(v))
                    big_s = max(big_s, abs(qd[i, j]))
            qd_done = big_t <= _TERM_TOL * big_s
        if phi_done and qd_done:
            for i in range(n):
                for j in range(n):
                    if not (math.isfinite(phi[i, j]) and math.isfinite(qd[i, j])):
                        return False
            return True
    return False


@_jit
def _is_spd(p: NDArray[np.float64]) -> bool:
    """Cholesky succeeds on a finite matrix."""
    n = p.shape[0]
    return cholesky_lower(p, np.zeros((n, n)))


@_jit
def cholesky_lower(p: NDArray[np.float64], lo: NDArray[np.float64]) -> bool:
    """
    Return whether the Cholesky factor ``L`` (``p = L Lᵀ``) of a finite ``p`` exists.

    ``L`` goes into the lower triangle of ``lo`` (its upper triangle is left as it is).
    """
    n = p.shape[0]
    for j in range(n):
        d = p[j, j]
        for c in range(j):
            d -= lo[j, c] * lo[j, c]
        if not (d > 0.0) or not math.isfinite(d):
            return False
        lo[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            v = p[i, j]
            if not math.isfinite(v):
                return False
            for c in range(j):
                v -= lo[i, c] * lo[j, c]
            lo[i, j] = v / lo[j, j]
    return True


@_jit
def _commit(
    x_new: NDArray[np.float64],
    p_new: NDArray[np.float64],
    x: NDArray[np.float64],
    p: NDArray[np.float64],
) -> bool:
    """
    Accept a finite, unit-quaternion, SPD candidate.

    (canonical sign ``w ≥ 0``) into ``x``, ``p``.
    """
    for i in range(STATE_SIZE):
        if not math.isfinite(x_new[i]):
            return False
    nq = math.sqrt(
        x_new[0] * x_new[0] + x_new[1] * x_new[1] + x_new[2] * x_new[2] + x_new[3] * x_new[3]
    )
    if abs(nq - 1.0) > _QUAT_NORM_TOL:
        return False
    if not _is_spd(p_new):
        return False
    for i in range(4):
        x_new[i] /= nq
    # quat_normalize: normalise once more, then w >= 0
    nq = math.sqrt(
        x_new[0] * x_new[0] + x_new[1] * x_new[1] + x_new[2] * x_new[2] + x_new[3] * x_new[3]
    )
    sign = -1.0 if x_new[3] / nq < 0.0 else 1.0
    for i in range(4):
        x_new[i] = sign * x_new[i] / nq
    x[:] = x_new
    p[:, :] = p_new
    return True


@_jit
def _sandwich_static(
    phi: NDArray[np.float64], p: NDArray[np.float64], tmp: NDArray[np.float64], nd: int
) -> None:
    """
    ``P ← Φ P Φᵀ`` in place for a ``Φ`` that is the identity from row and column ``nd`` on.

    (the static blocks; ``phi`` holds the dynamic corner ``Φ_d``, ``tmp`` is ``nd × n``): the
    corner ``Φ_d P_dd Φ_dᵀ`` and the cross block ``Φ_d P_ds``; ``P_ss`` is unchanged.
    """
    n = p.shape[0]
    _matmul(phi, p[:nd, :], tmp)  # Φ_d [P_dd P_ds]
    _matmul_t(tmp[:, :nd], phi, p[:nd, :nd])  # (Φ_d P_dd) Φ_dᵀ
    for i in range(nd):
        for j in range(nd, n):
            p[i, j] = tmp[i, j]
            p[j, i] = tmp[i, j]


@_jit
def predict_piece(
    x: NDArray[np.float64],
    p: NDArray[np.float64],
    span_s: float,
    sub_dt: NDArray[np.float64],
    sub_r: NDArray[np.float64],
    sub_has_r: NDArray[np.bool_],
    tau_c: NDArray[np.float64],
    dipole: NDArray[np.float64],
    has_field: bool,
    field_i: NDArray[np.float64],
    qc: NDArray[np.float64],
    inertia: NDArray[np.float64],
    inv: NDArray[np.float64],
    hw: NDArray[np.float64],
    mu: float,
    cols: NDArray[np.int64],
    inv_tau: NDArray[np.float64],
    phi_acc: NDArray[np.float64],
) -> int:
    """
    Return the prediction over one piece (``Mekf.predict``; equations in :mod:`.mekf`).

    The substeps ``sub_dt`` [s] with the mid-substep positions ``sub_r`` [m] (a substep whose
    ``sub_has_r`` is False has no gravity-gradient torque: the position is not known there), then
    the decay of the Gauss–Markov blocks over ``span_s`` (``inv_tau``: 1/τ per optional block, 0
    for a random walk); ``dipole`` is the commanded dipole (used with ``has_field``; the residual
    dipole is added when estimated). The state is changed only on :data:`ST_OK`.

    ``phi_acc``: an empty array, or the dynamic corner ``Φ_d`` (``nd × nd``, ``nd`` =
    :func:`static_column`) of a transition that is left-multiplied by each substep's (the
    smoother's record, :func:`run_epochs`; the static blocks' transition is the identity).
    """
    n = p.shape[0]
    xt = x.copy()
    pt = p.copy()
    # the static blocks (from column nd on) have no F entries and a block-diagonal Q_c: their Φ is
    # the identity and their Q_d is dt Q_c, so F, Φ and the Q_d series cover the dynamic corner
    # only
    nd = static_column(cols, n)
    dense = dense_columns(cols, n)
    f = np.empty((nd, nd))
    phi = np.empty((nd, nd))
    qd = np.empty((nd, nd))
    qcd = np.ascontiguousarray(qc[:nd, :nd])
    tmp = np.empty((nd, n))
    dip = np.empty(3)
    extra = np.empty(3)
    rh = np.zeros(3)
    accumulate = phi_acc.shape[0] == nd
    acc = np.empty((nd, nd)) if accumulate else np.empty((0, 0))
    for k in range(sub_dt.shape[0]):
        for i in range(3):
            extra[i] = tau_c[i] + xt[TAU + i]
            dip[i] = dipole[i] + (xt[M + i] if cols[1] >= 0 else 0.0)
        for i in range(7):
            if not math.isfinite(xt[i]):
                return ST_DIVERGED
        for i in range(3):
            if not math.isfinite(extra[i]):
                return ST_DIVERGED
        gg = 0.0
        has_r = sub_has_r[k]
        if has_r:
            radius = math.sqrt(sub_r[k, 0] ** 2 + sub_r[k, 1] ** 2 + sub_r[k, 2] ** 2)
            for i in range(3):
                rh[i] = sub_r[k, i] / radius
            gg = 3.0 * mu / radius**3
        jacobian(
            xt[Q: Q + 4],
            xt[W: W + 3],
            inertia,
            inv,
            hw,
            gg,
            rh,
            has_r,
            dip,
            field_i,
            has_field,
            has_field,
            cols,
            inv_tau,
            f,
        )
        if not discretise(f, qcd, sub_dt[k], dense, phi, qd):
            return ST_DIVERGED
        _rk4(
            xt[Q: Q + 4],
            xt[W: W + 3],
            sub_dt[k],
            inertia,
            inv,
            hw,
            gg,
            rh,
            has_r,
            dip,
            field_i,
            has_field,
            extra,
        )
        if accumulate:
            _matmul(phi, phi_acc, acc)
            phi_acc[:, :] = acc
        # P ← Φ P Φᵀ + Q_d, symmetrised
        _sandwich_static(phi, pt, tmp, nd)
        for i in range(nd):
            for j in range(i + 1):
                v = 0.5 * ((pt[i, j] + qd[i, j]) + (pt[j, i] + qd[j, i]))
                pt[i, j] = v
                pt[j, i] = v
        for i in range(nd, n):
            for j in range(nd):
                v = 0.5 * (pt[i, j] + pt[j, i])
                pt[i, j] = v
                pt[j, i] = v
            for j in range(nd, i + 1):
                v = 0.5 * ((pt[i, j] + sub_dt[k] * qc[i, j]) + (pt[j, i] + sub_dt[k] * qc[j, i]))
                pt[i, j] = v
                pt[j, i] = v
    for b, at in ((1, M), (2, BETA), (3, FIELD_ERR)):
        if cols[b] >= 0 and inv_tau[b] != 0.0:
            decay = math.exp(-span_s * inv_tau[b])
            for i in range(3):
                xt[at + i] *= decay
    if not _commit(xt, pt, x, p):
        return ST_DIVERGED
    return ST_OK


@_jit
def attitude_sigma_max(p: NDArray[np.float64]) -> float:
    """Largest attitude 1σ [rad]: ``sqrt(max eig P_θθ)``."""
    ev = np.linalg.eigvalsh(np.ascontiguousarray(p[:3, :3]))
    return math.sqrt(max(ev[2], 0.0))


@_jit
def measurement_prediction(
    q: NDArray[np.float64],
    r: NDArray[np.float64],
    h: NDArray[np.float64],
    h_theta: NDArray[np.float64],
) -> None:
    """
    Predicted observation ``h = dcm_bi(q̂) r``.

    (normalised) and its attitude sensitivity ``∂h/∂δθ = [h×]`` (with ``q_true = q̂ ⊗ δq(δθ)``,
    ``h_true = h − δθ × h``; :mod:`.mekf`).
    """
    hx, hy, hz = _to_body(q, r[0], r[1], r[2])
    nh = math.sqrt(hx * hx + hy * hy + hz * hz)
    h[0], h[1], h[2] = hx / nh, hy / nh, hz / nh
    _skew(h_theta, h[0], h[1], h[2])


@_jit
def reset_jacobian(dx: NDArray[np.float64], g: NDArray[np.float64]) -> None:
    """
    ``G = ∂δθ⁺/∂δθ = I − ½[δθ̂×]`` of the reset ``q̂ ← q̂ ⊗ δq(δθ̂)``.

    (Markley 2003; :mod:`.mekf`).
    """
    _skew(g, dx[0], dx[1], dx[2])
    for i in range(3):
        for j in range(3):
            g[i, j] = (1.0 if i == j else 0.0) - 0.5 * g[i, j]


@_jit
def _linearise(
    x: NDArray[np.float64],
    b: NDArray[np.float64],
    r: NDArray[np.float64],
    dx: NDArray[np.float64],
    biased: bool,
    bias_col: int,
    z: NDArray[np.float64],
    hm: NDArray[np.float64],
    h: NDArray[np.float64],
) -> None:
    """
    Tangent-plane residual ``z``, 2×n sensitivity ``hm`` and prediction ``h`` at ``x ⊞ δx``.

    (w.r.t. the error about ``x``: ``Eᵀ [h×] J_r(δθ)``, plus ``Eᵀ`` on the bias of a biased
    observation).
    """
    nd = math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
    moved = dx[0] != 0.0 or dx[1] != 0.0 or dx[2] != 0.0
    q = x[Q: Q + 4].copy()
    if moved:
        dq = np.empty(4)
        _rotvec_quat(dx[0], dx[1], dx[2], dq)
        q = _qmul(x[Q: Q + 4], dq)
    sh = np.empty((3, 3))
    measurement_prediction(q, r, h, sh)
    # tangent basis: e1 = h × a (a: the axis of the smallest |h_i|, first on ties), e2 = h × e1
    k = 0
    for i in range(1, 3):
        if abs(h[i]) < abs(h[k]):
            k = i
    a = np.zeros(3)
    a[k] = 1.0
    e1x, e1y, e1z = _cross(h[0], h[1], h[2], a[0], a[1], a[2])
    ne = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
    e1x, e1y, e1z = e1x / ne, e1y / ne, e1z / ne
    e2x, e2y, e2z = _cross(h[0], h[1], h[2], e1x, e1y, e1z)
    et = np.array([[e1x, e1y, e1z], [e2x, e2y, e2z]])
    eh = np.empty((2, 3))
    _matmul(et, sh, eh)
    hm[:, :] = 0.0
    if moved:
        jr = np.empty((3, 3))
        _right_jacobian(dx[0], dx[1], dx[2], nd, jr)
        t = np.empty((2, 3))
        _matmul(eh, jr, t)
        hm[:, :3] = t
    else:
        hm[:, :3] = eh
    res = np.empty(3)
    for i in range(3):
        res[i] = b[i] - h[i]
        if biased:
            res[i] = res[i] - x[BETA + i] - dx[bias_col + i]
    if biased:
        for i in range(2):
            for j in range(3):
                hm[i, bias_col + j] = et[i, j]
    for i in range(2):
        z[i] = et[i, 0] * res[0] + et[i, 1] * res[1] + et[i, 2] * res[2]


@_jit
def _rotvec_quat(px: float, py: float, pz: float, out: NDArray[np.float64]) -> None:
    """``frames.rotvec_to_quat``."""
    angle = math.sqrt(px * px + py * py + pz * pz)
    half = 0.5 * angle
    k = math.sin(half) / angle if angle > 1e-8 else 0.5 - angle**2 / 48.0
    out[0], out[1], out[2], out[3] = px * k, py * k, pz * k, math.cos(half)


@_jit
def _qmul(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``frames.quat_multiply`` (Hamilton, scalar last)."""
    x1, y1, z1, w1 = a[0], a[1], a[2], a[3]
    x2, y2, z2, w2 = b[0], b[1], b[2], b[3]
    return np.array(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ]
    )


@_jit
def _right_jacobian(px: float, py: float, pz: float, th: float, out: NDArray[np.float64]) -> None:
    """Right Jacobian of SO(3): ``exp(φ + ε) ≈ exp(φ) exp(J_r(φ) ε)``."""
    k = np.empty((3, 3))
    _skew(k, px, py, pz)
    kk = np.empty((3, 3))
    _matmul(k, k, kk)
    if th < 1e-6:
        a, c = 0.5, 1.0 / 6.0
    else:
        a, c = (1.0 - math.cos(th)) / th**2, (th - math.sin(th)) / th**3
    for i in range(3):
        for j in range(3):
            out[i, j] = (1.0 if i == j else 0.0) - a * k[i, j] + c * kk[i, j]


@_jit
def _gain(
    p: NDArray[np.float64],
    hm: NDArray[np.float64],
    var: float,
    ph: NDArray[np.float64],
    gain: NDArray[np.float64],
) -> tuple[float, float, float, float]:
    """
    ``ph = P Hᵀ``, ``S = H P Hᵀ + σ² I`` and ``K = ph S⁻ᵀ`` (``solve(S, phᵀ)ᵀ``).

    Returns S (s00, s01, s10, s11).
    """
    n = p.shape[0]
    _matmul_t(p, hm, ph)
    s00 = var
    s01 = 0.0
    s10 = 0.0
    s11 = var
    for c in range(n):
        s00 += hm[0, c] * ph[c, 0]
        s01 += hm[0, c] * ph[c, 1]
        s10 += hm[1, c] * ph[c, 0]
        s11 += hm[1, c] * ph[c, 1]
    det = s00 * s11 - s01 * s10
    for i in range(n):
        gain[i, 0] = (ph[i, 0] * s11 - ph[i, 1] * s01) / det
        gain[i, 1] = (ph[i, 1] * s00 - ph[i, 0] * s10) / det
    return s00, s01, s10, s11


@_jit
def update_vector(
    x: NDArray[np.float64],
    p: NDArray[np.float64],
    b: NDArray[np.float64],
    r: NDArray[np.float64],
    sigma: float,
    biased: bool,
    cols: NDArray[np.int64],
    gate_nis: float,
    gate_max_sigma: float,
    relinearise_above: float,
    out: NDArray[np.float64],
) -> int:
    """
    One vector update (``Mekf.update_vector``) with unit ``b`` (body) and ``r``.

    (inertial) at the filter time.

    ``out`` (6) gets (NIS, correction [rad], iterations, the predicted direction ``h`` (3) before
    the update). Returns :data:`ST_OK`, :data:`ST_GATED` (state unchanged) or :data:`ST_DIVERGED`
    (state unchanged); the caller keeps the counters.
    """
    n = p.shape[0]
    bias_col = cols[2]
    z = np.empty(2)
    hm = np.empty((2, n))
    h = np.empty(3)
    dx = np.zeros(n)
    var = sigma * sigma
    _linearise(x, b, r, dx, biased, bias_col, z, hm, h)
    ph = np.empty((n, 2))
    gain = np.empty((n, 2))
    s00, s01, s10, s11 = _gain(p, hm, var, ph, gain)
    det = s00 * s11 - s01 * s10
    nis = (z[0] * (s11 * z[0] - s01 * z[1]) + z[1] * (s00 * z[1] - s10 * z[0])) / det
    out[0] = nis
    out[1] = 0.0
    out[2] = 0.0
    out[3], out[4], out[5] = h[0], h[1], h[2]
    if not math.isfinite(nis):
        return ST_DIVERGED
    if nis > gate_nis and attitude_sigma_max(p) <= gate_max_sigma:
        return ST_GATED
    for i in range(n):
        dx[i] = gain[i, 0] * z[0] + gain[i, 1] * z[1]
    iterations = 1
    if math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]) > relinearise_above:
        zj = np.empty(2)
        for _ in range(_MAX_ITERATIONS - 1):
            _linearise(x, b, r, dx, biased, bias_col, zj, hm, h)
            _gain(p, hm, var, ph, gain)
            for rr in range(2):
                acc = zj[rr]
                for c in range(n):
                    acc += hm[rr, c] * dx[c]
                zj[rr] = acc
            step = 0.0
            for i in range(n):
                v = gain[i, 0] * zj[0] + gain[i, 1] * zj[1]
                if i < 3:
                    step = max(step, abs(v - dx[i]))
                dx[i] = v
            iterations += 1
            if step < _ITERATION_TOL_RAD:
                break
    out[1] = math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
    out[2] = iterations
    return _finish_update(x, p, dx, gain, ph, hm, var, cols)


@_jit
def _finish_update(
    x: NDArray[np.float64],
    p: NDArray[np.float64],
    dx: NDArray[np.float64],
    gain: NDArray[np.float64],
    ph: NDArray[np.float64],
    hm: NDArray[np.float64],
    var: float,
    cols: NDArray[np.int64],
) -> int:
    """
    Return the covariance update.

    (Joseph form with ``R = var I``), the reset and the commit of a correction ``dx`` with gain
    ``gain`` (n × m), ``ph = P Hᵀ`` and ``hm = H`` (m × n); the state is changed only on
    :data:`ST_OK`.
    """
    n = p.shape[0]
    m = hm.shape[0]
    # Joseph form (I − K H) P (I − K H)ᵀ + K R Kᵀ, with I − K H applied as a rank-m correction:
    # T = P − K (H P) (H P = phᵀ, P symmetric), then T (I − K H)ᵀ = T − (T Hᵀ) Kᵀ
    t = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            acc = p[i, j]
            for c in range(m):
                acc -= gain[i, c] * ph[j, c]
            t[i, j] = acc
    th = np.empty((n, m))
    _matmul_t(t, hm, th)
    pn = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            acc = t[i, j]
            kk = 0.0
            for c in range(m):
                acc -= th[i, c] * gain[j, c]
                kk += gain[i, c] * gain[j, c]
            pn[i, j] = acc + var * kk
    # reset Jacobian on the attitude block: G P Gᵀ with G = I − ½[δθ̂×] in the corner (rows and
    # columns 0–2 change, the rest of P is unchanged)
    g = np.empty((3, 3))
    reset_jacobian(dx, g)
    rows = np.empty((3, n))
    for i in range(3):
        for j in range(n):
            rows[i, j] = g[i, 0] * pn[0, j] + g[i, 1] * pn[1, j] + g[i, 2] * pn[2, j]
    for i in range(3):
        for j in range(n):
            pn[i, j] = rows[i, j]
    for i in range(n):
        c0, c1, c2 = pn[i, 0], pn[i, 1], pn[i, 2]
        for j in range(3):
            pn[i, j] = c0 * g[j, 0] + c1 * g[j, 1] + c2 * g[j, 2]
    for i in range(n):
        for j in range(i + 1):
            v = 0.5 * (pn[i, j] + pn[j, i])
            pn[i, j] = v
            pn[j, i] = v
    xn = x.copy()
    dq = np.empty(4)
    _rotvec_quat(dx[0], dx[1], dx[2], dq)
    xn[Q: Q + 4] = _qmul(x[Q: Q + 4], dq)
    for i in range(3):
        xn[W + i] += dx[3 + i]
    for b in range(len(_BLOCK_AT)):
        if cols[b] >= 0:
            at = _BLOCK_AT[b]
            for i in range(BLOCK_SIZES[b]):
                xn[at + i] += dx[cols[b] + i]
    if not _commit(xn, pn, x, p):
        return ST_DIVERGED
    return ST_OK


@_jit
def _linearise_field(
    x: NDArray[np.float64],
    m_t: NDArray[np.float64],
    ref_t: NDArray[np.float64],
    dx: NDArray[np.float64],
    cols: NDArray[np.int64],
    z: NDArray[np.float64],
    hm: NDArray[np.float64],
    h: NDArray[np.float64],
) -> None:
    """
    Residual ``z = m − h`` (3), sensitivity ``hm`` (3 × n) and prediction ``h =.

    (I + D) B_b + b_m`` [T] of a magnetometer reading ``m_t`` at ``x ⊞ δx`` (``B_b = dcm_bi
    ref_t``; :mod:`.mekf`, "Magnetometer calibration"): ``∂h/∂δθ = (I + D) [B_b×] J_r(δθ)``,
    ``∂h/∂δb_m = I``, ``∂h_i/∂δD_ij = B_b,j``.
    """
    q = x[Q: Q + 4].copy()
    moved = dx[0] != 0.0 or dx[1] != 0.0 or dx[2] != 0.0
    if moved:
        dq = np.empty(4)
        _rotvec_quat(dx[0], dx[1], dx[2], dq)
        q = _qmul(x[Q: Q + 4], dq)
    bx, by, bz = _to_body(q, ref_t[0], ref_t[1], ref_t[2])
    bb = np.array([bx, by, bz])
    cf, cb, cs = cols[3], cols[4], cols[5]
    a = np.eye(3)  # I + D
    if cs >= 0:
        for i in range(3):
            for j in range(3):
                a[i, j] += x[MAG_SCALE + 3 * i + j] + dx[cs + 3 * i + j]
    for i in range(3):
        acc = a[i, 0] * bb[0] + a[i, 1] * bb[1] + a[i, 2] * bb[2]
        if cb >= 0:
            acc += x[MAG_BIAS + i] + dx[cb + i]
        if cf >= 0:
            acc += x[FIELD_ERR + i] + dx[cf + i]
        h[i] = acc
        z[i] = m_t[i] - acc
    sb = np.empty((3, 3))
    _skew(sb, bx, by, bz)
    ht = np.empty((3, 3))
    _matmul(a, sb, ht)
    if moved:
        jr = np.empty((3, 3))
        _right_jacobian(
            dx[0], dx[1], dx[2], math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]), jr
        )
        t = np.empty((3, 3))
        _matmul(ht, jr, t)
        ht = t
    hm[:, :] = 0.0
    hm[:, :3] = ht
    if cb >= 0:
        for i in range(3):
            hm[i, cb + i] = 1.0
    if cf >= 0:
        for i in range(3):
            hm[i, cf + i] = 1.0
    if cs >= 0:
        for i in range(3):
            for j in range(3):
                hm[i, cs + 3 * i + j] = bb[j]


@_jit
def _gain3(
    p: NDArray[np.float64],
    hm: NDArray[np.float64],
    var: float,
    ph: NDArray[np.float64],
    gain: NDArray[np.float64],
    s_inv: NDArray[np.float64],
) -> bool:
    """
    ``ph = P Hᵀ``, ``S = H P Hᵀ + var I₃``, ``S⁻¹`` (cofactors) into ``s_inv`` and ``K = ph S⁻¹``.

    False for a singular or non-finite ``S``.
    """
    n = p.shape[0]
    _matmul_t(p, hm, ph)
    s = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            acc = var if i == j else 0.0
            for c in range(n):
                acc += hm[i, c] * ph[c, j]
            s[i, j] = acc
    for i in range(3):
        for j in range(i):
            v = 0.5 * (s[i, j] + s[j, i])
            s[i, j] = v
            s[j, i] = v
    c00 = s[1, 1] * s[2, 2] - s[1, 2] * s[2, 1]
    c01 = s[1, 2] * s[2, 0] - s[1, 0] * s[2, 2]
    c02 = s[1, 0] * s[2, 1] - s[1, 1] * s[2, 0]
    det = s[0, 0] * c00 + s[0, 1] * c01 + s[0, 2] * c02
    if not (math.isfinite(det) and det > 0.0):
        return False
    s_inv[0, 0] = c00 / det
    s_inv[1, 0] = c01 / det
    s_inv[2, 0] = c02 / det
    s_inv[0, 1] = (s[0, 2] * s[2, 1] - s[0, 1] * s[2, 2]) / det
    s_inv[1, 1] = (s[0, 0] * s[2, 2] - s[0, 2] * s[2, 0]) / det
    s_inv[2, 1] = (s[0, 1] * s[2, 0] - s[0, 0] * s[2, 1]) / det
    s_inv[0, 2] = (s[0, 1] * s[1, 2] - s[0, 2] * s[1, 1]) / det
    s_inv[1, 2] = (s[0, 2] * s[1, 0] - s[0, 0] * s[1, 2]) / det
    s_inv[2, 2] = (s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]) / det
    _matmul(ph, s_inv, gain)
    return True


@_jit
def update_field(
    x: NDArray[np.float64],
    p: NDArray[np.float64],
    m_t: NDArray[np.float64],
    ref_t: NDArray[np.float64],
    sigma_t: float,
    cols: NDArray[np.int64],
    gate_nis: float,
    gate_max_sigma: float,
    relinearise_above: float,
    out: NDArray[np.float64],
) -> int:
    """
    One magnetometer update on the reading itself (``Mekf.update_field``).

    ``m_t`` [T, body], the reference field ``ref_t`` [T, inertial], 1σ ``sigma_t`` [T] per axis;
    3-DOF NIS.

    ``out`` (6) gets (NIS, correction [rad], iterations, the predicted reading's direction (3)
    before the update). Returns :data:`ST_OK`, :data:`ST_GATED` (state unchanged) or
    :data:`ST_DIVERGED` (state unchanged).
    """
    n = p.shape[0]
    z = np.empty(3)
    hm = np.empty((3, n))
    h = np.empty(3)
    dx = np.zeros(n)
    var = sigma_t * sigma_t
    _linearise_field(x, m_t, ref_t, dx, cols, z, hm, h)
    nh = math.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2])
    out[1] = 0.0
    out[2] = 0.0
    out[3], out[4], out[5] = h[0] / nh, h[1] / nh, h[2] / nh
    ph = np.empty((n, 3))
    gain = np.empty((n, 3))
    s_inv = np.empty((3, 3))
    if not _gain3(p, hm, var, ph, gain, s_inv):
        out[0] = math.nan
        return ST_DIVERGED
    nis = 0.0
    for i in range(3):
        for j in range(3):
            nis += z[i] * s_inv[i, j] * z[j]
    out[0] = nis
    if not math.isfinite(nis):
        return ST_DIVERGED
    if nis > gate_nis and attitude_sigma_max(p) <= gate_max_sigma:
        return ST_GATED
    for i in range(n):
        dx[i] = gain[i, 0] * z[0] + gain[i, 1] * z[1] + gain[i, 2] * z[2]
    iterations = 1
    if math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]) > relinearise_above:
        zj = np.empty(3)
        for _ in range(_MAX_ITERATIONS - 1):
            _linearise_field(x, m_t, ref_t, dx, cols, zj, hm, h)
            if not _gain3(p, hm, var, ph, gain, s_inv):
                return ST_DIVERGED
            for rr in range(3):
                acc = zj[rr]
                for c in range(n):
                    acc += hm[rr, c] * dx[c]
                zj[rr] = acc
            step = 0.0
            for i in range(n):
                v = gain[i, 0] * zj[0] + gain[i, 1] * zj[1] + gain[i, 2] * zj[2]
                if i < 3:
                    step = max(step, abs(v - dx[i]))
                dx[i] = v
            iterations += 1
            if step < _ITERATION_TOL_RAD:
                break
    out[1] = math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
    out[2] = iterations
    return _finish_update(x, p, dx, gain, ph, hm, var, cols)


@_jit
def reinit_due(
    stamp: int,
    ist: NDArray[np.int64],
    cnt: NDArray[np.int64],
    p: NDArray[np.float64],
    max_outage_s: float,
    max_rejections: int,
    max_sigma: float,
) -> bool:
    """
    Return the re-initialisation policy (``Mekf.needs_reinit``).

    Not initialised, more than ``max_outage_s`` since the last accepted update, ``max_rejections``
    gated updates in a row, or the largest attitude 1σ above ``max_sigma`` [rad].
    """
    if ist[LIVE] == 0:
        return True
    return (
        (stamp - ist[LAST_UPDATE]) * 1e-9 > max_outage_s
        or cnt[CONSECUTIVE] >= max_rejections
        or attitude_sigma_max(p) > max_sigma
    )


@_jit
def run_epochs(
    k: int,
    k_stop: int,
    x: NDArray[np.float64],
    p: NDArray[np.float64],
    ist: NDArray[np.int64],
    cnt: NDArray[np.int64],
    last_nis: NDArray[np.float64],
    stamps: NDArray[np.int64],
    ep_start: NDArray[np.int64],
    regular: NDArray[np.bool_],
    has_mag: NDArray[np.bool_],
    mag_b: NDArray[np.float64],
    mag_ref: NDArray[np.float64],
    mag_sigma: NDArray[np.float64],
    has_sun: NDArray[np.bool_],
    sun_b: NDArray[np.float64],
    sun_ref: NDArray[np.float64],
    sun_sigma: NDArray[np.float64],
    first_piece: NDArray[np.int64],
    stop_piece: NDArray[np.int64],
    stale: NDArray[np.bool_],
    known: NDArray[np.bool_],
    span_ns: NDArray[np.int64],
    sub_first: NDArray[np.int64],
    n_sub: NDArray[np.int64],
    sub_dt: NDArray[np.float64],
    sub_r: NDArray[np.float64],
    sub_has_r: NDArray[np.bool_],
    p_dipole: NDArray[np.float64],
    need_field: NDArray[np.bool_],
    p_field: NDArray[np.float64],
    qc_known: NDArray[np.float64],
    qc_unknown: NDArray[np.float64],
    inertia: NDArray[np.float64],
    inv: NDArray[np.float64],
    hw: NDArray[np.float64],
    mu: float,
    cols: NDArray[np.int64],
    inv_tau: NDArray[np.float64],
    biased_mag: bool,
    biased_sun: bool,
    gate_nis: float,
    gate_max_sigma: float,
    relinearise_above: float,
    field_update: bool,
    mag_t: NDArray[np.float64],
    mag_ref_t: NDArray[np.float64],
    mag_sigma_t: NDArray[np.float64],
    gate_nis_field: float,
    max_outage_s: float,
    max_rejections: int,
    max_sigma: float,
    q_out: NDArray[np.float64],
    w_out: NDArray[np.float64],
    patt_out: NDArray[np.float64],
    prate_out: NDArray[np.float64],
    updated: NDArray[np.int64],
    emitted: NDArray[np.bool_],
    rec_flag: NDArray[np.int8],
    rec_x: NDArray[np.float64],
    rec_p: NDArray[np.float64],
    rec_phi: NDArray[np.float64],
) -> int:
    """
    Run the pipeline's filter step over the epochs ``k`` … ``k_stop − 1`` of an epoch table.

    The step is that of :class:`~ipss_ros.core.attitude.pipeline.AttitudePipeline`; the table is a
    ``pipeline.EpochTable`` (the pipeline runs it for one epoch, the offline batch for a day of
    them). An epoch is run when the filter is live, its time is the epoch's ``ep_start`` (the start
    of its first prediction piece), the epoch is ``regular`` (the caller knows everything it needs)
    and no re-initialisation is due (:func:`reinit_due`). Per epoch: the prediction pieces
    (``first_piece`` … ``stop_piece``; ``known``: with the magnetorquer command, else with the
    uncommanded ``qc_unknown``; ``stale`` counted), then the field (``field_update``: the reading
    ``mag_t`` [T] with the calibration states, :func:`update_field`; else its direction) and the
    sun vector updates, then the output row. Returns the first epoch not run (``k_stop`` at the
    end); after a divergence the next one, with ``ist[LIVE]`` 0. ``last_nis`` gets the NIS of the
    latest mag / sun update (left as it is when there was none).

    The smoother's record (offline only; empty arrays: none, the node's case): with ``rec_flag``
    (table length) each epoch run keeps ``rec_x[k]`` (2 × :data:`STATE_SIZE`: the predicted and
    the filtered reference state), ``rec_p[k]`` (2 × :func:`pack_lower` of the predicted and the
    filtered ``P``), ``rec_phi[k]`` (the dynamic corner of the transition from the epoch before,
    ``nd × nd``) and its flag (:data:`REC_OK`, and :data:`REC_LINKED` when it was predicted from
    the recorded epoch ``k − 1``: the filter ran on from there, no hand-over or
    re-initialisation between). :mod:`~ipss_ros.core.attitude.smoother` runs the backward pass.
    """
    zero3 = np.zeros(3)
    upd = np.zeros(6)
    bn = np.empty(3)
    record = rec_flag.shape[0] > 0
    nd = static_column(cols, p.shape[0])
    phi_acc = np.empty((nd, nd)) if record else np.empty((0, 0))
    while k < k_stop:
        stamp = stamps[k]
        if not (ist[LIVE] != 0 and regular[k] and ist[T0] == ep_start[k]):
            return k
        if reinit_due(stamp, ist, cnt, p, max_outage_s, max_rejections, max_sigma):
            return k
        linked = False
        if record:
            linked = k > 0 and (rec_flag[k - 1] & REC_OK) != 0
            rec_flag[k] = 0
            for i in range(nd):
                for j in range(nd):
                    phi_acc[i, j] = 1.0 if i == j else 0.0
        if has_sun[k]:
            ist[LAST_SUN] = k
        if has_mag[k]:
            ist[LAST_MAG] = k
        status = ST_OK
        for j in range(first_piece[k], stop_piece[k]):
            if stale[j]:
                cnt[STALE] += 1
            s0 = sub_first[j]
            s1 = s0 + n_sub[j]
            status = predict_piece(
                x,
                p,
                span_ns[j] * 1e-9,
                sub_dt[s0:s1],
                sub_r[s0:s1],
                sub_has_r[s0:s1],
                zero3,
                p_dipole[j],
                need_field[j],
                p_field[j],
                qc_known if known[j] else qc_unknown,
                inertia,
                inv,
                hw,
                mu,
                cols,
                inv_tau,
                phi_acc,
            )
            if status != ST_OK:
                break
            cnt[PREDICTIONS] += 1
        used = 0
        if status == ST_OK:
            ist[T0] = stamp
            if record:
                rec_x[k, 0] = x
                pack_lower(p, rec_p[k, 0])
                rec_phi[k] = phi_acc
            for m in range(2):  # the field first, then the sun vector
                if m == 0:
                    if not has_mag[k]:
                        continue
                    if field_update:
                        status = update_field(
                            x,
                            p,
                            mag_t[k],
                            mag_ref_t[k],
                            mag_sigma_t[k],
                            cols,
                            gate_nis_field,
                            gate_max_sigma,
                            relinearise_above,
                            upd,
                        )
                    else:
                        status = update_vector(
                            x,
                            p,
                            mag_b[k],
                            mag_ref[k],
                            mag_sigma[k],
                            biased_mag,
                            cols,
                            gate_nis,
                            gate_max_sigma,
                            relinearise_above,
                            upd,
                        )
                else:
                    if not has_sun[k]:
                        continue
                    norm = math.sqrt(
                        sun_b[k, 0] * sun_b[k, 0]
                        + sun_b[k, 1] * sun_b[k, 1]
                        + sun_b[k, 2] * sun_b[k, 2]
                    )
                    for i in range(3):
                        bn[i] = sun_b[k, i] / norm
                    status = update_vector(
                        x,
                        p,
                        bn,
                        sun_ref[k],
                        sun_sigma[k],
                        biased_sun,
                        cols,
                        gate_nis,
                        gate_max_sigma,
                        relinearise_above,
                        upd,
                    )
                if status == ST_DIVERGED:
                    break
                last_nis[m] = upd[0]
                if status == ST_OK:
                    cnt[ACC_MAG + m] += 1
                    cnt[CONSECUTIVE] = 0
                    ist[LAST_UPDATE] = stamp
                    used |= UPDATED_MAG if m == 0 else UPDATED_SUN
                else:
                    cnt[REJ_MAG + m] += 1
                    cnt[CONSECUTIVE] += 1
        if status == ST_DIVERGED:
            cnt[DIVERGENCES] += 1
            ist[LIVE] = 0
            return k + 1
        q_out[k] = x[Q: Q + 4]
        w_out[k] = x[W: W + 3]
        patt_out[k] = p[:3, :3]
        prate_out[k] = p[3:6, 3:6]
        updated[k] = used
        emitted[k] = True
        if record:
            rec_x[k, 1] = x
            pack_lower(p, rec_p[k, 1])
            rec_flag[k] = REC_OK | (REC_LINKED if linked else 0)
        k += 1
    return k
