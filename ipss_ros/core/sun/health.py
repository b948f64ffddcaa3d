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
Cell health across frames: fault detection, isolation and recovery (FDI) for the IPSS cells.

The estimator's χ² test (:mod:`ipss_ros.core.sun.estimator`) judges one frame alone: it
excludes at most ``max_excluded_cells`` cells and forgets them at the next frame. A failed
cell (Basilisk's coarse-sun-sensor fault modes: dead, stuck current, stuck at I_max, stuck at
a random value, random every sample) is the *same* cell frame after frame; :class:`CellHealth`
accumulates that evidence and excludes the cell from every later fit, and lets it back in
once it has agreed with the others for long enough (intermittent faults). The per-frame χ²
test stays in place for transients.

One frame (:meth:`CellHealth.step`):

1. **Fit without the failed cells.** The estimator runs with ``usable ∧ ¬excluded``
   (the kernel's ``usable`` input: no second estimator). This fit is the one published.
2. **Reference fit by consensus.** A fit's *disagreements* are the cells (usable, enabled, not
   excluded) that are lit or that the fit says should be, and whose reading is more than
   ``gate_sigma`` off the fit — the dark cells vote as well as the lit ones. When the frame's
   fit has any disagreement, or is ``inconsistent`` / ``not_converged`` (more bad cells than
   the χ² test may exclude), the fit is repeated with every lit cell left out in turn, and,
   while some cell still disagrees, with every pair left out (``search_depth``). The fit with
   the fewest disagreements (then the most cells used, then the smallest residual; the
   frame's own fit first, then the cells with the most evidence left out first) is the frame's
   *reference*. If another fit has fewer disagreements than the frame's own, the frame's own
   is not published (reason ``inconsistent``): a majority of lit cells stuck together can make
   a consistent fit that the remaining cells, lit and dark, contradict. A fit found by the
   search is never published either: a subset chosen after the fact is not a vetted estimate.
3. **Per-cell test against the reference fit.** Every enabled, usable cell — the failed
   ones included — is compared with the model of the fitted direction, the nominal cell
   model of eq. 6 times the fitted irradiance scale:
   ``z_j = (I_j − k·I_model,j(s)) / σ_j`` with ``σ_j² = σ_I,j² + model_error_a²`` (the χ²
   test's per-cell variance). A cell is *informative* in the frame when it is lit or the model
   says it should be (either current ≥ ``min_current_a``). This is the physics of the issue
   in one number: a cell lit while the fit says it faces away, a dead cell where the Sun
   shines, a current above what the fit allows (I_max included) — all give a large ``z``.
   A reading above ``impossible_current_ratio · I_max(T)`` (no season, albedo or calibration
   reaches it) counts as a disagreement even in a frame without any consistent fit.
4. **Evidence.** An informative frame with ``|z| > gate_sigma`` adds 1 to the cell's evidence;
   a *tested* agreement — ``|z| ≤ gate_sigma`` where the fit predicts at least
   ``gate_sigma · σ_j`` — removes ``evidence_decay`` (floored at 0, capped at ``max_evidence``).
   A cell in the shade that reads nothing agrees trivially and says nothing of its health (a
   cell stuck at a low value would otherwise earn back in the shade what it lost in the Sun). A
   healthy cell whose evidence reaches ``fail_evidence`` is declared **failed** and excluded
   from the next frame on (at most ``max_failed`` cells; beyond that the cells with the most
   evidence keep the places).
5. **Recovery.** A failed cell that agrees in ``recover_frames`` consecutive tested frames
   (untested ones neither count nor break the run) *and* over a Sun motion of at least
   ``recover_sun_motion_rad`` since the run of agreement began is declared **healthy** again
   (evidence reset to 0). A disagreement restarts the run. The Sun-motion condition is the
   "constant reading while the Sun moves" check: a stuck reading may match the model while
   the true current crosses its value, never over a 20° motion of the Sun.

Thresholds (defaults, :class:`HealthConfig`): the gate of 8 σ (≈ 31 mA at 5 mV / 2 Ω with the 3 mA
model error, 18 % of I_max) is above what Earth albedo puts on the cells the driver keeps and above
the Table-2 calibration spread, so a healthy cell rarely disagrees; 10 net disagreements declare a
cell failed, which a stuck cell collects within ~10–30 frames of random Sun directions, and which
the rare spurious disagreements of a healthy cell (a frame whose reference fit is itself off) do
not reach, since every agreeing frame removes 0.5 of it. Limits: a fault is seen only where it
moves the cell's current by more than the gate (a dead cell in the shade, a cell stuck near its
true current are not detected until they are); with fewer than three healthy cells lit no fit can
tell the faulty ones from the healthy ones (``bench/bench_fdi.py`` shows such rows). The figures
are measured by ``bench/bench_fdi.py`` (detection latency, false exclusions in a fault-free day
with albedo and Table-2 errors).

The same object serves the driver node frame by frame and the batch path
(:func:`estimate_sequence`, a sequential pass over a recorded sequence), so both give the
same numbers. Core code: no logging; the node logs every :class:`CellChange`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import math
from typing import NamedTuple

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sun.estimator import (
    _INVALID_VALUES,
    EstimatorConfig,
    SunEstimateBatch,
    SunValues,
)
from ipss_ros.core.sun.kernel import (
    _jit,
    estimate_one,
    INCONSISTENT,
    NOT_CONVERGED,
    OK,
    P_KELLY_TH,
    P_MIN_CURRENT,
    P_T0,
)
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Cell states (:attr:`CellHealth.state`): no evidence, some evidence (still used), failed
#: (excluded).
HEALTHY, SUSPECT, FAILED = 0, 1, 2
STATES = ('healthy', 'suspect', 'failed')


@dataclass(frozen=True)
class HealthConfig:
    """
    Thresholds of the cross-frame cell health (see the module docstring for their rationale).

    :param gate_sigma: a cell disagrees with the reference fit when ``|z| > gate_sigma``.
    :param fail_evidence: evidence at which a cell is declared failed.
    :param evidence_decay: evidence removed by an agreeing informative frame.
    :param max_evidence: cap of the evidence.
    :param recover_frames: consecutive tested agreeing frames before a failed cell is
        declared healthy again.
    :param recover_sun_motion_rad: the fitted Sun must also have moved this far during that run.
    :param max_failed: most cells excluded at once.
    :param search_depth: cells (0, 1 or 2) left out on top of the failed ones when the frame's
        fit is inconsistent, to find a reference fit.
    :param impossible_current_ratio: a reading above this times ``I_max(T)`` disagrees in any
        frame.
    """

    gate_sigma: float = 8.0
    fail_evidence: float = 10.0
    evidence_decay: float = 0.5
    max_evidence: float = 30.0
    recover_frames: int = 100
    recover_sun_motion_rad: float = float(np.radians(20.0))
    max_failed: int = 6
    search_depth: int = 2
    impossible_current_ratio: float = 1.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gate_sigma) and self.gate_sigma > 0.0):
            raise ConfigError('fdi_gate_sigma', f'must be > 0, got {self.gate_sigma}')
        if not (math.isfinite(self.fail_evidence) and self.fail_evidence >= 1.0):
            raise ConfigError('fdi_fail_evidence', f'must be >= 1, got {self.fail_evidence}')
        if not (math.isfinite(self.evidence_decay) and self.evidence_decay >= 0.0):
            raise ConfigError('fdi_evidence_decay', f'must be >= 0, got {self.evidence_decay}')
        if not self.max_evidence >= self.fail_evidence:
            raise ConfigError(
                'fdi_max_evidence',
                f'must be >= fdi_fail_evidence ({self.fail_evidence}), got {self.max_evidence}',
            )
        if self.recover_frames < 1:
            raise ConfigError('fdi_recover_frames', f'must be >= 1, got {self.recover_frames}')
        if not 0.0 <= self.recover_sun_motion_rad <= math.pi:
            raise ConfigError('fdi_recover_sun_motion_deg', 'must be in [0, 180] deg')
        if self.max_failed < 0:
            raise ConfigError('fdi_max_failed', f'must be >= 0, got {self.max_failed}')
        if self.search_depth not in (0, 1, 2):
            raise ConfigError('fdi_search_depth', f'must be 0, 1 or 2, got {self.search_depth}')
        if not self.impossible_current_ratio > 1.0:
            raise ConfigError(
                'fdi_impossible_current_ratio', f'must be > 1, got {self.impossible_current_ratio}'
            )

    def vector(self) -> FloatArray:
        """Return the parameter vector of the compiled update (positions ``H_*``)."""
        return np.array(
            [
                self.gate_sigma,
                self.fail_evidence,
                self.evidence_decay,
                self.max_evidence,
                self.recover_frames,
                math.cos(self.recover_sun_motion_rad),
                self.max_failed,
                self.search_depth,
                self.impossible_current_ratio,
            ],
            dtype=np.float64,
        )


class CellChange(NamedTuple):
    """One change of a cell's failed/healthy state (what the node logs)."""

    cell: int
    failed: bool  # True: declared failed (now excluded); False: declared healthy again
    evidence: float  # evidence at the change (before the reset of a recovery)
    z: float  # the cell's normalised residual in that frame (NaN: no reference fit)


class FrameHealth(NamedTuple):
    """One frame's outcome: the published estimate and the state changes it caused."""

    result: SunValues  # the fit without the failed cells (what the driver publishes)
    changes: tuple[CellChange, ...]
    reference: bool  # a consistent reference fit was found (published or by the search)


#: Positions in the health parameter vector (:meth:`HealthConfig.vector`).
(
    H_GATE,
    H_FAIL,
    H_DECAY,
    H_MAX_EVIDENCE,
    H_RECOVER_FRAMES,
    H_COS_RECOVER_MOTION,
    H_MAX_FAILED,
    H_SEARCH_DEPTH,
    H_IMPOSSIBLE,
) = range(9)


@_jit
def _model_current_a(
    rows: FloatArray, par: FloatArray, j: int, sx: float, sy: float, sz: float, temp_c: float
) -> float:
    """
    Eq. 6 for cell ``j`` of the kernel's cell table and the direction ``s`` (scale 1) [A].

    The kernel's cell table and the kernel's model (:func:`ipss_ros.core.sun.kernel._fit`
    evaluates the same expression); :func:`ipss_ros.core.sun.cell_model.photocurrent_a` is
    the numpy form it is tested against.
    """
    c = rows[j, 0] * sx + rows[j, 1] * sy + rows[j, 2] * sz
    c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
    imax = rows[j, 4] - rows[j, 5] * (temp_c - par[P_T0])
    th = par[P_KELLY_TH]
    theta = math.acos(c)
    current = imax * c - (rows[j, 6] * (theta - th) if theta > th else 0.0)
    return current if current > 0.0 else 0.0


@_jit
def _albedo_current_a(
    rows: FloatArray, par: FloatArray, j: int, ratio: float, temp_c: float
) -> float:
    """
    Return the known albedo current of cell ``j`` [A].

    The predicted albedo irradiance ratio × I_max(T), as the kernel's ``_screen`` adds it to the
    model (0 without albedo aiding).
    """
    return ratio * (rows[j, 4] - rows[j, 5] * (temp_c - par[P_T0])) if ratio != 0.0 else 0.0


@_jit
def _disagreements(
    v: FloatArray,
    t: FloatArray,
    usable: BoolArray,
    albedo: FloatArray,
    excluded: BoolArray,
    rows: FloatArray,
    par: FloatArray,
    hpar: FloatArray,
    sigma_a: FloatArray,
    sx: float,
    sy: float,
    sz: float,
    k: float,
) -> int:
    """
    Count the cells whose reading is more than the gate off the fit ``(s, k)``.

    Counted: the usable, enabled, not excluded, informative cells.

    The consensus measure of a fit: the dark cells vote as well as the lit ones, so a fit
    that a majority of stuck lit cells would make consistent is outvoted by the healthy cells
    it predicts lit while they read nothing (and by the healthy lit cells it contradicts).
    """
    n = rows.shape[0]
    min_current = par[P_MIN_CURRENT]
    count = 0
    for j in range(n):
        if excluded[j] or not (
            usable[j] and rows[j, 7] != 0.0 and math.isfinite(v[j]) and math.isfinite(t[j])
        ):
            continue
        current = v[j] / rows[j, 3]
        model = k * _model_current_a(rows, par, j, sx, sy, sz, t[j]) + _albedo_current_a(
            rows, par, j, albedo[j], t[j]
        )
        if (current >= min_current or model >= min_current) and abs(current - model) > hpar[
            H_GATE
        ] * sigma_a[j]:
            count += 1
    return count


@_jit
def _health_frame(
    v: FloatArray,
    t: FloatArray,
    usable: BoolArray,
    albedo: FloatArray,
    rows: FloatArray,
    par: FloatArray,
    hpar: FloatArray,
    sigma_a: FloatArray,
    excluded: BoolArray,
    evidence: FloatArray,
    agree_run: NDArray[np.int64],
    run_start: FloatArray,
    z: FloatArray,
    changes: FloatArray,
) -> tuple[int, int, float, float, float, float, float, float, float, bool, int]:
    """
    One frame of :class:`CellHealth` (steps 1–5 of the module docstring), in place.

    Updates ``excluded``, ``evidence``, ``agree_run``, ``run_start`` (per-cell Sun direction at
    the start of a failed cell's agreement run) and ``z``; writes each state change as a row
    ``(cell, failed 1/0, evidence, z)`` of ``changes``. Returns the published fit (as
    :func:`~ipss_ros.core.sun.kernel.estimate_one`), whether a reference fit was found, and
    the number of changes.
    """
    n = rows.shape[0]
    min_current = par[P_MIN_CURRENT]
    mask = np.empty(n, dtype=np.bool_)
    for j in range(n):
        mask[j] = usable[j] and not excluded[j]
    out = estimate_one(v, t, mask, albedo, rows, par)
    code = out[0]
    found = code == OK
    sx, sy, sz, k = out[2], out[3], out[4], out[8]
    base_d = (
        _disagreements(v, t, usable, albedo, excluded, rows, par, hpar, sigma_a, sx, sy, sz, k)
        if found
        else n + 1
    )
    published = found
    if (base_d > 0 and (found or code == INCONSISTENT or code == NOT_CONVERGED)) and hpar[
        H_SEARCH_DEPTH
    ] > 0:
        # the reference fit: the fit that the fewest cells disagree with, over the published
        # one and those with one, then two more lit cells left out
        lit = np.empty(n, dtype=np.int64)
        n_lit = 0
        for j in range(n):
            if (
                mask[j]
                and rows[j, 7] != 0.0
                and math.isfinite(v[j])
                and math.isfinite(t[j])
                and v[j] / rows[j, 3] >= min_current
            ):
                lit[n_lit] = j
                n_lit += 1
        order = lit[:n_lit][np.argsort(-evidence[lit[:n_lit]], kind='mergesort')]
        best_d = base_d
        best_used = out[1] if found else -1
        best_res = out[5] if found else math.inf
        depth_max = int(hpar[H_SEARCH_DEPTH])
        for depth in range(1, depth_max + 1):
            if best_d == 0 or n_lit < 4 or n_lit - depth < 3:
                break
            for i_a in range(n_lit):
                # depth 1: one pass with no second cell (i_b = -1); depth 2: every i_b after i_a
                b_lo, b_hi = (-1, 0) if depth == 1 else (i_a + 1, n_lit)
                for i_b in range(b_lo, b_hi):
                    mask[order[i_a]] = False
                    if i_b >= 0:
                        mask[order[i_b]] = False
                    r = estimate_one(v, t, mask, albedo, rows, par)
                    mask[order[i_a]] = True
                    if i_b >= 0:
                        mask[order[i_b]] = True
                    if r[0] != OK:
                        continue
                    d = _disagreements(
                        v,
                        t,
                        usable,
                        albedo,
                        excluded,
                        rows,
                        par,
                        hpar,
                        sigma_a,
                        r[2],
                        r[3],
                        r[4],
                        r[8],
                    )
                    if d < best_d or (
                        d == best_d
                        and (r[1] > best_used or (r[1] == best_used and r[5] < best_res))
                    ):
                        if d < base_d:
                            # another fit agrees with more cells: the frame's fit is not trusted
                            published = False
                        best_d, best_used, best_res = d, r[1], r[5]
                        sx, sy, sz, k = r[2], r[3], r[4], r[8]
                        found = True
    if found and not published and code == OK:
        nan = math.nan
        out = (INCONSISTENT, 0, nan, nan, nan, nan, nan, nan, nan)
    gate = hpar[H_GATE]
    decay = hpar[H_DECAY]
    cap = hpar[H_MAX_EVIDENCE]
    n_changes = 0
    n_excluded = 0
    for j in range(n):
        z[j] = math.nan
        if excluded[j]:
            n_excluded += 1
        ok = usable[j] and rows[j, 7] != 0.0 and math.isfinite(v[j]) and math.isfinite(t[j])
        if not ok:
            continue
        current = v[j] / rows[j, 3]
        imax = rows[j, 4] - rows[j, 5] * (t[j] - par[P_T0])
        disagree = current > hpar[H_IMPOSSIBLE] * imax
        # an agreement that says something: the fit predicts a current the gate tells from 0
        tested = False
        if found:
            model = k * _model_current_a(rows, par, j, sx, sy, sz, t[j]) + _albedo_current_a(
                rows, par, j, albedo[j], t[j]
            )
            z[j] = (current - model) / sigma_a[j]
            if (current >= min_current or model >= min_current) and abs(z[j]) > gate:
                disagree = True
            tested = not disagree and model >= gate * sigma_a[j]
        if disagree:
            evidence[j] = evidence[j] + 1.0 if evidence[j] + 1.0 < cap else cap
            agree_run[j] = 0
            continue
        if not tested:
            continue
        evidence[j] = evidence[j] - decay if evidence[j] - decay > 0.0 else 0.0
        if not excluded[j]:
            continue
        # recovery of a failed cell: consecutive tested agreement over enough Sun motion
        if agree_run[j] == 0:
            run_start[j, 0], run_start[j, 1], run_start[j, 2] = sx, sy, sz
        agree_run[j] += 1
        cos_moved = run_start[j, 0] * sx + run_start[j, 1] * sy + run_start[j, 2] * sz
        if agree_run[j] >= hpar[H_RECOVER_FRAMES] and cos_moved <= hpar[H_COS_RECOVER_MOTION]:
            (
                changes[n_changes, 0],
                changes[n_changes, 1],
                changes[n_changes, 2],
                changes[n_changes, 3],
            ) = (j, 0.0, evidence[j], z[j])
            n_changes += 1
            excluded[j] = False
            evidence[j] = 0.0
            agree_run[j] = 0
            n_excluded -= 1
    # new failures, the most evidence first, within max_failed
    while n_excluded < hpar[H_MAX_FAILED]:
        worst = -1
        for j in range(n):
            if (
                not excluded[j]
                and evidence[j] >= hpar[H_FAIL]
                and (worst < 0 or evidence[j] > evidence[worst])
            ):
                worst = j
        if worst < 0:
            break
        excluded[worst] = True
        agree_run[worst] = 0
        (
            changes[n_changes, 0],
            changes[n_changes, 1],
            changes[n_changes, 2],
            changes[n_changes, 3],
        ) = (worst, 1.0, evidence[worst], z[worst])
        n_changes += 1
        n_excluded += 1
    return out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8], found, n_changes


@_jit
def _health_many(
    v: FloatArray,
    t: FloatArray,
    usable: BoolArray,
    albedo: FloatArray,
    rows: FloatArray,
    par: FloatArray,
    hpar: FloatArray,
    sigma_a: FloatArray,
    excluded: BoolArray,
    evidence: FloatArray,
    agree_run: NDArray[np.int64],
    run_start: FloatArray,
    reason: NDArray[np.int8],
    sun_b: FloatArray,
    cells_used: NDArray[np.int64],
    residual_a: FloatArray,
    sigma_rad: FloatArray,
    sigma_post_rad: FloatArray,
    scale: FloatArray,
    excluded_out: BoolArray,
    evidence_out: FloatArray,
    z_out: FloatArray,
) -> None:
    """
    :func:`_health_frame` over the rows of ``v`` in order.

    (``usable``, ``albedo`` ``(N, n)`` or ``(1, n)``).
    """
    n = rows.shape[0]
    changes = np.empty((n, 4))
    per_row = usable.shape[0] == v.shape[0]
    albedo_per_row = albedo.shape[0] == v.shape[0]
    for i in range(v.shape[0]):
        for j in range(n):
            excluded_out[i, j] = excluded[j]
        out = _health_frame(
            v[i],
            t[i],
            usable[i] if per_row else usable[0],
            albedo[i] if albedo_per_row else albedo[0],
            rows,
            par,
            hpar,
            sigma_a,
            excluded,
            evidence,
            agree_run,
            run_start,
            z_out[i],
            changes,
        )
        reason[i] = out[0]
        cells_used[i] = out[1]
        sun_b[i, 0], sun_b[i, 1], sun_b[i, 2] = out[2], out[3], out[4]
        residual_a[i], sigma_rad[i], sigma_post_rad[i], scale[i] = out[5], out[6], out[7], out[8]
        for j in range(n):
            evidence_out[i, j] = evidence[j]


class CellHealth:
    """
    Cross-frame health of the cells of one sensor (mutable state; see the module docstring).

    :param est: the estimator configuration the fits use (its ``enabled`` cells are judged).
    :param cfg: the thresholds.
    """

    def __init__(self, est: EstimatorConfig, cfg: HealthConfig | None = None) -> None:
        self.est = est
        self.cfg = cfg if cfg is not None else HealthConfig()
        n = est.cells.n_cells
        self._n = n
        self._sigma_a = np.ascontiguousarray(
            np.sqrt(est.current_noise_a**2 + est.model_error_a**2), dtype=np.float64
        )
        self._hpar = self.cfg.vector()
        self._rows = est._kernel_rows
        self._par = est._kernel_params
        self._all_usable = np.ones(n, dtype=bool)
        self._no_albedo = np.zeros(n)
        self._changes = np.empty((n, 4))
        self.evidence = np.zeros(n)
        self.excluded = np.zeros(n, dtype=bool)
        self.agree_run = np.zeros(n, dtype=np.int64)
        self._run_start = np.zeros((n, 3))
        self.last_z = np.full(n, np.nan)
        self.frames = 0
        self.changes_total = 0

    @property
    def state(self) -> NDArray[np.int8]:
        """Per-cell state codes into :data:`STATES`."""
        s = np.where(self.evidence > 0.0, SUSPECT, HEALTHY).astype(np.int8)
        s[self.excluded] = FAILED
        return s

    @property
    def excluded_cells(self) -> tuple[int, ...]:
        """Return the cells excluded now (0-based)."""
        return tuple(int(i) for i in np.flatnonzero(self.excluded))

    def reset(self) -> None:
        """Forget every cell's history (all healthy)."""
        self.evidence[:] = 0.0
        self.excluded[:] = False
        self.agree_run[:] = 0
        self.last_z[:] = np.nan

    def step(
        self,
        *,
        voltage_v: Sequence[float] | ArrayLike,
        temp_c: Sequence[float] | ArrayLike,
        usable: Sequence[bool] | ArrayLike | None = None,
        albedo_ratio: Sequence[float] | ArrayLike | None = None,
    ) -> FrameHealth:
        """
        Estimate one frame without the failed cells and update every cell's health.

        :param voltage_v: ``n_cells`` sense voltages [V], cell order.
        :param temp_c: ``n_cells`` temperatures [°C].
        :param usable: per-cell screening result (``None``: every reading passed).
        :param albedo_ratio: per-cell predicted albedo irradiance ratio, as
            :func:`~ipss_ros.core.sun.estimator.estimate_values` takes it (``None``: no albedo
            term).
        :raises ValueError: a sequence does not hold ``n_cells`` values.
        """
        n = self._n
        v = np.array(voltage_v, dtype=np.float64).reshape(-1)
        t = np.array(temp_c, dtype=np.float64).reshape(-1)
        if v.shape != (n,) or t.shape != (n,):
            raise ValueError(f'voltage {v.shape} and temperature {t.shape} must both be ({n},)')
        u = self._all_usable if usable is None else np.array(usable, dtype=bool).reshape(-1)
        if u.shape != (n,):
            raise ValueError(f'usable mask {u.shape} must be ({n},)')
        a = (
            self._no_albedo
            if albedo_ratio is None
            else np.array(albedo_ratio, dtype=np.float64).reshape(-1)
        )
        if a.shape != (n,):
            raise ValueError(f'albedo ratio {a.shape} must be ({n},)')
        self.frames += 1
        code, n_used, sx, sy, sz, residual, sigma, sigma_post, k, found, n_changes = _health_frame(
            v,
            t,
            u,
            a,
            self._rows,
            self._par,
            self._hpar,
            self._sigma_a,
            self.excluded,
            self.evidence,
            self.agree_run,
            self._run_start,
            self.last_z,
            self._changes,
        )
        result = (
            SunValues(OK, (sx, sy, sz), n_used, residual, sigma, sigma_post, k)
            if code == OK
            else _INVALID_VALUES[code]
        )
        if not n_changes:
            return FrameHealth(result, (), found)
        self.changes_total += n_changes
        ch = self._changes
        changes = tuple(
            CellChange(int(ch[i, 0]), bool(ch[i, 1]), float(ch[i, 2]), float(ch[i, 3]))
            for i in range(n_changes)
        )
        return FrameHealth(result, changes, found)


def warm_up(health: CellHealth) -> None:
    """Load (the first time on a machine: compile) the per-frame health kernel on a dark frame."""
    n = health.est.cells.n_cells
    saved = (
        health.evidence.copy(),
        health.excluded.copy(),
        health.agree_run.copy(),
        health.frames,
    )
    health.step(voltage_v=np.zeros(n), temp_c=np.full(n, health.est.cells.t0_c))
    health.evidence[:], health.excluded[:], health.agree_run[:] = saved[0], saved[1], saved[2]
    health.frames = saved[3]


@dataclass(frozen=True)
class HealthSequence:
    """
    :func:`estimate_sequence`'s result: the estimates of N frames and the health after each.

    :ivar estimates: the published fits (as :func:`~ipss_ros.core.sun.estimator.estimate_batch`
        returns them; ``used`` is not filled: all False).
    :ivar excluded: ``(N, n_cells)`` cells excluded in the fit of each frame.
    :ivar evidence: ``(N, n_cells)`` evidence after each frame.
    :ivar changes: ``(frame index, change)`` for every state change.
    """

    estimates: SunEstimateBatch
    excluded: BoolArray
    evidence: FloatArray
    changes: tuple[tuple[int, CellChange], ...]


def estimate_sequence(
    est: EstimatorConfig,
    *,
    voltage_v: ArrayLike,
    temp_c: ArrayLike,
    usable: ArrayLike | None = None,
    albedo_ratio: ArrayLike | None = None,
    cfg: HealthConfig | None = None,
    health: CellHealth | None = None,
) -> HealthSequence:
    """
    Return the batch path of the driver with cell health.

    :meth:`CellHealth.step` over N frames in order.

    Frames depend on each other through the health state, so this is a sequential pass
    (compiled: the node's per-frame kernel, frame after frame; the same numbers as a driver
    fed the same frames).

    :param voltage_v: ``(N, n_cells)`` [V]; ``temp_c``: ``(N, n_cells)`` [°C].
    :param usable: optional ``(N, n_cells)`` screening mask.
    :param albedo_ratio: optional ``(N, n_cells)`` predicted albedo irradiance ratios.
    :param health: continue from this state, which is updated (default: a new one with ``cfg``).
    :raises ValueError: the arrays do not have the shapes above.
    """
    # writable C-contiguous copies: one type signature, so one compiled (and cached) version
    v = np.array(np.atleast_2d(np.asarray(voltage_v, dtype=np.float64)), order='C')
    t = np.array(np.atleast_2d(np.asarray(temp_c, dtype=np.float64)), order='C')
    n_cells = est.cells.n_cells
    if v.shape != t.shape or v.shape[1] != n_cells:
        raise ValueError(
            f'voltage {v.shape} and temperature {t.shape} must both be (N, {n_cells})'
        )
    if usable is None:
        u = np.ones((1, n_cells), dtype=bool)
    else:
        u = np.array(np.atleast_2d(np.asarray(usable, dtype=bool)), order='C')
        if u.shape != v.shape:
            raise ValueError(f'usable mask {u.shape} must be {v.shape}')
    if albedo_ratio is None:
        a = np.zeros((1, n_cells))
    else:
        a = np.array(np.atleast_2d(np.asarray(albedo_ratio, dtype=np.float64)), order='C')
        if a.shape != v.shape:
            raise ValueError(f'albedo ratio {a.shape} must be {v.shape}')
    h = health if health is not None else CellHealth(est, cfg)
    n = v.shape[0]
    reason = np.empty(n, dtype=np.int8)
    sun_b = np.empty((n, 3))
    cells_used = np.empty(n, dtype=np.int64)
    residual_a, sigma, sigma_post, scale = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    excluded = np.empty((n, n_cells), dtype=bool)
    evidence = np.empty((n, n_cells))
    z = np.empty((n, n_cells))
    _health_many(
        v,
        t,
        u,
        a,
        h._rows,
        h._par,
        h._hpar,
        h._sigma_a,
        h.excluded,
        h.evidence,
        h.agree_run,
        h._run_start,
        reason,
        sun_b,
        cells_used,
        residual_a,
        sigma,
        sigma_post,
        scale,
        excluded,
        evidence,
        z,
    )
    h.frames += n
    if n:
        h.last_z = z[-1].copy()
    # the state changes: where the exclusion set differs from the next frame's (or the final one)
    after = np.vstack([excluded[1:], h.excluded[None, :]]) if n else excluded
    changes: list[tuple[int, CellChange]] = []
    for i, j in zip(*np.nonzero(after != excluded)):
        changes.append(
            (
                int(i),
                CellChange(
                    int(j),
                    bool(after[i, j]),
                    float(evidence[i, j]) if after[i, j] else 0.0,
                    float(z[i, j]),
                ),
            )
        )
    h.changes_total += len(changes)
    batch = SunEstimateBatch(
        valid=reason == OK,
        reason=reason,
        sun_b=sun_b,
        used=np.zeros((n, n_cells), dtype=bool),
        cells_used=cells_used,
        residual_a=residual_a,
        sigma_rad=sigma,
        sigma_post_rad=sigma_post,
        irradiance_scale=scale,
    )
    return HealthSequence(
        estimates=batch, excluded=excluded, evidence=evidence, changes=tuple(changes)
    )
