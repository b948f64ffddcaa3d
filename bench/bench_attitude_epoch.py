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
Benchmark: the live attitude pipeline's cost per epoch (``sun_mag_attitude``'s work per stamp).

Input (simulated once, not timed): ``--seconds`` of the ``equinox_ltdn18`` scenario at 1 Hz from
the core simulator (``ipss_ros.core.sim.simulator``, the built-in zonal albedo) with the
driver's estimator on every frame (``core.sun.estimator.estimate``, the ``ipss_driver``
configuration of ``config/qsat.yaml``): per epoch a GNSS fix, a sun vector with its 1σ (when
valid), a magnetometer reading and the commanded magnetorquer dipole.

Timed: :class:`~ipss_ros.core.attitude.pipeline.AttitudePipeline` (the ``sun_mag_attitude``
configuration) fed epoch by epoch as the node feeds it — ``add_orbit_fix``, ``submit`` sun and
field, ``submit_dipole``, ``flush`` — each epoch timed alone (``perf_counter_ns``); the first
``--skip`` epochs (start-up, QUEST initialisation, a first compilation) are left out. Each tree
runs in its own process; with ``--baseline TREE`` (e.g. a ``git worktree add`` of an earlier
commit) the baseline runs in the same invocation, rounds alternating, and the ratios of the
medians are printed, with the largest difference between the two trees' attitude outputs.

Run: ``.venv/bin/python bench/bench_attitude_epoch.py [--seconds 900] [--rounds 2] [--baseline
TREE]``
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def simulate(path: Path, seconds: float, seed: int) -> None:
    """Return the scenario's inputs to the pipeline, into ``path`` (npz)."""
    sys.path.insert(0, str(REPO))
    from dataclasses import replace

    from ipss_ros.core.sim import simulator as sim
    from ipss_ros.core.sun.estimator import estimate
    from ipss_ros.params.driver import build_config as driver_config
    from ipss_ros.params.files import DEFAULT_PARAMS, node_values

    drv = node_values(DEFAULT_PARAMS, 'ipss_driver')
    est_cfg = driver_config({**drv, 'disabled_cells': drv.get('disabled_cells') or None}).estimator
    sc = replace(
        sim.load_scenarios(sim.default_scenarios_path())['equinox_ltdn18'], duration_s=seconds
    )
    simulator = sim.Simulator(
        sim.SimConfig(scenario=sc, cells=est_cfg.cells, seed=seed, albedo_map_file='')
    )
    rows: dict[str, list] = {
        k: [] for k in ('stamp', 'r', 'v', 'sun_ok', 'sun', 'sigma', 'mag', 'dipole')
    }
    for k in range(len(simulator)):
        s = simulator.step(k)
        e = estimate(est_cfg, voltage_v=s.voltage_v, temp_c=s.temp_meas_c)
        for key, value in (
            ('stamp', s.stamp_ns),
            ('r', s.gnss_r_i_m),
            ('v', s.gnss_v_i_m_s),
            ('sun_ok', bool(e.valid)),
            ('sun', e.sun_b if e.valid else np.zeros(3)),
            ('sigma', e.sigma_post_rad if e.valid else np.nan),
            ('mag', s.mag_meas_b_t),
            ('dipole', s.dipole_b_am2),
        ):
            rows[key].append(value)
    np.savez(path, **{k: np.asarray(v) for k, v in rows.items()})


def worker(tree: Path, inputs: Path, skip: int, result: Path) -> None:
    """
    Time the pipeline of ``tree`` on ``inputs``.

    Per-epoch times [ns] and the outputs into ``result``.
    """
    sys.path.insert(0, str(tree))
    import ipss_ros
    from ipss_ros.core.attitude.pipeline import AttitudePipeline
    from ipss_ros.params.attitude import build_config
    from ipss_ros.params.files import DEFAULT_PARAMS, node_values

    assert Path(ipss_ros.__file__).resolve().is_relative_to(tree.resolve()), ipss_ros.__file__
    with np.load(inputs) as f:
        d = {
            k: f[k] for k in f.files
        }  # into memory: an npz reads an array from the zip at every access
    pipe = AttitudePipeline(build_config(node_values(DEFAULT_PARAMS, 'sun_mag_attitude')))
    times, stamps, quats = [], [], []
    for k in range(d['stamp'].size):
        stamp = int(d['stamp'][k])
        t0 = time.perf_counter_ns()
        pipe.add_orbit_fix(stamp_ns=stamp, r_i_m=d['r'][k], v_i_m_s=d['v'][k])
        if d['sun_ok'][k]:
            pipe.submit(
                'sun', stamp_ns=stamp, vector_b=d['sun'][k], sigma_rad=float(d['sigma'][k])
            )
        pipe.submit('mag', stamp_ns=stamp, vector_b=d['mag'][k])
        pipe.submit_dipole(stamp_ns=stamp, dipole_b_am2=d['dipole'][k])
        outs = pipe.flush(stamp)
        times.append(time.perf_counter_ns() - t0)
        for o in outs:
            stamps.append(o.stamp_ns)
            quats.append(o.q_ib)
    np.savez(
        result,
        times=np.asarray(times[skip:]),
        stamps=np.asarray(stamps),
        q=np.asarray(quats),
        initialisations=pipe.stats.initialisations,
    )


def run_tree(tree: Path, inputs: Path, skip: int, tmp: Path, tag: str) -> dict:
    result = tmp / f'{tag}.npz'
    env = {**os.environ, 'OPENBLAS_NUM_THREADS': '1', 'PYTHONPATH': str(tree)}
    subprocess.run(
        [
            sys.executable,
            str(Path(__file__).resolve()),
            '--worker',
            str(tree),
            '--inputs',
            str(inputs),
            '--skip',
            str(skip),
            '--result',
            str(result),
        ],
        check=True,
        env=env,
    )
    r = np.load(result)
    return {
        'times': r['times'],
        'stamps': r['stamps'],
        'q': r['q'],
        'inits': int(r['initialisations']),
    }


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument('--seconds', type=float, default=900.0, help='simulated span at 1 Hz [s]')
    p.add_argument('--skip', type=int, default=60, help='epochs left out at the start')
    p.add_argument(
        '--rounds', type=int, default=2, help='alternating rounds (baseline, this tree)'
    )
    p.add_argument('--seed', type=int, default=1)
    p.add_argument(
        '--baseline',
        type=Path,
        default=None,
        help='another checkout of the package to time in the same run',
    )
    p.add_argument('--worker', type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument('--inputs', type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument('--result', type=Path, default=None, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker is not None:
        worker(a.worker, a.inputs, a.skip, a.result)
        return
    print('command:', ' '.join(sys.argv))
    print(
        f'load average at start: {os.getloadavg()[0]:.2f} (other processes share the cores: '
        'compare ratios, not absolutes)'
    )
    trees = [('this', REPO)] + ([('baseline', a.baseline.resolve())] if a.baseline else [])
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        inputs = tmp / 'inputs.npz'
        simulate(inputs, a.seconds, a.seed)
        pooled: dict[str, list[np.ndarray]] = {name: [] for name, _ in trees}
        last: dict[str, dict] = {}
        print(
            f'{"round":>5s} {"tree":>9s} {"median us":>10s} {"mean us":>9s} {"p99 us":>8s} '
            f'{"epochs":>7s}'
        )
        for rnd in range(a.rounds):
            for name, tree in reversed(trees):  # the baseline first in every round
                r = run_tree(tree, inputs, a.skip, tmp, f'{name}{rnd}')
                t = r['times'] * 1e-3
                pooled[name].append(t)
                last[name] = r
                print(
                    f'{rnd:5d} {name:>9s} {np.median(t):10.1f} {t.mean():9.1f} '
                    f'{np.percentile(t, 99):8.1f} {t.size:7d}'
                )
        summary = {name: float(np.median(np.concatenate(ts))) for name, ts in pooled.items()}
        print(
            '\npooled median per epoch: '
            + ', '.join(f'{n} {v:.1f} us' for n, v in summary.items())
        )
        if a.baseline:
            ratios = [
                float(np.median(x) / np.median(b))
                for x, b in zip(pooled['this'], pooled['baseline'])
            ]
            print(
                'this / baseline (median per epoch): pooled '
                f'{summary["this"] / summary["baseline"]:.3f}, per round '
                + ', '.join(f'{x:.3f}' for x in ratios)
            )
            x, b = last['this'], last['baseline']
            if x['stamps'].tolist() == b['stamps'].tolist():
                d = 2.0 * np.minimum(
                    np.linalg.norm(x['q'] - b['q'], axis=1),
                    np.linalg.norm(x['q'] + b['q'], axis=1),
                )
                print(
                    f'outputs: the same {x["stamps"].size} stamps; largest attitude difference '
                    f'{d.max():.2e} rad; '
                    f'QUEST initialisations {x["inits"]} / {b["inits"]}'
                )
            else:
                print(f'outputs: DIFFERENT stamps ({x["stamps"].size} / {b["stamps"].size})')
        print(json.dumps({'median_us': summary}))


if __name__ == '__main__':
    main()
