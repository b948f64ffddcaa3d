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
Benchmark: offline processing of a mission-length bag (issue 5: a 24 h bag at 1 Hz in ≤ 10 s).

Input (synthesised once into a temporary directory, not timed): 86 400 ``/ipss/raw`` frames at
1 Hz (``sensor_msgs/BatteryState``, the driver's input convention) plus one
``/magnetometer`` reading per frame, MCAP with zstd chunks, written through
``ipss_ros.bag.BagWriter``. The frames come from the truth generator of the unit tests
(``test/truth.py``): sun directions uniform on the sphere (so the run mixes every cell
geometry, including directions the albedo culling leaves with too few cells), per-cell
temperatures uniform in −25…60 °C, eq.-6 currents through the core cell model with the
shipped ``config/qsat.yaml`` cells, 5 mV voltage noise. Field readings are a fixed 30 µT
vector plus 250 nT noise (they are only copied).

Timed, best of ``--repeats``
    * ``bag_process``: :func:`ipss_ros.tools.bag_process.process_bag` (read + decode every
      frame, stamp gate, screening, one vectorised ``estimate_batch``, copy every input
      message — as the input's compressed chunks, unchanged — plus ``ipss/sun_vector`` and
      ``ipss/sun_quality``; no attitude filter);
    * baseline in the same run: a plain message-by-message copy of the same bag (read every
      message, write its bytes into a new bag with the same compression) — the I/O floor of a
      tool that handles every message (bag_process, copying chunks, can beat it).

With ``--attitude`` the input is instead a simulated telemetry bag
(:func:`ipss_ros.tools.make_sample_bags.make_pass_bag`: scenario ``equinox_ltdn18``, the
``truth_sim`` configuration with the built-in zonal albedo; ``ipss/raw``, ``magnetometer``,
``gnss/odom``, ``magnetorquer/dipole`` and truth at 1 Hz) and ``bag_process`` runs with
``attitude=True`` (the attitude pipeline over every epoch as well:
:mod:`ipss_ros.core.attitude.batch`, compiled MEKF steps, in a thread while the outputs are
written), followed by the offline smoother's ``attitude/smoothed`` unless ``--no-smooth``
(:mod:`ipss_ros.core.attitude.smoother`; ``bench/bench_smoother.py`` measures it).

Target: ``bag_process`` ≤ 10 s → PASS / FAIL. Other processes may share the 2 cores; the load
average is printed.

With ``--baseline TREE`` (another checkout of the package, e.g. a ``git worktree add`` of an
earlier commit) the same input is also processed by that tree's ``process_bag`` in a
subprocess, alternating with this tree's runs, and the ratio of the best times is printed.

Run: ``.venv/bin/python bench/bench_bag_process.py [--hours 24] [--repeats 2] [--attitude
[--no-smooth]] [--baseline TREE]``
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
import shlex
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))
sys.path.insert(0, str(REPO))

from ipss_ros.bag import (  # noqa: E402, I100
    BagReader,
    BagWriter,
    MessageFactory,  # noqa: E402
)
from ipss_ros.params.files import DEFAULT_PARAMS, node_values  # noqa: E402
from ipss_ros.tools.bag_process import process_bag  # noqa: E402
import truth  # noqa: E402  (test/truth.py: shared truth generator)

TARGET_S = 10.0
EPOCH_NS = 1_616_641_485_000_000_000  # 2021-03-25T03:04:45Z


def synthesise(path: Path, n: int, seed: int) -> None:
    """Write the benchmark input bag (module docstring)."""
    from ipss_ros.params.driver import build_config

    cells = build_config(node_values(DEFAULT_PARAMS, 'ipss_driver')).estimator.cells
    tr = truth.make_truth(cells, n=n, seed=seed, noise_v=0.005)
    rng = np.random.default_rng(seed + 1)
    mag = np.array([2e-5, -1e-5, 2e-5]) + rng.normal(scale=250e-9, size=(n, 3))
    with BagWriter(path, compression='zstd') as w:
        reg = w.registry
        make = MessageFactory(reg)
        BatteryState = reg.message_class('sensor_msgs/msg/BatteryState')
        MagneticField = reg.message_class('sensor_msgs/msg/MagneticField')
        w.add_topic('/ipss/raw', 'sensor_msgs/msg/BatteryState')
        w.add_topic('/magnetometer', 'sensor_msgs/msg/MagneticField')
        nan = math.nan
        cov = np.diag(np.full(3, 250e-9**2)).reshape(9)
        v32 = tr.voltage_v.astype(np.float32)
        t32 = tr.temp_c.astype(np.float32)
        for k in range(n):
            t = EPOCH_NS + k * 1_000_000_000
            w.write_message(
                '/ipss/raw',
                t,
                BatteryState(
                    header=make.header(t, 'qsat_body'),
                    voltage=nan,
                    temperature=nan,
                    current=nan,
                    charge=nan,
                    capacity=nan,
                    design_capacity=nan,
                    percentage=nan,
                    power_supply_status=0,
                    power_supply_health=0,
                    power_supply_technology=0,
                    present=True,
                    cell_voltage=v32[k],
                    cell_temperature=t32[k],
                    location='',
                    serial_number='',
                ),
            )
            w.write_message(
                '/magnetometer',
                t,
                MagneticField(
                    header=make.header(t, 'qsat_body'),
                    magnetic_field=make.vector3(mag[k]),
                    magnetic_field_covariance=cov.copy(),
                ),
            )


def plain_copy(src: Path, dst: Path) -> int:
    """Read every message and write its bytes into a new bag (same topics, QoS, zstd)."""
    n = 0
    with BagReader(src) as r, BagWriter(dst, compression='zstd') as w:
        for name, info in r.topics.items():
            w.add_topic(name, info.msgtype, offered_qos=info.offered_qos)
        for m in r.messages():
            w.write(m.topic, m.log_time_ns, m.data)
            n += 1
    return n


def _time_tree(tree: Path, src: Path, out: Path, attitude: bool) -> float:
    """
    ``process_bag`` of another checkout on ``src``, timed in a subprocess [s].

    (its import not timed).
    """
    code = (
        'import sys, time, shutil; from pathlib import Path; import ipss_ros; '
        f'assert Path(ipss_ros.__file__).resolve().is_relative_to(Path({str(tree.resolve())!r})); '
        'from ipss_ros.tools.bag_process import process_bag; t0 = time.perf_counter(); '
        f'process_bag(Path({str(src)!r}), Path({str(out)!r}), attitude={attitude}, '
        'progress=False); '
        f'print(time.perf_counter() - t0); shutil.rmtree({str(out)!r})'
    )
    env = {**os.environ, 'PYTHONPATH': str(tree.resolve())}
    done = subprocess.run(
        [sys.executable, '-c', code], check=True, env=env, cwd=tree, capture_output=True, text=True
    )
    return float(done.stdout.split()[-1])


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        '--hours', type=float, default=24.0, help='bag length at 1 Hz [h] (issue 5: 24)'
    )
    p.add_argument(
        '--repeats', type=int, default=2, help='timed runs of each case (best is reported)'
    )
    p.add_argument('--seed', type=int, default=1)
    p.add_argument(
        '--attitude',
        action='store_true',
        help='simulated telemetry bag, and the attitude filter too',
    )
    p.add_argument(
        '--no-smooth',
        dest='smooth',
        action='store_false',
        help="with --attitude, this tree's run without the offline smoother",
    )
    p.add_argument(
        '--baseline',
        type=Path,
        default=None,
        help='another checkout of the package, timed on the same input',
    )
    a = p.parse_args()
    n = int(round(a.hours * 3600))
    print('command:', shlex.join([Path(sys.executable).name, *sys.argv]))
    print(f'load average at start: {os.getloadavg()[0]:.2f}; {os.cpu_count()} CPUs')
    with tempfile.TemporaryDirectory(prefix='bench_bag_process_') as tmp:
        src = Path(tmp) / 'in'
        t0 = time.perf_counter()
        if a.attitude:
            from ipss_ros.tools.make_sample_bags import make_pass_bag

            src = make_pass_bag(
                tmp, seed=a.seed, scenario='equinox_ltdn18', duration_s=a.hours * 3600.0
            ).bag
            n = int(round(a.hours * 3600)) + 1
        else:
            synthesise(src, n, a.seed)
        size = sum(f.stat().st_size for f in src.iterdir())
        what = (
            'simulated telemetry (raw, field, GNSS, commands, truth)'
            if a.attitude
            else f'{n} field readings'
        )
        print(
            f'input: {n} frames ({a.hours:g} h at 1 Hz) + {what}, {size / 1e6:.1f} MB, '
            'synthesised in '
            f'{time.perf_counter() - t0:.1f} s (not timed)\n'
        )
        best_proc = best_copy = best_base = math.inf
        report = None
        for i in range(a.repeats):
            if a.baseline is not None:
                best_base = min(
                    best_base, _time_tree(a.baseline, src, Path(tmp) / f'base{i}', a.attitude)
                )
            out = Path(tmp) / f'copy{i}'
            t0 = time.perf_counter()
            copied = plain_copy(src, out)
            best_copy = min(best_copy, time.perf_counter() - t0)
            shutil.rmtree(out)
            out = Path(tmp) / f'proc{i}'
            t0 = time.perf_counter()
            report = process_bag(
                src, out, attitude=a.attitude, smooth=a.smooth, progress=False
            )
            best_proc = min(best_proc, time.perf_counter() - t0)
            shutil.rmtree(out)
        assert report is not None
        print(f"{'case':34s} {'best [s]':>9s} {'frames/s':>10s} {'ratio':>6s}")
        print(
            f"{'plain read+write copy (baseline)':34s} {best_copy:9.2f} {n / best_copy:10.0f} "
            f'{1.0:6.2f}'
        )
        label = (
            ('bag_process (batch + MEKF + RTS)' if a.smooth else 'bag_process (batch + MEKF)')
            if a.attitude
            else 'bag_process (driver batch)'
        )
        print(f'{label:34s} {best_proc:9.2f} {n / best_proc:10.0f} {best_proc / best_copy:6.2f}')
        if a.baseline is not None:
            print(
                f"{'the same, by ' + a.baseline.name:34s} {best_base:9.2f} {n / best_base:10.0f} "
                f'{best_base / best_copy:6.2f}'
            )
            print(f'this tree / {a.baseline}: {best_proc / best_base:.3f}')
        print(
            f'\nbaseline copied {copied} messages; bag_process: {report.sun_vectors} sun vectors '
            f'from {report.frames} frames '
            f'({", ".join(f"{k} {v}" for k, v in sorted(report.reasons.items()))})'
        )
        verdict = 'PASS' if best_proc <= TARGET_S * a.hours / 24.0 else 'FAIL'
        print(
            f'target: {TARGET_S:g} s for 24 h (scaled to {TARGET_S * a.hours / 24.0:g} s for '
            f'{a.hours:g} h): {verdict}'
        )
    print(f'load average at end: {os.getloadavg()[0]:.2f}')


if __name__ == '__main__':
    main()
