"""Cell health across frames: fault detection, isolation and recovery (FDI) for the IPSS cells.

The estimator's χ² test (:mod:`ipss_ros.core.sun.estimator`) judges one frame alone: it
excludes at most ``max_excluded_cells`` cells and forgets them at the next frame. A failed
cell (Basilisk's coarse-sun-sensor fault modes: dead, stuck current, stuck at I_max, stuck at
a random value, random every sample) is the *same* cell frame after frame; :class:`CellHealth`
accumulates that evidence and excludes the cell from every later fit, and lets it back in
once it has agreed with the others for long enough (intermittent faults). The per-frame χ²
test stays in place for transients.

One frame (:meth:`CellHealth.step`):

1. **Fit without the failed cells.** The estimator runs with ``usable ∧ ¬excluded``
   (the kernel's ``usable`` input: no second estimator). This fit is the published one.
2. **Search, for evidence only.** When that fit is ``inconsistent`` or ``not_converged``
   (more bad cells than the χ² test may exclude), the fit is repeated with one, then two
   more lit cells left out (highest evidence first); the consistent fit that keeps the most
   cells (then the smallest residual) is the *reference* fit of the frame. It is never
   published: a subset chosen after the fact is not a vetted estimate.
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
4. **Evidence.** An informative frame with ``|z| > gate_sigma`` adds 1 to the cell's evidence,
   an agreeing one removes ``evidence_decay`` (floored at 0, capped at ``max_evidence``). A
   healthy cell whose evidence reaches ``fail_evidence`` is declared **failed** and excluded
   from the next frame on (at most ``max_failed`` cells; beyond that the cells with the most
   evidence keep the places).
5. **Recovery.** A failed cell that agrees (``|z| ≤ gate_sigma``) in ``recover_frames``
   consecutive informative frames *and* over a Sun motion of at least
   ``recover_sun_motion_rad`` since the run of agreement began is declared **healthy** again
   (evidence reset to 0). A disagreement restarts the run. The Sun-motion condition is the
   "constant reading while the Sun moves" check: a stuck reading may match the model while
   the true current crosses its value, never over a 20° motion of the Sun.

Thresholds (defaults, :class:`HealthConfig`): the gate of 8 σ (≈ 31 mA at 5 mV / 2 Ω with the
3 mA model error, 18 % of I_max) is above what Earth albedo puts on the cells the driver keeps
and above the Table-2 calibration spread, so a healthy cell rarely disagrees; 10 net
disagreements declare a cell failed, which a stuck cell collects within ~10–30 frames of
random Sun directions, and which the rare spurious disagreements of a healthy cell (a frame
whose reference fit is itself off) do not reach, since every agreeing frame removes 0.5 of
it. The figures are measured by ``bench/bench_fdi.py`` (detection latency, false exclusions
in a fault-free day with albedo and Table-2 errors).

The same object serves the driver node frame by frame and the batch path
(:func:`estimate_sequence`, a sequential pass over a recorded sequence), so both give the
same numbers. Core code: no logging; the node logs every :class:`CellChange`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sun.cell_model import i_max_a, photocurrent_a
from ipss_ros.core.sun.estimator import (
    INCONSISTENT,
    NOT_CONVERGED,
    OK,
    EstimatorConfig,
    SunEstimateBatch,
    SunValues,
    estimate_values,
)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Cell states (:attr:`CellHealth.state`): no evidence, some evidence (still used), failed (excluded).
HEALTHY, SUSPECT, FAILED = 0, 1, 2
STATES = ("healthy", "suspect", "failed")


@dataclass(frozen=True)
class HealthConfig:
    """Thresholds of the cross-frame cell health (see the module docstring for their rationale).

    :param gate_sigma: a cell disagrees with the reference fit when ``|z| > gate_sigma``.
    :param fail_evidence: evidence at which a cell is declared failed.
    :param evidence_decay: evidence removed by an agreeing informative frame.
    :param max_evidence: cap of the evidence.
    :param recover_frames: consecutive agreeing informative frames before a failed cell is
        declared healthy again.
    :param recover_sun_motion_rad: the fitted Sun must also have moved this far during that run.
    :param max_failed: most cells excluded at once.
    :param search_depth: cells (0, 1 or 2) left out on top of the failed ones when the frame's
        fit is inconsistent, to find a reference fit.
    :param impossible_current_ratio: a reading above this times ``I_max(T)`` disagrees in any frame.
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
            raise ConfigError("fdi_gate_sigma", f"must be > 0, got {self.gate_sigma}")
        if not (math.isfinite(self.fail_evidence) and self.fail_evidence >= 1.0):
            raise ConfigError("fdi_fail_evidence", f"must be >= 1, got {self.fail_evidence}")
        if not (math.isfinite(self.evidence_decay) and self.evidence_decay >= 0.0):
            raise ConfigError("fdi_evidence_decay", f"must be >= 0, got {self.evidence_decay}")
        if not self.max_evidence >= self.fail_evidence:
            raise ConfigError("fdi_max_evidence", f"must be >= fdi_fail_evidence ({self.fail_evidence}), got {self.max_evidence}")
        if self.recover_frames < 1:
            raise ConfigError("fdi_recover_frames", f"must be >= 1, got {self.recover_frames}")
        if not 0.0 <= self.recover_sun_motion_rad <= math.pi:
            raise ConfigError("fdi_recover_sun_motion_deg", "must be in [0, 180] deg")
        if self.max_failed < 0:
            raise ConfigError("fdi_max_failed", f"must be >= 0, got {self.max_failed}")
        if self.search_depth not in (0, 1, 2):
            raise ConfigError("fdi_search_depth", f"must be 0, 1 or 2, got {self.search_depth}")
        if not self.impossible_current_ratio > 1.0:
            raise ConfigError("fdi_impossible_current_ratio", f"must be > 1, got {self.impossible_current_ratio}")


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


class CellHealth:
    """Cross-frame health of the cells of one sensor (mutable state; see the module docstring).

    :param est: the estimator configuration the fits use (its ``enabled`` cells are judged).
    :param cfg: the thresholds.
    :param n_cells: from ``est``.
    """

    def __init__(self, est: EstimatorConfig, cfg: HealthConfig | None = None) -> None:
        self.est = est
        self.cfg = cfg if cfg is not None else HealthConfig()
        n = est.cells.n_cells
        self._n = n
        self._sigma_a = np.sqrt(est.current_noise_a ** 2 + est.model_error_a ** 2)
        self._enabled = np.asarray(est.enabled, dtype=bool)
        self.evidence = np.zeros(n)
        self.excluded = np.zeros(n, dtype=bool)
        self.agree_run = np.zeros(n, dtype=np.int64)
        self._run_start_sun = np.full((n, 3), np.nan)
        self.last_z = np.full(n, np.nan)
        self.frames = 0
        self.changes_total = 0

    # --- state ---------------------------------------------------------------------------

    @property
    def state(self) -> NDArray[np.int8]:
        """Per-cell state codes into :data:`STATES`."""
        s = np.where(self.evidence > 0.0, SUSPECT, HEALTHY).astype(np.int8)
        s[self.excluded] = FAILED
        return s

    @property
    def excluded_cells(self) -> tuple[int, ...]:
        """The cells excluded now (0-based)."""
        return tuple(int(i) for i in np.flatnonzero(self.excluded))

    def reset(self) -> None:
        """Forget every cell's history (all healthy)."""
        self.evidence[:] = 0.0
        self.excluded[:] = False
        self.agree_run[:] = 0
        self._run_start_sun[:] = np.nan
        self.last_z[:] = np.nan

    # --- one frame -------------------------------------------------------------------------

    def step(self, *, voltage_v: Sequence[float] | ArrayLike, temp_c: Sequence[float] | ArrayLike,
             usable: Sequence[bool] | ArrayLike | None = None) -> FrameHealth:
        """Estimate one frame without the failed cells and update every cell's health.

        :param voltage_v: ``n_cells`` sense voltages [V], cell order.
        :param temp_c: ``n_cells`` temperatures [°C].
        :param usable: per-cell screening result (``None``: every reading passed).
        :raises ValueError: a sequence does not hold ``n_cells`` values.
        """
        n = self._n
        v = np.asarray(voltage_v, dtype=np.float64).reshape(-1)
        t = np.asarray(temp_c, dtype=np.float64).reshape(-1)
        if v.shape != (n,) or t.shape != (n,):
            raise ValueError(f"voltage {v.shape} and temperature {t.shape} must both be ({n},)")
        u = np.ones(n, dtype=bool) if usable is None else np.asarray(usable, dtype=bool).reshape(-1)
        if u.shape != (n,):
            raise ValueError(f"usable mask {u.shape} must be ({n},)")
        self.frames += 1
        est = self.est
        mask = u & ~self.excluded
        result = estimate_values(est, voltage_v=v.tolist(), temp_c=t.tolist(), usable=mask.tolist())
        ref: SunValues | None = result if result.reason == OK else None
        current = v / est.cells.sense_resistance_ohm
        usable_now = u & self._enabled & np.isfinite(current) & np.isfinite(t)
        if ref is None and result.reason in (INCONSISTENT, NOT_CONVERGED) and self.cfg.search_depth > 0:
            ref = self._search(v, t, mask, current)
        t_model = np.where(np.isfinite(t), t, est.cells.t0_c)
        imax = i_max_a(est.cells, t_model)
        disagree = np.zeros(n, dtype=bool)
        informative = np.zeros(n, dtype=bool)
        z = np.full(n, np.nan)
        if ref is not None:
            s = np.asarray(ref.sun_b)
            model = ref.irradiance_scale * photocurrent_a(est.cells, cos_incidence=est.cells.normals_b @ s, temp_c=t_model)
            z = (current - model) / self._sigma_a
            informative = usable_now & ((current >= est.min_current_a) | (model >= est.min_current_a))
            disagree = informative & (np.abs(z) > self.cfg.gate_sigma)
        impossible = usable_now & (current > self.cfg.impossible_current_ratio * imax)
        disagree |= impossible
        informative |= impossible
        self.last_z = z
        changes = self._update(disagree, informative, z, None if ref is None else ref.sun_b)
        return FrameHealth(result, changes, ref is not None)

    def _search(self, v: FloatArray, t: FloatArray, mask: BoolArray, current: FloatArray) -> SunValues | None:
        """A consistent fit with one, then two more lit cells left out (evidence first), or ``None``."""
        est = self.est
        lit = np.flatnonzero(mask & self._enabled & (current >= est.min_current_a))
        if lit.size < 4:
            return None
        order = lit[np.argsort(-self.evidence[lit], kind="stable")]
        vl, tl = v.tolist(), t.tolist()
        best: SunValues | None = None
        for depth in range(1, self.cfg.search_depth + 1):
            if order.size - depth < 3:
                break
            combos = ([(int(a),) for a in order] if depth == 1 else
                      [(int(order[i]), int(order[j])) for i in range(order.size) for j in range(i + 1, order.size)])
            for leave in combos:
                m = mask.copy()
                m[list(leave)] = False
                r = estimate_values(est, voltage_v=vl, temp_c=tl, usable=m.tolist())
                if r.reason != OK:
                    continue
                if best is None or (r.cells_used, -r.residual_a) > (best.cells_used, -best.residual_a):
                    best = r
            if best is not None:
                return best
        return None

    def _update(self, disagree: BoolArray, informative: BoolArray, z: FloatArray,
                sun_b: tuple[float, float, float] | None) -> tuple[CellChange, ...]:
        cfg = self.cfg
        agree = informative & ~disagree
        self.evidence[disagree] = np.minimum(self.evidence[disagree] + 1.0, cfg.max_evidence)
        self.evidence[agree] = np.maximum(self.evidence[agree] - cfg.evidence_decay, 0.0)
        changes: list[CellChange] = []
        # recovery of failed cells: consecutive agreement over enough Sun motion
        failed_idx = np.flatnonzero(self.excluded)
        for j in failed_idx:
            if disagree[j]:
                self.agree_run[j] = 0
                self._run_start_sun[j] = np.nan
            elif agree[j] and sun_b is not None:
                if self.agree_run[j] == 0:
                    self._run_start_sun[j] = sun_b
                self.agree_run[j] += 1
                moved = math.acos(max(-1.0, min(1.0, float(np.dot(self._run_start_sun[j], sun_b)))))
                if self.agree_run[j] >= cfg.recover_frames and moved >= cfg.recover_sun_motion_rad:
                    changes.append(CellChange(int(j), False, float(self.evidence[j]), float(z[j])))
                    self.excluded[j] = False
                    self.evidence[j] = 0.0
                    self.agree_run[j] = 0
                    self._run_start_sun[j] = np.nan
        # new failures, most evidence first, within max_failed
        candidates = np.flatnonzero(~self.excluded & (self.evidence >= cfg.fail_evidence))
        if candidates.size:
            for j in candidates[np.argsort(-self.evidence[candidates], kind="stable")]:
                if int(self.excluded.sum()) >= cfg.max_failed:
                    break
                self.excluded[j] = True
                self.agree_run[j] = 0
                self._run_start_sun[j] = np.nan
                changes.append(CellChange(int(j), True, float(self.evidence[j]), float(z[j])))
        self.changes_total += len(changes)
        return tuple(changes)


@dataclass(frozen=True)
class HealthSequence:
    """:func:`estimate_sequence`'s result: the estimates of N frames and the health after each.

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


def estimate_sequence(est: EstimatorConfig, *, voltage_v: ArrayLike, temp_c: ArrayLike, usable: ArrayLike | None = None,
                      cfg: HealthConfig | None = None, health: CellHealth | None = None) -> HealthSequence:
    """The batch path of the driver with cell health: :meth:`CellHealth.step` over N frames in order.

    Frames depend on each other through the health state, so this is a sequential pass (the
    node's per-frame path, frame after frame: the same numbers as a driver fed the same frames).

    :param voltage_v: ``(N, n_cells)`` [V]; ``temp_c``: ``(N, n_cells)`` [°C].
    :param usable: optional ``(N, n_cells)`` screening mask.
    :param health: continue from this state (default: a new one with ``cfg``).
    :raises ValueError: the arrays do not have the shapes above.
    """
    v = np.atleast_2d(np.asarray(voltage_v, dtype=np.float64))
    t = np.atleast_2d(np.asarray(temp_c, dtype=np.float64))
    n_cells = est.cells.n_cells
    if v.shape != t.shape or v.shape[1] != n_cells:
        raise ValueError(f"voltage {v.shape} and temperature {t.shape} must both be (N, {n_cells})")
    u = None if usable is None else np.atleast_2d(np.asarray(usable, dtype=bool))
    if u is not None and u.shape != v.shape:
        raise ValueError(f"usable mask {u.shape} must be {v.shape}")
    h = health if health is not None else CellHealth(est, cfg)
    n = v.shape[0]
    reason = np.empty(n, dtype=np.int8)
    sun_b = np.full((n, 3), np.nan)
    cells_used = np.zeros(n, dtype=np.int64)
    residual_a = np.full(n, np.nan)
    sigma = np.full(n, np.nan)
    sigma_post = np.full(n, np.nan)
    scale = np.full(n, np.nan)
    excluded = np.empty((n, n_cells), dtype=bool)
    evidence = np.empty((n, n_cells))
    changes: list[tuple[int, CellChange]] = []
    for i in range(n):
        excluded[i] = h.excluded
        fh = h.step(voltage_v=v[i], temp_c=t[i], usable=None if u is None else u[i])
        r = fh.result
        reason[i] = r.reason
        if r.reason == OK:
            sun_b[i] = r.sun_b
            cells_used[i] = r.cells_used
            residual_a[i] = r.residual_a
            sigma[i] = r.sigma_rad
            sigma_post[i] = r.sigma_post_rad
            scale[i] = r.irradiance_scale
        evidence[i] = h.evidence
        changes.extend((i, c) for c in fh.changes)
    batch = SunEstimateBatch(valid=reason == OK, reason=reason, sun_b=sun_b, used=np.zeros((n, n_cells), dtype=bool),
                             cells_used=cells_used, residual_a=residual_a, sigma_rad=sigma, sigma_post_rad=sigma_post,
                             irradiance_scale=scale)
    return HealthSequence(estimates=batch, excluded=excluded, evidence=evidence, changes=tuple(changes))
