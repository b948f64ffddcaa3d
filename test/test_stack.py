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
End-to-end test of the stack: ``truth_sim`` + ``ipss_driver`` + ``sun_mag_attitude`` as processes.

The three nodes run through :class:`ipss_ros.tools.stack.Stack` with ``config/qsat.yaml``:
``truth_sim`` plays scenario ``equinox_ltdn18`` (albedo, Table 2 hardware errors, 250 nT
magnetometer, as shipped) for :data:`DURATION_S` simulated seconds at
:data:`REAL_TIME_FACTOR` and drives ``/clock``; the two estimator nodes run with
``use_sim_time``. A test-side node collects ``truth/attitude`` vs ``attitude`` and
``truth/sun_vector`` vs ``ipss/sun_vector`` by stamp. ``truth_sim`` ends by itself
(``exit_when_done``); the others are stopped with SIGINT; every exit code must be 0.

Epochs that ``truth_sim`` publishes before discovery completes (up to a few seconds of wall
time) do not reach the other processes, so coverage is counted from the estimator's first
output on.

A second test runs the demo (``python -m ipss_ros.tools.demo``) briefly and checks its files.
"""

from __future__ import annotations

from collections.abc import Iterator
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any

from conftest import node_env, REPO_ROOT
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from ipss_ros.core.frames import angle_between_rad, quat_angle_rad
from ipss_ros.core.sim.simulator import default_scenarios_path, load_scenarios
from ipss_ros.nodes.common import stamp_to_ns
from ipss_ros.tools.stack import NodeHandle, Stack
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

NS = 1_000_000_000
SCENARIO = 'equinox_ltdn18'
DURATION_S = 300.0
REAL_TIME_FACTOR = 25.0
#: Accuracy is assessed over the last SETTLE_WINDOW_S of the run (the filter converges from
#: QUEST in about a minute of simulated time, see test_sun_mag_attitude_node.py).
SETTLE_WINDOW_S = 150.0
#: Attitude error bounds over that window. Offline runs of the same core pipeline on this
#: scenario with albedo give ~0.4° mean; the sun vector is the weak sensor (albedo on the
#: cells biases it by up to a few degrees, the driver's ~1–3° mean error below), the field
#: adds 250 nT/|B| ≈ 0.5–0.7° per epoch. The bounds leave a factor ~4 over the offline mean
#: for the different noise realisation and the epochs the processes drop, and the max
#: allows a few-degree albedo excursion.
ATT_MEAN_DEG = 1.5
ATT_MAX_DEG = 4.0
#: Body-rate error bound (mean over the window): the gyro-free filter reports a rate 1σ of ~0.01
#: °/s after two minutes (0.005 °/s measured); the bound is twice that, loose enough for the sun
#: vector's albedo bias, tight enough to catch a filter that does not track the rate (the orbit
#: rate itself is 0.064 °/s).
RATE_MEAN_DEG_S = 0.02
#: Mean sun-vector error bound of the driver (issue 4 and the paper's Table 4: ~1–2° with albedo).
SUN_MEAN_DEG = 3.0
#: Fraction of truth epochs after the estimator's first output that must have an estimate.
MIN_COVERAGE = 0.9
START_TIMEOUT_S = 30.0
RELIABLE = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE
)


class Monitor:
    """Test-side node: truth and estimates by stamp, and the attitude node's diagnostics."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self.truth_att: dict[int, np.ndarray] = {}
        self.att: dict[int, np.ndarray] = {}
        self.att_count: dict[int, int] = {}
        self.truth_sun: dict[int, np.ndarray] = {}
        self.sun: dict[int, np.ndarray] = {}
        self.diags: list[dict[str, str]] = []
        node.create_subscription(
            Odometry, 'truth/attitude', lambda m: self._odom(self.truth_att, m), RELIABLE
        )
        node.create_subscription(Odometry, 'attitude', self._on_att, RELIABLE)
        node.create_subscription(
            Vector3Stamped, 'truth/sun_vector', lambda m: self._vec(self.truth_sun, m), RELIABLE
        )
        node.create_subscription(
            Vector3Stamped, 'ipss/sun_vector', lambda m: self._vec(self.sun, m), RELIABLE
        )
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)

    @staticmethod
    def _odom(store: dict[int, np.ndarray], msg: Odometry) -> None:
        o, w = msg.pose.pose.orientation, msg.twist.twist.angular
        store[stamp_to_ns(msg.header.stamp)] = np.array([o.x, o.y, o.z, o.w, w.x, w.y, w.z])

    def _on_att(self, msg: Odometry) -> None:
        s = stamp_to_ns(msg.header.stamp)
        self._odom(self.att, msg)
        self.att_count[s] = self.att_count.get(s, 0) + 1

    @staticmethod
    def _vec(store: dict[int, np.ndarray], msg: Vector3Stamped) -> None:
        store[stamp_to_ns(msg.header.stamp)] = np.array([msg.vector.x, msg.vector.y, msg.vector.z])

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == 'sun_mag_attitude: attitude':
                d = {kv.key: kv.value for kv in status.values}
                d['_message'] = status.message
                self.diags.append(d)


@pytest.fixture
def monitor() -> Iterator[tuple[Monitor, Any]]:
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('test_stack_monitor', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield Monitor(node), executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def spin_for(executor: Any, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


def test_stack_attitude_vs_truth(monitor: tuple[Monitor, Any], tmp_path: Path) -> None:
    mon, executor = monitor
    node = mon.node
    stack = Stack(tmp_path / 'logs')
    try:
        stack.start('ipss_driver', use_sim_time=True)
        stack.start('sun_mag_attitude', use_sim_time=True)
        # the estimator side listens, and is heard, before the simulation starts publishing
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline and not (
            node.count_publishers('ipss/sun_vector')
            and node.count_publishers('attitude')
            and node.count_subscribers('ipss/raw')
            and node.count_subscribers('magnetometer')
            and node.count_subscribers('gnss/odom')
            and node.count_subscribers('ipss/sun_vector') >= 2
        ):
            executor.spin_once(timeout_sec=0.1)
            assert not stack.failed(), [n.log_text() for n in stack.failed()]
        # wait_for_subscribers: truth_sim holds its first epoch until the estimator inputs are
        # subscribed (rcl ignores the override for a truth_sim that does not declare it)
        sim = stack.start(
            'truth_sim',
            f'scenario:={SCENARIO}',
            f'real_time_factor:={REAL_TIME_FACTOR}',
            f'duration_s:={DURATION_S}',
            'wait_for_subscribers:=1',
        )
        wall_limit = time.monotonic() + DURATION_S / REAL_TIME_FACTOR + START_TIMEOUT_S
        while sim.proc.poll() is None and time.monotonic() < wall_limit and not stack.failed():
            executor.spin_once(timeout_sec=0.05)
        assert sim.proc.poll() == 0, f'truth_sim: exit {sim.proc.poll()}\n{sim.log_text()[-3000:]}'
        spin_for(executor, 1.0)  # the last estimates trail the last truth by up to max_wait_s
        assert not stack.failed(), [(n.name, n.log_text()[-2000:]) for n in stack.failed()]
    finally:
        codes = stack.stop()
    logs = {n.name: n.log_text() for n in stack.nodes}
    if codes != {'ipss_driver': 0, 'sun_mag_attitude': 0, 'truth_sim': 0}:
        for name, text in logs.items():  # printed whole: pytest shortens an assertion message
            print(f'--- {name} (exit {codes.get(name)}) ---\n{text[-6000:]}')
    assert codes == {'ipss_driver': 0, 'sun_mag_attitude': 0, 'truth_sim': 0}, codes
    assert not any('Traceback' in text for text in logs.values()), logs

    stamps = sorted(mon.truth_att)
    assert len(stamps) >= 0.5 * (DURATION_S + 1), f'{len(stamps)} truth epochs reached the monitor'
    assert mon.att, f'no attitude output\n{logs["sun_mag_attitude"][-3000:]}\n{mon.diags[-1:]}'
    # one output per stamp: the sun vector (through the driver) and the field of an epoch are
    # fused. A sun vector that comes later than max_wait_s (wall time) after the field is still
    # used, as a second update at the same stamp; on a loaded machine that may happen rarely.
    repeated = [s for s, n in mon.att_count.items() if n > 1]
    assert (
        len(repeated) <= 0.01 * len(mon.att_count) and max(mon.att_count.values()) <= 2
    ), repeated
    epoch_ns = load_scenarios(default_scenarios_path())[SCENARIO].epoch_ns
    assert all(
        (s - epoch_ns) % NS == 0 and 0 <= s - epoch_ns <= DURATION_S * NS for s in mon.att
    ), 'stamp not of a simulated epoch'
    first = min(mon.att)
    after = [s for s in stamps if s >= first]
    coverage = sum(s in mon.att for s in after) / len(after)
    end = stamps[-1]
    window = [s for s in after if s >= end - SETTLE_WINDOW_S * NS and s in mon.att]
    att_err = np.array(
        [math.degrees(float(quat_angle_rad(mon.att[s][:4], mon.truth_att[s][:4]))) for s in window]
    )
    rate_err = np.array(
        [
            math.degrees(float(np.linalg.norm(mon.att[s][4:] - mon.truth_att[s][4:])))
            for s in window
        ]
    )
    lit = [s for s in mon.truth_sun if s in mon.sun]
    sun_err = np.array(
        [math.degrees(float(angle_between_rad(mon.sun[s], mon.truth_sun[s]))) for s in lit]
    )
    print(
        f'\n{len(stamps)} truth epochs, first estimate {(first - stamps[0]) / NS:.0f} s after '
        f'the first truth, coverage {100 * coverage:.1f} %; '
        f'last {SETTLE_WINDOW_S:.0f} s ({len(window)} epochs): attitude error mean '
        f'{att_err.mean():.3f} deg, max {att_err.max():.3f} deg, '
        f'rate error mean {rate_err.mean():.4f} deg/s; sun-vector error mean '
        f'{sun_err.mean():.3f} deg over {len(lit)} epochs'
    )
    assert coverage >= MIN_COVERAGE, (coverage, mon.diags[-1:])
    assert len(window) >= MIN_COVERAGE * SETTLE_WINDOW_S
    assert att_err.mean() < ATT_MEAN_DEG and att_err.max() < ATT_MAX_DEG
    assert rate_err.mean() < RATE_MEAN_DEG_S
    assert len(lit) >= MIN_COVERAGE * len(after) and sun_err.mean() < SUN_MEAN_DEG
    d = mon.diags[
        -1
    ]  # diagnostics run on the sim clock: the last one may precede the last outputs
    assert (
        d['initialised'] == 'true'
        and d['divergences'] == '0'
        and int(d['published']) <= len(mon.att)
    ), d


def test_demo_short_run(tmp_path: Path) -> None:
    out = tmp_path / 'demo'
    proc = subprocess.run(
        [
            sys.executable,
            '-m',
            'ipss_ros.tools.demo',
            '--duration-s',
            '60',
            '--rtf',
            '30',
            '--out',
            str(out),
        ],
        env=node_env(),
        cwd=REPO_ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        timeout=120,
    )
    logs = (
        {p.name: p.read_text(errors='replace')[-1500:] for p in (out / 'logs').glob('*.log')}
        if (out / 'logs').is_dir()
        else {}
    )
    assert proc.returncode == 0, (proc.stdout[-3000:], logs)
    for name in ('errors.csv', 'errors.png', 'summary.md'):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    header = (out / 'errors.csv').read_text(encoding='utf-8').splitlines()[0].split(',')
    assert {'stamp_ns', 'sun_error_deg', 'attitude_error_deg', 'rate_error_deg_s'} <= set(header)
    assert (out / 'errors.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'attitude' in (out / 'summary.md').read_text(encoding='utf-8')
    assert not any('Traceback' in text for text in logs.values()), logs
    assert os.environ.get('ROS_DOMAIN_ID')  # the demo's nodes stayed in this test's domain


def test_stop_aborts_a_node_that_ignores_sigint_with_its_traceback_in_the_log(
    tmp_path: Path,
) -> None:
    # A stand-in for a hung node: ignores SIGINT, sleeps in a named function. Stack.stop must
    # not wait for ever: SIGABRT after the timeout, and faulthandler's traceback (the function
    # where it hangs) in the log.
    stack = Stack(tmp_path / 'logs')
    stack.log_dir.mkdir(parents=True)
    log = stack.log_dir / 'stuck.log'
    code = (
        'import signal, sys, time\n'
        'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
        'def stuck_in_shutdown():\n'
        '    print("ready", flush=True)\n'
        '    time.sleep(60)\n'
        'stuck_in_shutdown()\n'
    )
    with open(log, 'wb') as f:
        proc = subprocess.Popen(
            [sys.executable, '-c', code], env=stack.env, stdout=f, stderr=subprocess.STDOUT
        )
    stack.nodes.append(NodeHandle('stuck', proc, log))
    deadline = time.monotonic() + 30.0
    while 'ready' not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.05)
    t0 = time.monotonic()
    codes = stack.stop(timeout_s=1.0)
    assert codes == {'stuck': -6}  # SIGABRT
    assert time.monotonic() - t0 < 10.0
    text = log.read_text()
    assert 'Fatal Python error: Aborted' in text and 'stuck_in_shutdown' in text, text


def test_run_exits_on_sigint_even_when_the_executor_is_not_woken(tmp_path: Path) -> None:
    # rmw_fastrtps 8.4.3 can lose the guard-condition trigger that rclpy's SIGINT handler sends
    # (common.spin_waking). Stand-in for that loss: a node that uninstalls rclpy's handler, so a
    # SIGINT only sets Python's pending KeyboardInterrupt and nothing wakes rcl_wait (an idle node
    # on a sim-time timer). rclpy.spin would wait for ever; run() must exit 0 within a few
    # wake-ups.
    code = (
        'import sys\n'
        'import rclpy, rclpy.signals\n'
        'from rclpy.node import Node\n'
        'from ipss_ros.nodes.common import run\n'
        'def make():\n'
        '    rclpy.signals.uninstall_signal_handlers()\n'
        '    node = Node("idle", parameter_overrides=[rclpy.parameter.Parameter("use_sim_time", '
        'value=True)])\n'
        '    node.create_timer(1.0, lambda: None)\n'
        '    print("ready", flush=True)\n'
        '    return node\n'
        'sys.exit(run(make, name="idle"))\n'
    )
    log = tmp_path / 'idle.log'
    with open(log, 'wb') as f:
        proc = subprocess.Popen(
            [sys.executable, '-c', code],
            env=node_env(),
            cwd=REPO_ROOT,
            stdout=f,
            stderr=subprocess.STDOUT,
        )
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while (
            'ready' not in log.read_text() and time.monotonic() < deadline and proc.poll() is None
        ):
            time.sleep(0.05)
        assert 'ready' in log.read_text(), log.read_text()
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10.0) == 0, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
