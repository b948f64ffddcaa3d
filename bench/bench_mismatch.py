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
The mismatch matrix.

The stack on truth that disagrees with the filter, one perturbation at a time and all together.

Issue 10 item 2. For each case and each of the four Table-4 orbits (equinox / solstice × LTDN 18:00
/ 12:00) the simulator runs with the truth-only perturbations of the case
(:mod:`ipss_ros.core.sim.perturbations`, magnitudes from the ``perturbations`` block of the
``*_realistic`` scenarios in ``config/scenarios.yaml``) and feeds the driver's estimator and the
attitude pipeline in-process (:func:`ipss_ros.tools.inprocess.run_case`, the runner
``bench/bench_table4.py`` uses, here in its per-epoch mode, which records the NIS of every update:
TOMS albedo, Table-2 hardware errors, 5 mV ADC, 250 nT magnetometer, filter inertia +10 %, the
filter told the commanded dipole). Cases:

* ``baseline``: no perturbation (Table 4's setting);
* one row per perturbation group of :data:`ipss_ros.params.truth_sim.PERTURBATION_GROUPS`
  alone (``closed_loop``: the controller steers with the stack's own output, not the truth);
* ``all_no_field``: every group except the geomagnetic model error; ``all``: every group
  (150 nT RMS field error); ``all_field300``: every group with a 300 nT RMS field error.

Printed per case and orbit: attitude error mean / p95 / max after ``--settle-s`` and per-axis roll
/ pitch / yaw means [deg], rate error [deg/s], the filter's start (first output), time to < 1°
and until it stays < 1° (also counted from the start) and < 0.5° [s],
the mean NEES (3 DOF) and NIS (sun 2 DOF, field 3 with the calibrated field update) with the 99 %
band of each mean (the effective number of independent samples accounts for their correlation) —
then a Markdown summary over the orbits (range) for the README. Results are appended as JSON lines
to ``--out`` as they finish, so a long run can be stopped and its finished cases kept.

Usage: ``python bench/bench_mismatch.py [--hours 24] [--jobs 2] [--cases all baseline ...]
[--scenarios equinox_ltdn18 ...] [--modelled-control] [--out out/bench_mismatch.jsonl]``;
``--from-out`` prints the tables of the results already in ``--out`` without running anything.
The issue asks for 24 h per case: about 4–5 min of CPU per case and orbit (simulator, driver and
the compiled filter; ~11 s per simulated hour), so the whole matrix at 24 h is hours of a 2-core
machine; shorter runs say so in the output.
"""

from __future__ import annotations

import argparse
from concurrent.futures import as_completed, ProcessPoolExecutor
import json
import math
import os
from pathlib import Path
import sys
import time
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from ipss_ros.core.sim.simulator import default_scenarios_path  # noqa: E402, I100
from ipss_ros.params.truth_sim import PERTURBATION_GROUPS  # noqa: E402
from ipss_ros.tools.inprocess import CaseSpec, run_case, RunResult  # noqa: E402

ORBITS = ('equinox_ltdn18', 'equinox_ltdn12', 'solstice_ltdn18', 'solstice_ltdn12')
#: The scenario whose ``perturbations`` block holds the realistic magnitudes (the four share it).
PRESET_SCENARIO = 'equinox_ltdn18_realistic'
ALL_CASES = ('all', 'all_no_field', 'all_field300', 'baseline') + tuple(PERTURBATION_GROUPS)


def realistic_preset() -> dict[str, Any]:
    """Return the realistic perturbation values (``perturbations`` of :data:`PRESET_SCENARIO`)."""
    doc = yaml.safe_load(default_scenarios_path().read_text(encoding='utf-8'))
    return dict(doc[PRESET_SCENARIO]['perturbations'])


def case_overrides(case: str, preset: dict[str, Any], *, external_control: bool) -> dict[str, Any]:
    """``truth_sim`` parameter values of one matrix case."""
    if case == 'baseline':
        groups: tuple[str, ...] = ()
    elif case in ('all', 'all_field300'):
        groups = tuple(PERTURBATION_GROUPS)
    elif case == 'all_no_field':
        groups = tuple(g for g in PERTURBATION_GROUPS if g != 'field_error')
    elif case in PERTURBATION_GROUPS:
        groups = (case,)
    else:
        raise SystemExit(f"unknown case {case!r}; known: {', '.join(ALL_CASES)}")
    out = {k: preset[k] for g in groups for k in PERTURBATION_GROUPS[g] if k in preset}
    if case == 'all_field300':
        out['field_error_rms_t'] = 3.0e-7
    if 'control_attitude_source' in out and external_control:
        out['control_attitude_source'] = 'external'
    return out


def _row(r: RunResult) -> str:
    ax = '/'.join(f'{x:.2f}' for x in r.axis_mean_deg)
    nis = ' '.join(f'{k} {v.mean:.2f} [{v.band[0]:.2f},{v.band[1]:.2f}]' for k, v in r.nis.items())
    return (
        f'{r.label:16s} {r.scenario:16s} {r.att_mean_deg:7.3f} {r.att_p95_deg:7.3f} '
        f'{r.att_max_deg:7.2f} {ax:>16s} '
        f'{r.rate_mean_deg_s:8.5f} {r.first_output_s:6.0f} {r.time_below_1deg_s:6.0f} '
        f'{r.convergence_s:6.0f} {r.convergence_s - r.first_output_s:6.0f} '
        f'{r.time_stay_below_05deg_s:6.0f} '
        f'{r.nees.mean:6.2f} [{r.nees.band[0]:.2f},{r.nees.band[1]:.2f}]  {nis}  '
        f'({r.compute_s:.0f} s)'
    )


def _span(values: list[float], fmt: str, unit: str = '') -> str:
    """
    ``lo–hi`` over the orbits.

    (NaN = the error never gets / ends below the threshold: "never").
    """
    vals = [v for v in values if not math.isnan(v)]
    if not vals:
        return 'never'
    lo, hi = format(min(vals), fmt), format(max(vals), fmt)
    text = (lo if lo == hi else f'{lo}–{hi}') + unit
    return text if len(vals) == len(values) else f'{text} ({len(values) - len(vals)}× never)'


def markdown(results: list[RunResult], cases: list[str]) -> str:
    """One row per case: the range over the orbits of each figure."""
    lines = [
        '| case | orbits | attitude mean | p95 | max | roll / pitch / yaw mean | rate | filter '
        'starts after | < 1° after | stays < 1° after | (after the start) | stays < 0.5° after '
        '| NEES (3) | NEES in its 99 % band | NIS sun (2) / field (3) |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for case in cases:
        rs = [r for r in results if r.label == case]
        if not rs:
            continue
        axes = ' / '.join(_span([r.axis_mean_deg[i] for r in rs], '.2f') for i in range(3))
        inside = sum(r.nees.consistent for r in rs)
        lines.append(
            f"| {case} | {len(rs)} | {_span([r.att_mean_deg for r in rs], '.3f', '°')} | "
            f"{_span([r.att_p95_deg for r in rs], '.2f', '°')} "
            f"| {_span([r.att_max_deg for r in rs], '.2f', '°')} | {axes} ° | "
            f"{_span([r.rate_mean_deg_s for r in rs], '.4f', ' °/s')} "
            f"| {_span([r.first_output_s for r in rs], '.0f', ' s')} "
            f"| {_span([r.time_below_1deg_s for r in rs], '.0f', ' s')} | "
            f"{_span([r.convergence_s for r in rs], '.0f', ' s')} | "
            f"{_span([r.convergence_s - r.first_output_s for r in rs], '.0f', ' s')} "
            f"| {_span([r.time_stay_below_05deg_s for r in rs], '.0f', ' s')} | "
            f"{_span([r.nees.mean for r in rs], '.1f')} "
            f"| {inside} of {len(rs)} | {_span([r.nis['sun'].mean for r in rs], '.2f')} / "
            f"{_span([r.nis['mag'].mean for r in rs], '.2f')} |"
        )
    return '\n'.join(lines)


def load_results(path: Path) -> list[RunResult]:
    """Return the results of a ``--out`` file (the last line of each case and orbit wins)."""
    latest: dict[tuple[str, str], RunResult] = {}
    for line in path.read_text(encoding='utf-8').splitlines():
        d = json.loads(line)
        d.pop('hours'), d.pop('seed')
        r = RunResult.from_dict(d)
        latest[(r.label, r.scenario)] = r
    return list(latest.values())


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        '--hours',
        type=float,
        default=24.0,
        help='simulated hours per case and orbit (the issue: 24)',
    )
    p.add_argument(
        '--settle-s', type=float, default=600.0, help='attitude statistics start after this [s]'
    )
    p.add_argument('--jobs', type=int, default=2, help='cases simulated in parallel')
    p.add_argument('--seed', type=int, default=1)
    p.add_argument(
        '--cases',
        nargs='*',
        default=list(ALL_CASES),
        help=f"cases to run (default all: {', '.join(ALL_CASES)})",
    )
    p.add_argument('--scenarios', nargs='*', default=list(ORBITS))
    p.add_argument(
        '--modelled-control',
        action='store_true',
        help="closed_loop: steer with the preset's modelled estimate, not the stack's own output",
    )
    p.add_argument(
        '--out',
        default=str(REPO / 'out' / 'bench_mismatch.jsonl'),
        help='JSON lines of the finished cases',
    )
    p.add_argument(
        '--from-out',
        action='store_true',
        help='print the tables of the results already in --out, run nothing',
    )
    a = p.parse_args()
    if a.from_out:
        results = load_results(Path(a.out))
        for r in sorted(
            results,
            key=lambda r: (ALL_CASES.index(r.label) if r.label in ALL_CASES else 99, r.scenario),
        ):
            print(_row(r))
        print()
        print(markdown(results, [c for c in ALL_CASES if any(r.label == c for r in results)]))
        return
    preset = realistic_preset()
    print('command:', ' '.join(sys.argv))
    print(
        f'load average at start: {os.getloadavg()[0]:.2f} (2 cores); {a.hours:g} h per case and '
        'orbit at 1 Hz'
        f"{'' if a.hours >= 24 else ' (the issue asks for 24 h: a shorter run)'}, statistics "
        f'after {a.settle_s:g} s, seed {a.seed}'
    )
    print(
        f'realistic magnitudes from {PRESET_SCENARIO} in {default_scenarios_path().name}; closed '
        'loop on '
        f"{'a modelled estimate' if a.modelled_control else 'the stack output'}\n"
    )
    specs = [
        CaseSpec(
            scenario=sc,
            hours=a.hours,
            label=case,
            settle_s=a.settle_s,
            seed=a.seed,
            nis=True,
            overrides=tuple(
                sorted(
                    case_overrides(case, preset, external_control=not a.modelled_control).items()
                )
            ),
        )
        for case in a.cases
        for sc in a.scenarios
    ]
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    print(
        f"{'case':16s} {'orbit':16s} {'att':>7s} {'p95':>7s} {'max':>7s} {'r/p/y':>16s} "
        f"{'rate':>8s} {'start':>6s} {'<1°':>6s} {'st<1°':>6s} {'-start':>6s} "
        f"{'st<.5°':>6s} {'NEES [99 % band]':>20s}  NIS sun / mag [99 % band]"
    )
    results: list[RunResult] = []
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=a.jobs) as pool, out.open('a', encoding='utf-8') as log:
        futures = {pool.submit(run_case, s): s for s in specs}
        for fut in as_completed(futures):
            r = fut.result()
            results.append(r)
            print(_row(r), flush=True)
            log.write(json.dumps({'hours': a.hours, 'seed': a.seed, **r.as_dict()}) + '\n')
            log.flush()
    print(
        f"\n{len(results)} runs in {time.perf_counter() - t0:.0f} s wall; 'never' = the error "
        'ends above the threshold\n'
    )
    print(markdown(results, a.cases))


if __name__ == '__main__':
    main()
