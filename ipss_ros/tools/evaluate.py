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
Evaluate the estimates in a bag against its truth.

Per-stamp errors, a Table-4-style summary, Fig.-17-style plots.

Usage::

    python -m ipss_ros.tools.evaluate BAG [--out DIR] [--settle-s 60]

Input topics (matched with or without the leading ``/``): ``truth/sun_vector``,
``truth/attitude``, ``truth/illuminance`` (as ``truth_sim`` publishes them) and the estimates
``ipss/sun_vector`` (and ``ipss/sun_quality`` if present) and ``attitude`` (as ``ipss_driver``
and ``sun_mag_attitude`` publish them, or as ``bag_process`` writes them), and
``attitude/smoothed`` if present (``bag_process --attitude``'s offline smoother). Estimates and
truth are matched by ``header.stamp``.

Per truth stamp (``<out>/errors.csv``)
    ``sun_error_deg``: angle between the estimated and the true sun vector; ``sun_sigma_deg``:
    the driver's a-posteriori 1σ; ``attitude_error_deg``: angle of the rotation between the
    estimated and the true q_ib; ``rate_error_deg_s``: norm of the body-rate difference
    (both w.r.t. inertial, body axes); ``smoothed_attitude_error_deg`` and
    ``smoothed_rate_error_deg_s``: the same for ``attitude/smoothed``. NaN where there is no
    estimate.

Summary (``<out>/summary.md`` and ``<out>/summary.csv``, Table 4 of the paper)
    mean / RMS / p95 / max sun-vector error over sunlit epochs (illuminance > 0) with an
    estimate; sun-vector availability (sunlit epochs with an estimate / sunlit epochs);
    attitude availability (epochs with an attitude output / epochs); mean and p95 attitude
    error and mean rate error over the outputs after ``--settle-s`` seconds from the first
    truth stamp (the filter's convergence). With ``attitude/smoothed``: the same figures for the
    smoothed attitude, and the forward and the smoothed mean over the same epochs (settled, both
    present) with their ratio.

Plots (``<out>/errors.png``, matplotlib Agg): sun error (with the 1σ), attitude error and
rate error vs time since the first truth stamp.

Errors: an unreadable / empty / corrupt bag, or one without truth/sun_vector: one line naming
the file, exit 2.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import csv
from dataclasses import dataclass
import math
from pathlib import Path
import sys
from typing import Any

from ipss_ros.bag import BagError, BagReader, stamp_ns_of
from ipss_ros.core.frames import angle_between_rad, quat_angle_rad
from ipss_ros.tools.bag_process import _resolve, PROGRESS_MIN_MESSAGES
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

EXIT_INPUT_ERROR = 2
#: Default: attitude statistics start this long after the first truth stamp [s] (as the demo).
SETTLE_S = 60.0
TRUTH_SUN = 'truth/sun_vector'
TRUTH_ATTITUDE = 'truth/attitude'
TRUTH_ILLUMINANCE = 'truth/illuminance'
EST_SUN = 'ipss/sun_vector'
EST_QUALITY = 'ipss/sun_quality'
EST_ATTITUDE = 'attitude'
EST_SMOOTHED = 'attitude/smoothed'
CSV_COLUMNS = (
    'stamp_ns',
    't_s',
    'illuminance_lx',
    'truth_x',
    'truth_y',
    'truth_z',
    'est_x',
    'est_y',
    'est_z',
    'sun_error_deg',
    'sun_sigma_deg',
    'attitude_error_deg',
    'rate_error_deg_s',
    'smoothed_attitude_error_deg',
    'smoothed_rate_error_deg_s',
)
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Evaluation:
    """Per-stamp errors (columns of :data:`CSV_COLUMNS`) and the summary figures."""

    table: FloatArray  # (N, len(CSV_COLUMNS) - 1): every column but stamp_ns
    stamps_ns: NDArray[np.int64]
    summary: dict[str, float]


def _vec(m: Any) -> FloatArray:
    return np.array([m.vector.x, m.vector.y, m.vector.z], dtype=float)


def _att(m: Any) -> FloatArray:
    o, w = m.pose.pose.orientation, m.twist.twist.angular
    return np.array([o.x, o.y, o.z, o.w, w.x, w.y, w.z], dtype=float)


def read_topics(bag: Path | str, *, progress: bool | None = None) -> dict[str, dict[int, Any]]:
    """
    ``{name: {stamp_ns: value}}`` of the evaluated topics (last message wins per stamp).

    Values: 3-vectors for the sun topics, ``vector.z`` (1σ [rad]) for the quality,
    ``[qx, qy, qz, qw, wx, wy, wz]`` for the attitudes, lux for the illuminance.

    :raises BagError: unreadable bag, or no ``truth/sun_vector``.
    """
    conv = {
        TRUTH_SUN: _vec,
        EST_SUN: _vec,
        EST_QUALITY: lambda m: float(m.vector.z),
        TRUTH_ATTITUDE: _att,
        EST_ATTITUDE: _att,
        EST_SMOOTHED: _att,
        TRUTH_ILLUMINANCE: lambda m: float(m.illuminance),
    }
    out: dict[str, dict[int, Any]] = {name: {} for name in conv}
    with BagReader(bag) as reader:
        names = {name: _resolve(reader.topics, name) for name in conv}
        if names[TRUTH_SUN] is None:
            raise BagError(
                bag,
                f'no {TRUTH_SUN} topic: nothing to evaluate against (topics: '
                f'{", ".join(sorted(reader.topics))})',
            )
        wanted = {t: n for n, t in names.items() if t is not None}
        reader.check_types(list(wanted))
        total = sum(reader.topics[t].message_count for t in wanted)
        show = total >= PROGRESS_MIN_MESSAGES if progress is None else progress
        for m in tqdm(
            reader.messages(list(wanted)),
            total=total,
            desc='evaluate: read',
            unit='msg',
            disable=not show,
            leave=False,
        ):
            msg = reader.deserialize(m)
            name = wanted[m.topic]
            out[name][stamp_ns_of(msg)] = conv[name](msg)
    return out


def evaluate(data: dict[str, dict[int, Any]], *, settle_s: float = SETTLE_S) -> Evaluation:
    """Errors per truth stamp and the Table-4-style figures (module docstring)."""
    truth = data[TRUTH_SUN]
    stamps = sorted(truth)
    t0 = stamps[0]
    nan = math.nan
    rows = []
    smoothed = data.get(EST_SMOOTHED, {})

    def att_errors(att_t: FloatArray | None, att_e: FloatArray | None) -> tuple[float, float]:
        if att_t is None or att_e is None:
            return nan, nan
        return (
            float(np.degrees(quat_angle_rad(att_e[:4], att_t[:4]))),
            float(np.degrees(np.linalg.norm(att_e[4:] - att_t[4:]))),
        )

    for s in stamps:
        est = data[EST_SUN].get(s)
        err = float(np.degrees(angle_between_rad(est, truth[s]))) if est is not None else nan
        att_t = data[TRUTH_ATTITUDE].get(s)
        att_err, rate_err = att_errors(att_t, data[EST_ATTITUDE].get(s))
        sm_att_err, sm_rate_err = att_errors(att_t, smoothed.get(s))
        e = est if est is not None else (nan, nan, nan)
        rows.append(
            (
                (s - t0) / 1e9,
                data[TRUTH_ILLUMINANCE].get(s, nan),
                *truth[s],
                *e,
                err,
                math.degrees(data[EST_QUALITY].get(s, nan)),
                att_err,
                rate_err,
                sm_att_err,
                sm_rate_err,
            )
        )
    table = np.array(rows, dtype=float)
    t_s, lux, sun_err, att_err, rate_err = (
        table[:, 0],
        table[:, 1],
        table[:, 8],
        table[:, 10],
        table[:, 11],
    )
    have = np.isfinite(sun_err)
    sunlit = lux > 0.0  # NaN (no illuminance truth) counts as not sunlit
    lit = sun_err[sunlit & have]
    settled = np.isfinite(att_err) & (t_s >= settle_s)
    n = len(stamps)

    def stat(fn: Any, x: FloatArray) -> float:
        return float(fn(x)) if x.size else nan

    summary = {
        'epochs': float(n),
        'sunlit_epochs': float(sunlit.sum()),
        'sun_vectors_sunlit': float((sunlit & have).sum()),
        'sun_vectors_eclipse': float((~sunlit & have).sum()),
        'sun_availability': float((sunlit & have).sum() / sunlit.sum()) if sunlit.any() else nan,
        'sun_error_mean_deg': stat(np.mean, lit),
        'sun_error_rms_deg': stat(lambda x: np.sqrt(np.mean(x**2)), lit),
        'sun_error_p95_deg': stat(lambda x: np.percentile(x, 95), lit),
        'sun_error_max_deg': stat(np.max, lit),
        'attitude_outputs': float(np.isfinite(att_err).sum()),
        'attitude_availability': float(np.isfinite(att_err).sum() / n),
        'settle_s': float(settle_s),
        'attitude_error_mean_deg': stat(np.mean, att_err[settled]),
        'attitude_error_p95_deg': stat(lambda x: np.percentile(x, 95), att_err[settled]),
        'rate_error_mean_deg_s': stat(np.mean, rate_err[settled]),
    }
    if smoothed:
        sm_att, sm_rate = table[:, 12], table[:, 13]
        sm_settled = np.isfinite(sm_att) & (t_s >= settle_s)
        both = sm_settled & settled
        fwd_mean, sm_mean = stat(np.mean, att_err[both]), stat(np.mean, sm_att[both])
        summary.update(
            {
                'smoothed_outputs': float(np.isfinite(sm_att).sum()),
                'smoothed_attitude_error_mean_deg': stat(np.mean, sm_att[sm_settled]),
                'smoothed_attitude_error_p95_deg': stat(
                    lambda x: np.percentile(x, 95), sm_att[sm_settled]
                ),
                'smoothed_rate_error_mean_deg_s': stat(np.mean, sm_rate[sm_settled]),
                'forward_attitude_error_mean_common_deg': fwd_mean,
                'smoothed_attitude_error_mean_common_deg': sm_mean,
                'smoothed_to_forward_mean_ratio': (
                    sm_mean / fwd_mean if math.isfinite(fwd_mean) and fwd_mean > 0.0 else nan
                ),
            }
        )
    return Evaluation(table=table, stamps_ns=np.asarray(stamps, dtype=np.int64), summary=summary)


_LABELS = {
    'epochs': ('epochs (truth stamps)', '{:.0f}'),
    'sunlit_epochs': ('sunlit epochs', '{:.0f}'),
    'sun_vectors_sunlit': ('sun vectors, sunlit', '{:.0f}'),
    'sun_vectors_eclipse': ('sun vectors in eclipse', '{:.0f}'),
    'sun_availability': ('sun-vector availability (sunlit)', '{:.4f}'),
    'sun_error_mean_deg': ('sun-vector error, mean [deg]', '{:.4f}'),
    'sun_error_rms_deg': ('sun-vector error, RMS [deg]', '{:.4f}'),
    'sun_error_p95_deg': ('sun-vector error, p95 [deg]', '{:.4f}'),
    'sun_error_max_deg': ('sun-vector error, max [deg]', '{:.4f}'),
    'attitude_outputs': ('attitude outputs', '{:.0f}'),
    'attitude_availability': ('attitude availability (outputs / epochs)', '{:.4f}'),
    'settle_s': ('settle time [s]', '{:g}'),
    'attitude_error_mean_deg': ('attitude error after settle, mean [deg]', '{:.4f}'),
    'attitude_error_p95_deg': ('attitude error after settle, p95 [deg]', '{:.4f}'),
    'rate_error_mean_deg_s': ('body-rate error after settle, mean [deg/s]', '{:.6f}'),
    'smoothed_outputs': ('smoothed attitude outputs', '{:.0f}'),
    'smoothed_attitude_error_mean_deg': (
        'smoothed attitude error after settle, mean [deg]',
        '{:.4f}',
    ),
    'smoothed_attitude_error_p95_deg': (
        'smoothed attitude error after settle, p95 [deg]',
        '{:.4f}',
    ),
    'smoothed_rate_error_mean_deg_s': (
        'smoothed body-rate error after settle, mean [deg/s]',
        '{:.6f}',
    ),
    'forward_attitude_error_mean_common_deg': (
        'forward attitude error, mean over the epochs both have [deg]',
        '{:.4f}',
    ),
    'smoothed_attitude_error_mean_common_deg': (
        'smoothed attitude error, mean over the epochs both have [deg]',
        '{:.4f}',
    ),
    'smoothed_to_forward_mean_ratio': ('smoothed / forward mean attitude error', '{:.3f}'),
}


def write_outputs(ev: Evaluation, out: Path, *, title: str) -> dict[str, Path]:
    """
    Write errors.csv, summary.md, summary.csv and errors.png into ``out``.

    Return their paths.
    """
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        'errors_csv': out / 'errors.csv',
        'summary_md': out / 'summary.md',
        'summary_csv': out / 'summary.csv',
        'plot': out / 'errors.png',
    }
    with paths['errors_csv'].open('w', newline='', encoding='utf-8') as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for s, row in zip(ev.stamps_ns.tolist(), ev.table.tolist()):
            w.writerow([s, *(repr(x) for x in row)])
    with paths['summary_csv'].open('w', newline='', encoding='utf-8') as f:
        w = csv.writer(f)
        w.writerow(['figure', 'value'])
        for k, v in ev.summary.items():
            w.writerow([k, repr(v)])
    lines = [f'# {title}', '', '| figure | value |', '|---|---|']
    lines += [
        f'| {_LABELS[k][0]} | {_LABELS[k][1].format(v) if math.isfinite(v) else "n/a"} |'
        for k, v in ev.summary.items()
    ]
    paths['summary_md'].write_text('\n'.join(lines) + '\n', encoding='utf-8')
    _plot(ev.table, paths['plot'], title)
    return paths


def _plot(table: FloatArray, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    t = table[:, 0]
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    axes[0].plot(t, table[:, 8], '.', ms=2, label='sun-vector error')
    axes[0].plot(t, table[:, 9], '.', ms=1, alpha=0.5, label='driver 1-sigma (a-posteriori)')
    axes[0].set_ylabel('[deg]')
    axes[0].set_title(title)
    axes[1].plot(t, table[:, 10], '-', lw=0.8, label='attitude error')
    axes[1].set_ylabel('[deg]')
    axes[2].plot(t, table[:, 11], '-', lw=0.8, label='body-rate error')
    if np.isfinite(table[:, 12]).any():
        axes[1].plot(t, table[:, 12], '-', lw=0.8, label='smoothed attitude error')
        axes[2].plot(t, table[:, 13], '-', lw=0.8, label='smoothed body-rate error')
    axes[2].set_ylabel('[deg/s]')
    axes[2].set_xlabel('time since the first truth stamp [s]')
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc='upper right')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; exit 0, or 2 for bad input."""
    p = argparse.ArgumentParser(
        prog='python -m ipss_ros.tools.evaluate', description=(__doc__ or '').split('\n\n')[0]
    )
    p.add_argument('bag', help='bag with truth/* topics and the estimates')
    p.add_argument(
        '--out',
        type=Path,
        default=None,
        help='output directory (default: <bag>_eval beside the bag)',
    )
    p.add_argument(
        '--settle-s',
        type=float,
        default=SETTLE_S,
        help=f'attitude statistics start after this [s] (default {SETTLE_S:g})',
    )
    a = p.parse_args(argv)
    bag = Path(a.bag)
    out = a.out if a.out is not None else bag.parent / f'{bag.name}_eval'
    try:
        data = read_topics(bag)
        ev = evaluate(data, settle_s=a.settle_s)
        paths = write_outputs(ev, out, title=f'{bag.name}: estimates vs truth')
    except BagError as err:
        print(f'evaluate: error: {err}', file=sys.stderr)
        return EXIT_INPUT_ERROR
    except OSError as err:
        print(f'evaluate: error: {out}: cannot write: {err}', file=sys.stderr)
        return EXIT_INPUT_ERROR
    print(paths['summary_md'].read_text(encoding='utf-8'))
    print('written: ' + ', '.join(str(p) for p in paths.values()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
