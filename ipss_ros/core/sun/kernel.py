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
The sun-vector estimators, compiled (numba): one frame at a time, and a parallel batch loop.

Every method (``ml``, ``eq8``, ``eq10``; see :mod:`ipss_ros.core.sun.estimator` for the
mathematics) exists once, as :func:`_frame`: screening of one frame's 16 readings, the
fit, the validity rules, the reported σ. Two entry points call it:

* :func:`estimate_one_full` — one frame (the driver node's per-frame path, ``estimate`` and
  ``estimate_values``); :func:`estimate_one` is the same without the albedo scale (the cell
  health's fits);
* :func:`estimate_many` — N frames, ``prange`` over blocks of :data:`BLOCK_ROWS` rows on
  numba's threads (``bag_process``, ``estimate_batch``, the benches). A block reuses its
  scratch arrays for all its rows, so the per-frame cost is the arithmetic alone;
  :func:`estimate_serial` is the same loop on the calling thread, for batches of one block
  (waking a thread pool costs more than they do, the more so on a loaded machine).

So the batch and the per-frame path give the same numbers bit for bit, and a change to
an estimator is made here, once.

The functions take and return plain numbers and float64/bool arrays only; ``estimator``
packs its configuration into two arrays (:func:`kernel_rows`, :func:`kernel_params`).
``cache=True`` keeps the machine code beside this file (or in numba's user cache when that
is not writable), so only the first process on a machine pays the compilation.

Extension points. Per-frame, per-cell inputs travel like ``usable``: one ``(n_cells,)`` array
for :func:`estimate_one`, ``(N, n_cells)`` or ``(1, n_cells)`` for the batch loops, handed
by :func:`_rows` to :func:`_frame` and :func:`_screen`, so every method and both entry
points see them with no second implementation. The known Earth-albedo term is one:
``albedo`` holds each cell's predicted albedo irradiance ratio (to the solar irradiance at
normal incidence, already projected with the cell's angular response, as
:mod:`ipss_ros.core.world.albedo` computes it); :func:`_screen` turns it into a current,
``I_albedo = ratio · I_max(T)`` (how the simulator adds it), in the work-table column
``W_ALBEDO``; eqs. 8/10 invert ``I − I_albedo`` there; ML's model in :func:`_fit` is
``k·I_direct + a·I_albedo``, with ``k·I_direct`` in the ∂/∂log k terms and the albedo scale
``a`` fitted under a prior around 1 where the prediction is substantial (:func:`_ml`; the
predicted map is a climatological mean, the day's clouds differ), else ``a`` = 1. All-zero
``albedo`` gives the numbers of the model without it bit for bit. A per-cell exclusion mask (fault
detection across frames) is one more condition where :func:`_screen` reads ``usable``.

NaN semantics follow the numpy formulation the estimators were first written in:
``_pmax``/``_pmin`` are Python's ``max``/``min`` (the first argument wins unless the
second compares greater/smaller), ``_nmax`` is ``numpy.maximum`` (NaN wins), and the
``numpy`` error model makes a division by zero give inf/NaN, which the validity rules
then reject.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

# Reason codes, as in estimator (which imports them from here).
OK, ECLIPSE, TOO_FEW_CELLS, DEGENERATE_GEOMETRY, NOT_CONVERGED, NO_USABLE_CELLS, INCONSISTENT = (
    range(7)
)
#: Method codes (``par[P_METHOD]``), in the order of ``estimator.METHODS``.
ML, EQ8, EQ10 = range(3)

#: Columns of a kernel row (one per cell): normal (3), R_p [Ω], I_max(T0) [A], K [A/°C],
#: Kelly a [A/rad], enabled (1/0), n nᵀ packed (xx, xy, xz, yy, yz, zz), σ_I [A].
ROW_COLUMNS = 15

#: Positions in the parameter vector (:func:`kernel_params`); the χ² limits by degrees
#: of freedom (0..n_cells) follow from :data:`P_CHI2`.
(
    P_METHOD,
    P_SIN2,
    P_T0,
    P_MIN_CURRENT,
    P_KELLY_TH,
    P_COS_TD,
    P_EST_K,
    P_ITERATIONS,
    P_MAX_EXCLUDED,
    P_MIN_CONDITIONING,
    P_SCALE_LO,
    P_SCALE_HI,
    P_NOISE_EFF2,
    P_NOISE2,
    P_CONVERGENCE,
    P_ALBEDO_SIGMA,
    P_CHI2,
) = range(17)

#: Columns of the per-frame work table (one row per lit cell, in cell order): normal (3),
#: I_max(T) [A], Kelly a [A/rad], current [A], cos θ estimate (eqs. 8/10), σ_I [A],
#: n nᵀ packed (6), cell index, known albedo current [A].
W_NX, W_NY, W_NZ, W_IMAX, W_KELLY, W_CURRENT, W_COS, W_SIGMA, W_PROD, W_INDEX, W_ALBEDO = (
    0,
    1,
    2,
    3,
    4,
    5,
    6,
    7,
    8,
    14,
    15,
)
WORK_COLUMNS = 16

#: Rows per block of :func:`estimate_many` (one set of scratch arrays per block; blocks
#: are spread over the threads).
BLOCK_ROWS = 1024

#: Newton steps of the Kelly inversion (eq. 8).
INVERSION_ITERATIONS = 6

#: ML with the albedo scale: step halvings a frame may take besides its iterations
#: (:func:`_fit`).
MAX_HALVINGS = 8

_jit = numba.njit(cache=True, error_model='numpy', nogil=True)


def kernel_rows(
    normals_b: NDArray[np.float64],
    sense_resistance_ohm: NDArray[np.float64],
    i_max_t0_a: NDArray[np.float64],
    temp_coeff_a_per_c: NDArray[np.float64],
    kelly_a_a_per_rad: NDArray[np.float64],
    enabled: NDArray[np.bool_],
    products: NDArray[np.float64],
    current_noise_a: NDArray[np.float64],
) -> NDArray[np.float64]:
    """
    Return the ``(n_cells, ROW_COLUMNS)`` cell table the kernels read.

    Left writable on purpose: numba types a read-only array apart from a writable one, and
    every array argument must have one type for one compiled version.
    """
    return np.ascontiguousarray(
        np.column_stack(
            [
                normals_b,
                sense_resistance_ohm,
                i_max_t0_a,
                temp_coeff_a_per_c,
                kelly_a_a_per_rad,
                enabled.astype(float),
                products,
                current_noise_a,
            ]
        ),
        dtype=np.float64,
    )


def kernel_params(
    *,
    method: int,
    sin2: bool,
    t0_c: float,
    min_current_a: float,
    kelly_threshold_rad: float,
    cos_max_incidence: float,
    estimate_irradiance: bool,
    iterations: int,
    max_excluded: int,
    min_conditioning: float,
    scale_lo: float,
    scale_hi: float,
    noise_eff2: float,
    noise2: float,
    convergence_sigma: float,
    chi2_limit: NDArray[np.float64],
    albedo_scale_sigma: float = 0.0,
) -> NDArray[np.float64]:
    """
    Return the parameter vector the kernels read.

    (positions ``P_*``; writable, see :func:`kernel_rows`). ``albedo_scale_sigma``: the prior 1σ
    of the ML fit's albedo scale (:func:`_fit`); 0 = the scale is not fitted.
    """
    head = [
        method,
        float(sin2),
        t0_c,
        min_current_a,
        kelly_threshold_rad,
        cos_max_incidence,
        float(estimate_irradiance),
        iterations,
        max_excluded,
        min_conditioning,
        scale_lo,
        scale_hi,
        noise_eff2,
        noise2,
        convergence_sigma,
        albedo_scale_sigma,
    ]
    return np.concatenate(
        [np.array(head, dtype=np.float64), np.asarray(chi2_limit, dtype=np.float64)]
    )


@_jit
def _pmax(a: float, b: float) -> float:
    return b if b > a else a


@_jit
def _pmin(a: float, b: float) -> float:
    return b if b < a else a


@_jit
def _nmax(a: float, b: float) -> float:
    """``numpy.maximum``: NaN if either is NaN."""
    if a != a or b != b:
        return math.nan
    return a if a > b else b


@_jit
def _clip(x: float, lo: float, hi: float) -> float:
    """``numpy.clip`` (NaN stays NaN)."""
    return lo if x < lo else (hi if x > hi else x)


@_jit
def eigen_ratio(a: float, b: float, c: float, d: float, e: float, f: float) -> float:
    """``λ_min / λ_max`` of the packed symmetric 3x3 (closed form; 0 if not finite)."""
    q = (a + d + f) / 3.0
    p1 = b * b + c * c + e * e
    p = math.sqrt(((a - q) ** 2 + (d - q) ** 2 + (f - q) ** 2 + 2.0 * p1) / 6.0)
    if p == 0.0:
        return 1.0 if q > 0.0 else 0.0
    ba, bd, bf, bb, bc, be = (a - q) / p, (d - q) / p, (f - q) / p, b / p, c / p, e / p
    det_b = ba * (bd * bf - be * be) - bb * (bb * bf - be * bc) + bc * (bb * be - bd * bc)
    phi = math.acos(_pmin(_pmax(det_b / 2.0, -1.0), 1.0)) / 3.0
    lam_max = q + 2.0 * p * math.cos(phi)
    lam_min = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    ratio = _pmax(lam_min, 0.0) / lam_max
    return ratio if math.isfinite(ratio) else 0.0


@_jit
def ill_conditioned(m: NDArray[np.float64], min_conditioning: float) -> bool:
    """
    ``eigen_ratio(m) < min_conditioning`` for the packed ``Σ n nᵀ`` in ``m``.

    Most frames pass on a cheap sufficient bound: ``λ_min ≥ 4 det / tr²`` and
    ``λ_max ≤ tr`` give ``λ_min/λ_max ≥ 4 det / tr³``. The bound is used only with a
    relative margin of 1e-9 (the rounding of det and of the closed form are ~1e-14
    relative), so the decision is the closed form's; otherwise the closed form decides.
    """
    a, b, c, d, e, f = m[0], m[1], m[2], m[3], m[4], m[5]
    tr = a + d + f
    det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    if tr > 0.0 and 4.0 * det >= min_conditioning * (1.0 + 1e-9) * tr * tr * tr:
        return False
    return eigen_ratio(a, b, c, d, e, f) < min_conditioning


@_jit
def sym_solve(
    a: float, bb: float, c: float, d: float, e: float, f: float, b0: float, b1: float, b2: float
) -> tuple[float, float, float, float]:
    """``M⁻¹ b`` by cofactors for a packed symmetric 3x3 ``M``; returns (x0, x1, x2, det)."""
    c00 = d * f - e * e
    c01 = c * e - bb * f
    c02 = bb * e - c * d
    c11 = a * f - c * c
    c12 = bb * c - a * e
    c22 = a * d - bb * bb
    det = a * c00 + bb * c01 + c * c02
    safe = det if det != 0.0 else 1.0
    return (
        (c00 * b0 + c01 * b1 + c02 * b2) / safe,
        (c01 * b0 + c11 * b1 + c12 * b2) / safe,
        (c02 * b0 + c12 * b1 + c22 * b2) / safe,
        det,
    )


@_jit
def cell_imax_a(
    rows: NDArray[np.float64], par: NDArray[np.float64], j: int, temp_c: float
) -> float:
    """
    Return eq. 5, I_max(T) = I_max,T0 - K (T - T0), of cell ``j`` of the cell table [A].

    The one compiled form of eq. 5 (the kernels and :mod:`ipss_ros.core.sun.health`);
    :func:`ipss_ros.core.sun.cell_model.i_max_a` is the numpy form it is tested against.
    """
    return rows[j, 4] - rows[j, 5] * (temp_c - par[P_T0])


@_jit
def cell_direct_a(
    imax_a: float, kelly_a: float, cos_inc: float, cos_th: float, th: float
) -> tuple[float, float]:
    """
    Return eq. 6 at unit irradiance scale and its slope: (I [A], dI/d(n.s) [A]).

    ``cos_inc`` is ``n.s`` (clipped to [-1, 1] here); on the Kelly branch (eq. 4,
    ``n.s < cos th``) the slope is ``I_max + a / sin(theta)``. Where the model current is
    not positive both are 0. The one compiled form of the cell model: the ML fit
    (:func:`_fit`) and the per-cell test of :mod:`ipss_ros.core.sun.health` call it;
    :func:`ipss_ros.core.sun.cell_model.photocurrent_a` is the numpy form it is tested
    against.
    """
    c = 1.0 if cos_inc > 1.0 else (-1.0 if cos_inc < -1.0 else cos_inc)
    if c < cos_th:  # Kelly branch (eq. 4)
        base = imax_a * c - kelly_a * (math.acos(c) - th)
        if not base > 0.0:
            return 0.0, 0.0
        q = 1.0 - c * c
        return base, imax_a + kelly_a / math.sqrt(1e-18 if 1e-18 > q else q)
    base = imax_a * c
    if not base > 0.0:
        return 0.0, 0.0
    return base, imax_a


@_jit
def incidence_rad(
    current_a: float, imax_a: float, kelly_a: float, th: float, iterations: int
) -> float:
    """
    Kelly-inverted incidence angle θ [rad] of one cell (eq. 4 solved for θ; used by eq. 8).

    Above ``I_max cos θ_th`` the plain arccos is exact; below it Newton's method on the
    monotone Kelly branch (concave, decreasing), clipped to ``[θ_th, π/2]``. Currents above
    ``I_max`` give 0, currents ≤ 0 the zero-current angle.
    """
    x = _clip(current_a / imax_a, -1.0, 1.0)
    theta = math.acos(_clip(x, 0.0, 1.0))
    if x < math.cos(th):
        t = theta
        target = _nmax(current_a, 0.0)
        for _ in range(iterations):
            g = imax_a * math.cos(t) - kelly_a * (t - th) - target
            dg = -imax_a * math.sin(t) - kelly_a
            t_next = _clip(t - g / dg, th, math.pi / 2)
            if t_next == t:  # a fixed point: the remaining steps would not change t
                break
            t = t_next
        theta = t
    return theta


@_jit
def incidence_many(
    current_a: NDArray[np.float64],
    imax_a: NDArray[np.float64],
    kelly_a: NDArray[np.float64],
    th: float,
    iterations: int,
    out: NDArray[np.float64],
) -> None:
    """:func:`incidence_rad` element by element over equally shaped flat arrays."""
    for i in range(current_a.shape[0]):
        out[i] = incidence_rad(current_a[i], imax_a[i], kelly_a[i], th, iterations)


@_jit
def _screen(
    v: NDArray[np.float64],
    t: NDArray[np.float64],
    usable: NDArray[np.bool_],
    albedo: NDArray[np.float64],
    rows: NDArray[np.float64],
    par: NDArray[np.float64],
    work: NDArray[np.float64],
) -> tuple[int, int, int]:
    """
    Fill ``work`` with the frame's used cells; returns (usable readings, lit cells, used cells).

    A reading is usable when its cell is enabled, ``usable`` and both values are finite; a
    usable cell is lit at ``I ≥ min_current_a`` and ``I > 0``. ML uses every lit cell;
    eqs. 8/10 the lit cells with ``cos θ_est ≥ cos θ_d`` (eq. 9), ``cos θ_est`` being the
    Kelly inversion (eq. 8) or ``max(I / I_max(T), 0)`` as it is (eq. 10: a bright season
    may exceed 1; clipping would break its insensitivity to the irradiance scale), both of
    the direct part ``I − I_albedo`` (``I_albedo = albedo · I_max(T)``). Lit is decided on
    the measured current: the cells see light, direct or reflected.
    """
    method = int(par[P_METHOD])
    min_current = par[P_MIN_CURRENT]
    th = par[P_KELLY_TH]
    cos_td = par[P_COS_TD]
    n_ok = 0
    n_lit = 0
    n_used = 0
    for j in range(rows.shape[0]):
        vi, ti = v[j], t[j]
        if not (usable[j] and rows[j, 7] != 0.0 and math.isfinite(vi) and math.isfinite(ti)):
            continue
        n_ok += 1
        current = vi / rows[j, 3]
        if not (current >= min_current and current > 0.0):
            continue
        n_lit += 1
        imax = cell_imax_a(rows, par, j, ti)
        alb = albedo[j] * imax
        if method == ML:
            cos_est = 0.0
        else:
            if method == EQ8:
                cos_est = math.cos(
                    incidence_rad(current - alb, imax, rows[j, 6], th, INVERSION_ITERATIONS)
                )
            else:
                x = (current - alb) / imax
                cos_est = 0.0 if x < 0.0 else x
            if not cos_est >= cos_td:
                continue
        k = n_used
        work[k, W_NX] = rows[j, 0]
        work[k, W_NY] = rows[j, 1]
        work[k, W_NZ] = rows[j, 2]
        work[k, W_IMAX] = imax
        work[k, W_KELLY] = rows[j, 6]
        work[k, W_CURRENT] = current
        work[k, W_COS] = cos_est
        work[k, W_SIGMA] = rows[j, 14]
        for i in range(6):
            work[k, W_PROD + i] = rows[j, 8 + i]
        work[k, W_INDEX] = j
        work[k, W_ALBEDO] = alb
        n_used += 1
    return n_ok, n_lit, n_used


@_jit
def _scatter(work: NDArray[np.float64], n_used: int, m: NDArray[np.float64]) -> None:
    """``m`` = packed ``Σ n nᵀ`` over the first ``n_used`` work rows, in order."""
    for i in range(6):
        m[i] = 0.0
    for j in range(n_used):
        for i in range(6):
            m[i] += work[j, W_PROD + i]


@_jit
def _fit(
    work: NDArray[np.float64],
    n_lit: int,
    m: NDArray[np.float64],
    cos_th: float,
    th: float,
    est_k: bool,
    iterations: int,
    res: NDArray[np.float64],
    h: NDArray[np.float64],
    prior_w: float,
) -> tuple[float, float, float, float, float, float]:
    """
    ML: Gauss–Newton on the sphere over the first ``n_lit`` work rows.

    (eq. 6 model plus the predicted albedo current, ``k·I_direct + a·I_albedo``).

    Starts from eq. 10 with every used cell (``(I − I_albedo) / I_max`` clipped to a cosine, ``m``
    their ``Σ n nᵀ``); the step is limited to 0.3 rad (trust region); with ``est_k`` the log of a
    common irradiance scale ``k`` is fitted too (step limited to ±0.5).

    ``prior_w > 0`` fits the albedo scale ``a`` too (else ``a`` = 1: the known term as it is),
    with the prior ``a ~ N(1, σ_a²)`` as one more measurement, ``√prior_w · (1 − a)`` against
    ``0`` in the cells' units (``prior_w = σ_I² / σ_a²``), so the cost is the χ² of the cells
    and of the prior together. ``a`` is linear in the model; its row of the normal equations is
    eliminated (Schur complement), the reduced 3x3 system is solved as without it, and ``h``
    holds the reduced matrix: its tangent block inverted is that of the full inverse, so the σ
    of :func:`_ml` accounts for the extra parameter. ``a`` is kept ≥ 0 (its step under the same
    trust-region factor). A cell the direct model leaves dark still informs ``a``.

    Fills ``res`` (the cells' residuals [A]) and ``h`` (the packed tangent-plane information at
    the last iterate); returns (sx, sy, sz, log k, a, last step [rad]).
    """
    b0 = b1 = b2 = 0.0
    for j in range(n_lit):
        x = _clip((work[j, W_CURRENT] - work[j, W_ALBEDO]) / work[j, W_IMAX], 0.0, 1.0)
        b0 += x * work[j, W_NX]
        b1 += x * work[j, W_NY]
        b2 += x * work[j, W_NZ]
    s0x, s0y, s0z, _ = sym_solve(m[0], m[1], m[2], m[3], m[4], m[5], b0, b1, b2)
    norm0 = math.sqrt(s0x**2 + s0y**2 + s0z**2)
    if norm0 > 0.0:
        sx, sy, sz = s0x / norm0, s0y / norm0, s0z / norm0
    else:
        sx, sy, sz = 1.0, 0.0, 0.0
    log_k = 0.0
    a_alb = 1.0
    fit_a = prior_w > 0.0
    step = math.inf
    # with the albedo scale: the last accepted iterate and its cost, for the step halving
    psx = psy = psz = plog_k = pa = 0.0
    p_cost = math.inf
    halvings = 0
    damp = 1.0  # the trust region's share left after the halvings
    it = 0
    while True:
        k = math.exp(log_k)
        h0 = h1 = h2 = h4 = h5 = h6 = 0.0
        g0 = g1 = g2 = 0.0
        c0 = c1 = c2 = 0.0
        h33 = g_k = 0.0
        # the albedo scale's column: Σ I_alb², Σ slope I_alb n, Σ I_direct I_alb, Σ I_alb r
        haa = hak = ga = 0.0
        ha0 = ha1 = ha2 = 0.0
        cost = 0.0  # Σ r² (with the albedo scale)
        for j in range(n_lit):
            nx, ny, nz = work[j, W_NX], work[j, W_NY], work[j, W_NZ]
            im, ka, cj, alb0 = (
                work[j, W_IMAX],
                work[j, W_KELLY],
                work[j, W_CURRENT],
                work[j, W_ALBEDO],
            )
            alb = a_alb * alb0  # exact for a = 1: the known-term model bit for bit
            base, dbase = cell_direct_a(im, ka, sx * nx + sy * ny + sz * nz, cos_th, th)
            if not base > 0.0:
                r = cj - alb  # direct model and slope are 0
                res[j] = r
                if fit_a:
                    haa += alb0 * alb0
                    ga += alb0 * r
                    cost += r * r
                continue
            slope = dbase * k
            direct = base * k
            r = cj - (direct + alb)
            res[j] = r
            if fit_a:
                haa += alb0 * alb0
                ga += alb0 * r
                cost += r * r
                hak += direct * alb0
                p = slope * alb0
                ha0 += p * nx
                ha1 += p * ny
                ha2 += p * nz
            s2 = slope * slope
            p = s2 * nx
            h0 += p * nx
            h1 += p * ny
            h2 += p * nz
            p = s2 * ny
            h4 += p * ny
            h5 += p * nz
            h6 += s2 * nz * nz
            p = slope * r
            g0 += p * nx
            g1 += p * ny
            g2 += p * nz
            p = slope * direct
            c0 += p * nx
            c1 += p * ny
            c2 += p * nz
            h33 += direct * direct
            g_k += direct * r
        if fit_a:
            # a cell whose direct current reaches 0 is a kink of the cost, about which the
            # albedo scale lets Gauss–Newton oscillate: an iterate that raised the cost is
            # replaced by the midpoint towards the last accepted one, and the later steps are
            # halved too (at most MAX_HALVINGS times a frame; a halving is no iteration)
            cost += prior_w * (a_alb - 1.0) * (a_alb - 1.0)
            if cost > p_cost * (1.0 + 1e-12) and halvings < MAX_HALVINGS:
                halvings += 1
                damp *= 0.5
                dx, dy, dz = sx - psx, sy - psy, sz - psz
                step = 0.5 * math.sqrt(dx * dx + dy * dy + dz * dz)
                sx, sy, sz = psx + sx, psy + sy, psz + sz
                ns = math.sqrt(sx**2 + sy**2 + sz**2)
                sx, sy, sz = sx / ns, sy / ns, sz / ns
                log_k = 0.5 * (plog_k + log_k)
                a_alb = 0.5 * (pa + a_alb)
                continue
            psx, psy, psz, plog_k, pa, p_cost = sx, sy, sz, log_k, a_alb, cost
        # tangent basis: e1 = s × (the first axis of smallest |component|), e2 = s × e1
        ax, ay, az = abs(sx), abs(sy), abs(sz)
        if ax <= ay and ax <= az:
            e1x, e1y, e1z = 0.0, sz, -sy
        elif ay <= az:
            e1x, e1y, e1z = -sz, 0.0, sx
        else:
            e1x, e1y, e1z = sy, -sx, 0.0
        ne = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
        e1x, e1y, e1z = e1x / ne, e1y / ne, e1z / ne
        e2x, e2y, e2z = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
        a0, a1, a2 = (
            h0 * e1x + h1 * e1y + h2 * e1z,
            h1 * e1x + h4 * e1y + h5 * e1z,
            h2 * e1x + h5 * e1y + h6 * e1z,
        )
        d0, d1, d2 = (
            h0 * e2x + h1 * e2y + h2 * e2z,
            h1 * e2x + h4 * e2y + h5 * e2z,
            h2 * e2x + h5 * e2y + h6 * e2z,
        )
        if est_k:
            h13 = c0 * e1x + c1 * e1y + c2 * e1z
            h23 = c0 * e2x + c1 * e2y + c2 * e2z
        else:
            h13 = h23 = g_k = hak = 0.0
            h33 = 1.0
        h[0] = a0 * e1x + a1 * e1y + a2 * e1z
        h[1] = a0 * e2x + a1 * e2y + a2 * e2z
        h[2] = h13
        h[3] = d0 * e2x + d1 * e2y + d2 * e2z
        h[4] = h23
        h[5] = h33
        gt1 = g0 * e1x + g1 * e1y + g2 * e1z
        gt2 = g0 * e2x + g1 * e2y + g2 * e2z
        q1 = q2 = 0.0
        if fit_a:
            # the prior as a measurement; then the Schur complement of the a row
            haa += prior_w
            ga += prior_w * (1.0 - a_alb)
            q1 = ha0 * e1x + ha1 * e1y + ha2 * e1z
            q2 = ha0 * e2x + ha1 * e2y + ha2 * e2z
            h[0] -= q1 * q1 / haa
            h[1] -= q1 * q2 / haa
            h[2] -= q1 * hak / haa
            h[3] -= q2 * q2 / haa
            h[4] -= q2 * hak / haa
            h[5] -= hak * hak / haa
            gt1 -= q1 * ga / haa
            gt2 -= q2 * ga / haa
            g_k -= hak * ga / haa
        if it == iterations:
            break
        it += 1
        dl0, dl1, dl2, _ = sym_solve(h[0], h[1], h[2], h[3], h[4], h[5], gt1, gt2, g_k)
        dn = math.sqrt(dl0**2 + dl1**2)
        limit = _pmin(1.0, 0.3 / _pmax(dn, 1e-300))  # trust region: ≤ 0.3 rad per step
        if fit_a:
            da = (ga - q1 * dl0 - q2 * dl1 - hak * dl2) / haa
            limit *= damp
            dl2 *= damp
            a_alb = _pmax(a_alb + da * limit, 0.0)
        dt1, dt2 = dl0 * limit, dl1 * limit
        step = dn * limit
        sx, sy, sz = (
            sx + dt1 * e1x + dt2 * e2x,
            sy + dt1 * e1y + dt2 * e2y,
            sz + dt1 * e1z + dt2 * e2z,
        )
        ns = math.sqrt(sx**2 + sy**2 + sz**2)
        sx, sy, sz = sx / ns, sy / ns, sz / ns
        log_k += _pmin(_pmax(dl2, -0.5), 0.5)
    return sx, sy, sz, log_k, a_alb, step


@_jit
def _ml(
    work: NDArray[np.float64],
    n_lit: int,
    par: NDArray[np.float64],
    res: NDArray[np.float64],
    h: NDArray[np.float64],
    m: NDArray[np.float64],
) -> tuple[int, int, float, float, float, float, float, float, float, float]:
    """
    ML with fault detection and exclusion.

    (the residual χ² test, then the worst cell out, at most ``max_excluded`` times) and the
    validity rules.

    Returns (reason, cells used, sx, sy, sz, residual [A], σ, σ_post [rad], scale, albedo
    scale); the used cells are the first ``cells used`` work rows afterwards.

    The albedo scale (``par[P_ALBEDO_SIGMA]`` = its prior 1σ ``σ_a``, 0 = off) is fitted in a
    pass whose cells' information on it, ``Σ I_alb² / σ_I²``, is at least the prior's,
    ``1 / σ_a²`` (a 1σ scale error moves the model currents by at least the noise, root sum
    square); otherwise the known term is taken as it is (the scale is 1), the model without the
    scale exactly. The prior is one measurement more for one parameter more: the χ² test keeps
    its degrees of freedom and counts the prior's residual ``σ_I² (a − 1)² / σ_a²``.
    """
    nan = math.nan
    est_k = par[P_EST_K] != 0.0
    iterations = int(par[P_ITERATIONS])
    max_excluded = int(par[P_MAX_EXCLUDED])
    noise2 = par[P_NOISE2]
    n_par = 3 if est_k else 2
    th = par[P_KELLY_TH]
    cos_th = math.cos(th)
    sigma_a = par[P_ALBEDO_SIGMA]
    sx = sy = sz = log_k = step = rr = 0.0
    a_alb = 1.0
    bad = False
    for excluded in range(max_excluded + 1):
        if n_lit < 3:
            return TOO_FEW_CELLS, 0, nan, nan, nan, nan, nan, nan, nan, nan
        _scatter(work, n_lit, m)
        if ill_conditioned(m, par[P_MIN_CONDITIONING]):
            return DEGENERATE_GEOMETRY, 0, nan, nan, nan, nan, nan, nan, nan, nan
        prior_w = 0.0
        if sigma_a > 0.0:
            s_alb2 = 0.0
            for j in range(n_lit):
                s_alb2 += work[j, W_ALBEDO] * work[j, W_ALBEDO]
            if sigma_a * sigma_a * s_alb2 >= noise2:
                prior_w = noise2 / (sigma_a * sigma_a)
        sx, sy, sz, log_k, a_alb, step = _fit(
            work, n_lit, m, cos_th, th, est_k, iterations, res, h, prior_w
        )
        rr = 0.0
        for j in range(n_lit):
            rr += res[j] * res[j]
        rr_cells = rr
        if prior_w > 0.0:
            rr += prior_w * (a_alb - 1.0) * (a_alb - 1.0)
        dof = n_lit - n_par
        k = math.exp(log_k)
        bad = dof > 0 and (
            rr > par[P_CHI2 + dof] * par[P_NOISE_EFF2]
            or not (par[P_SCALE_LO] <= k <= par[P_SCALE_HI])
        )
        if not bad or excluded == max_excluded:
            break
        worst = 0  # first of equal maxima
        for j in range(1, n_lit):
            if abs(res[j]) > abs(res[worst]):
                worst = j
        for j in range(worst, n_lit - 1):
            work[j] = work[j + 1]
        n_lit -= 1
    residual = math.sqrt(rr_cells / n_lit)
    a_, b_, c_, d_, e_, f_ = h[0], h[1], h[2], h[3], h[4], h[5]
    det = a_ * (d_ * f_ - e_ * e_) + b_ * (c_ * e_ - b_ * f_) + c_ * (b_ * e_ - c_ * d_)
    # σ² = trace of the tangent-plane block of H⁻¹ times σ_I² (same R_p-scaled noise on every cell)
    var = ((d_ * f_ - e_ * e_) + (a_ * f_ - c_ * c_)) / det * noise2 if det != 0.0 else nan
    sigma = math.sqrt(_pmax(var, 0.0)) if math.isfinite(var) else nan
    dof1 = n_lit - n_par
    dof1 = 1 if 1 > dof1 else dof1
    chi2_red = rr / (dof1 * noise2)
    sigma_fit = sigma * math.sqrt(_pmax(1.0, chi2_red)) if math.isfinite(sigma) else nan
    # the published a-posteriori σ: at least the σ of the residual test's per-cell variance
    # (noise plus model error: albedo and calibration errors move the fit without showing in
    # a residual of few degrees of freedom), more when the residual says so
    sigma_post = (
        sigma * math.sqrt(_pmax(par[P_NOISE_EFF2] / noise2, chi2_red))
        if math.isfinite(sigma)
        else nan
    )
    # converged: the last step is small against the a-posteriori uncertainty (σ scaled by
    # the residual when the model misfits, e.g. under Earth albedo, where Gauss–Newton
    # converges only linearly)
    if not step <= par[P_CONVERGENCE] * sigma_fit:
        return NOT_CONVERGED, 0, nan, nan, nan, nan, nan, nan, nan, nan
    if bad:
        return INCONSISTENT, 0, nan, nan, nan, nan, nan, nan, nan, nan
    if not (
        math.isfinite(sx) and math.isfinite(sy) and math.isfinite(sz) and math.isfinite(sigma)
    ):
        return NOT_CONVERGED, 0, nan, nan, nan, nan, nan, nan, nan, nan
    return OK, n_lit, sx, sy, sz, residual, sigma, sigma_post, math.exp(log_k), a_alb


@_jit
def _linear(
    work: NDArray[np.float64], n_used: int, par: NDArray[np.float64], m: NDArray[np.float64]
) -> tuple[int, int, float, float, float, float, float, float, float, float]:
    """
    Eqs. 8/10: weighted least squares ``s =.

    (AᵀWA)⁻¹ AᵀW c`` on the used cells' ``cos θ`` estimates, normalised, with its linearly
    propagated covariance.

    Weights: binary (eq. 9) or ``sin²θ``. σ: ``cov(s_raw) = M⁻¹ (Aᵀ W Σ W A) M⁻¹`` with
    ``Σ = var(cos θ_est)`` from the current noise (eq. 10: ``σ_I / I_max``; eq. 8: through
    the Kelly inversion, ``dcosθ/dI = sinθ / (I_max sinθ + a)`` beyond θ_th), projected on
    the tangent plane and divided by ``|s_raw|``. Returns as :func:`_ml`.
    """
    nan = math.nan
    eq8 = int(par[P_METHOD]) == EQ8
    sin2 = par[P_SIN2] != 0.0
    th = par[P_KELLY_TH]
    if n_used < 3:
        return TOO_FEW_CELLS, 0, nan, nan, nan, nan, nan, nan, nan, nan
    _scatter(work, n_used, m)
    if ill_conditioned(m, par[P_MIN_CONDITIONING]):
        return DEGENERATE_GEOMETRY, 0, nan, nan, nan, nan, nan, nan, nan, nan
    # M = Aᵀ W A, b = Aᵀ W c, and the inner matrix Aᵀ W Σ W A (packed)
    m0 = m1 = m2 = m3 = m4 = m5 = 0.0
    q0 = q1 = q2 = q3 = q4 = q5 = 0.0
    b0 = b1 = b2 = 0.0
    for j in range(n_used):
        c = work[j, W_COS]
        w = _nmax(1.0 - c * c, 0.0) if sin2 else 1.0
        im = work[j, W_IMAX]
        sig = work[j, W_SIGMA]
        if eq8:
            theta = math.acos(c)
            sin_t = math.sin(theta)
            kel = work[j, W_KELLY] if theta > th else 0.0
            if kel > 0.0:
                var_c = (sig * sin_t / _nmax(im * sin_t + kel, 1e-12)) ** 2
            else:
                var_c = (sig / im) ** 2
        else:
            var_c = (sig / im) ** 2
        wv = w * w * var_c
        p0, p1, p2 = work[j, W_PROD], work[j, W_PROD + 1], work[j, W_PROD + 2]
        p3, p4, p5 = work[j, W_PROD + 3], work[j, W_PROD + 4], work[j, W_PROD + 5]
        m0 += w * p0
        m1 += w * p1
        m2 += w * p2
        m3 += w * p3
        m4 += w * p4
        m5 += w * p5
        q0 += wv * p0
        q1 += wv * p1
        q2 += wv * p2
        q3 += wv * p3
        q4 += wv * p4
        q5 += wv * p5
        wc = w * c
        b0 += wc * work[j, W_NX]
        b1 += wc * work[j, W_NY]
        b2 += wc * work[j, W_NZ]
    rx, ry, rz, det = sym_solve(m0, m1, m2, m3, m4, m5, b0, b1, b2)
    norm = math.sqrt(rx * rx + ry * ry + rz * rz)
    safe = norm if norm > 0.0 else 1.0
    sx, sy, sz = rx / safe, ry / safe, rz / safe
    rr = 0.0
    for j in range(n_used):
        d = (
            work[j, W_COS] - (rx * work[j, W_NX] + ry * work[j, W_NY] + rz * work[j, W_NZ])
        ) * work[j, W_IMAX]
        rr += d * d
    residual = math.sqrt(rr / n_used)
    # M⁻¹ by cofactors (singular: inf/NaN, rejected below)
    i0 = (m3 * m5 - m4 * m4) / det
    i1 = (m2 * m4 - m1 * m5) / det
    i2 = (m1 * m4 - m2 * m3) / det
    i3 = (m0 * m5 - m2 * m2) / det
    i4 = (m1 * m2 - m0 * m4) / det
    i5 = (m0 * m3 - m1 * m1) / det
    # T = M⁻¹ Q, cov = T M⁻¹ (full 3x3, symmetric up to rounding)
    t00 = i0 * q0 + i1 * q1 + i2 * q2
    t01 = i0 * q1 + i1 * q3 + i2 * q4
    t02 = i0 * q2 + i1 * q4 + i2 * q5
    t10 = i1 * q0 + i3 * q1 + i4 * q2
    t11 = i1 * q1 + i3 * q3 + i4 * q4
    t12 = i1 * q2 + i3 * q4 + i4 * q5
    t20 = i2 * q0 + i4 * q1 + i5 * q2
    t21 = i2 * q1 + i4 * q3 + i5 * q4
    t22 = i2 * q2 + i4 * q4 + i5 * q5
    c00 = t00 * i0 + t01 * i1 + t02 * i2
    c01 = t00 * i1 + t01 * i3 + t02 * i4
    c02 = t00 * i2 + t01 * i4 + t02 * i5
    c10 = t10 * i0 + t11 * i1 + t12 * i2
    c11 = t10 * i1 + t11 * i3 + t12 * i4
    c12 = t10 * i2 + t11 * i4 + t12 * i5
    c20 = t20 * i0 + t21 * i1 + t22 * i2
    c21 = t20 * i1 + t21 * i3 + t22 * i4
    c22 = t20 * i2 + t21 * i4 + t22 * i5
    s_cov_s = (
        sx * (c00 * sx + c01 * sy + c02 * sz)
        + sy * (c10 * sx + c11 * sy + c12 * sz)
        + sz * (c20 * sx + c21 * sy + c22 * sz)
    )
    tangent_var = c00 + c11 + c22 - s_cov_s
    sigma = math.sqrt(_nmax(tangent_var, 0.0)) / norm
    if not (det > 0.0 and norm > 0.0):
        return DEGENERATE_GEOMETRY, 0, nan, nan, nan, nan, nan, nan, nan, nan
    chi2_red = n_used * residual * residual / (_pmax(n_used - 3, 1) * par[P_NOISE2])
    # as _ml: the model error is a floor
    sigma_post = sigma * math.sqrt(_nmax(par[P_NOISE_EFF2] / par[P_NOISE2], chi2_red))
    if not (
        math.isfinite(sx)
        and math.isfinite(sy)
        and math.isfinite(sz)
        and math.isfinite(sigma)
        and math.isfinite(sigma_post)
    ):
        return NOT_CONVERGED, 0, nan, nan, nan, nan, nan, nan, nan, nan
    return OK, n_used, sx, sy, sz, residual, sigma, sigma_post, 1.0, 1.0


@_jit
def _frame(
    v: NDArray[np.float64],
    t: NDArray[np.float64],
    usable: NDArray[np.bool_],
    albedo: NDArray[np.float64],
    rows: NDArray[np.float64],
    par: NDArray[np.float64],
    work: NDArray[np.float64],
    res: NDArray[np.float64],
    h: NDArray[np.float64],
    m: NDArray[np.float64],
    used: NDArray[np.bool_],
) -> tuple[int, int, float, float, float, float, float, float, float, float]:
    """
    One frame, any method.

    (reason, cells used, sx, sy, sz, residual [A], σ [rad], σ_post [rad], irradiance scale,
    albedo scale: fitted by ML as :func:`_ml` says, else 1).

    ``v`` [V], ``t`` [°C], ``usable``, ``albedo`` (known albedo irradiance ratio, 0 = none)
    per cell in cell order; ``work``, ``res``, ``h``, ``m``
    are scratch; ``used`` (per cell) is set to the cells of a valid fit, else cleared. The
    floats are NaN unless the reason is ``OK``. Validity, in this order: no usable reading
    → ``no_usable_cells``; no lit cell → ``eclipse``; < 3 used → ``too_few_cells``;
    ``λ_min/λ_max`` of the used normals' scatter below ``min_conditioning`` →
    ``degenerate_geometry``; then the method's own rules.
    """
    for j in range(used.shape[0]):
        used[j] = False
    n_ok, n_lit, n_used = _screen(v, t, usable, albedo, rows, par, work)
    nan = math.nan
    if n_ok == 0:
        return NO_USABLE_CELLS, 0, nan, nan, nan, nan, nan, nan, nan, nan
    if n_lit == 0:
        return ECLIPSE, 0, nan, nan, nan, nan, nan, nan, nan, nan
    if int(par[P_METHOD]) == ML:
        out = _ml(work, n_used, par, res, h, m)
    else:
        out = _linear(work, n_used, par, m)
    for j in range(out[1]):
        used[int(work[j, W_INDEX])] = True
    return out


@_jit
def estimate_one_full(
    v: NDArray[np.float64],
    t: NDArray[np.float64],
    usable: NDArray[np.bool_],
    albedo: NDArray[np.float64],
    rows: NDArray[np.float64],
    par: NDArray[np.float64],
) -> tuple[int, int, float, float, float, float, float, float, float, float]:
    """:func:`_frame` on one frame with its own scratch arrays (the per-frame path)."""
    n = rows.shape[0]
    return _frame(
        v,
        t,
        usable,
        albedo,
        rows,
        par,
        np.empty((n, WORK_COLUMNS)),
        np.empty(n),
        np.empty(6),
        np.empty(6),
        np.empty(n, dtype=np.bool_),
    )


@_jit
def estimate_one(
    v: NDArray[np.float64],
    t: NDArray[np.float64],
    usable: NDArray[np.bool_],
    albedo: NDArray[np.float64],
    rows: NDArray[np.float64],
    par: NDArray[np.float64],
) -> tuple[int, int, float, float, float, float, float, float, float]:
    """
    Return :func:`estimate_one_full` without the albedo scale (the first nine values).

    (:mod:`ipss_ros.core.sun.health` takes its fits this way.)
    """
    out = estimate_one_full(v, t, usable, albedo, rows, par)
    return out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8]


@_jit
def _rows(
    lo: int,
    hi: int,
    v: NDArray[np.float64],
    t: NDArray[np.float64],
    usable: NDArray[np.bool_],
    albedo: NDArray[np.float64],
    rows: NDArray[np.float64],
    par: NDArray[np.float64],
    reason: NDArray[np.int8],
    sun_b: NDArray[np.float64],
    used: NDArray[np.bool_],
    cells_used: NDArray[np.int64],
    residual_a: NDArray[np.float64],
    sigma_rad: NDArray[np.float64],
    sigma_post_rad: NDArray[np.float64],
    irradiance_scale: NDArray[np.float64],
    albedo_scale: NDArray[np.float64],
) -> None:
    """
    :func:`_frame` on rows ``lo..hi-1`` into the output arrays, with one set of scratch arrays.

    ``usable`` and ``albedo`` are ``(N, n_cells)`` or ``(1, n_cells)`` (one for every row).
    """
    n_cells = rows.shape[0]
    work = np.empty((n_cells, WORK_COLUMNS))
    res = np.empty(n_cells)
    h = np.empty(6)
    m = np.empty(6)
    per_row_mask = usable.shape[0] == v.shape[0]
    per_row_albedo = albedo.shape[0] == v.shape[0]
    for i in range(lo, hi):
        u = usable[i] if per_row_mask else usable[0]
        a = albedo[i] if per_row_albedo else albedo[0]
        code, k, sx, sy, sz, r, s, sp, scale, alb_scale = _frame(
            v[i], t[i], u, a, rows, par, work, res, h, m, used[i]
        )
        reason[i] = code
        cells_used[i] = k
        sun_b[i, 0] = sx
        sun_b[i, 1] = sy
        sun_b[i, 2] = sz
        residual_a[i] = r
        sigma_rad[i] = s
        sigma_post_rad[i] = sp
        irradiance_scale[i] = scale
        albedo_scale[i] = alb_scale


@_jit
def estimate_serial(
    v: NDArray[np.float64],
    t: NDArray[np.float64],
    usable: NDArray[np.bool_],
    albedo: NDArray[np.float64],
    rows: NDArray[np.float64],
    par: NDArray[np.float64],
    reason: NDArray[np.int8],
    sun_b: NDArray[np.float64],
    used: NDArray[np.bool_],
    cells_used: NDArray[np.int64],
    residual_a: NDArray[np.float64],
    sigma_rad: NDArray[np.float64],
    sigma_post_rad: NDArray[np.float64],
    irradiance_scale: NDArray[np.float64],
    albedo_scale: NDArray[np.float64],
) -> None:
    """
    :func:`estimate_many` on the calling thread alone.

    (small batches: no thread pool wake-up).
    """
    _rows(
        0,
        v.shape[0],
        v,
        t,
        usable,
        albedo,
        rows,
        par,
        reason,
        sun_b,
        used,
        cells_used,
        residual_a,
        sigma_rad,
        sigma_post_rad,
        irradiance_scale,
        albedo_scale,
    )


@numba.njit(cache=True, error_model='numpy', nogil=True, parallel=True)
def estimate_many(
    v: NDArray[np.float64],
    t: NDArray[np.float64],
    usable: NDArray[np.bool_],
    albedo: NDArray[np.float64],
    rows: NDArray[np.float64],
    par: NDArray[np.float64],
    block_rows: int,
    reason: NDArray[np.int8],
    sun_b: NDArray[np.float64],
    used: NDArray[np.bool_],
    cells_used: NDArray[np.int64],
    residual_a: NDArray[np.float64],
    sigma_rad: NDArray[np.float64],
    sigma_post_rad: NDArray[np.float64],
    irradiance_scale: NDArray[np.float64],
    albedo_scale: NDArray[np.float64],
) -> None:
    """
    :func:`_frame` on every row of ``(N, n_cells)`` ``v``, ``t`` into the output arrays.

    ``usable`` and ``albedo`` are ``(N, n_cells)`` or ``(1, n_cells)`` (one for every row). Rows
    are processed in blocks of ``block_rows`` spread over numba's threads
    (``numba.set_num_threads``); a block allocates its scratch arrays once.
    """
    n = v.shape[0]
    n_blocks = (n + block_rows - 1) // block_rows
    for b in numba.prange(n_blocks):
        _rows(
            b * block_rows,
            min(n, (b + 1) * block_rows),
            v,
            t,
            usable,
            albedo,
            rows,
            par,
            reason,
            sun_b,
            used,
            cells_used,
            residual_a,
            sigma_rad,
            sigma_post_rad,
            irradiance_scale,
            albedo_scale,
        )
