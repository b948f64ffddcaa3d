"""Compiled per-sample maximum-likelihood sun-vector fit (numba), the driver node's hot path.

:func:`ml_one` is the scalar form of ``estimator._estimate_block`` + ``_ml`` for one
frame: the same screening, the same eq.-10 start, the same Gauss–Newton steps on the sphere
(trust region, irradiance scale), the same residual test with cell exclusion and the same
validity rules, so it agrees with the vectorised batch code to rounding (the tests hold it to
1e-12). Compiled, one frame costs a few microseconds instead of ~100 µs of interpreted
arithmetic, which is what keeps the node's latency at the pass-through relay's.

The functions take and return plain numbers and float64 arrays only; ``estimator``
packs its configuration into them (:func:`kernel_rows`). ``cache=True`` keeps the machine
code beside this file (or in numba's user cache when that is not writable), so only the first
process on a machine pays the compilation (a few seconds).

NaN semantics follow the interpreted code: ``_pmax``/``_pmin`` are Python's ``max``/``min``
(the first argument wins unless the second compares greater/smaller), and the ``numpy`` error
model makes a division by zero give inf/NaN, which the validity rules then reject.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

# Reason codes, as in estimator (which imports them from here).
OK, ECLIPSE, TOO_FEW_CELLS, DEGENERATE_GEOMETRY, NOT_CONVERGED, NO_USABLE_CELLS, INCONSISTENT = range(7)

#: Columns of a kernel row (one per cell): normal (3), R_p [Ω], I_max(T0) [A], K [A/°C],
#: Kelly a [A/rad], enabled (1/0), n nᵀ packed (xx, xy, xz, yy, yz, zz).
ROW_COLUMNS = 14

_jit = numba.njit(cache=True, error_model="numpy", nogil=True)


def kernel_rows(normals_b: NDArray[np.float64], sense_resistance_ohm: NDArray[np.float64], i_max_t0_a: NDArray[np.float64],
                temp_coeff_a_per_c: NDArray[np.float64], kelly_a_a_per_rad: NDArray[np.float64], enabled: NDArray[np.bool_],
                products: NDArray[np.float64]) -> NDArray[np.float64]:
    """The ``(n_cells, ROW_COLUMNS)`` table :func:`ml_one` reads.

    Left writable on purpose: numba types a read-only array apart from a writable one, and
    every array argument of :func:`ml_one` must have one type for one compiled version.
    """
    return np.ascontiguousarray(np.column_stack([normals_b, sense_resistance_ohm, i_max_t0_a, temp_coeff_a_per_c,
                                                 kelly_a_a_per_rad, enabled.astype(float), products]), dtype=np.float64)


@_jit
def _pmax(a: float, b: float) -> float:
    return b if b > a else a


@_jit
def _pmin(a: float, b: float) -> float:
    return b if b < a else a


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
def sym_solve(a: float, bb: float, c: float, d: float, e: float, f: float,
              b0: float, b1: float, b2: float) -> tuple[float, float, float, float]:
    """``M⁻¹ b`` by cofactors for a packed symmetric 3x3 ``M``; returns (x0, x1, x2, det)."""
    c00 = d * f - e * e
    c01 = c * e - bb * f
    c02 = bb * e - c * d
    c11 = a * f - c * c
    c12 = bb * c - a * e
    c22 = a * d - bb * bb
    det = a * c00 + bb * c01 + c * c02
    safe = det if det != 0.0 else 1.0
    return ((c00 * b0 + c01 * b1 + c02 * b2) / safe, (c01 * b0 + c11 * b1 + c12 * b2) / safe,
            (c02 * b0 + c12 * b1 + c22 * b2) / safe, det)


@_jit
def _fit(lit: NDArray[np.float64], n_lit: int, m: NDArray[np.float64], cos_th: float, th: float, est_k: bool,
         iterations: int, res: NDArray[np.float64], h: NDArray[np.float64]) -> tuple[float, float, float, float, float]:
    """Gauss–Newton on the first ``n_lit`` rows of ``lit`` (nx, ny, nz, I_max(T), a, I).

    Fills ``res`` (residuals [A]) and ``h`` (packed tangent-plane information); returns
    (sx, sy, sz, log k, last step [rad]).
    """
    b0 = b1 = b2 = 0.0
    for j in range(n_lit):
        x = lit[j, 5] / lit[j, 3]
        x = 0.0 if 0.0 > x else x  # min(max(x, 0), 1) with NaN kept
        x = 1.0 if 1.0 < x else x
        b0 += x * lit[j, 0]
        b1 += x * lit[j, 1]
        b2 += x * lit[j, 2]
    s0x, s0y, s0z, _ = sym_solve(m[0], m[1], m[2], m[3], m[4], m[5], b0, b1, b2)
    norm0 = math.sqrt(s0x ** 2 + s0y ** 2 + s0z ** 2)
    if norm0 > 0.0:
        sx, sy, sz = s0x / norm0, s0y / norm0, s0z / norm0
    else:
        sx, sy, sz = 1.0, 0.0, 0.0
    log_k = 0.0
    step = math.inf
    for it in range(iterations + 1):
        k = math.exp(log_k)
        h0 = h1 = h2 = h4 = h5 = h6 = 0.0
        g0 = g1 = g2 = 0.0
        c0 = c1 = c2 = 0.0
        h33 = g_k = 0.0
        for j in range(n_lit):
            nx, ny, nz, im, ka, cj = lit[j, 0], lit[j, 1], lit[j, 2], lit[j, 3], lit[j, 4], lit[j, 5]
            c = sx * nx + sy * ny + sz * nz
            c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
            if c < cos_th:  # Kelly branch (eq. 4)
                base = im * c - ka * (math.acos(c) - th)
                if not base > 0.0:
                    res[j] = cj  # model and slope are 0
                    continue
                q = 1.0 - c * c
                slope = (im + ka / math.sqrt(1e-18 if 1e-18 > q else q)) * k
            else:
                base = im * c
                if not base > 0.0:
                    res[j] = cj
                    continue
                slope = im * k
            model = base * k
            r = cj - model
            res[j] = r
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
            p = slope * model
            c0 += p * nx
            c1 += p * ny
            c2 += p * nz
            h33 += model * model
            g_k += model * r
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
        a0, a1, a2 = h0 * e1x + h1 * e1y + h2 * e1z, h1 * e1x + h4 * e1y + h5 * e1z, h2 * e1x + h5 * e1y + h6 * e1z
        d0, d1, d2 = h0 * e2x + h1 * e2y + h2 * e2z, h1 * e2x + h4 * e2y + h5 * e2z, h2 * e2x + h5 * e2y + h6 * e2z
        if est_k:
            h13 = c0 * e1x + c1 * e1y + c2 * e1z
            h23 = c0 * e2x + c1 * e2y + c2 * e2z
        else:
            h13 = h23 = g_k = 0.0
            h33 = 1.0
        h[0] = a0 * e1x + a1 * e1y + a2 * e1z
        h[1] = a0 * e2x + a1 * e2y + a2 * e2z
        h[2] = h13
        h[3] = d0 * e2x + d1 * e2y + d2 * e2z
        h[4] = h23
        h[5] = h33
        if it == iterations:
            break
        dl0, dl1, dl2, _ = sym_solve(h[0], h[1], h[2], h[3], h[4], h[5],
                                     g0 * e1x + g1 * e1y + g2 * e1z, g0 * e2x + g1 * e2y + g2 * e2z, g_k)
        dn = math.sqrt(dl0 ** 2 + dl1 ** 2)
        limit = _pmin(1.0, 0.3 / _pmax(dn, 1e-300))  # trust region: ≤ 0.3 rad per step
        dt1, dt2 = dl0 * limit, dl1 * limit
        step = dn * limit
        sx, sy, sz = sx + dt1 * e1x + dt2 * e2x, sy + dt1 * e1y + dt2 * e2y, sz + dt1 * e1z + dt2 * e2z
        ns = math.sqrt(sx ** 2 + sy ** 2 + sz ** 2)
        sx, sy, sz = sx / ns, sy / ns, sz / ns
        log_k += _pmin(_pmax(dl2, -0.5), 0.5)
    return sx, sy, sz, log_k, step


@_jit
def ml_one(v: NDArray[np.float64], t: NDArray[np.float64], usable: NDArray[np.bool_], rows: NDArray[np.float64],
           t0_c: float, min_current_a: float, kelly_threshold_rad: float, est_k: bool, iterations: int,
           max_excluded: int, min_conditioning: float, scale_lo: float, scale_hi: float,
           chi2_limit: NDArray[np.float64], noise_eff2: float, noise2: float,
           convergence_sigma: float) -> tuple[int, float, float, float, int, float, float, float, float]:
    """One frame: (reason, sx, sy, sz, cells used, residual [A], σ [rad], σ_post [rad], irradiance scale).

    ``v`` [V], ``t`` [°C], ``usable`` per cell in cell order; the floats after the reason are
    NaN unless it is ``OK``.
    """
    n = rows.shape[0]
    lit = np.empty((n, 6))
    prods = np.empty((n, 6))
    res = np.empty(n)
    h = np.empty(6)
    m = np.zeros(6)
    nan = math.nan
    n_ok = 0
    n_lit = 0
    for j in range(n):
        vi, ti = v[j], t[j]
        if not (usable[j] and rows[j, 7] != 0.0 and math.isfinite(vi) and math.isfinite(ti)):
            continue
        n_ok += 1
        current = vi / rows[j, 3]
        if current >= min_current_a and current > 0.0:
            lit[n_lit, 0], lit[n_lit, 1], lit[n_lit, 2] = rows[j, 0], rows[j, 1], rows[j, 2]
            lit[n_lit, 3] = rows[j, 4] - rows[j, 5] * (ti - t0_c)
            lit[n_lit, 4] = rows[j, 6]
            lit[n_lit, 5] = current
            for i in range(6):
                prods[n_lit, i] = rows[j, 8 + i]
                m[i] += rows[j, 8 + i]
            n_lit += 1
    if n_ok == 0:
        return NO_USABLE_CELLS, nan, nan, nan, 0, nan, nan, nan, nan
    if n_lit == 0:
        return ECLIPSE, nan, nan, nan, 0, nan, nan, nan, nan
    n_par = 3 if est_k else 2
    cos_th = math.cos(kelly_threshold_rad)
    sx = sy = sz = log_k = step = rr = 0.0
    bad = False
    for excluded in range(max_excluded + 1):
        if n_lit < 3:
            return TOO_FEW_CELLS, nan, nan, nan, 0, nan, nan, nan, nan
        if excluded:  # Σ n nᵀ again over the remaining cells, in the same order
            for i in range(6):
                m[i] = 0.0
            for j in range(n_lit):
                for i in range(6):
                    m[i] += prods[j, i]
        if eigen_ratio(m[0], m[1], m[2], m[3], m[4], m[5]) < min_conditioning:
            return DEGENERATE_GEOMETRY, nan, nan, nan, 0, nan, nan, nan, nan
        sx, sy, sz, log_k, step = _fit(lit, n_lit, m, cos_th, kelly_threshold_rad, est_k, iterations, res, h)
        rr = 0.0
        for j in range(n_lit):
            rr += res[j] * res[j]
        dof = n_lit - n_par
        k = math.exp(log_k)
        bad = dof > 0 and (rr > chi2_limit[dof] * noise_eff2 or not (scale_lo <= k <= scale_hi))
        if not bad or excluded == max_excluded:
            break
        worst = 0  # first of equal maxima, as numpy's argmax
        for j in range(1, n_lit):
            if abs(res[j]) > abs(res[worst]):
                worst = j
        for j in range(worst, n_lit - 1):
            lit[j] = lit[j + 1]
            prods[j] = prods[j + 1]
        n_lit -= 1
    residual = math.sqrt(rr / n_lit)
    a_, b_, c_, d_, e_, f_ = h[0], h[1], h[2], h[3], h[4], h[5]
    det = a_ * (d_ * f_ - e_ * e_) + b_ * (c_ * e_ - b_ * f_) + c_ * (b_ * e_ - c_ * d_)
    var = ((d_ * f_ - e_ * e_) + (a_ * f_ - c_ * c_)) / det * noise2 if det != 0.0 else nan
    sigma = math.sqrt(_pmax(var, 0.0)) if math.isfinite(var) else nan
    dof1 = n_lit - n_par
    dof1 = 1 if 1 > dof1 else dof1
    sigma_post = sigma * math.sqrt(_pmax(1.0, rr / (dof1 * noise2))) if math.isfinite(sigma) else nan
    if not step <= convergence_sigma * sigma_post:
        return NOT_CONVERGED, nan, nan, nan, 0, nan, nan, nan, nan
    if bad:
        return INCONSISTENT, nan, nan, nan, 0, nan, nan, nan, nan
    if not (math.isfinite(sx) and math.isfinite(sy) and math.isfinite(sz) and math.isfinite(sigma)):
        return NOT_CONVERGED, nan, nan, nan, 0, nan, nan, nan, nan
    return OK, sx, sy, sz, n_lit, residual, sigma, sigma_post, math.exp(log_k)
