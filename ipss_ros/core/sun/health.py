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
   reaches it) counts as a disagreement even in a frame without any consistent fit. In a frame
   without albedo prediction (every ratio 0: the threshold fallback) a reading *above* the
   model disagrees only beyond the gate plus ``albedo_tolerance_ratio · I_max(T)``: the sunlit
   Earth only adds current (up to ~0.2 I_max on the Earth-facing cells of the noon orbit, which
   hovered just at the gate there and were declared failed), and such an excess within the
   tolerance is no tested agreement either. The same test counts the consensus disagreements.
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
6. **The Sun track** (frames with a stamp). In Earth pointing the Sun moves slowly in the body
   frame (at most the orbit rate, 0.065°/s; 0.008°/s in the dawn-dusk orbit), so a cell's
   reading must follow the direction of the previous frames. The published fits feed a
   constant-velocity Kalman filter on the sphere (isotropic tangent-plane covariance of
   angle and rate; rate prior ``track_rate_rad_s``, white angular acceleration
   ``track_accel_rad_s2``); after ``track_confirm_frames`` fits on it the track is
   *confirmed* (random directions never confirm it: every fit leaves the 3σ gate and seeds it
   again). The process noise adapts to the body rates: in each frame that shows no fault (the
   fit OK, publishable and within the gate, every cell agreeing with it, none stepped away
   from the track, two lit cells beyond the fit's parameters) the normalised innovation
   ``d² / (2 P00 + σ²)`` enters a fading mean (weight ``track_adapt_gain``; 1 for a consistent
   track). While that mean is 3 of its own σ above 1 (a run of innovations the constant-rate
   model does not explain, not the fits' noise), the innovation's excess ``d² − (2 P00 + σ²)``
   (the variance a white acceleration of density ``q`` adds in the frame's age,
   ``2 q age³ / 3``) enters a fading mean that is ``q`` (between ``track_accel_rad_s2²`` and
   ``track_accel_max_rad_s2²``; otherwise ``q`` fades back), and this frame's prediction
   already uses it. A tumble thus widens the track instead of being refused; a fit off the
   gate never widens it (a consistent-looking jump stays refused, as a cell stuck within the
   gate of its true current makes it). A confirmed track

   * refuses a fit farther than ``track_gate_sigma`` × √(track variance + fit σ²) from the
     predicted direction (neither published nor a reference), and publishes a fit it
     contradicts by more than twice the fit's σ with half that distance as its σ (the track
     is an independent estimate: the error of such a fit is about that distance);
   * tests every cell's residual to the direct current (eq. 6 times the scale, no albedo term:
     the albedo prediction comes and goes with the attitude aiding, the albedo on the cell
     does not) of the predicted direction against that residual's mean over the last
     ``track_confirm_frames`` fits (calibration and albedo biases are in the mean): beyond
     ``gate_sigma`` · σ_I plus the current the prediction's 3σ motion makes, the cell
     *departed*. A cell that departed in one frame from within half
     that limit (a step; a latch kept while it stays beyond half) is blamed — +1 evidence,
     the frame's fit is not published when the cell is lit — if the fit of the other cells is
     on the track (then it is the frame's reference and updates the track), or if they are
     the majority and the frame's own fit is inconsistent; a cell whose reading stepped by
     more than any body rate up to ``max_rate_rad_s`` explains is blamed in any case. This is
     what outvotes a majority of stuck lit cells: before the onset the track knew the
     direction, and a reading cannot jump while the Sun does not. A cell that drifts away
     gradually is the Sun moving as far as the track can tell; when most cells departed and
     none is blamed, ``track_reacquire_frames`` frames whose fit every cell agrees with
     restart the track there (a slew faster than the track follows: its vectors are lost
     meanwhile, no cell is blamed). No fit on the track for ``track_max_gap_s`` (eclipse, a
     stamp going back) drops it.

   A fit that the per-frame χ² test had to shrink to no redundant cell (as many cells as
   parameters) is not published: nothing shows whether the cells it kept are the right ones.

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
with albedo and Table-2 errors). The track's step test needs a step: a fault that drifts in (or a
slew faster than ``max_rate_rad_s`` right after a confirmed track) is beyond it.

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
    cell_direct_a,
    cell_imax_a,
    estimate_one,
    INCONSISTENT,
    NOT_CONVERGED,
    OK,
    P_EST_K,
    P_KELLY_TH,
    P_MIN_CURRENT,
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
    :param track_confirm_frames: published fits on the Sun track before it tests frames
        (0: no track).
    :param track_rate_rad_s: 1σ of the body-frame Sun rate before the track has measured it
        (total).
    :param track_accel_rad_s2: white angular acceleration of the body-frame Sun direction, the
        track's process noise (1σ density, total over the two axes).
    :param track_gate_sigma: a fit farther from the prediction than this many
        √(track variance + fit σ²) is refused.
    :param track_reacquire_frames: frames off the track, every cell agreeing with the fit while
        most cells departed and none is blamed, before the track restarts there.
    :param track_max_gap_s: the track is dropped after this long without a fit on it.
    :param max_rate_rad_s: a step of a reading beyond what this body rate makes is a fault even
        when most cells departed.
    :param track_adapt_gain: weight of a frame's innovation in the fading mean that adapts the
        track's process noise (0: the fixed ``track_accel_rad_s2``; below 1 / track_gate_sigma²
        a single frame's jump is never admitted).
    :param track_accel_max_rad_s2: the largest process noise the adaptation reaches (1σ
        density).
    :param albedo_tolerance_ratio: in a frame without albedo prediction and under a confirmed
        track, a reading may exceed the model by this times ``I_max(T)`` beyond the gate before
        it disagrees (albedo only adds current).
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
    track_confirm_frames: int = 10
    track_rate_rad_s: float = float(np.radians(0.1))
    track_accel_rad_s2: float = float(np.radians(1e-3))
    max_rate_rad_s: float = float(np.radians(10.0))
    track_gate_sigma: float = 3.0
    track_reacquire_frames: int = 10
    track_max_gap_s: float = 60.0
    track_adapt_gain: float = 0.1
    track_accel_max_rad_s2: float = float(np.radians(1.0))
    albedo_tolerance_ratio: float = 0.2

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
        if self.track_confirm_frames < 0:
            raise ConfigError(
                'fdi_track_confirm_frames',
                f'must be >= 0 (0 = no track), got {self.track_confirm_frames}',
            )
        if not (math.isfinite(self.track_rate_rad_s) and self.track_rate_rad_s > 0.0):
            raise ConfigError(
                'fdi_track_rate_deg_s',
                f'must be > 0, got {math.degrees(self.track_rate_rad_s)} deg/s',
            )
        if not (math.isfinite(self.track_accel_rad_s2) and self.track_accel_rad_s2 > 0.0):
            raise ConfigError(
                'fdi_track_accel_deg_s2',
                f'must be > 0, got {math.degrees(self.track_accel_rad_s2)} deg/s^2',
            )
        if not (math.isfinite(self.max_rate_rad_s) and self.max_rate_rad_s > 0.0):
            raise ConfigError(
                'fdi_max_rate_deg_s', f'must be > 0, got {math.degrees(self.max_rate_rad_s)} deg/s'
            )
        if not (math.isfinite(self.track_gate_sigma) and self.track_gate_sigma > 0.0):
            raise ConfigError('fdi_track_gate_sigma', f'must be > 0, got {self.track_gate_sigma}')
        if self.track_reacquire_frames < 1:
            raise ConfigError(
                'fdi_track_reacquire_frames', f'must be >= 1, got {self.track_reacquire_frames}'
            )
        if not (math.isfinite(self.track_max_gap_s) and self.track_max_gap_s > 0.0):
            raise ConfigError('fdi_track_max_gap_s', f'must be > 0, got {self.track_max_gap_s}')
        if not 0.0 <= self.track_adapt_gain < 1.0:
            raise ConfigError(
                'fdi_track_adapt_gain', f'must be in [0, 1), got {self.track_adapt_gain}'
            )
        if not (
            math.isfinite(self.track_accel_max_rad_s2)
            and self.track_accel_max_rad_s2 >= self.track_accel_rad_s2
        ):
            raise ConfigError(
                'fdi_track_accel_max_deg_s2',
                f'must be finite and >= fdi_track_accel_deg_s2, got '
                f'{math.degrees(self.track_accel_max_rad_s2)} deg/s^2',
            )
        if not (math.isfinite(self.albedo_tolerance_ratio) and self.albedo_tolerance_ratio >= 0.0):
            raise ConfigError(
                'fdi_albedo_tolerance_ratio', f'must be >= 0, got {self.albedo_tolerance_ratio}'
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
                self.track_confirm_frames,
                self.track_rate_rad_s,
                self.track_gate_sigma,
                self.track_reacquire_frames,
                self.track_max_gap_s,
                self.track_accel_rad_s2,
                self.max_rate_rad_s,
                self.track_adapt_gain,
                self.track_accel_max_rad_s2,
                self.albedo_tolerance_ratio,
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
    H_TRACK_CONFIRM,
    H_TRACK_RATE,
    H_TRACK_GATE,
    H_TRACK_REACQUIRE,
    H_TRACK_MAX_GAP,
    H_TRACK_ACCEL,
    H_MAX_RATE,
    H_TRACK_ADAPT,
    H_TRACK_ACCEL_MAX,
    H_ALBEDO_TOLERANCE,
) = range(19)
#: Positions in the track state (:attr:`CellHealth.track`): the tracked direction (3) and its
#: velocity (3, tangent) [rad/s] at the last update, the per-axis covariance of (angle,
#: angular rate) then (P00 [rad^2], P01 [rad^2/s], P11 [rad^2/s^2]), the irradiance scale of
#: the last update, the stamp of the last update [s], updates since the track was seeded,
#: consecutive off-track frames, the stamp of the previous frame [s].
(
    T_SX,
    T_SY,
    T_SZ,
    T_WX,
    T_WY,
    T_WZ,
    T_P00,
    T_P01,
    T_P11,
    T_K,
    T_STAMP,
    T_UPDATES,
    T_OFF,
    T_PREV_STAMP,
    T_Q,
    T_NIS,
) = range(16)
TRACK_SIZE = 16


@_jit
def _model_current_a(
    rows: FloatArray,
    par: FloatArray,
    j: int,
    sx: float,
    sy: float,
    sz: float,
    k: float,
    ratio: float,
    temp_c: float,
) -> float:
    """
    Return the fit's model current of cell ``j`` [A]: ``k`` times eq. 6 plus the albedo current.

    Eq. 5 and eq. 6 are the kernel's own compiled expressions
    (:func:`~ipss_ros.core.sun.kernel.cell_imax_a`,
    :func:`~ipss_ros.core.sun.kernel.cell_direct_a`, the ML fit's model); the albedo current is
    ``ratio * I_max(T)``, as the kernel's ``_screen`` adds it (0 without albedo aiding).
    """
    imax = cell_imax_a(rows, par, j, temp_c)
    th = par[P_KELLY_TH]
    cos_inc = rows[j, 0] * sx + rows[j, 1] * sy + rows[j, 2] * sz
    direct = cell_direct_a(imax, rows[j, 6], cos_inc, math.cos(th), th)[0]
    return k * direct + (ratio * imax if ratio != 0.0 else 0.0)


@_jit
def _albedo_tolerance(albedo: FloatArray, hpar: FloatArray) -> float:
    """
    Return the one-sided albedo tolerance of a frame, a ratio of ``I_max(T)``.

    ``H_ALBEDO_TOLERANCE`` where the frame carries no albedo prediction (every ratio 0: the
    threshold fallback, the sunlit Earth unknown), else 0 (the model holds the predicted
    albedo current). Applied under a confirmed track only (the caller).
    """
    for j in range(albedo.shape[0]):
        if albedo[j] != 0.0:
            return 0.0
    return hpar[H_ALBEDO_TOLERANCE]


@_jit
def _off_gate(residual_a: float, gate_a: float, tolerance_a: float) -> bool:
    """
    Return whether a cell's residual (reading minus model) [A] is a disagreement.

    Beyond ``gate_a`` below the model; beyond ``gate_a + tolerance_a`` above it: albedo only
    adds current, so a healthy cell may read up to the albedo it sees above the model.
    """
    return residual_a > gate_a + tolerance_a or residual_a < -gate_a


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
    tolerance: float,
) -> int:
    """
    Count the cells whose reading is more than the gate off the fit ``(s, k)``.

    ``tolerance``: the one-sided albedo tolerance, a ratio of ``I_max(T)`` (:func:`_off_gate`).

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
        model = _model_current_a(rows, par, j, sx, sy, sz, k, albedo[j], t[j])
        if (current >= min_current or model >= min_current) and _off_gate(
            current - model,
            hpar[H_GATE] * sigma_a[j],
            tolerance * cell_imax_a(rows, par, j, t[j]),
        ):
            count += 1
    return count


@_jit
def _track_predict(track: FloatArray, age: float, accel2: float, pred: FloatArray) -> None:
    """
    Predict the track ``age`` seconds after its last update into ``pred``.

    ``pred`` = (direction (3), per-axis P00, P01, P11): constant angular velocity on the sphere,
    white angular acceleration of total density ``accel2`` [rad^2/s^3] as process noise.
    """
    px = track[T_SX] + track[T_WX] * age
    py = track[T_SY] + track[T_WY] * age
    pz = track[T_SZ] + track[T_WZ] * age
    norm = math.sqrt(px * px + py * py + pz * pz)
    pred[0], pred[1], pred[2] = px / norm, py / norm, pz / norm
    q = 0.5 * accel2
    p00, p01, p11 = track[T_P00], track[T_P01], track[T_P11]
    pred[3] = p00 + 2.0 * age * p01 + age * age * p11 + q * age**3 / 3.0
    pred[4] = p01 + age * p11 + q * age * age / 2.0
    pred[5] = p11 + q * age


@_jit
def _track_distance(pred: FloatArray, sx: float, sy: float, sz: float, sigma: float) -> float:
    """
    Return the angle of ``s`` from the predicted direction over its 1-sigma.

    The 1-sigma is ``sqrt(2 P00 + sigma^2)`` (total over the two tangent axes; ``sigma``
    the fit's a-posteriori 1-sigma); NaN gives inf.
    """
    c = pred[0] * sx + pred[1] * sy + pred[2] * sz
    c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
    r = math.acos(c) / math.sqrt(2.0 * pred[3] + sigma * sigma)
    return r if r == r else math.inf


@_jit
def _track_update(
    track: FloatArray,
    pred: FloatArray,
    stamp: float,
    sx: float,
    sy: float,
    sz: float,
    sigma: float,
    k: float,
    rate_sigma: float,
) -> None:
    """
    Update the track with a fit (a constant-velocity Kalman step on the sphere), or seed it.

    The tangent-plane filter has the same per-axis covariance on both axes (the fit's
    uncertainty is isotropic, ``sigma^2 / 2`` per axis). Seeding: the fit's direction, zero
    velocity with the 1-sigma ``rate_sigma`` (total).
    """
    if track[T_UPDATES] == 0.0:
        track[T_SX], track[T_SY], track[T_SZ] = sx, sy, sz
        track[T_WX], track[T_WY], track[T_WZ] = 0.0, 0.0, 0.0
        track[T_P00], track[T_P01] = 0.5 * sigma * sigma, 0.0
        track[T_P11] = 0.5 * rate_sigma * rate_sigma
        track[T_UPDATES] = 1.0
        track[T_Q] = 0.0
        track[T_NIS] = 1.0
    else:
        ux, uy, uz = pred[0], pred[1], pred[2]
        c = sx * ux + sy * uy + sz * uz
        # the innovation, tangent at the prediction
        ex, ey, ez = sx - c * ux, sy - c * uy, sz - c * uz
        wx, wy, wz = track[T_WX], track[T_WY], track[T_WZ]
        cw = wx * ux + wy * uy + wz * uz
        # the velocity carried to the prediction
        wx, wy, wz = wx - cw * ux, wy - cw * uy, wz - cw * uz
        p00, p01, p11 = pred[3], pred[4], pred[5]
        innov = p00 + 0.5 * sigma * sigma
        kp, kv = p00 / innov, p01 / innov
        px, py, pz = ux + kp * ex, uy + kp * ey, uz + kp * ez
        norm = math.sqrt(px * px + py * py + pz * pz)
        px, py, pz = px / norm, py / norm, pz / norm
        wx, wy, wz = wx + kv * ex, wy + kv * ey, wz + kv * ez
        cw = wx * px + wy * py + wz * pz
        track[T_SX], track[T_SY], track[T_SZ] = px, py, pz
        track[T_WX], track[T_WY], track[T_WZ] = wx - cw * px, wy - cw * py, wz - cw * pz
        track[T_P00], track[T_P01] = (1.0 - kp) * p00, (1.0 - kp) * p01
        track[T_P11] = p11 - kv * p01
        track[T_UPDATES] += 1.0
    track[T_K] = k
    track[T_STAMP] = stamp
    track[T_OFF] = 0.0


@_jit
def _health_frame(
    v: FloatArray,
    t: FloatArray,
    usable: BoolArray,
    albedo: FloatArray,
    stamp: float,
    rows: FloatArray,
    par: FloatArray,
    hpar: FloatArray,
    sigma_a: FloatArray,
    excluded: BoolArray,
    evidence: FloatArray,
    agree_run: NDArray[np.int64],
    run_start: FloatArray,
    track: FloatArray,
    cell_track: FloatArray,
    z: FloatArray,
    changes: FloatArray,
) -> tuple[int, int, float, float, float, float, float, float, float, bool, int]:
    """
    Run one frame of :class:`CellHealth` (steps 1-6 of the module docstring), in place.

    Updates ``excluded``, ``evidence``, ``agree_run``, ``run_start`` (per-cell Sun direction at
    the start of a failed cell's agreement run), ``track`` (positions ``T_*``; ``stamp`` [s],
    NaN = none: no track) and ``z``; writes each state change as a row
    ``(cell, failed 1/0, evidence, z)`` of ``changes``. Returns the published fit (as
    :func:`~ipss_ros.core.sun.kernel.estimate_one`), whether a reference fit was found, and
    the number of changes.
    """
    n = rows.shape[0]
    min_current = par[P_MIN_CURRENT]
    gate = hpar[H_GATE]
    # the track: predicted to this stamp, dropped after a gap or without a stamp
    age = stamp - track[T_STAMP]
    if track[T_UPDATES] > 0.0 and not (math.isfinite(age) and 0.0 <= age <= hpar[H_TRACK_MAX_GAP]):
        track[T_UPDATES] = 0.0
        track[T_OFF] = 0.0
    if not math.isfinite(stamp) or hpar[H_TRACK_CONFIRM] == 0.0:
        track[T_UPDATES] = 0.0
    pred = np.zeros(6)
    # the process noise: the configured floor, or what the innovations of the frames that show
    # no fault required since (T_Q, adapted below)
    accel2 = hpar[H_TRACK_ACCEL] ** 2
    accel2 = accel2 if track[T_Q] < accel2 else track[T_Q]
    if track[T_UPDATES] > 0.0:
        _track_predict(track, age, accel2, pred)
    var_pred = 2.0 * pred[3] if track[T_UPDATES] > 0.0 else math.inf  # total [rad^2]
    frame_dt = stamp - track[T_PREV_STAMP]  # since the previous frame (NaN: none)
    frame_dt = frame_dt if frame_dt >= 0.0 else math.inf
    active = track[T_UPDATES] >= hpar[H_TRACK_CONFIRM] and hpar[H_TRACK_CONFIRM] > 0.0
    # the one-sided albedo tolerance: under a confirmed track (a fault is a step there, which
    # the track tests; the albedo on a cell changes slowly), without albedo prediction
    tolerance = _albedo_tolerance(albedo, hpar) if active else 0.0
    mask = np.empty(n, dtype=np.bool_)
    for j in range(n):
        mask[j] = usable[j] and not excluded[j]
    # the track test (step 6): each cell's residual to the model of the tracked direction
    # against that residual's recent mean (a healthy cell's reading follows the track; a
    # fault is a step)
    track_bad = np.zeros(n, dtype=np.bool_)
    track_res = np.full(n, math.nan)
    n_track_bad = 0
    track_lit_bad = False
    if track[T_UPDATES] > 0.0:
        th = par[P_KELLY_TH]
        cos_th = math.cos(th)
        # the direction's 3-sigma motion since the last update [rad]
        moved = 3.0 * math.sqrt(var_pred)
        moved = moved if moved < 1.0 else 1.0
        n_informative = 0
        for j in range(n):
            if not (mask[j] and rows[j, 7] != 0.0 and math.isfinite(v[j]) and math.isfinite(t[j])):
                continue
            current = v[j] / rows[j, 3]
            imax = cell_imax_a(rows, par, j, t[j])
            cos_inc = rows[j, 0] * pred[0] + rows[j, 1] * pred[1] + rows[j, 2] * pred[2]
            direct, slope = cell_direct_a(imax, rows[j, 6], cos_inc, cos_th, th)
            # the residual to the direct current alone: the albedo a cell sees changes slowly,
            # its prediction comes and goes with the attitude aiding (a step of the model, not
            # of the reading), so the recent mean below holds the albedo either way
            track_res[j] = current - track[T_K] * direct
            model = track[T_K] * direct + (albedo[j] * imax if albedo[j] != 0.0 else 0.0)
            if not (active and cell_track[j, 1] > 0.0):
                continue
            gain = track[T_K] * (slope if slope > imax else imax)
            limit = gate * rows[j, 14] + gain * moved
            dev = abs(track_res[j] - cell_track[j, 0])
            prev_dev = cell_track[j, 4]
            cell_track[j, 4] = dev / limit  # for the next frame's step test
            if not (current >= min_current or model >= min_current):
                cell_track[j, 2] = 0.0
                continue
            n_informative += 1
            # a latched cell is departed until it is back within half the limit
            if dev > (0.5 * limit if cell_track[j, 2] > 0.0 else limit):
                track_bad[j] = True
                n_track_bad += 1
                # how the cell departed, latched while it stays beyond half the limit: in one
                # frame from within half the limit (1: a step; the Sun's motion on the track is
                # in the model), by a step of its reading that no body rate up to H_MAX_RATE
                # makes (2); a drift is no fault the track can tell from the Sun's motion (0)
                step_limit = math.sqrt(2.0) * gate * rows[j, 14]
                rate_step = gain * min(hpar[H_MAX_RATE] * frame_dt, 1.0)
                if abs(current - cell_track[j, 3]) > step_limit + rate_step:
                    cell_track[j, 2] = 2.0
                elif prev_dev < 0.5 and cell_track[j, 2] < 1.0:
                    cell_track[j, 2] = 1.0
            else:
                cell_track[j, 2] = 0.0
    minority = 2 * n_track_bad < n_informative if track[T_UPDATES] > 0.0 else False
    # every cell's reading, for the next frame's step test
    for j in range(n):
        cell_track[j, 3] = v[j] / rows[j, 3] if math.isfinite(v[j]) else math.nan
        if track_res[j] != track_res[j]:
            cell_track[j, 4] = math.nan
    track[T_PREV_STAMP] = stamp
    out = estimate_one(v, t, mask, albedo, rows, par)
    code = out[0]
    found = code == OK
    sx, sy, sz, k = out[2], out[3], out[4], out[8]
    ref_sigma = out[7]
    ref_is_own = found
    base_d = (
        _disagreements(
            v, t, usable, albedo, excluded, rows, par, hpar, sigma_a, sx, sy, sz, k, tolerance
        )
        if found
        else n + 1
    )
    published = found
    n_lit_mask = 0
    n_par = 3 if par[P_EST_K] != 0.0 else 2
    if found:
        # a fit that the per-frame chi-square test had to shrink must keep a redundant cell:
        # with none left, nothing shows whether the cells it kept are the right ones
        for j in range(n):
            if (
                mask[j]
                and rows[j, 7] != 0.0
                and math.isfinite(v[j])
                and math.isfinite(t[j])
                and v[j] / rows[j, 3] >= min_current
            ):
                n_lit_mask += 1
        if out[1] < n_lit_mask and out[1] <= n_par:
            published = False
    if found and published and active and base_d == 0 and age > 0.0 and n_lit_mask >= n_par + 2:
        # the process noise adapts from the innovations of the frames that show no fault: every
        # cell agrees with the fit, none stepped away from the track, and two lit cells are
        # redundant (with one, a cell biased within the gate, a fault the gate does not see,
        # bends the fit without a residual, and the track would follow it). The excess of the
        # innovation over its predicted variance is the angular acceleration the constant-rate
        # model missed (a tumble, a slew): white acceleration of density q adds 2 q age^3 / 3
        # to the total variance. A fading mean with weight H_TRACK_ADAPT < 1 / gate^2 never
        # admits a single frame's jump, however large
        stepped_any = False
        for j in range(n):
            stepped_any = stepped_any or (track_bad[j] and cell_track[j, 2] > 0.0)
        if not stepped_any and _track_distance(pred, sx, sy, sz, out[7]) <= hpar[H_TRACK_GATE]:
            c = pred[0] * sx + pred[1] * sy + pred[2] * sz
            d = math.acos(1.0 if c > 1.0 else (-1.0 if c < -1.0 else c))
            s_pred = 2.0 * pred[3] + out[7] * out[7]
            excess = d * d - s_pred
            beta = hpar[H_TRACK_ADAPT]
            # the fading mean of the normalised innovation (1 for a consistent track, its
            # standard deviation sqrt(beta / (2 - beta)) for chi-square 2 / 2): the process
            # noise grows only while that mean is 3 of its sigma above 1 (the fits' own noise
            # does not widen the track), else it fades back to the floor
            track[T_NIS] = (1.0 - beta) * track[T_NIS] + beta * d * d / s_pred
            significant = track[T_NIS] > 1.0 + 3.0 * math.sqrt(beta / (2.0 - beta))
            q_add = 1.5 * excess / age**3 if (significant and excess > 0.0) else 0.0
            q_new = (1.0 - beta) * track[T_Q] + beta * q_add
            q_max = hpar[H_TRACK_ACCEL_MAX] ** 2
            track[T_Q] = q_new if q_new < q_max else q_max
            if track[T_Q] > accel2:
                accel2 = track[T_Q]
                _track_predict(track, age, accel2, pred)
    off_track = False
    if found and active and _track_distance(pred, sx, sy, sz, out[7]) > hpar[H_TRACK_GATE]:
        off_track = True
        published = False
        found = False  # a fit off the track is not a reference either
        own_d = base_d
        base_d = n + 1
    else:
        own_d = base_d
    # the track's fit: without the cells that stepped away from the track; on the track, it is
    # the frame's reference (and keeps the track), else the consensus search decides
    tf = out
    track_fit = False
    n_stepped = 0
    for j in range(n):
        if track_bad[j] and cell_track[j, 2] > 0.0:
            mask[j] = False
            n_stepped += 1
    if n_stepped > 0:
        tf = estimate_one(v, t, mask, albedo, rows, par)
        if tf[0] == OK and _track_distance(pred, tf[2], tf[3], tf[4], tf[7]) <= hpar[H_TRACK_GATE]:
            track_fit = True
            found = True
            sx, sy, sz, k, ref_sigma, ref_is_own = tf[2], tf[3], tf[4], tf[8], tf[7], False
    for j in range(n):
        mask[j] = usable[j] and not excluded[j]
    # the cells blamed: a step beyond any body rate; or a step while the other cells still fit
    # the track, or while they are the majority and the frame's own fit is inconsistent
    own_inconsistent = code == INCONSISTENT or code == NOT_CONVERGED or (code == OK and own_d > 0)
    n_departed = n_track_bad
    n_track_bad = 0
    track_lit_bad = False
    for j in range(n):
        latch = cell_track[j, 2]
        others_agree = track_fit or (minority and own_inconsistent)
        track_bad[j] = track_bad[j] and (latch == 2.0 or (latch == 1.0 and others_agree))
        if track_bad[j]:
            n_track_bad += 1
            track_lit_bad = track_lit_bad or v[j] / rows[j, 3] >= min_current
    # most cells departed, none blamed: the Sun moved
    moved_on = n_departed > 0 and not minority and n_track_bad == 0
    if n_track_bad > 0 and track_lit_bad:
        published = False  # the fit used a cell that departed from the track alone
    search = (
        (base_d > 0 and (found or code == INCONSISTENT or code == NOT_CONVERGED))
        or off_track
        or n_track_bad > 0
    )
    if search and hpar[H_SEARCH_DEPTH] > 0 and not track_fit:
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
                    if r[0] != OK or (
                        active
                        and _track_distance(pred, r[2], r[3], r[4], r[7]) > hpar[H_TRACK_GATE]
                    ):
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
                        tolerance,
                    )
                    if d < best_d or (
                        d == best_d
                        and (r[1] > best_used or (r[1] == best_used and r[5] < best_res))
                    ):
                        if d < base_d:
                            # another fit agrees with more cells: the frame's fit is not trusted
                            published = False
                        best_d, best_used, best_res = d, r[1], r[5]
                        sx, sy, sz, k, ref_sigma, ref_is_own = r[2], r[3], r[4], r[8], r[7], False
                        found = True
    if published and active:
        # the track is an independent estimate: a published fit it contradicts by more than
        # twice the fit's sigma is published with half that distance as its sigma
        c = pred[0] * out[2] + pred[1] * out[3] + pred[2] * out[4]
        half = 0.5 * math.acos(1.0 if c > 1.0 else (-1.0 if c < -1.0 else c))
        if half > out[7]:
            out = (out[0], out[1], out[2], out[3], out[4], out[5], out[6], half, out[8])
    own = out
    if not published and code == OK:
        nan = math.nan
        out = (INCONSISTENT, 0, nan, nan, nan, nan, nan, nan, nan)
    decay = hpar[H_DECAY]
    cap = hpar[H_MAX_EVIDENCE]
    n_changes = 0
    n_excluded = 0
    dis = np.zeros(n, dtype=np.bool_)
    for j in range(n):
        z[j] = math.nan
        if excluded[j]:
            n_excluded += 1
        ok = usable[j] and rows[j, 7] != 0.0 and math.isfinite(v[j]) and math.isfinite(t[j])
        if not ok:
            continue
        current = v[j] / rows[j, 3]
        imax = cell_imax_a(rows, par, j, t[j])
        disagree = current > hpar[H_IMPOSSIBLE] * imax or track_bad[j]
        # an agreement that says something: the fit predicts a current the gate tells from 0
        tested = False
        if found:
            model = _model_current_a(rows, par, j, sx, sy, sz, k, albedo[j], t[j])
            z[j] = (current - model) / sigma_a[j]
            if (current >= min_current or model >= min_current) and _off_gate(
                current - model, gate * sigma_a[j], tolerance * imax
            ):
                disagree = True
            # an excess within the albedo tolerance tells nothing either way
            tested = not disagree and z[j] <= gate and model >= gate * sigma_a[j]
        if disagree:
            dis[j] = True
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
    # the track follows the published fits, or, while it is confirmed, the frame's reference on
    # it; a fit off the track re-acquires it after H_TRACK_REACQUIRE frames in which every cell
    # agrees with it while most cells departed from the track (a slew faster than it allows)
    if math.isfinite(stamp) and hpar[H_TRACK_CONFIRM] > 0.0:
        update = False
        ux, uy, uz, u_sigma, u_k = sx, sy, sz, ref_sigma, k
        if code == OK and published:
            ux, uy, uz, u_sigma, u_k = own[2], own[3], own[4], own[7], own[8]
            if (
                track[T_UPDATES] > 0.0
                and not active
                and _track_distance(pred, ux, uy, uz, u_sigma) > hpar[H_TRACK_GATE]
            ):
                track[T_UPDATES] = 0.0  # not yet confirmed and left behind: seed again
            update = True
        elif active and found and not (ref_is_own and track_lit_bad):
            update = True
        if update:
            if track[T_UPDATES] == 0.0:
                for j in range(n):
                    cell_track[j, 1] = 0.0
                    cell_track[j, 2] = 0.0
            else:
                # each agreeing cell's mean residual to the track, over the last
                # H_TRACK_CONFIRM frames
                for j in range(n):
                    if track_res[j] == track_res[j] and not dis[j]:
                        cell_track[j, 1] = min(cell_track[j, 1] + 1.0, hpar[H_TRACK_CONFIRM])
                        cell_track[j, 0] += (track_res[j] - cell_track[j, 0]) / cell_track[j, 1]
            _track_update(track, pred, stamp, ux, uy, uz, u_sigma, u_k, hpar[H_TRACK_RATE])
        elif code == OK and off_track and moved_on:
            track[T_OFF] = track[T_OFF] + 1.0 if own_d == 0 else 0.0
            if track[T_OFF] >= hpar[H_TRACK_REACQUIRE]:
                track[T_UPDATES] = 0.0
                for j in range(n):
                    cell_track[j, 1] = 0.0
                    cell_track[j, 2] = 0.0
                _track_update(
                    track, pred, stamp, own[2], own[3], own[4], own[7], own[8], hpar[H_TRACK_RATE]
                )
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
    stamp: FloatArray,
    rows: FloatArray,
    par: FloatArray,
    hpar: FloatArray,
    sigma_a: FloatArray,
    excluded: BoolArray,
    evidence: FloatArray,
    agree_run: NDArray[np.int64],
    run_start: FloatArray,
    track: FloatArray,
    cell_track: FloatArray,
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
    Run :func:`_health_frame` over the rows of ``v`` in order.

    ``usable``, ``albedo`` are ``(N, n)`` or ``(1, n)``; ``stamp`` ``(N,)`` [s] or ``(1,)`` NaN
    (no track).
    """
    n = rows.shape[0]
    changes = np.empty((n, 4))
    per_row = usable.shape[0] == v.shape[0]
    albedo_per_row = albedo.shape[0] == v.shape[0]
    stamp_per_row = stamp.shape[0] == v.shape[0]
    for i in range(v.shape[0]):
        for j in range(n):
            excluded_out[i, j] = excluded[j]
        out = _health_frame(
            v[i],
            t[i],
            usable[i] if per_row else usable[0],
            albedo[i] if albedo_per_row else albedo[0],
            stamp[i] if stamp_per_row else stamp[0],
            rows,
            par,
            hpar,
            sigma_a,
            excluded,
            evidence,
            agree_run,
            run_start,
            track,
            cell_track,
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
        self.track = np.zeros(TRACK_SIZE)
        # per cell: mean residual to the track [A], frames in that mean, departure latch (0, 1,
        # 2), the previous frame's current [A] and departure from that mean (over its limit)
        self._cell_track = np.zeros((n, 5))
        self._cell_track[:, 3:] = np.nan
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
        self.track[:] = 0.0
        self._cell_track[:, :3] = 0.0
        self._cell_track[:, 3:] = np.nan
        self.last_z[:] = np.nan

    @property
    def track_active(self) -> bool:
        """Return whether the Sun track is confirmed (its direction tests the next frame)."""
        confirm = self.cfg.track_confirm_frames
        return confirm > 0 and self.track[T_UPDATES] >= confirm

    def step(
        self,
        *,
        voltage_v: Sequence[float] | ArrayLike,
        temp_c: Sequence[float] | ArrayLike,
        usable: Sequence[bool] | ArrayLike | None = None,
        albedo_ratio: Sequence[float] | ArrayLike | None = None,
        stamp_s: float | None = None,
    ) -> FrameHealth:
        """
        Estimate one frame without the failed cells and update every cell's health.

        :param voltage_v: ``n_cells`` sense voltages [V], cell order.
        :param temp_c: ``n_cells`` temperatures [°C].
        :param usable: per-cell screening result (``None``: every reading passed).
        :param albedo_ratio: per-cell predicted albedo irradiance ratio, as
            :func:`~ipss_ros.core.sun.estimator.estimate_values` takes it (``None``: no albedo
            term).
        :param stamp_s: the frame's time [s] (any origin, increasing): the Sun track needs it
            (``None``: no track; a stamp that goes back or a gap beyond ``track_max_gap_s``
            drops the track).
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
            math.nan if stamp_s is None else float(stamp_s),
            self._rows,
            self._par,
            self._hpar,
            self._sigma_a,
            self.excluded,
            self.evidence,
            self.agree_run,
            self._run_start,
            self.track,
            self._cell_track,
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
        health.track.copy(),
        health._cell_track.copy(),
    )
    health.step(voltage_v=np.zeros(n), temp_c=np.full(n, health.est.cells.t0_c), stamp_s=0.0)
    health.evidence[:], health.excluded[:], health.agree_run[:] = saved[0], saved[1], saved[2]
    health.frames = saved[3]
    health.track[:] = saved[4]
    health._cell_track[:] = saved[5]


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
    stamp_s: ArrayLike | None = None,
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
    :param stamp_s: optional ``(N,)`` frame times [s] (the Sun track; ``None``: no track).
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
    if stamp_s is None:
        st = np.full(1, np.nan)
    else:
        st = np.array(np.asarray(stamp_s, dtype=np.float64).reshape(-1), order='C')
        if st.shape != (v.shape[0],):
            raise ValueError(f'stamps {st.shape} must be ({v.shape[0]},)')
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
        st,
        h._rows,
        h._par,
        h._hpar,
        h._sigma_a,
        h.excluded,
        h.evidence,
        h.agree_run,
        h._run_start,
        h.track,
        h._cell_track,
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
