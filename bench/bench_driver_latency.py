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
Benchmark 3.

Round-trip latency ``ipss/raw`` → ``ipss/sun_vector`` of ``ipss_driver`` against the pass-through
``relay`` node, measured in the same run over DDS.

Each node runs alone as a subprocess with ``config/qsat.yaml`` (they use the same topics),
in ``--rounds`` alternating rounds (relay, driver; then driver, relay; ...): a single pair of
back-to-back runs differs by ±15 % from one pair to the next on a shared 2-core machine, so the
100 Hz latencies of all rounds are pooled per node. This process is the client: it publishes
``sensor_msgs/BatteryState`` frames (realistic ones: the core cell model at random sun
directions, per-cell temperatures −25…60 °C, 5 mV noise, seeded) and takes the latency of
each reply as receive time − publish time on one monotonic clock, matched by stamp.

1. 100 Hz for ``--duration-s`` (10 s) per round: median, p90, p99 and max latency,
   delivered fraction, per round and pooled; ratio driver/relay of the pooled medians
   (target: ≤ 1.2 ×), and of each round's pair.
2. Rate steps (``--rates``, ``--step-s`` each, first round only): the highest rate with
   ≥ 99 % of the frames answered.
The driver's own callback cost (mean/max over each diagnostics period, from /diagnostics:
screening, estimate and both publishes) is reported too, for the 100 Hz
run and over all runs (100 Hz and the rate steps). Column ``cpu_us``: the CPU time (user +
system, from ``/proc/<pid>/stat``) of the node under test during the run over the replies it
sent: on a shared machine, where the latency depends on who else runs, the cost per frame
that decides which rate a node can keep up with.

``--aided``: the client also publishes ``attitude`` and ``gnss/odom`` at 1 Hz (a fixed attitude,
a 500 km position 60° from the subsolar point, so the sunlit Earth is in view), and the frames
are made for that geometry (the Sun where the attitude puts it, plus the albedo current the
driver's predictor gives), so the driver runs with the albedo model on (``modelled``; the
count of modelled frames from ``/diagnostics`` is printed). The relay is unaffected.

DDS stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) on a domain of its
own (``--domain-id``, default derived from the PID). Usage::

    .venv/bin/python bench/bench_driver_latency.py [--duration-s 10] [--rounds 4] [--rates
    100,200,500,1000,2000] [--aided]
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from _benchlib import command_line  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import Vector3Stamped  # noqa: E402
from ipss_ros.core.sun.cell_model import (  # noqa: E402
    i_max_a,
    photocurrent_a,
    voltage_from_current_v,
)  # noqa: E402
from ipss_ros.nodes.ipss_driver import DIAGNOSTIC_NAME  # noqa: E402
from ipss_ros.params.driver import build_config  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import BatteryState  # noqa: E402
import yaml  # noqa: E402

CONFIG = REPO_ROOT / 'config' / 'qsat.yaml'


def _set_dds_env(domain_id: int) -> None:
    # read by rclpy.init() here and inherited by the node subprocesses
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)


@dataclass(frozen=True)
class RunResult:
    """One paced run at a fixed rate."""

    rate_hz: float
    sent: int
    received: int
    latency_ms: list[float]
    cpu_s: float = float('nan')  # CPU time of the node under test during the run (user + system)

    @property
    def delivered(self) -> float:
        return self.received / self.sent if self.sent else 0.0

    @property
    def cpu_us_per_reply(self) -> float:
        return 1e6 * self.cpu_s / self.received if self.received else float('nan')

    def pct(self, q: float) -> float:
        return float(np.percentile(self.latency_ms, q)) if self.latency_ms else float('nan')


class Client:
    """The test-side rclpy node: paced publisher of frames, receiver of replies."""

    def __init__(self, n_frames: int = 500, seed: int = 3, aided: bool = False) -> None:
        rclpy.init()
        self.node = rclpy.create_node('bench_driver_latency_client')
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.pub = self.node.create_publisher(
            BatteryState, 'ipss/raw', QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        )
        self.sub = self.node.create_subscription(
            Vector3Stamped,
            'ipss/sun_vector',
            self._on_reply,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
        )
        self.diag_sub = self.node.create_subscription(
            DiagnosticArray, '/diagnostics', self._on_diag, 10
        )
        self.sent_ns: dict[int, int] = {}
        self.latency_ns: dict[int, int] = {}
        self.callback_us: list[tuple[float, float]] = []
        self.callback_us_100hz: list[tuple[float, float]] = (
            []
        )  # the periods of the last 100 Hz run
        self.modelled = 0  # frames the driver answered with the albedo model (last diagnostics)
        self.aided = aided
        self._last_aid_ns = 0

        doc = yaml.safe_load(CONFIG.read_text(encoding='utf-8'))
        params = {**doc['/**']['ros__parameters'], **doc['/**/ipss_driver']['ros__parameters']}
        values = {k: (None if v == [] else v) for k, v in params.items()}
        cells = build_config(values).estimator.cells
        rng = np.random.default_rng(seed)
        sun_b = rng.normal(size=(n_frames, 3))
        sun_b /= np.linalg.norm(sun_b, axis=1, keepdims=True)
        temp_c = rng.uniform(-25.0, 60.0, size=(n_frames, cells.n_cells))
        if aided:
            sun_b, albedo = self._aid_geometry(cells)
            sun_b = np.broadcast_to(sun_b, (n_frames, 3))
        else:
            albedo = np.zeros(cells.n_cells)
        current = photocurrent_a(
            cells, cos_incidence=sun_b @ cells.normals_b.T, temp_c=temp_c
        ) + albedo * i_max_a(cells, temp_c)
        voltage_v = voltage_from_current_v(cells, current)
        voltage_v += params['voltage_noise_v'] * rng.normal(size=voltage_v.shape)
        self.frames = []
        for v, t in zip(voltage_v, temp_c):
            msg = BatteryState()
            msg.cell_voltage = v.astype(np.float32).tolist()
            msg.cell_temperature = t.astype(np.float32).tolist()
            self.frames.append(msg)
        self._k = 0
        self._wall0_ns = time.time_ns()
        self._mono0_ns = time.perf_counter_ns()

    def _aid_geometry(self, cells: object) -> tuple[np.ndarray, np.ndarray]:
        """Publish of the aiding inputs, and the sun vector and albedo ratios they imply."""
        from ipss_ros.core.sun.albedo_aid import AlbedoPredictor
        from ipss_ros.core.world import ephemeris
        from ipss_ros.core.world.albedo import fallback_map

        self.att_pub = self.node.create_publisher(Odometry, 'attitude', 10)
        self.gnss_pub = self.node.create_publisher(Odometry, 'gnss/odom', 10)
        now_ns = time.time_ns()
        sun_i = ephemeris.sun_direction_i(np.array([now_ns]))[0]
        axis = np.cross(sun_i, [0.0, 0.0, 1.0])
        axis /= np.linalg.norm(axis)
        tilt = np.radians(60.0)
        self.r_i_m = 6_871e3 * (np.cos(tilt) * sun_i + np.sin(tilt) * np.cross(axis, sun_i))
        self.q_ib = np.array([0.0, 0.0, 0.0, 1.0])
        view = AlbedoPredictor(cells, fallback_map()).view(  # type: ignore[arg-type]
            stamp_ns=now_ns, r_i_m=self.r_i_m, q_ib=self.q_ib
        )
        return view.sun_b, view.albedo_ratio

    def publish_aid(self, stamp_ns: int) -> None:
        """``attitude`` and ``gnss/odom`` for ``stamp_ns`` (with ``--aided``, once a second)."""
        stamp = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        g = Odometry()
        g.header.stamp, g.header.frame_id, g.child_frame_id = stamp, 'eci', 'qsat_gnss'
        g.pose.pose.position.x, g.pose.pose.position.y, g.pose.pose.position.z = (
            float(x) for x in self.r_i_m
        )
        self.gnss_pub.publish(g)
        a = Odometry()
        a.header.stamp, a.header.frame_id, a.child_frame_id = stamp, 'eci', 'qsat_body'
        a.pose.pose.orientation.w = 1.0
        self.att_pub.publish(a)
        self._last_aid_ns = stamp_ns

    def _on_reply(self, msg: Vector3Stamped) -> None:
        now = time.perf_counter_ns()
        stamp = msg.header.stamp
        key = stamp.sec * 1_000_000_000 + stamp.nanosec
        sent = self.sent_ns.get(key)
        if sent is not None and key not in self.latency_ns:
            self.latency_ns[key] = now - sent

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == DIAGNOSTIC_NAME:
                d = {kv.key: kv.value for kv in status.values}
                self.modelled = int(d.get('albedo_mode.modelled', self.modelled))
                if d.get('callback_mean_us', 'nan') != 'nan':
                    self.callback_us.append(
                        (float(d['callback_mean_us']), float(d['callback_max_us']))
                    )

    def spin_until(self, cond: Callable[[], object], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not cond() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)
        return bool(cond())

    def publish_one(self) -> int:
        msg = self.frames[self._k % len(self.frames)]
        self._k += 1
        t = time.perf_counter_ns()
        stamp_ns = self._wall0_ns + (t - self._mono0_ns)  # strictly increasing, close to UTC
        if self.aided and stamp_ns - self._last_aid_ns >= 1_000_000_000:
            self.publish_aid(
                stamp_ns - 1
            )  # an attitude as the filter gives it: just before the frame
        msg.header.stamp = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        self.sent_ns[stamp_ns] = time.perf_counter_ns()
        self.pub.publish(msg)
        return stamp_ns

    def prime(self, timeout: float = 20.0) -> None:
        """Wait for matching, then send frames every 50 ms until one is answered."""
        if not self.spin_until(
            lambda: self.pub.get_subscription_count() > 0 and self.sub.get_publisher_count() > 0,
            timeout,
        ):
            raise RuntimeError(
                'the node under test did not come up (no matching within %.0f s)' % timeout
            )
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            stamp = self.publish_one()
            if self.spin_until(lambda: stamp in self.latency_ns, 0.05):
                return
        raise RuntimeError('the node under test never answered')

    def run(self, rate_hz: float, duration_s: float, drain_s: float = 1.0) -> RunResult:
        """Publish at ``rate_hz`` on a fixed schedule for ``duration_s``; collect late replies."""
        period_ns = int(1e9 / rate_hz)
        n = max(1, int(round(rate_hz * duration_s)))
        stamps = []
        t_next = time.perf_counter_ns()
        for _ in range(n):
            while True:
                wait_ns = t_next - time.perf_counter_ns()
                if wait_ns <= 0:
                    break
                self.executor.spin_once(timeout_sec=wait_ns / 1e9)
            stamps.append(self.publish_one())
            t_next += period_ns
        self.spin_until(lambda: all(s in self.latency_ns for s in stamps[-50:]), drain_s)
        lat = [self.latency_ns[s] / 1e6 for s in stamps if s in self.latency_ns]
        return RunResult(rate_hz=rate_hz, sent=n, received=len(lat), latency_ms=lat)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()


def start(
    module: str, log_dir: Path, params: Sequence[str] = ()
) -> tuple[subprocess.Popen[bytes], Path]:
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join([str(REPO_ROOT), *filter(None, [env.get('PYTHONPATH')])])
    log = log_dir / (module.rsplit('.', 1)[-1] + '.log')
    f = open(log, 'wb')
    node = module.rsplit('.', 1)[-1]
    # node-qualified: a plain -p is a wildcard, which the node's own block in qsat.yaml overrides
    overrides = [a for p in params for a in ('-p', f'{node}:{p}')]
    proc = subprocess.Popen(
        [sys.executable, '-m', module, '--ros-args', '--params-file', str(CONFIG), *overrides],
        env=env,
        cwd=str(REPO_ROOT),
        stdin=subprocess.DEVNULL,
        stdout=f,
        stderr=subprocess.STDOUT,
    )
    f.close()
    return proc, log


def stop(proc: subprocess.Popen[bytes]) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def cpu_time_s(pid: int) -> float:
    """
    Return the CPU time (user + system) of process ``pid`` so far [s].

    NaN where ``/proc`` is missing.
    """
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return float('nan')
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def timed_run(client: Client, pid: int, rate_hz: float, duration_s: float) -> RunResult:
    """One :meth:`Client.run` with the node's CPU time over it."""
    cpu0 = cpu_time_s(pid)
    r = client.run(rate_hz, duration_s)
    return RunResult(r.rate_hz, r.sent, r.received, r.latency_ms, cpu_time_s(pid) - cpu0)


def measure(
    client: Client,
    module: str,
    log_dir: Path,
    duration_s: float,
    rates: list[float],
    step_s: float,
    params: Sequence[str] = (),
) -> tuple[RunResult, list[RunResult], int]:
    proc, log = start(module, log_dir, params)
    try:
        client.prime()
        client.run(100.0, 1.0)  # warm-up, not reported
        n_cb = len(client.callback_us)
        base = timed_run(client, proc.pid, 100.0, duration_s)
        client.callback_us_100hz = client.callback_us[n_cb:]
        steps = [timed_run(client, proc.pid, rate, step_s) for rate in rates]
    finally:
        code = stop(proc)
    if code != 0:
        print(
            f'{module} exited with {code}; log:\n{log.read_text(errors="replace")}',
            file=sys.stderr,
        )
    return base, steps, code


NODES = (('relay', 'ipss_ros.nodes.relay'), ('ipss_driver', 'ipss_ros.nodes.ipss_driver'))


def pooled(runs: Sequence[RunResult]) -> RunResult:
    """Return the runs at one rate as one sample."""
    return RunResult(
        rate_hz=runs[0].rate_hz,
        sent=sum(r.sent for r in runs),
        received=sum(r.received for r in runs),
        latency_ms=[x for r in runs for x in r.latency_ms],
        cpu_s=sum(r.cpu_s for r in runs),
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument(
        '--duration-s', type=float, default=10.0, help='length of the 100 Hz run of each round [s]'
    )
    ap.add_argument(
        '--rounds',
        type=int,
        default=4,
        help='alternating relay/driver rounds (order swapped each round)',
    )
    ap.add_argument(
        '--rates',
        default='100,200,500,1000,2000',
        help='rate steps [Hz], comma separated (first round)',
    )
    ap.add_argument('--step-s', type=float, default=3.0, help='length of each rate step [s]')
    ap.add_argument(
        '--domain-id', type=int, default=10 + os.getpid() % 90, help='ROS_DOMAIN_ID (0-101)'
    )
    ap.add_argument(
        '--driver-param',
        action='append',
        default=[],
        metavar='NAME:=VALUE',
        help='extra -p override for ipss_driver (repeatable), e.g. method:=eq10',
    )
    ap.add_argument(
        '--aided', action='store_true', help='publish attitude and gnss/odom: the albedo model on'
    )
    args = ap.parse_args()
    # the frames come from sun directions all over the sphere, also near nadir, where an
    # Earth-pointing satellite is never sunlit: albedo culling off, so every frame has an answer
    args.driver_param = ['albedo_cull_angle_deg:=0.0', *args.driver_param]
    rates = [float(r) for r in args.rates.split(',')]
    _set_dds_env(args.domain_id)

    load0 = os.getloadavg()[0]
    client = Client(aided=args.aided)
    cb: list[tuple[float, float]] = []
    cb_100hz: list[tuple[float, float]] = []
    base: dict[str, list[RunResult]] = {name: [] for name, _ in NODES}
    steps: dict[str, list[RunResult]] = {}
    codes: dict[str, list[int]] = {name: [] for name, _ in NODES}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for rnd in range(args.rounds):
                for name, module in (NODES if rnd % 2 == 0 else NODES[::-1]):
                    n_cb = len(client.callback_us)
                    params = args.driver_param if name == 'ipss_driver' else []
                    b, st, code = measure(
                        client,
                        module,
                        Path(tmp),
                        args.duration_s,
                        rates if rnd == 0 else [],
                        args.step_s,
                        params,
                    )
                    base[name].append(b)
                    codes[name].append(code)
                    if rnd == 0:
                        steps[name] = st
                    if name == 'ipss_driver':
                        cb += client.callback_us[n_cb:]
                        cb_100hz += client.callback_us_100hz
    finally:
        client.close()

    print(
        f'ROS_DOMAIN_ID={args.domain_id}, {os.cpu_count()} CPUs; {args.rounds} rounds of 100 Hz '
        f'for {args.duration_s:g} s '
        f'per node; rate steps of {args.step_s:g} s; latency = publish -> reply received, same '
        'process'
        + (f'; driver overrides {args.driver_param}' if args.driver_param else '')
    )
    print()
    print(
        f'{"node":<12} {"run":>8} {"rate_hz":>8} {"sent":>6} {"recv":>6} {"deliv_%":>8} '
        f'{"p50_ms":>8} {"p90_ms":>8} {"p99_ms":>8} {"max_ms":>8} {"cpu_us":>7}'
    )
    for name, _ in NODES:
        rows = [(f'round {i}', r) for i, r in enumerate(base[name])] + [
            ('pooled', pooled(base[name]))
        ]
        rows += [('step', r) for r in steps[name]]
        for label, r in rows:
            print(
                f'{name:<12} {label:>8} {r.rate_hz:>8.0f} {r.sent:>6} {r.received:>6} '
                f'{100 * r.delivered:>8.1f} '
                f'{r.pct(50):>8.3f} {r.pct(90):>8.3f} {r.pct(99):>8.3f} '
                f'{max(r.latency_ms, default=float("nan")):>8.3f} {r.cpu_us_per_reply:>7.0f}'
            )
    relay, driver = pooled(base['relay']), pooled(base['ipss_driver'])
    print()
    per_round = ', '.join(
        f'{d.pct(50) / r.pct(50):.2f}' for r, d in zip(base['relay'], base['ipss_driver'])
    )
    print(
        f'ratio driver/relay at 100 Hz, pooled over {args.rounds} rounds: median '
        f'{driver.pct(50) / relay.pct(50):.2f} x '
        f'(target <= 1.2), p99 {driver.pct(99) / relay.pct(99):.2f} x; median ratio per round: '
        f'{per_round}'
    )
    for name, st in steps.items():
        ok = [r.rate_hz for r in st if r.delivered >= 0.99]
        print(
            f'highest rate with >= 99 % delivered, {name}: '
            + (f'{max(ok):.0f} Hz' if ok else f'none of {rates}')
        )
    for label, periods in (('100 Hz runs', cb_100hz), ('all runs', cb)):
        if periods:
            means = sorted(m for m, _ in periods)
            print(
                f'ipss_driver callback, {label} (from /diagnostics, {len(periods)} periods): '
                f'mean {sum(means) / len(means):.0f} us, median of the period means '
                f'{means[len(means) // 2]:.0f} us, '
                f'max {max(x for _, x in periods):.0f} us'
            )
    if args.aided:
        print(
            'frames answered with the albedo model (last driver run, /diagnostics '
            f'albedo_mode.modelled): {client.modelled}'
        )
    print(
        f'command: {command_line()}; load average (1 min) {load0:.2f} at the start, '
        f'{os.getloadavg()[0]:.2f} at the end'
    )
    print('exit codes after SIGINT: ' + ', '.join(f'{n} {c}' for n, c in codes.items()))
    return 0 if all(c == 0 for cs in codes.values() for c in cs) else 1


if __name__ == '__main__':
    sys.exit(main())
