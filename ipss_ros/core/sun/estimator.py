"""Sun-vector estimation from the 16 IPSS cell currents (paper §2.3, eqs. 7–10).

Three methods, all vectorised over a batch of N samples (``(N, n_cells)`` arrays):

``eq10``
    Normalised currents ``x_i = I_i / I_max(T_i)`` taken as ``cos θ_i`` (plain cosine
    law), weighted least squares ``s = (Aᵀ W A)⁻¹ Aᵀ W x``, normalised. (The paper prints
    ``(AᵀWA)⁻¹ W Aᵀ``, which does not conform; the weighted normal equations are meant.)
    Insensitive to the absolute irradiance. The paper's robust form.
``eq8``
    Same least squares on the Kelly-inverted ``cos θ_i`` (eq. 4 solved for θ).
``ml`` (default)
    Constrained maximum likelihood on the unit sphere: Gauss–Newton in the tangent
    plane of ``s`` on the full Kelly + temperature model of every lit cell (eq. 6),
    with Gaussian current noise ``σ_I = σ_V / R_p``, initialised from eq. 10. With
    ``estimate_irradiance`` the common irradiance scale (season, I_max calibration)
    is estimated jointly, which makes it as intensity-robust as eq. 10.

Weights (eqs. 8/10): ``binary`` (eq. 9: 1 if θ_i ≤ θ_d else 0) or ``sin2``
(``sin²θ_i`` for θ_i ≤ θ_d, the squared slope of the cosine).

Validity (reason codes in :data:`REASONS`): a cell is *lit* when it is enabled, its
reading is usable and its current is at least ``min_current_a`` (the paper's albedo
threshold). No usable reading at all (every cell disabled or masked) → ``no_usable_cells``;
no lit cell → ``eclipse``; fewer than 3 used cells → ``too_few_cells``;
used normals whose scatter matrix ``Σ n nᵀ`` has ``λ_min/λ_max`` below
``min_conditioning`` (coplanar or clustered cells) → ``degenerate_geometry``;
a Gauss–Newton run that has not settled → ``not_converged``.

Fault detection and exclusion (ML): the post-fit residuals are tested against
``χ²(n_used − n_params)`` at false-alarm probability :data:`RESIDUAL_TEST_P`, with the
per-cell variance ``σ_I² + model_error_a²`` (noise plus the Table-2 calibration errors).
A failing fit drops its worst cell and is solved again, up to ``max_excluded_cells``
times — a corrupt channel or a strongly albedo-lit cell is removed this way; a fit that
still fails is ``inconsistent`` (never a silently wrong vector).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2
from threadpoolctl import threadpool_limits

from ipss_ros.core.sun.cell_model import CellParams, i_max_a, incidence_from_current_rad
from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sun.kernel import (
    DEGENERATE_GEOMETRY,
    ECLIPSE,
    INCONSISTENT,
    NO_USABLE_CELLS,
    NOT_CONVERGED,
    OK,
    TOO_FEW_CELLS,
    kernel_rows,
    ml_one,
)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

METHODS = ("ml", "eq8", "eq10")
WEIGHTINGS = ("binary", "sin2")

#: Reason names by code; ``reason == OK`` means a valid estimate.
REASONS = ("ok", "eclipse", "too_few_cells", "degenerate_geometry", "not_converged", "no_usable_cells", "inconsistent")
#: False-alarm probability of the ML residual (chi-square) test on a clean frame.
RESIDUAL_TEST_P = 1e-6


@dataclass(frozen=True)
class EstimatorConfig:
    """Estimator settings (one per driver; validated on construction).

    :param cells: the cell model.
    :param method: ``ml``, ``eq8`` or ``eq10``.
    :param weighting: ``binary`` or ``sin2`` (eqs. 8/10 only).
    :param max_incidence_rad: θ_d of eq. 9 (eqs. 8/10 only).
    :param min_current_a: a cell below this current is not used (albedo threshold, eclipse test).
    :param enabled: per-cell flags; ``False`` for failed/disabled cells.
    :param voltage_noise_v: 1σ voltage error of one (averaged) sample, for the ML noise model
        and the reported uncertainty.
    :param min_conditioning: smallest allowed ``λ_min/λ_max`` of the used normals' scatter matrix.
    :param estimate_irradiance: ML only: estimate a common irradiance scale factor.
    :param model_error_a: ML residual test: 1σ per-cell model error besides noise [A].
    :param max_excluded_cells: ML: cells the residual test may exclude before giving up.
    :param irradiance_scale_range: ML: a fit whose irradiance scale falls outside this range
        fails the consistency test like a large residual (season ±3.4 %, calibration and
        albedo stay well inside it; a corrupt channel absorbed by the scale does not).
    :param iterations: ML Gauss–Newton iterations.
    :param convergence_sigma: ML: the last Gauss–Newton step must be below this fraction
        of the estimate's own 1σ uncertainty (a converged iterate is far closer to the
        optimum than the statistical error). The Kelly threshold is a kink of the model (the
        slope jumps by a / sin θ_th); an optimum on it makes Gauss–Newton oscillate with a
        tiny amplitude, which this relative test accepts.
    """

    cells: CellParams
    method: str = "ml"
    weighting: str = "binary"
    max_incidence_rad: float = float(np.radians(75.0))
    min_current_a: float = 0.0
    enabled: BoolArray | None = None
    voltage_noise_v: float = 0.005
    min_conditioning: float = 0.02
    estimate_irradiance: bool = True
    model_error_a: float = 0.003
    max_excluded_cells: int = 2
    irradiance_scale_range: tuple[float, float] = (0.7, 1.4)
    iterations: int = 3
    convergence_sigma: float = 0.1
    _products: FloatArray = field(init=False, repr=False)
    _kernel_rows: FloatArray = field(init=False, repr=False)
    _all_usable: BoolArray = field(init=False, repr=False)
    _noise2: float = field(init=False, repr=False)
    _noise_eff2: float = field(init=False, repr=False)
    _chi2_limit: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = self.cells.n_cells
        if self.method not in METHODS:
            raise ConfigError("method", f"must be one of {METHODS}, got {self.method!r}")
        if self.weighting not in WEIGHTINGS:
            raise ConfigError("weighting", f"must be one of {WEIGHTINGS}, got {self.weighting!r}")
        if not 0.0 < self.max_incidence_rad <= np.pi / 2:
            raise ConfigError("max_incidence_deg", "must be in (0, 90]")
        if not (np.isfinite(self.min_current_a) and self.min_current_a >= 0.0):
            raise ConfigError("min_current_a", "must be finite and >= 0")
        if not (np.isfinite(self.voltage_noise_v) and self.voltage_noise_v > 0.0):
            raise ConfigError("voltage_noise_v", "must be > 0")
        if not 0.0 <= self.min_conditioning < 1.0:
            raise ConfigError("min_conditioning", "must be in [0, 1)")
        if self.iterations < 1:
            raise ConfigError("iterations", "must be >= 1")
        if not 0.0 < self.convergence_sigma:
            raise ConfigError("convergence_sigma", "must be > 0")
        if not (math.isfinite(self.model_error_a) and self.model_error_a >= 0.0):
            raise ConfigError("model_error_a", "must be finite and >= 0")
        lo, hi = self.irradiance_scale_range
        if not 0.0 < lo < 1.0 < hi:
            raise ConfigError("irradiance_scale_range", f"need 0 < low < 1 < high, got {self.irradiance_scale_range}")
        if not 0 <= self.max_excluded_cells <= n - 3:
            raise ConfigError("max_excluded_cells", f"must be in 0..{n - 3}")
        enabled = np.ones(n, dtype=bool) if self.enabled is None else np.asarray(self.enabled, dtype=bool)
        if enabled.shape != (n,):
            raise ConfigError("disabled_cells", f"expected {n} enabled flags, got shape {enabled.shape}")
        enabled = enabled.copy()
        enabled.setflags(write=False)
        object.__setattr__(self, "enabled", enabled)
        a = self.cells.normals_b
        # products n_j n_k for the 6 unique entries of a symmetric 3x3 (xx, xy, xz, yy, yz, zz)
        prod = np.stack([a[:, 0] * a[:, 0], a[:, 0] * a[:, 1], a[:, 0] * a[:, 2], a[:, 1] * a[:, 1], a[:, 1] * a[:, 2], a[:, 2] * a[:, 2]], axis=1)
        prod.setflags(write=False)
        object.__setattr__(self, "_products", prod)
        c = self.cells
        # the compiled per-sample ML kernel's cell table: nx, ny, nz, R_p, I_max(T0), K, Kelly a,
        # enabled, n nᵀ packed as in _products (the same IEEE products)
        krows = kernel_rows(c.normals_b, c.sense_resistance_ohm, c.i_max_t0_a, c.temp_coeff_a_per_c, c.kelly_a_a_per_rad, enabled, prod)
        object.__setattr__(self, "_kernel_rows", krows)
        object.__setattr__(self, "_all_usable", np.ones(n, dtype=bool))  # writable: see kernel_rows
        object.__setattr__(self, "_noise2", float(self.current_noise_a.mean()) ** 2)
        object.__setattr__(self, "_noise_eff2", self._noise2 + self.model_error_a**2)
        # by degrees of freedom (none: no test); writable: see kernel_rows
        limits = np.array([math.inf] + [float(chi2.isf(RESIDUAL_TEST_P, dof)) for dof in range(1, n + 1)])
        object.__setattr__(self, "_chi2_limit", limits)

    @property
    def current_noise_a(self) -> FloatArray:
        """1σ current noise per cell [A] (``σ_V / R_p``)."""
        return self.voltage_noise_v / self.cells.sense_resistance_ohm


@dataclass(frozen=True)
class SunEstimate:
    """One sample's result. ``sun_b`` is ``None`` unless ``valid``."""

    valid: bool
    reason: str
    sun_b: FloatArray | None
    cells_used: int
    residual_a: float
    sigma_rad: float
    sigma_post_rad: float
    irradiance_scale: float


class SunValues(NamedTuple):
    """One sample's result as plain Python values: what :class:`SunEstimate` holds, built
    without a numpy array and a dataclass per sample (the driver node's per-frame path,
    :func:`estimate_values`). Invalid: ``sun_b`` is ``None`` and the floats are NaN."""

    reason: int  # code into REASONS; OK (0) = valid
    sun_b: tuple[float, float, float] | None  # unit sun vector, body frame
    cells_used: int
    residual_a: float
    sigma_rad: float
    sigma_post_rad: float
    irradiance_scale: float


@dataclass(frozen=True)
class SunEstimateBatch:
    """Results for N samples. Invalid rows have NaN in ``sun_b``, ``residual_a``, ``sigma_rad``.

    :ivar valid: ``(N,)`` True where a sun vector was found.
    :ivar reason: ``(N,)`` codes into :data:`REASONS`.
    :ivar sun_b: ``(N, 3)`` unit sun vectors in the body frame.
    :ivar used: ``(N, n_cells)`` cells that entered the fit.
    :ivar cells_used: ``(N,)`` number of used cells.
    :ivar residual_a: ``(N,)`` RMS post-fit residual of the method's own model [A].
    :ivar sigma_rad: ``(N,)`` 1σ angular uncertainty (√ of the trace of the tangent-plane
        covariance) from the estimator's information matrix [rad]: the noise-only bound.
    :ivar sigma_post_rad: ``(N,)`` the a-posteriori 1σ: ``sigma_rad`` scaled by
        ``√max(1, χ²/dof)`` of the post-fit residuals, so that a fit whose residuals exceed the
        noise (Earth albedo, calibration errors) reports a proportionally larger uncertainty.
    :ivar irradiance_scale: ``(N,)`` estimated irradiance scale (1 unless estimated).
    """

    valid: BoolArray
    reason: NDArray[np.int8]
    sun_b: FloatArray
    used: BoolArray
    cells_used: NDArray[np.int64]
    residual_a: FloatArray
    sigma_rad: FloatArray
    sigma_post_rad: FloatArray
    irradiance_scale: FloatArray

    def __len__(self) -> int:
        return int(self.valid.shape[0])

    def __getitem__(self, i: int) -> SunEstimate:
        valid = bool(self.valid[i])
        return SunEstimate(
            valid=valid,
            reason=REASONS[int(self.reason[i])],
            sun_b=self.sun_b[i].copy() if valid else None,
            cells_used=int(self.cells_used[i]),
            residual_a=float(self.residual_a[i]),
            sigma_rad=float(self.sigma_rad[i]),
            sigma_post_rad=float(self.sigma_post_rad[i]),
            irradiance_scale=float(self.irradiance_scale[i]),
        )


# --- small vectorised linear algebra on (N, 6) packed symmetric 3x3 matrices -------------


def _cofactors(m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Packed adjugate ``(c00, c01, c02, c11, c12, c22)`` and determinant of packed symmetric 3x3 matrices."""
    a, bb, c, d, e, f = m.T
    adj = np.stack([d * f - e * e, c * e - bb * f, bb * e - c * d, a * f - c * c, bb * c - a * e, a * d - bb * bb], axis=1)
    return adj, a * adj[:, 0] + bb * adj[:, 1] + c * adj[:, 2]


def _sym_solve(m: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Solve packed symmetric 3x3 systems by the adjugate; returns (x, det)."""
    adj, det = _cofactors(m)
    c00, c01, c02, c11, c12, c22 = adj.T
    safe = np.where(det != 0.0, det, 1.0)
    x0 = (c00 * b[:, 0] + c01 * b[:, 1] + c02 * b[:, 2]) / safe
    x1 = (c01 * b[:, 0] + c11 * b[:, 1] + c12 * b[:, 2]) / safe
    x2 = (c02 * b[:, 0] + c12 * b[:, 1] + c22 * b[:, 2]) / safe
    return np.stack([x0, x1, x2], axis=1), det


def _sym_inverse(m: FloatArray) -> FloatArray:
    """Packed inverse of packed symmetric 3x3 matrices (singular rows give inf/nan)."""
    adj, det = _cofactors(m)
    with np.errstate(divide="ignore", invalid="ignore"):
        return adj / det[:, None]


def _unpack(m: FloatArray) -> FloatArray:
    a, b, c, d, e, f = m.T
    return np.stack([np.stack([a, b, c], -1), np.stack([b, d, e], -1), np.stack([c, e, f], -1)], -2)


def _eigen_ratio(m: FloatArray) -> FloatArray:
    """``λ_min/λ_max`` of packed symmetric positive semi-definite 3x3 matrices (closed form)."""
    a, b, c, d, e, f = m.T
    q = (a + d + f) / 3.0
    p1 = b * b + c * c + e * e
    p2 = (a - q) ** 2 + (d - q) ** 2 + (f - q) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    ps = np.where(p > 0.0, p, 1.0)
    ba, bd, bf = (a - q) / ps, (d - q) / ps, (f - q) / ps
    bb, bc, be = b / ps, c / ps, e / ps
    det_b = ba * (bd * bf - be * be) - bb * (bb * bf - be * bc) + bc * (bb * be - bd * bc)
    phi = np.arccos(np.clip(det_b / 2.0, -1.0, 1.0)) / 3.0
    lam_max = q + 2.0 * p * np.cos(phi)
    lam_min = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(p > 0.0, np.maximum(lam_min, 0.0) / lam_max, np.where(q > 0.0, 1.0, 0.0))
    return np.nan_to_num(ratio, nan=0.0)


def _rowdot(x: FloatArray, y: FloatArray) -> FloatArray:
    """Row-wise dot products of two ``(N, m)`` arrays."""
    return np.einsum("ni,ni->n", x, y)


def _tangent_basis(s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two orthonormal vectors spanning the tangent plane of each unit vector in ``s``."""
    helper = np.zeros_like(s)
    axis = np.argmin(np.abs(s), axis=1)
    helper[np.arange(s.shape[0]), axis] = 1.0
    e1 = np.cross(s, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(s, e1)


# --- estimators ---------------------------------------------------------------------------


def _weighted_ls(cfg: EstimatorConfig, cos_est: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Weighted LS ``(AᵀWA)⁻¹AᵀW c``; returns (s_raw, packed AᵀWA, det)."""
    m = w @ cfg._products
    b = (w * cos_est) @ cfg.cells.normals_b
    s_raw, det = _sym_solve(m, b)
    return s_raw, m, det


#: Rows per block: large batches are cut into blocks that fit the CPU caches and are
#: spread over the cores (numpy releases the GIL inside its loops).
BLOCK_ROWS = 8192


def estimate_batch(
    cfg: EstimatorConfig,
    *,
    voltage_v: ArrayLike,
    temp_c: ArrayLike,
    usable: ArrayLike | None = None,
    workers: int | None = None,
) -> SunEstimateBatch:
    """Estimate N sun vectors from ``(N, n_cells)`` sense voltages [V] and temperatures [°C].

    Rows are independent; a batch is processed in blocks of :data:`BLOCK_ROWS` rows on
    ``workers`` threads (default: the number of CPUs).

    :param usable: optional ``(N, n_cells)`` mask of readings that passed input screening
        (see :mod:`ipss_ros.core.sun.adc_frame`); NaN readings are treated as unusable anyway.
    """
    v = np.atleast_2d(np.asarray(voltage_v, dtype=float))
    t = np.atleast_2d(np.asarray(temp_c, dtype=float))
    n_cells = cfg.cells.n_cells
    if v.shape != t.shape or v.shape[1] != n_cells:
        raise ValueError(f"voltage {v.shape} and temperature {t.shape} must both be (N, {n_cells})")
    ok = np.isfinite(v) & np.isfinite(t) & cfg.enabled
    if usable is not None:
        u = np.atleast_2d(np.asarray(usable, dtype=bool))
        if u.shape != v.shape:
            raise ValueError(f"usable mask {u.shape} must be {v.shape}")
        ok &= u
    n = v.shape[0]
    if n <= BLOCK_ROWS:
        return _estimate_block(cfg, v, t, ok)
    starts = range(0, n, BLOCK_ROWS)
    # the blocks are the parallelism: BLAS's own threads inside each block's small products
    # would oversubscribe the cores (OpenBLAS spins while waiting) and make two workers
    # slower than one
    with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        parts = list(pool.map(lambda i: _estimate_block(cfg, v[i : i + BLOCK_ROWS], t[i : i + BLOCK_ROWS], ok[i : i + BLOCK_ROWS]), starts))
    return SunEstimateBatch(**{name: np.concatenate([getattr(p, name) for p in parts]) for name in SunEstimateBatch.__dataclass_fields__})


def _estimate_block(cfg: EstimatorConfig, v: FloatArray, t: FloatArray, ok: BoolArray) -> SunEstimateBatch:
    """:func:`estimate_batch` on one block of rows (``ok``: usable readings)."""
    cells = cfg.cells
    n = v.shape[0]
    current = np.where(ok, v, 0.0) / cells.sense_resistance_ohm
    imax = i_max_a(cells, np.where(ok, t, cells.t0_c))
    lit = ok & (current >= cfg.min_current_a) & (current > 0.0)
    x = current / imax

    if cfg.method == "eq8":
        theta = incidence_from_current_rad(cells, current_a=current, temp_c=np.where(ok, t, cells.t0_c))
        cos_est = np.cos(theta)
    else:
        # eq. 10 takes I / I_max(T) as it is (a bright season may exceed 1; clipping would
        # break its insensitivity to the irradiance scale)
        cos_est = np.maximum(x, 0.0)
    if cfg.method == "ml":
        used = lit
    else:
        used = lit & (cos_est >= np.cos(cfg.max_incidence_rad))
    n_used = used.sum(axis=1)
    conditioning = _eigen_ratio(used.astype(float) @ cfg._products)

    reason = np.full(n, OK, dtype=np.int8)
    reason[conditioning < cfg.min_conditioning] = DEGENERATE_GEOMETRY
    reason[n_used < 3] = TOO_FEW_CELLS
    reason[lit.sum(axis=1) == 0] = ECLIPSE
    reason[ok.sum(axis=1) == 0] = NO_USABLE_CELLS

    sigma_i = cfg.current_noise_a
    if cfg.method == "ml":
        s, scale, residual, sigma, step, r = _ml(cfg, current, imax, used, x)
        limit = cfg._chi2_limit
        n_par = 3 if cfg.estimate_irradiance else 2
        for _ in range(cfg.max_excluded_cells):
            dof = np.maximum(n_used - n_par, 0)
            fail = np.flatnonzero((reason == OK) & (dof > 0) & _inconsistent(cfg, r, scale, limit[dof]))
            if fail.size == 0:
                break
            worst = np.argmax(np.where(used[fail], np.abs(r[fail]), -1.0), axis=1)
            used[fail, worst] = False
            n_used[fail] -= 1
            sub_reason = np.full(fail.size, OK, dtype=np.int8)
            sub_reason[_eigen_ratio(used[fail].astype(float) @ cfg._products) < cfg.min_conditioning] = DEGENERATE_GEOMETRY
            sub_reason[n_used[fail] < 3] = TOO_FEW_CELLS
            reason[fail] = sub_reason
            s[fail], scale[fail], residual[fail], sigma[fail], step[fail], r[fail] = _ml(cfg, current[fail], imax[fail], used[fail], x[fail])
        # converged: the last step is small against the a-posteriori uncertainty (σ scaled
        # by the residual when the model misfits, e.g. under Earth albedo, where Gauss–Newton
        # converges only linearly)
        sigma_post = _posterior_sigma(cfg, sigma, residual, n_used, n_par)
        reason[(reason == OK) & ~(step <= cfg.convergence_sigma * sigma_post)] = NOT_CONVERGED
        dof = np.maximum(n_used - n_par, 0)
        reason[(reason == OK) & (dof > 0) & _inconsistent(cfg, r, scale, limit[dof])] = INCONSISTENT
    else:
        if cfg.weighting == "sin2":
            w = used * np.maximum(1.0 - cos_est**2, 0.0)
        else:
            w = used.astype(float)
        s_raw, m, det = _weighted_ls(cfg, cos_est, w)
        norm = np.linalg.norm(s_raw, axis=1)
        s = s_raw / np.where(norm > 0.0, norm, 1.0)[:, None]
        scale = np.ones(n)
        fit = s_raw @ cells.normals_b.T
        with np.errstate(invalid="ignore", divide="ignore"):
            residual = np.sqrt(np.sum(used * ((cos_est - fit) * imax) ** 2, axis=1) / n_used)
            # linear error propagation: cov(s_raw) = M⁻¹ (Aᵀ W Σ W A) M⁻¹, Σ = var(cos_est)
            if cfg.method == "eq8":
                # d cosθ / dI = sinθ / (I_max sinθ + a·u(θ − θ_th)) on the Kelly branch, 1/I_max below it
                theta_est = np.arccos(cos_est)
                sin_t = np.sin(theta_est)
                kel = cells.kelly_a_a_per_rad * (theta_est > cells.kelly_threshold_rad)
                var_c = (sigma_i * sin_t / np.maximum(imax * sin_t + kel, 1e-12)) ** 2
                var_c = np.where(kel > 0.0, var_c, (sigma_i / imax) ** 2)
            else:
                var_c = (sigma_i / imax) ** 2
            minv = _unpack(_sym_inverse(m))
            inner = _unpack((w * w * var_c) @ cfg._products)
            cov = minv @ inner @ minv
            tangent_var = np.trace(cov, axis1=1, axis2=2) - np.einsum("ni,nij,nj->n", s, cov, s)
            sigma = np.sqrt(np.maximum(tangent_var, 0.0)) / norm
        reason[(reason == OK) & ~((det > 0.0) & (norm > 0.0))] = DEGENERATE_GEOMETRY
        sigma_post = _posterior_sigma(cfg, sigma, residual, n_used, 3)

    valid = reason == OK
    finite = np.all(np.isfinite(s), axis=1) & np.isfinite(sigma) & np.isfinite(sigma_post)
    reason[valid & ~finite] = NOT_CONVERGED
    valid &= finite
    nan = np.full(n, np.nan)
    return SunEstimateBatch(
        valid=valid,
        reason=reason,
        sun_b=np.where(valid[:, None], s, np.nan),
        used=used & valid[:, None],
        cells_used=np.where(valid, n_used, 0),
        residual_a=np.where(valid, residual, nan),
        sigma_rad=np.where(valid, sigma, nan),
        sigma_post_rad=np.where(valid, sigma_post, nan),
        irradiance_scale=np.where(valid, scale, nan),
    )


def _posterior_sigma(cfg: EstimatorConfig, sigma: FloatArray, residual_a: FloatArray, n_used: NDArray[np.int64], n_params: int) -> FloatArray:
    """``σ · √max(1, χ²/dof)`` with ``χ² = n_used · residual² / σ_I²`` (see :class:`SunEstimateBatch`)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        chi2_red = n_used * residual_a**2 / (np.maximum(n_used - n_params, 1) * cfg._noise2)
        return sigma * np.sqrt(np.maximum(1.0, chi2_red))


def _inconsistent(cfg: EstimatorConfig, r: FloatArray, scale: FloatArray, chi2_limit: FloatArray) -> BoolArray:
    """Rows whose fit fails the residual χ² test or has an implausible irradiance scale."""
    lo, hi = cfg.irradiance_scale_range
    return (np.sum(r * r, axis=1) > chi2_limit * cfg._noise_eff2) | (scale < lo) | (scale > hi)


def _ml(
    cfg: EstimatorConfig, current: FloatArray, imax: FloatArray, used: BoolArray, x: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Gauss–Newton on the sphere; returns (s, scale, residual_a, sigma_rad, last_step_rad, residuals (N, n) [A])."""
    cells = cfg.cells
    normals = cells.normals_b
    a = cells.kelly_a_a_per_rad
    th = cells.kelly_threshold_rad
    # eq. 10 with every used cell as the starting point (x clipped to a cosine)
    s0, _, _ = _weighted_ls(cfg, np.clip(x, 0.0, 1.0), used.astype(float))
    norm0 = np.linalg.norm(s0, axis=1, keepdims=True)
    s = np.where(norm0 > 0.0, s0 / np.where(norm0 > 0.0, norm0, 1.0), np.array([1.0, 0.0, 0.0]))
    log_k = np.zeros(s.shape[0])
    step = np.full(s.shape[0], np.inf)
    products = cfg._products
    usedf = used.astype(float)
    cos_th = np.cos(th)
    for it in range(cfg.iterations + 1):
        k = np.exp(log_k)[:, None]
        c = np.clip(s @ normals.T, -1.0, 1.0)
        kelly = (c < cos_th).astype(float)
        base = imax * c - a * kelly * (np.arccos(c) - th)  # eq. 6 before clipping at zero
        posf = (base > 0.0) * usedf
        model = base * posf * k
        # ∂I/∂(n·s) = I_max + a / sin θ on the Kelly branch; the Jacobian w.r.t. s is (∂I/∂c) n
        slope = (imax + (a * kelly) / np.sqrt(np.maximum(1.0 - c * c, 1e-18))) * posf * k
        r = (current - model) * usedf
        # Normal equations in 3D (one BLAS product each), then projected on the tangent plane
        h3 = _unpack((slope * slope) @ products)
        g3 = (slope * r) @ normals
        e1, e2 = _tangent_basis(s)
        h3e1 = np.einsum("nij,nj->ni", h3, e1)
        h3e2 = np.einsum("nij,nj->ni", h3, e2)
        if cfg.estimate_irradiance:
            cross = (slope * model) @ normals
            h13, h23 = _rowdot(cross, e1), _rowdot(cross, e2)
            h33, g_k = _rowdot(model, model), _rowdot(model, r)
        else:
            h13 = h23 = g_k = np.zeros(s.shape[0])
            h33 = np.ones(s.shape[0])
        h = np.stack([_rowdot(h3e1, e1), _rowdot(h3e1, e2), h13, _rowdot(h3e2, e2), h23, h33], axis=1)
        if it == cfg.iterations:
            break
        g = np.stack([_rowdot(g3, e1), _rowdot(g3, e2), g_k], axis=1)
        delta, _ = _sym_solve(h, g)
        dt = delta[:, :2]
        dn = np.linalg.norm(dt, axis=1)
        limit = np.minimum(1.0, 0.3 / np.maximum(dn, 1e-300))  # trust region: ≤ 0.3 rad per step
        dt = dt * limit[:, None]
        step = dn * limit
        s = s + dt[:, 0:1] * e1 + dt[:, 1:2] * e2
        s /= np.linalg.norm(s, axis=1, keepdims=True)
        log_k = log_k + np.clip(delta[:, 2], -0.5, 0.5)
    n_used = np.maximum(used.sum(axis=1), 1)
    residual = np.sqrt(_rowdot(r, r) / n_used)
    cov = _sym_inverse(h) * cfg.current_noise_a.mean() ** 2  # same R_p-scaled noise on every cell
    sigma = np.sqrt(np.maximum(cov[:, 0] + cov[:, 3], 0.0))
    return s, np.exp(log_k), residual, sigma, step, r


def estimate(
    cfg: EstimatorConfig,
    *,
    voltage_v: ArrayLike,
    temp_c: ArrayLike,
    usable: ArrayLike | None = None,
) -> SunEstimate:
    """Estimate one sun vector from ``(n_cells,)`` voltages [V] and temperatures [°C].

    Runs :func:`estimate_values`, the per-sample path of the driver node, on the arrays'
    values; it agrees with :func:`estimate_batch` to rounding (≤ 1e-12).

    :param usable: optional ``(n_cells,)`` screening mask (see :func:`estimate_batch`).
    """
    v = np.asarray(voltage_v, dtype=float).reshape(-1)
    t = np.asarray(temp_c, dtype=float).reshape(-1)
    n = cfg.cells.n_cells
    if v.shape != (n,) or t.shape != (n,):
        raise ValueError(f"voltage {v.shape} and temperature {t.shape} must both be ({n},)")
    u = None if usable is None else np.asarray(usable, dtype=bool).reshape(-1).tolist()
    r = estimate_values(cfg, voltage_v=v.tolist(), temp_c=t.tolist(), usable=u)
    if r.sun_b is None:
        return _INVALID_ESTIMATE[r.reason]
    return SunEstimate(valid=True, reason=REASONS[OK], sun_b=np.array(r.sun_b), cells_used=r.cells_used, residual_a=r.residual_a,
                       sigma_rad=r.sigma_rad, sigma_post_rad=r.sigma_post_rad, irradiance_scale=r.irradiance_scale)


def estimate_values(
    cfg: EstimatorConfig,
    *,
    voltage_v: Sequence[float],
    temp_c: Sequence[float],
    usable: Sequence[bool] | None = None,
) -> SunValues:
    """Estimate one sun vector from ``n_cells`` voltages [V] and temperatures [°C] given as Python floats.

    The per-sample path of the driver node (paper eqs. 6 and 10). For ``ml`` it is a
    compiled scalar transcription of the batch algorithm (:mod:`.sun_kernel`; on 16 values
    numpy's per-call overhead is far larger than the arithmetic) with the same steps, so it
    agrees with :func:`estimate_batch` to rounding (≤ 1e-12); the other methods run the
    batch code on one row. :func:`estimate` is the same on arrays, with a :class:`SunEstimate`.

    :param voltage_v: sense voltages [V], cell order (e.g. from
        :func:`ipss_ros.core.sun.adc_frame.check_lengths_one`).
    :param temp_c: cell temperatures [°C], cell order.
    :param usable: optional per-cell screening result; NaN/Inf readings and disabled cells
        are unusable anyway.
    :raises ValueError: a sequence does not hold ``n_cells`` values.
    """
    n = cfg.cells.n_cells
    if len(voltage_v) != n or len(temp_c) != n or (usable is not None and len(usable) != n):
        raise ValueError(f"voltage ({len(voltage_v)}), temperature ({len(temp_c)}) and usable must all hold {n} values")
    if cfg.method == "ml":
        return _ml_one(cfg, voltage_v, temp_c, usable)
    b = estimate_batch(cfg, voltage_v=[voltage_v], temp_c=[temp_c], usable=None if usable is None else [usable])
    code = int(b.reason[0])
    if not b.valid[0]:
        return _INVALID_VALUES[code]
    x, y, z = b.sun_b[0].tolist()
    return SunValues(code, (x, y, z), int(b.cells_used[0]), float(b.residual_a[0]), float(b.sigma_rad[0]),
                     float(b.sigma_post_rad[0]), float(b.irradiance_scale[0]))


#: The invalid results by reason code (immutable, shared).
_INVALID_VALUES = tuple(SunValues(code, None, 0, math.nan, math.nan, math.nan, math.nan) for code in range(len(REASONS)))
_INVALID_ESTIMATE = tuple(
    SunEstimate(valid=False, reason=REASONS[code], sun_b=None, cells_used=0, residual_a=math.nan, sigma_rad=math.nan,
                sigma_post_rad=math.nan, irradiance_scale=math.nan)
    for code in range(len(REASONS)))


def warm_up(cfg: EstimatorConfig) -> None:
    """Run the per-sample path once on a dark frame, so that the compiled kernel is loaded
    (or, the first time on a machine, compiled: a few seconds) before real frames arrive."""
    n = cfg.cells.n_cells
    estimate_values(cfg, voltage_v=[0.0] * n, temp_c=[cfg.cells.t0_c] * n)


def _ml_one(cfg: EstimatorConfig, v: Sequence[float], t: Sequence[float], usable: Sequence[bool] | None) -> SunValues:
    """:func:`_estimate_block` + :func:`_ml` for one sample, through the compiled kernel (:mod:`.sun_kernel`)."""
    code, sx, sy, sz, n_used, residual, sigma, sigma_post, k = ml_one(
        np.array(v, dtype=float), np.array(t, dtype=float), cfg._all_usable if usable is None else np.array(usable, dtype=bool),
        cfg._kernel_rows, cfg.cells.t0_c, cfg.min_current_a, cfg.cells.kelly_threshold_rad, cfg.estimate_irradiance,
        cfg.iterations, cfg.max_excluded_cells, cfg.min_conditioning, *cfg.irradiance_scale_range, cfg._chi2_limit,
        cfg._noise_eff2, cfg._noise2, cfg.convergence_sigma)
    if code != OK:
        return _INVALID_VALUES[code]
    return SunValues(OK, (sx, sy, sz), n_used, residual, sigma, sigma_post, k)
