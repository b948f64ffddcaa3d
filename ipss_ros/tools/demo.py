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
The main job: the simulated Q-SAT stack end to end, recorded to MCAP and evaluated.

Starts, as processes, ``bag_recorder`` (every topic, MCAP, ``use_sim_time``),
``ipss_driver`` and ``sun_mag_attitude`` (``use_sim_time``), then ``truth_sim`` (a scenario of
``config/scenarios.yaml`` faster than real time, driving ``/clock``; it waits until the
recorder and the estimators are subscribed). When the simulation ends the nodes are stopped
(the recorder closes the bag) and :mod:`ipss_ros.tools.evaluate` turns the bag into

* ``<out>/bag/``: the rosbag2 MCAP recording (replay it with ``bag_player``, open it in Foxglove);
* ``<out>/errors.csv``: per epoch the sun-vector, attitude and body-rate errors vs truth;
* ``<out>/summary.md``, ``<out>/summary.csv``: the Table-4-style figures;
* ``<out>/errors.png``: the errors over time (Fig.-17 style);
* ``<out>/logs/``: every node's log.

Usage: ``python -m ipss_ros.tools.demo [--scenario NAME] [--rtf N] [--duration-s S] [--out DIR]``;
the default is one orbit of the spring-equinox dawn-dusk scenario at 50x real time (about
two minutes). ``--scenario changsha_pass_20210325 --duration-s 0`` runs the on-orbit pass of
Figs. 18-19, where the sun and the field are within ~15 deg of anti-parallel for minutes and
the attitude about their common line is weakly observed (the paper's remark in Section 4.2).
"""

from __future__ import annotations

import argparse
from pathlib import Path
import shutil
import sys
import time

from geometry_msgs.msg import Vector3Stamped
from ipss_ros.bag import BagError
from ipss_ros.core.sim.simulator import default_scenarios_path, load_scenarios
from ipss_ros.tools.evaluate import evaluate, read_topics, SETTLE_S, write_outputs
from ipss_ros.tools.stack import Stack
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from tqdm import tqdm

#: Wait this long for the nodes to come up and match [s].
START_TIMEOUT_S = 30.0
#: After the simulation ends, let the last estimates reach the recorder [s].
DRAIN_S = 2.0


def run_demo(scenario: str, rtf: float, duration_s: float, out: Path) -> int:
    """Run the stack once and evaluate its recording; returns a process exit code."""
    sc = load_scenarios(default_scenarios_path())[scenario]
    duration = duration_s or sc.duration_s
    n_epochs = int(round(duration / sc.step_s)) + 1
    bag = out / 'bag'
    if bag.exists():
        shutil.rmtree(bag)  # the recorder refuses to overwrite; this directory belongs to the demo
    out.mkdir(parents=True, exist_ok=True)
    print(f'scenario {scenario}: {sc.description}')
    print(f'simulating {duration:g} s ({n_epochs} epochs) at {rtf:g}x real time; outputs in {out}')
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('ipss_demo_progress', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    seen: set[int] = set()
    qos = QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=500, reliability=ReliabilityPolicy.RELIABLE
    )
    node.create_subscription(
        Vector3Stamped, 'truth/sun_vector', lambda m: seen.add(m.header.stamp.sec), qos
    )
    stack = Stack(out / 'logs')
    try:
        stack.start('bag_recorder', f'output:={bag}', use_sim_time=True)
        stack.start('ipss_driver', use_sim_time=True)
        stack.start('sun_mag_attitude', use_sim_time=True)
        deadline = time.monotonic() + START_TIMEOUT_S
        while (
            node.count_publishers('ipss/sun_vector') == 0 or node.count_publishers('attitude') == 0
        ) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        # ipss/raw: driver + recorder; magnetometer and gnss/odom: attitude node + recorder
        sim = stack.start(
            'truth_sim',
            f'scenario:={scenario}',
            f'real_time_factor:={rtf}',
            f'duration_s:={float(duration)}',
            'wait_for_subscribers:=2',
        )
        with tqdm(total=n_epochs, unit='epoch', desc='simulated epochs', mininterval=1.0) as bar:
            while sim.proc.poll() is None and not stack.failed():
                executor.spin_once(timeout_sec=0.05)
                bar.update(len(seen) - bar.n)
            end = time.monotonic() + DRAIN_S
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
            bar.update(len(seen) - bar.n)
        failed = stack.failed()
    finally:
        codes = stack.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    for n in failed:
        print(
            f'node {n.name} failed (exit {n.proc.returncode}); its log:\n{n.log_text()[-3000:]}',
            file=sys.stderr,
        )
    bad_exit = {k: v for k, v in codes.items() if v != 0}
    if failed or bad_exit:
        print(f"nodes exited with errors: {bad_exit}; logs in {out / 'logs'}", file=sys.stderr)
        return 1
    try:
        ev = evaluate(read_topics(bag), settle_s=min(SETTLE_S, 0.5 * duration))
        paths = write_outputs(
            ev, out, title=f'{scenario}: truth_sim + ipss_driver + sun_mag_attitude vs truth'
        )
    except BagError as err:
        print(f'demo: the recording cannot be evaluated: {err}', file=sys.stderr)
        return 1
    print(paths['summary_md'].read_text(encoding='utf-8'))
    print(
        f"bag: {bag}\nsummary: {paths['summary_md']} and {paths['summary_csv']}\nplots: "
        f"{paths['plot']}\n"
        f"per-epoch errors: {paths['errors_csv']}\nnode logs: {out / 'logs'}"
    )
    return 0


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        '--scenario', default='equinox_ltdn18', help='scenario in config/scenarios.yaml'
    )
    p.add_argument(
        '--rtf',
        type=float,
        default=50.0,
        help='real-time factor of the simulation (0 = as fast as possible)',
    )
    p.add_argument(
        '--duration-s',
        type=float,
        default=5700.0,
        help="simulated duration [s] (default: one orbit); 0 = the scenario's",
    )
    p.add_argument('--out', type=Path, default=Path('out/demo'), help='output directory')
    a = p.parse_args(argv)
    sys.exit(run_demo(a.scenario, a.rtf, a.duration_s, a.out))


if __name__ == '__main__':
    main()
