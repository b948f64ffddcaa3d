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
Sun-vector estimation from the 16 IPSS cell currents (paper §2.3, eqs. 7–10).

Three methods, each for one frame or a batch of N frames (``(N, n_cells)`` arrays):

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

Earth albedo (paper §3.1.4): every entry point takes an optional per-cell ``albedo_ratio``,
the predicted albedo irradiance on each cell as a fraction of the solar irradiance at normal
incidence, projected with the cell's angular response (what
:class:`ipss_ros.core.world.albedo.AlbedoModel` gives; see
:mod:`ipss_ros.core.sun.albedo_aid`). It is a known current ``ratio · I_max(T)``: eqs. 8/10
invert the direct part ``I − I_albedo``; ML fits ``k·I_direct + a·I_albedo``, so a cell that sees
both the Sun and the sunlit Earth still contributes. With ``albedo_scale_sigma`` > 0 the albedo
scale ``a`` is fitted too, under the prior ``a ~ N(1, albedo_scale_sigma²)`` (the predicted map is
a climatological mean; the day's clouds make the Earth brighter or darker), in the frames whose
predicted albedo currents carry at least the prior's information on it (``Σ I_alb² / σ_I² ≥
1 / σ_a²``); elsewhere, and with ``albedo_scale_sigma`` = 0, ``a`` = 1. The reported σ accounts
for the extra parameter; ``albedo_scale`` is in the results. ``None`` (or zeros) is the model
without albedo, bit for bit.

Implementation: every method is compiled once, per frame, in :mod:`ipss_ros.core.sun.kernel`;
this module holds the configuration, the result types and the entry points.
:func:`estimate_values` / :func:`estimate` run that per-frame kernel on one frame (the
driver node), :func:`estimate_batch` runs it on N frames in a parallel loop (``bag_process``,
the benches), so both paths give the same numbers bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
import math
import threading
from typing import NamedTuple

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sun.cell_model import CellParams
from ipss_ros.core.sun.kernel import (
    BLOCK_ROWS,
    DEGENERATE_GEOMETRY,
    ECLIPSE,
    estimate_many,
    estimate_one_full,
    estimate_serial,
    INCONSISTENT,
    kernel_params,
    kernel_rows,
    NO_USABLE_CELLS,
    NOT_CONVERGED,
    OK,
    TOO_FEW_CELLS,
)
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = [
    'ALBEDO_SCALE_SIGMA',
    'BLOCK_ROWS',
    'DEGENERATE_GEOMETRY',
    'ECLIPSE',
    'INCONSISTENT',
    'METHODS',
    'NOT_CONVERGED',
    'NO_USABLE_CELLS',
    'OK',
    'REASONS',
    'RESIDUAL_TEST_P',
    'TOO_FEW_CELLS',
    'WEIGHTINGS',
    'EstimatorConfig',
    'SunEstimate',
    'SunEstimateBatch',
    'SunValues',
    'estimate',
    'estimate_batch',
    'estimate_values',
    'warm_up',
]

METHODS = ('ml', 'eq8', 'eq10')
WEIGHTINGS = ('binary', 'sin2')

#: Reason names by code; ``reason == OK`` means a valid estimate.
REASONS = (
    'ok',
    'eclipse',
    'too_few_cells',
    'degenerate_geometry',
    'not_converged',
    'no_usable_cells',
    'inconsistent',
)
#: False-alarm probability of the ML residual (chi-square) test on a clean frame.
RESIDUAL_TEST_P = 1e-6
#: Prior 1σ of the fitted albedo scale: the area-weighted day-to-day standard deviation of the
#: TOMS-EP reflectivity over its area-weighted mean (17.2 / 31.5 percent points of the shipped
#: maps, ``ipss_ros/data/albedo``). Per map cell, so wide for the average over a visible cap
#: thousands of km across: the prior only keeps the scale well-posed where few cells see the
#: Earth, the cells decide elsewhere.
ALBEDO_SCALE_SIGMA = 0.55


@dataclass(frozen=True)
class EstimatorConfig:
    """
    Estimator settings (one per driver; validated on construction).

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
    :param albedo_scale_sigma: ML: prior 1σ of the fitted scale on the predicted albedo
        currents (:data:`ALBEDO_SCALE_SIGMA`); 0 = no scale (the prediction is taken as it is).
    :param convergence_sigma: ML: the last Gauss–Newton step must be below this fraction
        of the estimate's own 1σ uncertainty (a converged iterate is far closer to the
        optimum than the statistical error). The Kelly threshold is a kink of the model (the
        slope jumps by a / sin θ_th); an optimum on it makes Gauss–Newton oscillate with a
        tiny amplitude, which this relative test accepts.
    """

    cells: CellParams
    method: str = 'ml'
    weighting: str = 'binary'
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
    albedo_scale_sigma: float = 0.0
    _kernel_rows: FloatArray = field(init=False, repr=False)
    _kernel_params: FloatArray = field(init=False, repr=False)
    _all_usable: BoolArray = field(init=False, repr=False)
    _all_usable_row: BoolArray = field(init=False, repr=False)
    _no_albedo: FloatArray = field(init=False, repr=False)
    _no_albedo_row: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = self.cells.n_cells
        if self.method not in METHODS:
            raise ConfigError('method', f'must be one of {METHODS}, got {self.method!r}')
        if self.weighting not in WEIGHTINGS:
            raise ConfigError('weighting', f'must be one of {WEIGHTINGS}, got {self.weighting!r}')
        if not 0.0 < self.max_incidence_rad <= np.pi / 2:
            raise ConfigError('max_incidence_deg', 'must be in (0, 90]')
        if not (np.isfinite(self.min_current_a) and self.min_current_a >= 0.0):
            raise ConfigError('min_current_a', 'must be finite and >= 0')
        if not (np.isfinite(self.voltage_noise_v) and self.voltage_noise_v > 0.0):
            raise ConfigError('voltage_noise_v', 'must be > 0')
        if not 0.0 <= self.min_conditioning < 1.0:
            raise ConfigError('min_conditioning', 'must be in [0, 1)')
        if self.iterations < 1:
            raise ConfigError('iterations', 'must be >= 1')
        if not 0.0 < self.convergence_sigma:
            raise ConfigError('convergence_sigma', 'must be > 0')
        if not (math.isfinite(self.model_error_a) and self.model_error_a >= 0.0):
            raise ConfigError('model_error_a', 'must be finite and >= 0')
        if not (math.isfinite(self.albedo_scale_sigma) and self.albedo_scale_sigma >= 0.0):
            raise ConfigError('albedo_scale_sigma', 'must be finite and >= 0')
        lo, hi = self.irradiance_scale_range
        if not 0.0 < lo < 1.0 < hi:
            raise ConfigError(
                'irradiance_scale_range',
                f'need 0 < low < 1 < high, got {self.irradiance_scale_range}',
            )
        if not 0 <= self.max_excluded_cells <= n - 3:
            raise ConfigError('max_excluded_cells', f'must be in 0..{n - 3}')
        enabled = (
            np.ones(n, dtype=bool)
            if self.enabled is None
            else np.asarray(self.enabled, dtype=bool)
        )
        if enabled.shape != (n,):
            raise ConfigError(
                'disabled_cells', f'expected {n} enabled flags, got shape {enabled.shape}'
            )
        enabled = enabled.copy()
        enabled.setflags(write=False)
        object.__setattr__(self, 'enabled', enabled)
        a = self.cells.normals_b
        # products n_j n_k for the 6 unique entries of a symmetric 3x3 (xx, xy, xz, yy, yz, zz)
        prod = np.stack(
            [
                a[:, 0] * a[:, 0],
                a[:, 0] * a[:, 1],
                a[:, 0] * a[:, 2],
                a[:, 1] * a[:, 1],
                a[:, 1] * a[:, 2],
                a[:, 2] * a[:, 2],
            ],
            axis=1,
        )
        c = self.cells
        # the kernel's cell table and parameter vector (writable: see kernel.kernel_rows)
        krows = kernel_rows(
            c.normals_b,
            c.sense_resistance_ohm,
            c.i_max_t0_a,
            c.temp_coeff_a_per_c,
            c.kelly_a_a_per_rad,
            enabled,
            prod,
            self.current_noise_a,
        )
        object.__setattr__(self, '_kernel_rows', krows)
        noise2 = float(self.current_noise_a.mean()) ** 2
        # χ² limits by degrees of freedom (none: no test)
        limits = np.array(
            [math.inf] + [float(chi2.isf(RESIDUAL_TEST_P, dof)) for dof in range(1, n + 1)]
        )
        lo, hi = self.irradiance_scale_range
        par = kernel_params(
            method=METHODS.index(self.method),
            sin2=self.weighting == 'sin2',
            t0_c=c.t0_c,
            min_current_a=self.min_current_a,
            kelly_threshold_rad=c.kelly_threshold_rad,
            cos_max_incidence=float(np.cos(self.max_incidence_rad)),
            estimate_irradiance=self.estimate_irradiance,
            iterations=self.iterations,
            max_excluded=self.max_excluded_cells,
            min_conditioning=self.min_conditioning,
            scale_lo=lo,
            scale_hi=hi,
            noise_eff2=noise2 + self.model_error_a**2,
            noise2=noise2,
            convergence_sigma=self.convergence_sigma,
            chi2_limit=limits,
            albedo_scale_sigma=self.albedo_scale_sigma,
        )
        object.__setattr__(self, '_kernel_params', par)
        object.__setattr__(self, '_all_usable', np.ones(n, dtype=bool))
        object.__setattr__(self, '_all_usable_row', np.ones((1, n), dtype=bool))
        object.__setattr__(self, '_no_albedo', np.zeros(n))
        object.__setattr__(self, '_no_albedo_row', np.zeros((1, n)))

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
    albedo_scale: float = math.nan  # the fitted albedo scale (1 where not fitted)


class SunValues(NamedTuple):
    """
    One sample's result as plain Python values.

    What :class:`SunEstimate` holds, built without a numpy array and a dataclass per sample (the
    driver node's per-frame path, :func:`estimate_values`). Invalid: ``sun_b`` is ``None`` and the
    floats are NaN. ``albedo_scale`` is NaN also where the producer does not report it (the
    cell health's fits).
    """

    reason: int  # code into REASONS; OK (0) = valid
    sun_b: tuple[float, float, float] | None  # unit sun vector, body frame
    cells_used: int
    residual_a: float
    sigma_rad: float
    sigma_post_rad: float
    irradiance_scale: float
    albedo_scale: float = math.nan  # the fitted albedo scale (1 where not fitted)


@dataclass(frozen=True)
class SunEstimateBatch:
    """
    Results for N samples. Invalid rows have NaN in ``sun_b``, ``residual_a``, ``sigma_rad``.

    :ivar valid: ``(N,)`` True where a sun vector was found.
    :ivar reason: ``(N,)`` codes into :data:`REASONS`.
    :ivar sun_b: ``(N, 3)`` unit sun vectors in the body frame.
    :ivar used: ``(N, n_cells)`` cells that entered the fit.
    :ivar cells_used: ``(N,)`` number of used cells.
    :ivar residual_a: ``(N,)`` RMS post-fit residual of the method's own model [A].
    :ivar sigma_rad: ``(N,)`` 1σ angular uncertainty (√ of the trace of the tangent-plane
        covariance) from the estimator's information matrix [rad]: the noise-only bound.
    :ivar sigma_post_rad: ``(N,)`` the a-posteriori 1σ: ``sigma_rad`` scaled by
        ``√max((σ_I² + model_error_a²) / σ_I², χ²/dof)`` of the post-fit residuals (χ² against
        σ_I²), so that a fit whose residuals exceed the noise (Earth albedo, calibration
        errors) reports a proportionally larger uncertainty, and no fit less than the residual
        test's per-cell variance (noise plus model error) allows: with few degrees of freedom
        the fit absorbs a systematic error without a residual.
    :ivar irradiance_scale: ``(N,)`` estimated irradiance scale (1 unless estimated).
    :ivar albedo_scale: ``(N,)`` fitted scale of the predicted albedo currents (1 where not
        fitted, NaN where invalid); ``None`` where the producer does not report it.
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
    albedo_scale: FloatArray | None = None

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
            albedo_scale=math.nan if self.albedo_scale is None else float(self.albedo_scale[i]),
        )


_BATCH_LOCK = threading.Lock()


def _float_rows(x: ArrayLike) -> FloatArray:
    """``x`` as a C-contiguous, writable 2-D float64 array (one compiled kernel version)."""
    a = np.ascontiguousarray(np.atleast_2d(np.asarray(x, dtype=np.float64)))
    return a if a.flags.writeable else a.copy()


def estimate_batch(
    cfg: EstimatorConfig,
    *,
    voltage_v: ArrayLike,
    temp_c: ArrayLike,
    usable: ArrayLike | None = None,
    albedo_ratio: ArrayLike | None = None,
    workers: int | None = None,
) -> SunEstimateBatch:
    """
    Estimate N sun vectors from ``(N, n_cells)`` sense voltages [V] and temperatures [°C].

    Rows are independent: the compiled per-frame estimator (:mod:`.kernel`, the same code
    as :func:`estimate_values`) runs over blocks of :data:`BLOCK_ROWS` rows on numba's
    threads, ``workers`` of them (default: numba's thread count, the number of CPUs); a
    batch of one block, or ``workers=1``, runs on the calling thread.

    :param usable: optional ``(N, n_cells)`` mask of readings that passed input screening
        (see :mod:`ipss_ros.core.sun.adc_frame`); NaN readings are treated as unusable anyway.
    :param albedo_ratio: optional ``(N, n_cells)`` or ``(n_cells,)`` (every row) predicted albedo
        irradiance ratio per cell (see the module docstring); ``None`` = no albedo term.
    :raises ValueError: the arrays do not have the shapes above, or ``workers`` < 0.
    """
    v = _float_rows(voltage_v)
    t = _float_rows(temp_c)
    n_cells = cfg.cells.n_cells
    if v.shape != t.shape or v.shape[1] != n_cells:
        raise ValueError(
            f'voltage {v.shape} and temperature {t.shape} must both be (N, {n_cells})'
        )
    if usable is None:
        u = cfg._all_usable_row
    else:
        u = np.ascontiguousarray(np.atleast_2d(np.asarray(usable, dtype=bool)))
        if u.shape != v.shape:
            raise ValueError(f'usable mask {u.shape} must be {v.shape}')
        if not u.flags.writeable:
            u = u.copy()
    if albedo_ratio is None:
        alb = cfg._no_albedo_row
    else:
        alb = _float_rows(albedo_ratio)
        if alb.shape not in (v.shape, (1, n_cells)):
            raise ValueError(f'albedo_ratio {alb.shape} must be {v.shape} or (1, {n_cells})')
    if workers is not None and workers < 0:
        raise ValueError(f'workers must be >= 0, got {workers}')
    n = v.shape[0]
    reason = np.empty(n, dtype=np.int8)
    sun_b = np.empty((n, 3))
    used = np.empty((n, n_cells), dtype=bool)
    cells_used = np.empty(n, dtype=np.int64)
    residual_a = np.empty(n)
    sigma_rad = np.empty(n)
    sigma_post_rad = np.empty(n)
    scale = np.empty(n)
    alb_scale = np.empty(n)
    if n <= BLOCK_ROWS or workers == 1:
        estimate_serial(
            v,
            t,
            u,
            alb,
            cfg._kernel_rows,
            cfg._kernel_params,
            reason,
            sun_b,
            used,
            cells_used,
            residual_a,
            sigma_rad,
            sigma_post_rad,
            scale,
            alb_scale,
        )
        return _batch_result(
            reason,
            sun_b,
            used,
            cells_used,
            residual_a,
            sigma_rad,
            sigma_post_rad,
            scale,
            alb_scale,
        )
    # one batch at a time: numba's fallback thread pool (workqueue, where neither TBB nor
    # OpenMP is installed) must not be entered from two threads at once
    with _BATCH_LOCK:
        threads = numba.get_num_threads()
        if workers:
            numba.set_num_threads(min(workers, numba.config.NUMBA_NUM_THREADS))
        try:
            estimate_many(
                v,
                t,
                u,
                alb,
                cfg._kernel_rows,
                cfg._kernel_params,
                BLOCK_ROWS,
                reason,
                sun_b,
                used,
                cells_used,
                residual_a,
                sigma_rad,
                sigma_post_rad,
                scale,
                alb_scale,
            )
        finally:
            numba.set_num_threads(threads)
    return _batch_result(
        reason, sun_b, used, cells_used, residual_a, sigma_rad, sigma_post_rad, scale, alb_scale
    )


def _batch_result(
    reason: NDArray[np.int8],
    sun_b: FloatArray,
    used: BoolArray,
    cells_used: NDArray[np.int64],
    residual_a: FloatArray,
    sigma_rad: FloatArray,
    sigma_post_rad: FloatArray,
    scale: FloatArray,
    alb_scale: FloatArray,
) -> SunEstimateBatch:
    return SunEstimateBatch(
        valid=reason == OK,
        reason=reason,
        sun_b=sun_b,
        used=used,
        cells_used=cells_used,
        residual_a=residual_a,
        sigma_rad=sigma_rad,
        sigma_post_rad=sigma_post_rad,
        irradiance_scale=scale,
        albedo_scale=alb_scale,
    )


def estimate(
    cfg: EstimatorConfig,
    *,
    voltage_v: ArrayLike,
    temp_c: ArrayLike,
    usable: ArrayLike | None = None,
    albedo_ratio: ArrayLike | None = None,
) -> SunEstimate:
    """
    Estimate one sun vector from ``(n_cells,)`` voltages [V] and temperatures [°C].

    The per-frame path (the kernel :func:`estimate_values` runs) on arrays, with a
    :class:`SunEstimate`; the same numbers as the row of :func:`estimate_batch`.

    :param usable: optional ``(n_cells,)`` screening mask (see :func:`estimate_batch`).
    :param albedo_ratio: optional ``(n_cells,)`` predicted albedo irradiance ratio per cell.
    :raises ValueError: an array does not hold ``n_cells`` values.
    """
    v = np.array(voltage_v, dtype=np.float64).reshape(-1)
    t = np.array(temp_c, dtype=np.float64).reshape(-1)
    n = cfg.cells.n_cells
    if v.shape != (n,) or t.shape != (n,):
        raise ValueError(f'voltage {v.shape} and temperature {t.shape} must both be ({n},)')
    if usable is None:
        u = cfg._all_usable
    else:
        u = np.array(usable, dtype=bool).reshape(-1)
        if u.shape != (n,):
            raise ValueError(f'usable mask {u.shape} must be ({n},)')
    if albedo_ratio is None:
        alb = cfg._no_albedo
    else:
        alb = np.array(albedo_ratio, dtype=np.float64).reshape(-1)
        if alb.shape != (n,):
            raise ValueError(f'albedo_ratio {alb.shape} must be ({n},)')
    code, n_used, sx, sy, sz, residual, sigma, sigma_post, k, a = estimate_one_full(
        v, t, u, alb, cfg._kernel_rows, cfg._kernel_params
    )
    if code != OK:
        return _INVALID_ESTIMATE[code]
    return SunEstimate(
        valid=True,
        reason=REASONS[OK],
        sun_b=np.array((sx, sy, sz)),
        cells_used=n_used,
        residual_a=residual,
        sigma_rad=sigma,
        sigma_post_rad=sigma_post,
        irradiance_scale=k,
        albedo_scale=a,
    )


def estimate_values(
    cfg: EstimatorConfig,
    *,
    voltage_v: Sequence[float],
    temp_c: Sequence[float],
    usable: Sequence[bool] | None = None,
    albedo_ratio: Sequence[float] | None = None,
) -> SunValues:
    """
    Estimate one sun vector from ``n_cells`` voltages [V] and temperatures [°C] (Python floats).

    The per-frame path of the driver node (paper eqs. 6–10): the compiled per-frame
    estimator of :mod:`.kernel` (on 16 values numpy's per-call overhead would be far
    larger than the arithmetic), the same code :func:`estimate_batch` runs on every row.
    :func:`estimate` is the same on arrays, with a :class:`SunEstimate`.

    :param voltage_v: sense voltages [V], cell order (e.g. from
        :func:`ipss_ros.core.sun.adc_frame.check_lengths_one`).
    :param temp_c: cell temperatures [°C], cell order.
    :param usable: optional per-cell screening result; NaN/Inf readings and disabled cells
        are unusable anyway.
    :param albedo_ratio: optional predicted albedo irradiance ratio per cell (module docstring).
    :raises ValueError: a sequence does not hold ``n_cells`` values.
    """
    n = cfg.cells.n_cells
    if (
        len(voltage_v) != n
        or len(temp_c) != n
        or (usable is not None and len(usable) != n)
        or (albedo_ratio is not None and len(albedo_ratio) != n)
    ):
        raise ValueError(
            f'voltage ({len(voltage_v)}), temperature ({len(temp_c)}), usable and albedo_ratio '
            'must all '
            f'hold {n} values'
        )
    u = cfg._all_usable if usable is None else np.array(usable, dtype=bool)
    alb = cfg._no_albedo if albedo_ratio is None else np.array(albedo_ratio, dtype=np.float64)
    code, n_used, sx, sy, sz, residual, sigma, sigma_post, k, a = estimate_one_full(
        np.array(voltage_v, dtype=np.float64),
        np.array(temp_c, dtype=np.float64),
        u,
        alb,
        cfg._kernel_rows,
        cfg._kernel_params,
    )
    if code != OK:
        return _INVALID_VALUES[code]
    return SunValues(OK, (sx, sy, sz), n_used, residual, sigma, sigma_post, k, a)


#: The invalid results by reason code (immutable, shared).
_INVALID_VALUES = tuple(
    SunValues(code, None, 0, math.nan, math.nan, math.nan, math.nan)
    for code in range(len(REASONS))
)
_INVALID_ESTIMATE = tuple(
    SunEstimate(
        valid=False,
        reason=REASONS[code],
        sun_b=None,
        cells_used=0,
        residual_a=math.nan,
        sigma_rad=math.nan,
        sigma_post_rad=math.nan,
        irradiance_scale=math.nan,
    )
    for code in range(len(REASONS))
)


def warm_up(cfg: EstimatorConfig, *, batch: bool = False) -> None:
    """
    Run the per-frame kernel once on a dark frame, so that it is loaded.

    (or, the first time on a machine, compiled: a few seconds) before real frames arrive.

    :param batch: also the batch kernels of :func:`estimate_batch`, serial and parallel (not
        needed by the driver node; loading the parallel one starts numba's thread pool).
    """
    n = cfg.cells.n_cells
    estimate_values(cfg, voltage_v=[0.0] * n, temp_c=[cfg.cells.t0_c] * n)
    if batch:
        for rows in (1, BLOCK_ROWS + 1):
            estimate_batch(
                cfg, voltage_v=np.zeros((rows, n)), temp_c=np.full((rows, n), cfg.cells.t0_c)
            )
