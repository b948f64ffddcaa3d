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
Offline Rauch–Tung–Striebel smoother for the multiplicative EKF of :mod:`.mekf`.

A replayed recording can use the measurements after an epoch as well as those before it: the
forward filter's estimate at ``k`` is corrected by the fixed-interval smoother of Rauch, Tung &
Striebel (*AIAA J.* 3(8):1445–1450, 1965), run backwards over the filter's record
(Crassidis & Junkins, *Optimal Estimation of Dynamic Systems*, 2nd ed., §5.1; for a
multiplicative error state as in Markley & Crassidis, *Fundamentals of Spacecraft Attitude
Determination and Control*, 2014, §6.2.4's reset convention).

The forward pass (``mekf_kernel.run_epochs`` with a :class:`SmootherRecord`, offline only) keeps
per epoch ``k``: the predicted reference state ``x⁻_k`` and covariance ``P⁻_k`` (after the
prediction from the epoch before, before the updates), the filtered ``x⁺_k`` and ``P⁺_k``, and
the transition ``Φ_k`` from ``k − 1`` to ``k`` (the product of the substeps' Van Loan ``Φ``; only
its dynamic corner: the static calibration blocks' transition is the identity). The covariances
are stored as packed lower triangles; for the 30-state filter with an 18-state dynamic corner an
epoch takes 10.5 kB (2 × 465 + 324 + 2 × 31 doubles), 0.9 GB for a day at 1 Hz.

Backward pass, in error-state form (:func:`backward`): with the smoothed reference ``x^s_{k+1}``
expressed as an error against the *predicted* reference at ``k + 1``,

    δx_{k+1} = x^s_{k+1} ⊟ x⁻_{k+1}     (attitude: the rotation vector of q⁻⁻¹ ⊗ q^s; the other
                                           blocks: the difference)
    C_k      = P⁺_k Φ_{k+1}ᵀ (P⁻_{k+1})⁻¹   (a solve with the symmetrically scaled P⁻, no inverse)
    δx^s_k   = C_k δx_{k+1},   x^s_k = x⁺_k ⊞ δx^s_k   (q^s = q⁺ ⊗ δq(δθ^s))
    P^s_k    = P⁺_k + C_k (P^s_{k+1} − P⁻_{k+1}) C_kᵀ

(the filtered error at ``k`` is zero about ``x⁺_k``, so the usual ``x⁺ + C (x^s − x⁻)`` becomes a
correction of the reference). ``P^s_{k+1}`` is about ``x^s_{k+1}`` and ``P⁻_{k+1}`` about
``x⁻_{k+1}``; the change of reference between them (the reset Jacobian ``I − ½[δθ×]`` of the
smoothed correction) is of second order and neglected, as the forward filter neglects it for
its small corrections.

Segments: a QUEST (re-)initialisation, a divergence, or any epoch the batch hands to the
pipeline (a gap, a missing orbit) breaks the chain: an epoch is smoothed from ``k + 1`` only when
``k + 1`` was predicted from the recorded ``k`` (``mekf_kernel.REC_LINKED``). The last epoch of a
segment keeps the filtered state (the smoother's boundary condition), and the epochs without a
record (the QUEST outputs, the handed-over ones) have no smoothed estimate.

With an additive state (``multiplicative=False``) the same loop is the linear RTS smoother;
the tests hold it to a batch least-squares solution of a linear Gaussian system.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

from ipss_ros.core.attitude import mekf_kernel as kern
import numba
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_jit = numba.njit(cache=True, error_model='numpy', nogil=True)


@dataclass(eq=False)
class SmootherRecord:
    """
    The forward pass's record for the backward pass (module docstring), filled by the kernel.

    Create it empty and hand it to :func:`~ipss_ros.core.attitude.batch.iter_batch`, which sizes it
    for its epoch table (:meth:`allocate`); then :func:`smooth`.

    :ivar stamp_ns: the table's epochs [ns].
    :ivar flag: per epoch ``mekf_kernel.REC_OK | REC_LINKED`` bits (0: not run by the kernel).
    :ivar x: ``(n, 2, STATE_SIZE)``: the predicted and the filtered reference state.
    :ivar p: ``(n, 2, m (m + 1) / 2)``: the predicted and the filtered covariance (packed lower
        triangles, ``m`` error states).
    :ivar phi: ``(n, nd, nd)``: the dynamic corner of the transition from the epoch before.
    :ivar cols: the filter's ``mekf_kernel.error_columns``.
    """

    stamp_ns: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    flag: NDArray[np.int8] = field(default_factory=lambda: np.zeros(0, dtype=np.int8))
    x: FloatArray = field(default_factory=lambda: np.zeros((0, 2, kern.STATE_SIZE)))
    p: FloatArray = field(default_factory=lambda: np.zeros((0, 2, 0)))
    phi: FloatArray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    cols: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    n_error: int = 0

    def allocate(
        self, stamp_ns: NDArray[np.int64], n_error: int, cols: NDArray[np.int64]
    ) -> None:
        """Size the record for the epochs ``stamp_ns`` of a filter with ``n_error`` states."""
        n_ep = int(stamp_ns.size)
        nd = int(kern.static_column(cols, n_error))
        self.stamp_ns = np.asarray(stamp_ns, dtype=np.int64).copy()
        self.flag = np.zeros(n_ep, dtype=np.int8)
        self.x = np.zeros((n_ep, 2, kern.STATE_SIZE))
        self.p = np.zeros((n_ep, 2, n_error * (n_error + 1) // 2))
        self.phi = np.zeros((n_ep, nd, nd))
        self.cols = np.asarray(cols, dtype=np.int64).copy()
        self.n_error = int(n_error)

    def kernel_arrays(self) -> tuple[NDArray[np.int8], FloatArray, FloatArray, FloatArray]:
        """Return the arrays ``mekf_kernel.run_epochs`` fills (``rec_flag`` … ``rec_phi``)."""
        return self.flag, self.x, self.p, self.phi

    @property
    def nbytes(self) -> int:
        """Memory the record holds [bytes]."""
        return int(self.flag.nbytes + self.x.nbytes + self.p.nbytes + self.phi.nbytes)


@dataclass(frozen=True, eq=False)
class SmoothedEpochs:
    """
    The smoothed estimate at every recorded epoch.

    :ivar stamp_ns: ``(N,)`` epochs [ns].
    :ivar q_ib: ``(N, 4)`` smoothed attitude (scalar last, ``w ≥ 0``).
    :ivar omega_b_rad_s: ``(N, 3)`` smoothed body rate [rad/s].
    :ivar cov_att_b_rad2: ``(N, 3, 3)`` smoothed attitude covariance (body-frame error) [rad²].
    :ivar cov_rate_rad2_s2: ``(N, 3, 3)`` smoothed rate covariance [rad²/s²].
    :ivar smoothed: ``(N,)`` corrected from the epoch after (False: a segment's last epoch, which
        keeps the filtered estimate).
    """

    stamp_ns: NDArray[np.int64]
    q_ib: FloatArray
    omega_b_rad_s: FloatArray
    cov_att_b_rad2: FloatArray
    cov_rate_rad2_s2: FloatArray
    smoothed: NDArray[np.bool_]


@_jit
def _quat_rotvec(q: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """Rotation vector of the unit quaternion ``q`` (scalar last), angle in [0, π]."""
    s = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
    w = q[3]
    sign = -1.0 if w < 0.0 else 1.0
    if s < 1e-12:
        k = 2.0 * sign / max(abs(w), 1e-300)
    else:
        k = 2.0 * math.atan2(s, abs(w)) / s * sign
    out[0], out[1], out[2] = k * q[0], k * q[1], k * q[2]


@_jit
def _box_minus(
    xs: NDArray[np.float64],
    xm: NDArray[np.float64],
    cols: NDArray[np.int64],
    multiplicative: bool,
    delta: NDArray[np.float64],
) -> None:
    """``δ = xs ⊟ xm`` in error-state coordinates (module docstring)."""
    if not multiplicative:
        for i in range(delta.shape[0]):
            delta[i] = xs[i] - xm[i]
        return
    qm_inv = np.array([-xm[kern.Q], -xm[kern.Q + 1], -xm[kern.Q + 2], xm[kern.Q + 3]])
    dq = kern._qmul(qm_inv, xs[kern.Q: kern.Q + 4])
    _quat_rotvec(dq, delta[:3])
    for i in range(3):
        delta[3 + i] = xs[kern.W + i] - xm[kern.W + i]
    for b in range(cols.shape[0]):
        if cols[b] >= 0:
            at = kern._BLOCK_AT[b]
            for i in range(kern.BLOCK_SIZES[b]):
                delta[cols[b] + i] = xs[at + i] - xm[at + i]


@_jit
def _box_plus(
    xp: NDArray[np.float64],
    dx: NDArray[np.float64],
    cols: NDArray[np.int64],
    multiplicative: bool,
    out: NDArray[np.float64],
) -> None:
    """``out = xp ⊞ δx`` (the forward filter's reset: ``q ⊗ δq(δθ)``, the rest added)."""
    out[:] = xp
    if not multiplicative:
        for i in range(dx.shape[0]):
            out[i] += dx[i]
        return
    dq = np.empty(4)
    kern._rotvec_quat(dx[0], dx[1], dx[2], dq)
    q = kern._qmul(xp[kern.Q: kern.Q + 4], dq)
    nq = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = -1.0 if q[3] < 0.0 else 1.0
    for i in range(4):
        out[kern.Q + i] = sign * q[i] / nq
    for i in range(3):
        out[kern.W + i] += dx[3 + i]
    for b in range(cols.shape[0]):
        if cols[b] >= 0:
            at = kern._BLOCK_AT[b]
            for i in range(kern.BLOCK_SIZES[b]):
                out[at + i] += dx[cols[b] + i]


@_jit
def rts_step(
    pp: NDArray[np.float64],
    pm_next: NDArray[np.float64],
    phi_next: NDArray[np.float64],
    delta_next: NDArray[np.float64],
    ps_next: NDArray[np.float64],
    ds: NDArray[np.float64],
    ps: NDArray[np.float64],
) -> bool:
    """
    One backward step: ``δx^s_k = C δx_{k+1}``, ``P^s_k`` (module docstring), into ``ds``, ``ps``.

    ``pp`` = ``P⁺_k``, ``pm_next`` = ``P⁻_{k+1}``, ``phi_next``: the dynamic corner (``nd × nd``)
    of ``Φ_{k+1}`` (the identity beyond it), ``delta_next`` = ``x^s_{k+1} ⊟ x⁻_{k+1}``,
    ``ps_next`` = ``P^s_{k+1}``. ``C_k = P⁺ Φᵀ (P⁻)⁻¹`` as ``Cᵀ = solve(P⁻, Φ P⁺)`` by the
    Cholesky factor of ``P⁻`` scaled to a unit diagonal (its entries span rad² to T²). False when
    ``P⁻`` is not positive definite or the result not finite (the caller keeps the filtered
    estimate).
    """
    n = pp.shape[0]
    nd = phi_next.shape[0]
    d = np.empty(n)
    for i in range(n):
        v = pm_next[i, i]
        if not (v > 0.0):
            return False
        d[i] = 1.0 / math.sqrt(v)
    # the loops below run along rows (contiguous, vectorised)
    # A = D Φ P⁺ (rows beyond nd: Φ is the identity there), D = diag(P⁻)^-½
    ct = np.zeros((n, n))
    for i in range(nd):
        for c in range(nd):
            f = phi_next[i, c]
            if f != 0.0:
                for j in range(n):
                    ct[i, j] += f * pp[c, j]
        for j in range(n):
            ct[i, j] *= d[i]
    for i in range(nd, n):
        for j in range(n):
            ct[i, j] = d[i] * pp[i, j]
    # (D P⁻ D) (D⁻¹ Cᵀ) = D A by the Cholesky factor L of D P⁻ D: L Y = D A, then Lᵀ Z = Y
    sm = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            sm[i, j] = d[i] * pm_next[i, j] * d[j]
    lo = np.empty((n, n))
    if not kern.cholesky_lower(sm, lo):
        return False
    for i in range(n):
        for c in range(i):
            f = lo[i, c]
            for j in range(n):
                ct[i, j] -= f * ct[c, j]
        f = 1.0 / lo[i, i]
        for j in range(n):
            ct[i, j] *= f
    for i in range(n - 1, -1, -1):
        for c in range(i + 1, n):
            f = lo[c, i]
            for j in range(n):
                ct[i, j] -= f * ct[c, j]
        f = 1.0 / lo[i, i]
        for j in range(n):
            ct[i, j] *= f
    for i in range(n):  # Cᵀ = D Z
        for j in range(n):
            ct[i, j] *= d[i]
    # δx^s = C δ = (Cᵀ)ᵀ δ
    for j in range(n):
        acc = 0.0
        for i in range(n):
            acc += ct[i, j] * delta_next[i]
        ds[j] = acc
    # P^s = P⁺ + C (P^s' − P⁻) Cᵀ
    m = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            m[i, j] = ps_next[i, j] - pm_next[i, j]
    t = np.dot(m, ct)
    u = np.dot(ct.T, t)
    for i in range(n):
        for j in range(i + 1):
            v = pp[i, j] + 0.5 * (u[i, j] + u[j, i])
            if not math.isfinite(v):
                return False
            ps[i, j] = v
            ps[j, i] = v
    for i in range(n):
        if not (math.isfinite(ds[i]) and ps[i, i] > 0.0):
            return False
    return True


@_jit
def backward(
    flag: NDArray[np.int8],
    rec_x: NDArray[np.float64],
    rec_p: NDArray[np.float64],
    rec_phi: NDArray[np.float64],
    cols: NDArray[np.int64],
    n: int,
    multiplicative: bool,
    xs_out: NDArray[np.float64],
    patt_out: NDArray[np.float64],
    prate_out: NDArray[np.float64],
    ps_out: NDArray[np.float64],
    smoothed: NDArray[np.bool_],
) -> int:
    """
    Run the backward pass over a record (module docstring); return the epochs smoothed.

    ``rec_*`` as :class:`SmootherRecord` (``rec_x`` rows: the predicted, then the filtered
    reference state; with ``multiplicative`` False the state is the ``n`` error coordinates
    themselves). Per recorded epoch: ``xs_out`` the smoothed reference state, ``patt_out`` and
    ``prate_out`` the smoothed covariance's attitude and rate blocks (rows / columns 0–2, 3–5;
    with ``n`` ≥ 6), ``ps_out`` (when it has rows) the whole smoothed covariance packed as
    ``mekf_kernel.pack_lower``, ``smoothed`` whether it was corrected from the epoch after.
    """
    n_ep = flag.shape[0]
    pp = np.empty((n, n))
    pm = np.empty((n, n))
    ps_next = np.empty((n, n))
    ps = np.empty((n, n))
    delta = np.empty(n)
    ds = np.empty(n)
    xs = np.empty(rec_x.shape[2])
    have = False
    count = 0
    for k in range(n_ep - 1, -1, -1):
        if (flag[k] & kern.REC_OK) == 0:
            have = False
            continue
        kern.unpack_lower(rec_p[k, 1], pp)
        done = False
        if have and (flag[k + 1] & kern.REC_LINKED) != 0:
            kern.unpack_lower(rec_p[k + 1, 0], pm)
            _box_minus(xs_out[k + 1], rec_x[k + 1, 0], cols, multiplicative, delta)
            if rts_step(pp, pm, rec_phi[k + 1], delta, ps_next, ds, ps):
                _box_plus(rec_x[k, 1], ds, cols, multiplicative, xs)
                done = True
        if not done:
            xs[:] = rec_x[k, 1]
            ps[:, :] = pp
        xs_out[k] = xs
        if n >= 6:
            patt_out[k] = ps[:3, :3]
            prate_out[k] = ps[3:6, 3:6]
        if ps_out.shape[0] > 0:
            kern.pack_lower(ps, ps_out[k])
        smoothed[k] = done
        count += int(done)
        ps_next[:, :] = ps
        have = True
    return count


def smooth(record: SmootherRecord) -> SmoothedEpochs:
    """Return the smoothed estimate at the recorded epochs of a filled :class:`SmootherRecord`."""
    n_ep = record.flag.size
    xs = np.zeros((n_ep, kern.STATE_SIZE))
    patt = np.zeros((n_ep, 3, 3))
    prate = np.zeros((n_ep, 3, 3))
    done = np.zeros(n_ep, dtype=bool)
    backward(
        record.flag,
        record.x,
        record.p,
        record.phi,
        record.cols,
        record.n_error,
        True,
        xs,
        patt,
        prate,
        np.zeros((0, 0)),
        done,
    )
    rows = np.flatnonzero(record.flag & kern.REC_OK)
    return SmoothedEpochs(
        stamp_ns=record.stamp_ns[rows],
        q_ib=xs[rows, kern.Q: kern.Q + 4],
        omega_b_rad_s=xs[rows, kern.W: kern.W + 3],
        cov_att_b_rad2=patt[rows],
        cov_rate_rad2_s2=prate[rows],
        smoothed=done[rows],
    )
