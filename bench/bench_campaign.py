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
Campaign scaling: the same seeded runs serially, on 1 and on 2 Dask workers.

Per-run cost and overhead.

Runs ``--runs`` runs of ``config/campaign_example.yaml`` (its perturbations and scenarios; the run
length from ``--duration-s``) three times in one process, with the same seeds:

* **serial**: in this process, no Dask (the baseline);
* **1 worker**: a LocalCluster with one worker process;
* **2 workers**: a LocalCluster with two worker processes.

Printed: wall times (cluster start-up and a one-minute warm-up run in every worker apart), the sum
of the runs' own compute times (``compute_s``, measured inside each run), the speed-up 1 → 2
workers (target ≥ 1.8×), and the scheduling overhead two ways — 1 worker against serial, ``(wall_1
− wall_serial) / wall_serial``, and ``1 − Σ compute_s / (workers × wall)`` (idle worker time, which
includes the tail of the last runs) — against the ≤ 5 % target; then the per-run cost per simulated
second and the projection of a 1000-run campaign of 24 h runs. Records of the three executions are
checked identical (apart from ``compute_s``). The machine's load average is printed at start and
end: on a shared machine the scaling figure is bounded by the cores other processes leave free.

Usage: ``.venv/bin/python bench/bench_campaign.py [--runs 8] [--duration-s 1200] [--config
config/campaign_example.yaml]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
from pathlib import Path
import shlex
import sys
import time

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from ipss_ros.tools import campaign as cp  # noqa: E402
from ipss_ros.tools.dask_pool import task_pool  # noqa: E402


def _warm_up(cfg: cp.CampaignConfig) -> None:
    """Warm the imports, nominal configurations and numba kernels of a run (a one-minute run)."""
    cp.run_one(dataclasses.replace(cfg, duration_s=60.0), 0)


def _execute(cfg: cp.CampaignConfig, workers: int | None) -> tuple[float, float, dict[int, dict]]:
    """
    (cluster start-up s, wall s of the runs, records) with ``workers`` Dask workers.

    (None: serial).
    """
    t0 = time.perf_counter()
    with task_pool(workers=0 if workers is None else workers) as pool:
        pool.wait_for_workers(
            workers or 1
        )  # the start-up is timed apart, with a warm-up run in every worker
        pool.on_every_worker(_warm_up, cfg)
        t1 = time.perf_counter()
        records = dict(
            pool.run(cp.run_one, [(i, (cfg, i)) for i in range(cfg.runs)], progress=False)
        )
        t2 = time.perf_counter()
    return t1 - t0, t2 - t1, records


def _strip(records: dict[int, dict]) -> dict[int, str]:
    out = {}
    for i, r in records.items():
        r = json.loads(json.dumps(r))
        r.get('metrics', {}).pop('compute_s', None)
        r.get('metrics', {}).pop('cpu_s', None)
        out[i] = json.dumps(r, sort_keys=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--runs', type=int, default=8)
    ap.add_argument('--duration-s', type=float, default=1200.0, help='simulated seconds per run')
    ap.add_argument('--config', default=str(REPO / 'config' / 'campaign_example.yaml'))
    a = ap.parse_args()
    cfg = dataclasses.replace(cp.load_campaign(a.config), runs=a.runs, duration_s=a.duration_s)
    print(f"# command: {shlex.join([sys.executable.replace(str(REPO) + '/', ''), *sys.argv])}")
    print(
        f'# {a.runs} runs of {a.duration_s:g} simulated s ({Path(a.config).name}: its scenarios '
        'and perturbations); '
        f'load average at start {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs'
    )
    rows = {}
    cpus: dict[str, float] = {}
    for label, workers in (('serial', None), ('1 worker', 1), ('2 workers', 2)):
        start, wall, records = _execute(cfg, workers)
        compute = sum(r['metrics']['compute_s'] for r in records.values() if r['status'] == 'ok')
        cpu = sum(r['metrics']['cpu_s'] for r in records.values() if r['status'] == 'ok')
        rows[label] = (workers or 1, start, wall, compute, records)
        cpus[label] = cpu
        print(
            f'{label:10s} start-up {start:6.1f} s  wall {wall:7.1f} s  sum of run compute '
            f'{compute:7.1f} s  CPU {cpu:7.1f} s  '
            f'load {os.getloadavg()[0]:.2f}'
        )
    ref = _strip(rows['serial'][4])
    same = all(_strip(r[4]) == ref for r in rows.values())
    _, _, w_serial, c_serial, _ = rows['serial']
    _, _, w1, c1, _ = rows['1 worker']
    _, _, w2, c2, _ = rows['2 workers']
    print()
    print(
        f"records identical in the three executions (compute_s aside): {'yes' if same else 'NO'}"
    )
    print(f'speed-up 1 -> 2 workers: {w1 / w2:.2f}x (target >= 1.8x)')
    print(
        f'scheduling overhead, 1 worker vs serial: {100 * (w1 - w_serial) / w_serial:+.1f} % of '
        'the work (target <= 5 %)'
    )
    print(
        'CPU of the runs in a worker / in this process: 1 worker '
        f"{cpus['1 worker'] / cpus['serial']:.2f}x, "
        f"2 workers {cpus['2 workers'] / cpus['serial']:.2f}x (the cost of running on Dask, less "
        'sensitive to other load)'
    )
    for label, (w, _, wall, comp, _) in rows.items():
        if label != 'serial':
            print(
                f'idle worker time, {label}: {100 * (1 - comp / (w * wall)):.1f} % (1 - sum '
                'compute / (workers x wall))'
            )
    per_sim_s = cpus['serial'] / (a.runs * a.duration_s)
    print(
        f"per-run cost: {c_serial / a.runs:.1f} s wall, {cpus['serial'] / a.runs:.1f} s CPU for "
        f'{a.duration_s:g} simulated s = '
        f'{1e3 * per_sim_s:.2f} CPU-ms per simulated s (serial)'
    )
    day = per_sim_s * 86_400.0
    print(
        f'projection from the CPU time: one 24 h run {day / 60:.1f} CPU-min; 1000 such runs '
        f'{1000 * day / 3600:.0f} CPU-h = '
        + ', '.join(
            f"{1000 * day / 3600 / (n * 2):.1f} h on {n} machine{'s' if n > 1 else ''} of 2 cores"
            for n in (1, 4, 16, 64)
        )
    )
    print(f'# load average at end {os.getloadavg()[0]:.2f}')
    return 0 if same and not math.isnan(w2) else 1


if __name__ == '__main__':
    sys.exit(main())
