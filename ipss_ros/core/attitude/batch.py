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
Offline attitude over a whole recording: :class:`AttitudePipeline` run over many epochs at once.

``bag_process --attitude`` feeds a day of 1 Hz telemetry through the same synchronisation
and filter as the ``sun_mag_attitude`` node, and through the same code: the pipeline's step
per epoch is its filter's compiled loop (:meth:`Mekf.run_epochs
<ipss_ros.core.attitude.mekf.Mekf.run_epochs>`) over an
:class:`~ipss_ros.core.attitude.mekf.EpochTable` of one epoch; :func:`run_batch` builds that
table for every epoch of the recording with the pipeline's own functions
(:func:`~ipss_ros.core.attitude.pipeline.prediction_pieces`, ``sun_sigma_rad``,
``mag_observation``, ``epoch_table``) and runs the pipeline's own
:meth:`~ipss_ros.core.attitude.pipeline.AttitudePipeline.run_epochs` over it. What is done
here, once and vectorised, is what the node does per message from its buffers: the checks of
``add_orbit_fix`` / ``submit`` / ``submit_dipole``, the orbit at every stamp and mid-substep
(the :class:`~ipss_ros.core.attitude.references.OrbitBuffer` rules: the fixes received up to the
stamp being processed, the last ``max_fixes`` of them, exact fix or cubic Hermite), the Sun
(DE421) and the IGRF field.

An epoch the table cannot give as the node would see it goes through the pipeline's
:meth:`~ipss_ros.core.attitude.pipeline.AttitudePipeline.flush` itself, so its rules stay in one
place: the (re-)initialisation from QUEST (:meth:`Mekf.needs_reinit`), an epoch whose filter
time is not the previous epoch (after a dropped one), an orbit that needs the J2
extrapolation or is missing. The pipeline is given the orbit fixes and the commands received
so far (the filter and the latest measurements it already has), processes the epoch, and the
table's loop goes on from its filter.

Reference field: the pipeline's :class:`~ipss_ros.core.attitude.references.ReferenceCache`
interpolates IGRF along a J2-predicted path at 10 s spacing; here IGRF is evaluated at every
10th epoch's actual position (and at every epoch next to a gap) and interpolated linearly in
time between them: the same scheme, ≤ 4 nT from IGRF at the point on a 500 km orbit (1.6 % of
the 250 nT magnetometer noise), while ppigrf at every point would cost ~2 s for a day. The
outputs agree with the pipeline's to the effect of that difference on the filter (the test
bounds it at 1e-4 rad); with the same references they agree to rounding (1e-9 rad, tested).

Only the ``mekf`` estimator has a batch form; ``quest`` runs every epoch through the pipeline.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from ipss_ros.core.attitude import mekf_kernel as kern
from ipss_ros.core.attitude.mekf import EpochOutputs
from ipss_ros.core.attitude.pipeline import (
    AttitudeOutput,
    AttitudePipeline,
    epoch_table,
    mag_observation,
    MAX_DIPOLE_AM2,
    MIN_FIELD_NORM_T,
    MIN_SUN_NORM,
    PipelineConfig,
    PipelineStats,
    prediction_pieces,
    SUN_NORM_TOLERANCE,
    sun_sigma_rad,
)
from ipss_ros.core.attitude.references import hermite, OrbitFix, plausible_orbit_states
from ipss_ros.core.attitude.smoother import SmootherRecord
from ipss_ros.core.frames import euler321_from_dcm, orbit_frame_dcm, quat_to_dcm
from ipss_ros.core.world import ephemeris, magfield
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: IGRF is evaluated at every this-many-th epoch and interpolated in time between (module
#: docstring).
FIELD_STRIDE = 10
#: ... unless the two samples are further apart than this [ns] (a gap): then at the epoch itself.
FIELD_MAX_SPAN_NS = 20_000_000_000


@dataclass(frozen=True)
class BatchInputs:
    """
    Stamped inputs, each kind in stamp order (as a bag gives them).

    :ivar fix_stamp_ns, fix_r_i_m, fix_v_i_m_s: GNSS fixes [ns, m, m/s] (inertial frame).
    :ivar cmd_stamp_ns, cmd_dipole_b_am2: magnetorquer commands [ns, A·m²] (body frame).
    :ivar sun_stamp_ns, sun_b, sun_sigma_rad: IPSS sun vectors (unit, body) and the driver's 1σ
        (NaN: unknown).
    :ivar mag_stamp_ns, mag_b_t: magnetometer readings [T] (body frame).
    """

    fix_stamp_ns: IntArray
    fix_r_i_m: FloatArray
    fix_v_i_m_s: FloatArray
    cmd_stamp_ns: IntArray
    cmd_dipole_b_am2: FloatArray
    sun_stamp_ns: IntArray
    sun_b: FloatArray
    sun_sigma_rad: FloatArray
    mag_stamp_ns: IntArray
    mag_b_t: FloatArray


@dataclass(frozen=True)
class BatchResult:
    """
    One row per output.

    (the pipeline's :class:`AttitudeOutput` fields as arrays) and the counters.
    """

    stamp_ns: IntArray
    q_ib: FloatArray
    cov_att_i_rad2: FloatArray
    omega_b_rad_s: FloatArray
    cov_rate_rad2_s2: FloatArray
    euler_orbit_rad: FloatArray
    r_i_m: FloatArray
    v_i_m_s: FloatArray
    updated: list[tuple[str, ...]]
    stats: PipelineStats
    handed_over: int  #: epochs processed by the pipeline itself (module docstring)


#: The :class:`BatchResult` arrays taken from the pipeline's :class:`AttitudeOutput` for a
#: handed-over epoch.
_OUTPUT_FIELDS = (
    'q_ib',
    'cov_att_i_rad2',
    'omega_b_rad_s',
    'cov_rate_rad2_s2',
    'r_i_m',
    'v_i_m_s',
)


def _count(stats: PipelineStats, reason: str, mask: NDArray[np.bool_]) -> None:
    n = int(np.count_nonzero(mask))
    if n:
        stats.drops[reason] += n


def _last_per_stamp(stamps: IntArray) -> tuple[IntArray, IntArray]:
    """
    Return the unique stamps and the index of the last row of each.

    (a later reading of a stamp replaces an earlier one).
    """
    rev = stamps[::-1]
    uniq, first_in_rev = np.unique(rev, return_index=True)
    return uniq, stamps.size - 1 - first_in_rev


def fix_checks(
    t: IntArray, r: FloatArray, v: FloatArray
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    """
    ``OrbitBuffer.add`` over stamp-ordered fixes.

    (finite, plausible radius and speed, accepted), each per fix.
    """
    finite = np.all(np.isfinite(r), axis=1) & np.all(np.isfinite(v), axis=1)
    plausible = finite & plausible_orbit_states(
        np.where(finite[:, None], r, 0.0), np.where(finite[:, None], v, 0.0)
    )
    accepted = plausible.copy()
    rows = np.flatnonzero(plausible)
    accepted[rows[1:]] = np.diff(t[rows]) > 0  # a repeated stamp is not after the last fix
    return finite, plausible, accepted


class _Orbit:
    """The accepted fixes and the ``OrbitBuffer.state_at`` rules, vectorised."""

    def __init__(
        self, t: IntArray, r: FloatArray, v: FloatArray, max_gap_ns: int, max_fixes: int
    ) -> None:
        self.t, self.r, self.v, self.max_gap_ns, self.max_fixes = t, r, v, max_gap_ns, max_fixes

    def at(
        self, query_ns: IntArray, processing_ns: IntArray
    ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Return position, velocity, and whether the buffer gives them without extrapolation."""
        t = self.t
        n = query_ns.size
        r_out = np.zeros((n, 3))
        v_out = np.zeros((n, 3))
        if t.size == 0:
            return r_out, v_out, np.zeros(n, dtype=bool)
        j = np.searchsorted(t, processing_ns, side='right') - 1  # newest fix received
        lo = np.maximum(j - (self.max_fixes - 1), 0)
        k = np.clip(np.searchsorted(t, query_ns, side='left'), lo, j + 1)
        kc = np.minimum(k, t.size - 1)
        exact = (j >= 0) & (k <= j) & (t[kc] == query_ns)
        km = np.maximum(kc - 1, 0)
        herm = ~exact & (j >= 0) & (k > lo) & (k <= j) & (t[kc] - t[km] <= self.max_gap_ns)
        r_out[exact], v_out[exact] = self.r[kc[exact]], self.v[kc[exact]]
        if np.any(herm):
            a, b = km[herm], kc[herm]
            r_out[herm], v_out[herm] = hermite(
                t[a], self.r[a], self.v[a], t[b], self.r[b], self.v[b], query_ns[herm]
            )
        return r_out, v_out, exact | herm

    def buffer(self, processing_ns: int) -> list[OrbitFix]:
        """Return the fixes the pipeline's buffer holds while ``processing_ns`` is processed."""
        j = int(np.searchsorted(self.t, processing_ns, side='right'))
        return [
            OrbitFix(int(self.t[i]), self.r[i].copy(), self.v[i].copy())
            for i in range(max(0, j - self.max_fixes), j)
        ]


def _field_i_t(stamps: IntArray, r: FloatArray, ok: NDArray[np.bool_], stride: int) -> FloatArray:
    """
    IGRF [T] at the ``ok`` rows (time-sorted).

    Every ``stride``-th evaluated, the rest interpolated.
    """
    out = np.zeros((stamps.size, 3))
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    samples = np.union1d(idx[::stride], idx[-1:])
    pos = np.searchsorted(samples, idx, side='right') - 1
    nxt = np.minimum(pos + 1, samples.size - 1)
    a, b = samples[pos], samples[nxt]
    span = stamps[b] - stamps[a]
    direct = (a != idx) & ((span > FIELD_MAX_SPAN_NS) | (b == a))
    evaluate = np.union1d(samples, idx[direct])
    out[evaluate] = magfield.field_i_t(r[evaluate], stamps[evaluate])
    interp = (a != idx) & ~direct
    if np.any(interp):
        w = ((stamps[idx[interp]] - stamps[a[interp]]) / span[interp])[:, None]
        out[idx[interp]] = (1.0 - w) * out[a[interp]] + w * out[b[interp]]
    return out


def run_batch(
    cfg: PipelineConfig, inputs: BatchInputs, *, field_stride: int = FIELD_STRIDE
) -> BatchResult:
    """
    Return the outputs of :class:`AttitudePipeline` fed ``inputs`` in stamp order.

    One flush per stamp (orbit fix and command first, then sun and field, as ``bag_process`` does);
    module docstring.

    :param field_stride: IGRF at every this-many-th epoch, interpolated between (1: at every one).
    """
    blocks = list(iter_batch(cfg, inputs, field_stride=field_stride))
    arrays = {
        f: np.concatenate([getattr(b, f) for b in blocks])
        for f in (*_OUTPUT_FIELDS, 'stamp_ns', 'euler_orbit_rad')
    }
    return BatchResult(
        updated=[u for b in blocks for u in b.updated],
        stats=blocks[-1].stats,
        handed_over=blocks[-1].handed_over,
        **arrays,
    )


def iter_batch(
    cfg: PipelineConfig,
    inputs: BatchInputs,
    *,
    field_stride: int = FIELD_STRIDE,
    block_epochs: int | None = None,
    record: SmootherRecord | None = None,
) -> Iterator[BatchResult]:
    """
    :func:`run_batch` in blocks of ``block_epochs`` epochs.

    (None: one block), each yielded as soon as it is filtered, so a caller can write one block
    while the next is computed (the compiled loop releases the GIL). At least one block is yielded;
    ``stats`` and ``handed_over`` of a block count everything up to its end (the last block's are
    the totals).

    :param record: an empty :class:`~ipss_ros.core.attitude.smoother.SmootherRecord` to size and
        fill for the offline smoother (the epochs the compiled step runs; the handed-over ones
        break its segments); complete once the iteration ends, then
        :func:`~ipss_ros.core.attitude.smoother.smooth`. None: nothing kept.
    """
    pipe = AttitudePipeline(cfg)
    stats = pipe.stats

    # --- the input checks of add_orbit_fix / submit_dipole / submit ------------------------------
    ft, fr, fv = inputs.fix_stamp_ns, inputs.fix_r_i_m, inputs.fix_v_i_m_s
    finite, plausible, accepted = fix_checks(ft, fr, fv)
    _count(stats, 'nonfinite_orbit', ~finite)
    _count(stats, 'implausible_orbit', finite & ~plausible)
    _count(stats, 'out_of_order_orbit', plausible & ~accepted)
    orbit = _Orbit(
        ft[accepted], fr[accepted], fv[accepted], pipe.orbit.max_gap_ns, pipe.orbit.max_fixes
    )

    ct, cm = inputs.cmd_stamp_ns, inputs.cmd_dipole_b_am2
    positive = ct > 0
    _count(stats, 'zero_stamp', ~positive)
    valid = (
        positive
        & np.all(np.isfinite(cm), axis=1)
        & (np.max(np.abs(np.nan_to_num(cm, nan=np.inf)), axis=1) <= MAX_DIPOLE_AM2)
    )
    _count(stats, 'invalid_dipole', positive & ~valid)
    ct, cm = ct[valid], cm[valid]
    fresh = np.r_[True, np.diff(ct) > 0] if ct.size else np.zeros(0, dtype=bool)
    _count(stats, 'out_of_order_dipole', ~fresh)
    ct, cm = ct[fresh], cm[fresh]
    stats.dipole_commands += int(ct.size)

    def measurements(kind: str, t: IntArray, v: FloatArray) -> tuple[IntArray, IntArray]:
        with np.errstate(invalid='ignore', over='ignore'):
            norm = np.linalg.norm(v, axis=1)
        positive = t > 0
        _count(stats, 'zero_stamp', ~positive)
        usable = (
            positive
            & np.isfinite(norm)
            & (norm > (MIN_FIELD_NORM_T if kind == 'mag' else MIN_SUN_NORM))
        )
        if kind == 'sun':
            usable &= np.abs(norm - 1.0) <= SUN_NORM_TOLERANCE
        _count(stats, 'invalid_vector', positive & ~usable)
        rows = np.flatnonzero(usable)
        stamps, last = _last_per_stamp(t[rows])
        return stamps, rows[last]

    sun_t, sun_rows = measurements('sun', inputs.sun_stamp_ns, inputs.sun_b)
    mag_t, mag_rows = measurements('mag', inputs.mag_stamp_ns, inputs.mag_b_t)
    stamps = np.union1d(sun_t, mag_t)
    n_ep = stamps.size
    has_sun = np.isin(stamps, sun_t)
    has_mag = np.isin(stamps, mag_t)
    sun_b = np.zeros((n_ep, 3))
    sun_b[has_sun] = inputs.sun_b[sun_rows]
    sun_sigma = np.zeros(n_ep)
    sun_sigma[has_sun] = sun_sigma_rad(cfg, inputs.sun_sigma_rad[sun_rows])
    mag_raw = np.zeros((n_ep, 3))
    mag_raw[has_mag] = inputs.mag_b_t[mag_rows]
    mag_b = np.zeros((n_ep, 3))
    mag_sigma = np.zeros(n_ep)
    if np.any(has_mag):
        mag_b[has_mag], mag_sigma[has_mag] = mag_observation(cfg, mag_raw[has_mag])

    # --- orbit and references at the epochs ------------------------------------------------------
    r_ep, v_ep, ok_ep = orbit.at(stamps, stamps)
    sun_ref = np.zeros((n_ep, 3))
    if np.any(ok_ep):
        sun_ref[ok_ep] = ephemeris.sun_direction_from_sat_i(stamps[ok_ep], r_ep[ok_ep])

    # --- the pipeline's prediction pieces (filter time = the previous epoch), their fields and
    # positions
    pieces = prediction_pieces(
        cfg,
        t_start_ns=int(stamps[0]) if n_ep else 0,
        stamp_ns=stamps,
        cmd_stamp_ns=ct,
        cmd_dipole_b_am2=cm,
    )
    p_end, p_epoch, need_field = pieces.end_ns, pieces.epoch, pieces.need_field
    r_end, _, ok_end = orbit.at(p_end, stamps[p_epoch])
    ok_end |= ~need_field
    # the field at every epoch and piece end, interpolated along the time-sorted union
    at_t = np.concatenate([stamps, p_end])
    at_r = np.concatenate([r_ep, r_end])
    at_ok = np.concatenate([ok_ep, ok_end & need_field])
    order = np.argsort(at_t, kind='stable')
    field_sorted = _field_i_t(at_t[order], at_r[order], at_ok[order], field_stride)
    field_all = np.empty_like(field_sorted)
    field_all[order] = field_sorted
    mag_i = field_all[:n_ep]
    mag_ref = np.zeros((n_ep, 3))
    mag_ref[ok_ep] = mag_i[ok_ep] / np.linalg.norm(mag_i[ok_ep], axis=1, keepdims=True)
    # positions at the RK4 substeps' middles (the OrbitBuffer of the epoch being processed)
    sub_r, _, ok_sub = orbit.at(pieces.sub_mid_ns, stamps[p_epoch[pieces.sub_piece]])
    ok_piece = ok_end & (np.bincount(pieces.sub_piece, weights=~ok_sub, minlength=p_end.size) == 0)
    # an epoch the table cannot give as the pipeline would see it (an orbit that needs the J2
    # extrapolation, or none) is handed to the pipeline itself
    regular = ok_ep & (np.bincount(p_epoch, weights=~ok_piece, minlength=n_ep) == 0)
    table = epoch_table(
        pieces,
        stamp_ns=stamps,
        regular=regular,
        has_mag=has_mag,
        mag_b=mag_b,
        mag_ref_i=mag_ref,
        mag_sigma_rad=mag_sigma,
        has_sun=has_sun,
        sun_b=sun_b,
        sun_ref_i=sun_ref,
        sun_sigma_rad=sun_sigma,
        field_i_t=field_all[n_ep:],
        sub_r_i_m=sub_r,
        sub_has_r=ok_sub,
        mag_t=mag_raw,
        mag_ref_t=np.where(ok_ep[:, None], mag_i, 0.0),
        mag_sigma_t=np.full(n_ep, cfg.field_sigma_t),
    )

    # --- the pipeline, epoch by epoch: its compiled step over the table's runs of regular epochs,
    # its flush for the others --------------------------------------------------------------------
    mekf_batch = cfg.estimator == 'mekf'
    if record is not None:
        record.allocate(stamps, cfg.mekf.n_error, cfg.mekf.state_columns)
    out = EpochOutputs.empty(n_ep)
    handed: dict[int, AttitudeOutput] = {}
    hand_overs = 0

    def hand_over(k: int) -> None:
        nonlocal hand_overs
        hand_overs += 1
        stamp = int(stamps[k])
        t0 = pipe.filter.t_ns
        i0 = max(0, int(np.searchsorted(ct, stamp if t0 is None else t0, side='right')) - 1)
        i1 = int(np.searchsorted(ct, stamp, side='right'))
        pipe.load_inputs(
            fixes=orbit.buffer(stamp), commands=[(int(ct[i]), cm[i].copy()) for i in range(i0, i1)]
        )
        if has_sun[k]:
            row = sun_rows[np.searchsorted(sun_t, stamp)]
            pipe.submit(
                'sun',
                stamp_ns=stamp,
                vector_b=inputs.sun_b[row],
                sigma_rad=float(inputs.sun_sigma_rad[row]),
            )
        if has_mag[k]:
            pipe.submit('mag', stamp_ns=stamp, vector_b=mag_raw[k])
        for o in pipe.flush(stamp):
            handed[k] = o
            out.q_ib[k] = o.q_ib  # the rest of its row is taken from it below
            out.emitted[k] = True

    block = n_ep if block_epochs is None else max(1, int(block_epochs))
    k = 0
    for k0 in range(0, max(n_ep, 1), max(block, 1)):
        k1 = min(n_ep, k0 + block)
        while k < k1:
            if mekf_batch and pipe.filter.initialised:
                k = pipe.run_epochs(table, k, k1, out, record)
                if k >= k1:
                    break
            hand_over(k)
            k += 1

        # --- outputs: the pipeline's rows for the table's epochs, its own for the handed-over ones
        rows = k0 + np.flatnonzero(out.emitted[k0:k1])
        rot = quat_to_dcm(out.q_ib[rows]) if rows.size else np.zeros((0, 3, 3))
        cov_i = rot @ out.cov_att_b_rad2[rows] @ np.swapaxes(rot, 1, 2)
        res = {
            'stamp_ns': stamps[rows].astype(np.int64),
            'q_ib': out.q_ib[rows],
            'cov_att_i_rad2': cov_i,
            'omega_b_rad_s': out.omega_b_rad_s[rows],
            'cov_rate_rad2_s2': out.cov_rate_rad2_s2[rows],
            'r_i_m': r_ep[rows],
            'v_i_m_s': v_ep[rows],
        }
        labels: list[tuple[str, ...]] = []
        for pos, kr in enumerate(rows.tolist()):
            o = handed.pop(kr, None)
            if o is not None:
                for key in _OUTPUT_FIELDS:
                    res[key][pos] = getattr(o, key)
                labels.append(o.updated)
            else:
                labels.append(
                    tuple(
                        label
                        for label, bit in (('mag', kern.UPDATED_MAG), ('sun', kern.UPDATED_SUN))
                        if out.updated[kr] & bit
                    )
                )
        if rows.size:
            dcm_bo = np.swapaxes(quat_to_dcm(res['q_ib']), 1, 2) @ np.swapaxes(
                orbit_frame_dcm(res['r_i_m'], res['v_i_m_s']), 1, 2
            )
            euler = euler321_from_dcm(dcm_bo)
        else:
            euler = np.zeros((0, 3))
        yield BatchResult(
            euler_orbit_rad=euler, updated=labels, stats=stats, handed_over=hand_overs, **res
        )
