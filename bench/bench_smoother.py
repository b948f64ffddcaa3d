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
Benchmark: the offline RTS smoother of ``bag_process --attitude`` against the forward filter.

Input (simulated once per scenario into a temporary directory, not timed): a telemetry bag of
``--hours`` from :func:`ipss_ros.tools.make_sample_bags.make_pass_bag` (``ipss/raw``,
``magnetometer``, ``gnss/odom``, ``magnetorquer/dipole`` and truth at 1 Hz, the shipped
``truth_sim`` configuration with the built-in zonal albedo), for each ``--scenarios`` entry of
``config/scenarios.yaml`` (default: ``equinox_ltdn18`` and ``equinox_ltdn18_realistic``, the
latter with the truth-only perturbations the filter does not model). The bag maker has no TOMS
standard-deviation map with the zonal albedo, so a scenario with ``cloud_variability`` runs
without the day's cloud field (every other perturbation kept), as ``<name>_noclouds`` of a
temporary copy of the scenarios file; the output says so.

Per scenario, in the same run:

* baseline: ``process_bag(attitude=True, smooth=False)`` (the forward filter only), timed;
* ``process_bag(attitude=True)`` (the forward filter, then the smoother's ``attitude/smoothed``),
  timed; the backward pass alone (:func:`ipss_ros.core.attitude.smoother.smooth`) is timed
  inside it, and the record's size printed;
* :func:`ipss_ros.tools.evaluate.evaluate` of the second output against the bag's truth: mean and
  p95 attitude error and mean rate error after ``--settle-s``, forward and smoothed, over the
  same epochs, and their ratio.

Target (issue 10): smoothed mean attitude error ≤ 0.70 × the forward filter's → PASS / FAIL.
The extra time is reported (the aim: < 1.5 s of backward pass for 24 h, i.e. scaled by
``--hours`` / 24). Other processes may share the 2 cores; the load average is printed.

Run: ``.venv/bin/python bench/bench_smoother.py [--hours 2] [--scenarios equinox_ltdn18
equinox_ltdn18_realistic] [--seed 1] [--settle-s 600]``
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import shlex
import shutil
import sys
import tempfile
import time
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from ipss_ros.core.attitude import smoother  # noqa: E402
from ipss_ros.core.sim.simulator import default_scenarios_path, load_scenarios  # noqa: E402
from ipss_ros.params.files import DEFAULT_PARAMS  # noqa: E402
from ipss_ros.tools.bag_process import process_bag  # noqa: E402
from ipss_ros.tools.evaluate import evaluate, read_topics  # noqa: E402
from ipss_ros.tools.make_sample_bags import make_pass_bag  # noqa: E402

TARGET_RATIO = 0.70
AIM_BACKWARD_24H_S = 1.5


class _TimedSmooth:
    """Wrap :func:`smoother.smooth` to time the backward pass inside ``process_bag``."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.record_bytes = 0
        self._real = smoother.smooth

    def __call__(self, record: smoother.SmootherRecord) -> Any:
        self.record_bytes = record.nbytes
        t0 = time.perf_counter()
        out = self._real(record)
        self.seconds = time.perf_counter() - t0
        return out

    def __enter__(self) -> _TimedSmooth:
        smoother.smooth = self
        return self

    def __exit__(self, *exc: object) -> None:
        smoother.smooth = self._real


def _bag_scenario(tmp: str, scenario: str) -> tuple[str, Path]:
    """
    Return the scenario name and params file for :func:`make_pass_bag` (module docstring).

    A scenario with ``cloud_variability`` becomes ``<name>_noclouds`` in a copy of the scenarios
    file that a copy of the params file names.
    """
    import yaml

    scenarios = load_scenarios(default_scenarios_path())
    pert = dict(scenarios[scenario].perturbations) if scenario in scenarios else {}
    if not pert.get('cloud_variability'):
        return scenario, Path(DEFAULT_PARAMS)
    with open(default_scenarios_path(), encoding='utf-8') as f:
        raw = yaml.safe_load(f)
    name = f'{scenario}_noclouds'
    raw[name] = {**raw[scenario], 'perturbations': {**pert, 'cloud_variability': False}}
    raw[name]['description'] = f'{scenario} without the cloud field'
    scen_path = Path(tmp) / 'scenarios.yaml'
    scen_path.write_text(yaml.safe_dump(raw), encoding='utf-8')
    with open(DEFAULT_PARAMS, encoding='utf-8') as f:
        params = yaml.safe_load(f)
    key = next(k for k in params if k.endswith('truth_sim'))
    params[key]['ros__parameters']['scenarios_file'] = str(scen_path)
    params_path = Path(tmp) / 'params.yaml'
    params_path.write_text(yaml.safe_dump(params), encoding='utf-8')
    return name, params_path


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument('--hours', type=float, default=2.0, help='simulated length [h]')
    p.add_argument(
        '--scenarios',
        nargs='+',
        default=['equinox_ltdn18', 'equinox_ltdn18_realistic'],
        help='scenarios of config/scenarios.yaml',
    )
    p.add_argument('--seed', type=int, default=1)
    p.add_argument(
        '--settle-s',
        type=float,
        default=600.0,
        help='error statistics start this long after the first epoch [s] (the filter converges)',
    )
    a = p.parse_args()
    print('command:', shlex.join([Path(sys.executable).name, *sys.argv]))
    print(f'load average at start: {os.getloadavg()[0]:.2f}; {os.cpu_count()} CPUs')
    # compile (and cache) the kernels outside the timings
    with tempfile.TemporaryDirectory(prefix='bench_smoother_') as tmp:
        # (a scenario that starts in sunlight: a bag without one sun vector is another matter)
        warm = make_pass_bag(tmp, seed=a.seed, scenario='equinox_ltdn18', duration_s=120.0).bag
        process_bag(warm, Path(tmp) / 'warm', attitude=True, progress=False)
    rows = []
    for scenario in a.scenarios:
        with tempfile.TemporaryDirectory(prefix='bench_smoother_') as tmp:
            t0 = time.perf_counter()
            scenario, params = _bag_scenario(tmp, scenario)
            src = make_pass_bag(
                tmp,
                seed=a.seed,
                scenario=scenario,
                duration_s=a.hours * 3600.0,
                params_file=params,
            ).bag
            print(
                f'{scenario}: {a.hours:g} h simulated in {time.perf_counter() - t0:.0f} s '
                '(not timed)'
            )
            t0 = time.perf_counter()
            process_bag(src, Path(tmp) / 'fwd', attitude=True, smooth=False, progress=False)
            t_fwd = time.perf_counter() - t0
            shutil.rmtree(Path(tmp) / 'fwd')
            with _TimedSmooth() as timed:
                t0 = time.perf_counter()
                rep = process_bag(src, Path(tmp) / 'out', attitude=True, progress=False)
                t_sm = time.perf_counter() - t0
            ev = evaluate(
                read_topics(Path(tmp) / 'out', progress=False), settle_s=a.settle_s
            ).summary
            rows.append((scenario, ev, t_fwd, t_sm, timed, rep))
    print()
    print(
        f"{'scenario':28s} {'':9s} {'mean [deg]':>10s} {'p95 [deg]':>10s} {'rate [deg/s]':>12s}"
    )
    verdicts = []
    for scenario, ev, *_ in rows:
        print(
            f"{scenario:28s} {'forward':9s} {ev['attitude_error_mean_deg']:10.4f} "
            f"{ev['attitude_error_p95_deg']:10.4f} {ev['rate_error_mean_deg_s']:12.6f}"
        )
        print(
            f"{'':28s} {'smoothed':9s} {ev['smoothed_attitude_error_mean_deg']:10.4f} "
            f"{ev['smoothed_attitude_error_p95_deg']:10.4f} "
            f"{ev['smoothed_rate_error_mean_deg_s']:12.6f}"
        )
        ratio = ev['smoothed_to_forward_mean_ratio']
        verdict = 'PASS' if ratio <= TARGET_RATIO else 'FAIL'
        verdicts.append(verdict)
        print(
            f"{'':28s} {'ratio':9s} {ratio:10.3f} "
            f"{ev['smoothed_attitude_error_p95_deg'] / ev['attitude_error_p95_deg']:10.3f} "
            f"{ev['smoothed_rate_error_mean_deg_s'] / ev['rate_error_mean_deg_s']:12.3f}  "
            f'(mean target <= {TARGET_RATIO:.2f}: {verdict})'
        )
    print()
    print(
        f"{'scenario':28s} {'forward [s]':>11s} {'+smoother [s]':>13s} {'extra [s]':>9s} "
        f"{'backward [s]':>12s} {'record [MB]':>11s} {'smoothed':>9s}"
    )
    for scenario, _, t_fwd, t_sm, timed, rep in rows:
        print(
            f'{scenario:28s} {t_fwd:11.2f} {t_sm:13.2f} {t_sm - t_fwd:9.2f} '
            f'{timed.seconds:12.2f} {timed.record_bytes / 1e6:11.1f} '
            f'{rep.smoothed_outputs:9d}'
        )
    aim = AIM_BACKWARD_24H_S * a.hours / 24.0
    worst = max(r[4].seconds for r in rows)
    print(
        f'\nbackward pass: worst {worst:.2f} s for {a.hours:g} h, {worst * 24.0 / a.hours:.2f} s '
        f'scaled to 24 h (aim {AIM_BACKWARD_24H_S:g} s for 24 h, {aim:.2f} s here: '
        f"{'PASS' if worst <= aim else 'FAIL'})"
    )
    print(f"smoothed / forward mean attitude error <= {TARGET_RATIO:.2f}: {', '.join(verdicts)}")
    print(f'load average at end: {os.getloadavg()[0]:.2f}')


if __name__ == '__main__':
    main()
