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
Integration tests of ``bag_recorder``, ``bag_player`` and ``bag_recover`` (launch_testing style).

Each node runs as a subprocess; a test-side rclpy node on a private context publishes or
subscribes, and every wait is for a condition (matching, a diagnostics count, the process
exit), never a fixed sleep. Recorded bags are checked with an independent reader (``mcap``
+ ``mcap_ros2`` decoder) against what the test sent, field by field.

* recorder: all topics, including one that appears after the start (graph poll) and a
  best-effort one (QoS recorded as offered); SIGINT gives exit 0 and a valid bag;
* SIGKILL mid-recording, then ``python -m ipss_ros.tools.bag_recover``: the flushed messages
  come back (at least all but the last chunk);
* player: replays a bag written by rosbags' serializer in MCAP storage, in sqlite3 storage
  and as a bare ``.mcap``; the subscriber gets every message in order with the header
  stamps as recorded, ``/clock`` carries the log times, the rate scale shows in the timing,
  topic filter and remap work, and the player exits 0 at the end; looping at a high rate it
  still exits 0 on SIGINT (the signal lands inside a publish);
* bad input: truncated, unclosed, missing, empty bags → exit 2 with one FATAL line naming
  the file; an existing output → the recorder exits 2; SIGTERM and ``max_duration_s`` → 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from typing import Any

from conftest import node_env, NodeProcess, REPO_ROOT, RosHandle, StartNode
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from ipss_ros.bag import BagCorrupt, BagReader, BagWriter, TypeRegistry
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import BatteryState
import yaml

RECORDER = 'ipss_ros.nodes.bag_recorder'
PLAYER = 'ipss_ros.nodes.bag_player'
MATCH_TIMEOUT_S = 15.0
MSG_TIMEOUT_S = 15.0
EXIT_TIMEOUT_S = 20.0
DIAG_NAME = 'bag_recorder: recording'
T0_NS = 1_616_641_485_000_000_000  # 2021-03-25T03:04:45Z
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
BEST_EFFORT = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)


# --- helpers ---------------------------------------------------------------------------------


@dataclass
class RecorderDiag:
    """Return the latest ``bag_recorder`` diagnostics values (the test node's /diagnostics)."""

    values: dict[str, str] = field(default_factory=dict)

    def on_msg(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == DIAG_NAME:
                self.values = {kv.key: kv.value for kv in status.values}

    def count(self, topic: str) -> int:
        return int(self.values.get(f'msgs.{topic}', '0'))


def start_recorder(start_node: StartNode, output: Path, *params: str) -> NodeProcess:
    args = [
        '--ros-args',
        '-p',
        f'output:={output}',
        '-p',
        'poll_period_s:=0.2',
        '-p',
        'diagnostics_period_s:=0.2',
        '-p',
        'flush_period_s:=0.2',
    ]
    for p in params:
        args += ['-p', p]
    return start_node(RECORDER, extra_args=args)


def vec_msg(i: int, frame_id: str = 'imu_link') -> Vector3Stamped:
    m = Vector3Stamped()
    m.header.frame_id = frame_id
    m.header.stamp.sec, m.header.stamp.nanosec = 1_700_000_000 + i, 1000 * i + 1
    m.vector.x, m.vector.y, m.vector.z = float(i), math.sin(i), -1.0 / (i + 1)
    return m


def decoded(path: Path, topic: str) -> list[tuple[int, Any]]:
    """(log time, decoded message) of ``topic`` with the independent reader."""
    with open(path, 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        return [
            (m.log_time, d)
            for _, ch, m, d in reader.iter_decoded_messages(topics=[topic], log_time_order=True)
        ]


def assert_vec_equal(sent: Vector3Stamped, got: Any) -> None:
    assert (got.header.stamp.sec, got.header.stamp.nanosec, got.header.frame_id) == (
        sent.header.stamp.sec,
        sent.header.stamp.nanosec,
        sent.header.frame_id,
    )
    assert (got.vector.x, got.vector.y, got.vector.z) == (
        sent.vector.x,
        sent.vector.y,
        sent.vector.z,
    )


def publish_paced(ros: RosHandle, pub: Any, msgs: list[Any], period_s: float) -> None:
    for m in msgs:
        pub.publish(m)
        ros.executor.spin_once(timeout_sec=period_s)


def wait_exit(ros: RosHandle, proc: NodeProcess, timeout: float = EXIT_TIMEOUT_S) -> int:
    ros.spin_until(lambda: proc.proc.poll() is not None, timeout)
    assert proc.proc.poll() is not None, f'{proc.argv} still running:\n{proc.log_text()}'
    return proc.proc.returncode


# --- recorder --------------------------------------------------------------------------------


def test_recorder_records_all_topics_then_closes_on_sigint(
    ros: RosHandle, start_node: StartNode, tmp_path: Path
) -> None:
    node = ros.node
    diag = RecorderDiag()
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.on_msg, 50)
    out = tmp_path / 'rec'
    wall_before = time.time_ns()
    pub_vec = node.create_publisher(Vector3Stamped, '/t1/vec', RELIABLE)
    pub_be = node.create_publisher(Vector3Stamped, '/t1/best_effort', BEST_EFFORT)
    rec = start_recorder(start_node, out)
    assert ros.spin_until(
        lambda: pub_vec.get_subscription_count() > 0 and pub_be.get_subscription_count() > 0,
        MATCH_TIMEOUT_S,
    ), rec.log_text()
    sent_vec = [vec_msg(i) for i in range(50)]
    publish_paced(ros, pub_vec, sent_vec, 0.005)

    # a topic that appears after the recorder started: picked up by the graph poll
    pub_late = node.create_publisher(BatteryState, '/t1/late', RELIABLE)
    assert ros.spin_until(
        lambda: pub_late.get_subscription_count() > 0, MATCH_TIMEOUT_S
    ), rec.log_text()
    rng = np.random.default_rng(1)
    sent_late = []
    for i in range(20):
        m = BatteryState()
        m.header.stamp.sec, m.header.frame_id = 1_700_000_100 + i, 'qsat_body'
        m.cell_voltage = [float(v) for v in rng.uniform(0.0, 0.45, 16).astype(np.float32)]
        m.cell_temperature = [20.0 + i] * 16
        sent_late.append(m)
    publish_paced(ros, pub_late, sent_late, 0.005)
    # best-effort: keep sending until some arrive (only the recorded QoS is checked)
    for i in range(200):
        pub_be.publish(vec_msg(i, 'be'))
        if ros.spin_until(lambda: diag.count('/t1/best_effort') >= 3, 0.02):
            break

    assert ros.spin_until(
        lambda: diag.count('/t1/vec') == 50 and diag.count('/t1/late') == 20, MSG_TIMEOUT_S
    ), (diag.values, rec.log_text())
    assert diag.values['drops./t1/vec'] == '0' and diag.values['write_errors'] == '0'
    assert rec.stop(signal.SIGINT) == 0, rec.log_text()
    wall_after = time.time_ns()
    assert 'Traceback' not in rec.log_text()

    mcap = out / 'rec.mcap'
    got_vec = decoded(mcap, '/t1/vec')
    assert len(got_vec) == len(sent_vec)
    for s, (_, g) in zip(sent_vec, got_vec, strict=True):
        assert_vec_equal(s, g)  # header stamps untouched, values exact
    log_times = [t for t, _ in got_vec]
    assert (
        log_times == sorted(log_times)
        and wall_before <= log_times[0]
        and log_times[-1] <= wall_after
    )
    got_late = decoded(mcap, '/t1/late')
    assert len(got_late) == len(sent_late)
    for s, (_, g) in zip(sent_late, got_late, strict=True):
        assert g.header.stamp.sec == s.header.stamp.sec and list(g.cell_voltage) == list(
            s.cell_voltage
        )
        assert list(g.cell_temperature) == list(s.cell_temperature)

    with open(mcap, 'rb') as f:
        channels = {c.topic: c for c in make_reader(f).get_summary().channels.values()}
    qos = {
        t: yaml.safe_load(c.metadata['offered_qos_profiles'])
        for t, c in channels.items()
        if t.startswith('/t1/')
    }
    assert [q['reliability'] for q in qos['/t1/vec']] == ['reliable']
    assert [q['reliability'] for q in qos['/t1/best_effort']] == ['best_effort']
    assert '/rosout' not in channels and '/parameter_events' not in channels  # default exclude
    with BagReader(out) as r:  # metadata.yaml written on close
        assert r.topics['/t1/vec'].message_count == 50 and r.topics['/t1/late'].message_count == 20


def test_sigkill_then_bag_recover(ros: RosHandle, start_node: StartNode, tmp_path: Path) -> None:
    node = ros.node
    diag = RecorderDiag()
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.on_msg, 50)
    out = tmp_path / 'killed'
    chunk_size = 2048
    pub = node.create_publisher(Vector3Stamped, '/t2/vec', RELIABLE)
    rec = start_recorder(
        start_node,
        out,
        f'chunk_size_bytes:={chunk_size}',
        'compression:=zstd',
        'topics:=[/t2/vec]',
    )
    assert ros.spin_until(
        lambda: pub.get_subscription_count() > 0, MATCH_TIMEOUT_S
    ), rec.log_text()
    sent = [vec_msg(i, 'kill_test') for i in range(300)]
    publish_paced(ros, pub, sent, 0.002)
    # every message received and its chunk written (the periodic flush)
    assert ros.spin_until(
        lambda: diag.count('/t2/vec') == len(sent) and diag.values['unflushed_messages'] == '0',
        MSG_TIMEOUT_S,
    ), (diag.values, rec.log_text())
    assert int(diag.values['chunks_written']) >= 5
    rec.proc.kill()
    rec.proc.wait()

    assert not (out / 'metadata.yaml').exists()
    with pytest.raises(BagCorrupt, match='metadata.yaml is missing.*bag_recover'):
        BagReader(out)
    res = subprocess.run(
        [
            sys.executable,
            '-m',
            'ipss_ros.tools.bag_recover',
            str(out),
            str(tmp_path / 'recovered'),
        ],
        env=node_env(),
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert 'recovered' in res.stdout and '/t2/vec' in res.stdout
    got = decoded(tmp_path / 'recovered' / 'recovered.mcap', '/t2/vec')
    # every message of a flushed chunk: at least all but one chunk's worth (a Vector3Stamped
    # record is > 100 bytes, so a chunk holds fewer than chunk_size / 100 messages)
    assert len(got) >= len(sent) - chunk_size // 100, (len(got), res.stdout)
    for s, (_, g) in zip(sent, got):
        assert_vec_equal(s, g)
    with BagReader(tmp_path / 'recovered') as r:
        assert r.topics['/t2/vec'].message_count == len(got)


# --- player ----------------------------------------------------------------------------------


@dataclass
class Played:
    """What the test node received from a player."""

    vec: list[tuple[float, Vector3Stamped]] = field(default_factory=list)
    renamed: list[tuple[float, Vector3Stamped]] = field(default_factory=list)
    raw: list[BatteryState] = field(default_factory=list)
    clock_ns: list[int] = field(default_factory=list)


def play_bag(
    path: Path, *, kind: str, n_vec: int = 30, n_raw: int = 15
) -> tuple[list[int], list[Any], list[int]]:
    """
    Return a bag with /t3/vec at 20 Hz and /t3/raw at 10 Hz, serialized by rosbags (not rclpy).

    Header stamps differ from the log times, so a player that rewrote them would be caught.
    :return: log times and messages of /t3/vec, log times of /t3/raw.
    """
    reg = TypeRegistry()
    vec_cls, hdr, tm, v3 = (
        reg.message_class(n)
        for n in (
            'geometry_msgs/msg/Vector3Stamped',
            'std_msgs/msg/Header',
            'builtin_interfaces/msg/Time',
            'geometry_msgs/msg/Vector3',
        )
    )
    bs = reg.message_class('sensor_msgs/msg/BatteryState')
    vec_t = [T0_NS + k * 50_000_000 for k in range(n_vec)]
    raw_t = [T0_NS + k * 100_000_000 + 1_000_000 for k in range(n_raw)]
    vecs = [
        vec_cls(
            header=hdr(stamp=tm(sec=1_000 + k, nanosec=7 * k + 3), frame_id='qsat_body'),
            vector=v3(x=float(k), y=0.25, z=-0.5),
        )
        for k in range(n_vec)
    ]
    nan = math.nan
    bag = path if kind != 'bare_mcap' else path.with_name(path.name + '_dir')
    with BagWriter(bag, storage='sqlite3' if kind == 'sqlite3' else 'mcap', registry=reg) as w:
        w.add_topic('/t3/vec', 'geometry_msgs/msg/Vector3Stamped')
        w.add_topic('/t3/raw', 'sensor_msgs/msg/BatteryState')
        items = [(t, '/t3/vec', m) for t, m in zip(vec_t, vecs)]
        items += [
            (
                t,
                '/t3/raw',
                bs(
                    header=hdr(stamp=tm(sec=2_000 + k, nanosec=0), frame_id='qsat_body'),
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
                    cell_voltage=np.full(16, 0.1 * k, np.float32),
                    cell_temperature=np.zeros(16, np.float32),
                    location='',
                    serial_number='',
                ),
            )
            for k, t in enumerate(raw_t)
        ]
        for t, topic, m in sorted(items, key=lambda x: x[0]):
            w.write_message(topic, t, m)
    if kind == 'bare_mcap':
        shutil.copy(bag / f'{bag.name}.mcap', path)
    return vec_t, vecs, raw_t


@pytest.mark.parametrize('kind', ['mcap_dir', 'sqlite3', 'bare_mcap'])
def test_player_replays_with_timing_clock_and_stamps(
    ros: RosHandle, start_node: StartNode, tmp_path: Path, kind: str
) -> None:
    path = tmp_path / ('bag.mcap' if kind == 'bare_mcap' else 'bag')
    vec_t, vecs, raw_t = play_bag(path, kind=kind)
    node = ros.node
    got = Played()
    node.create_subscription(
        Vector3Stamped, '/t3/vec', lambda m: got.vec.append((time.monotonic(), m)), RELIABLE
    )
    node.create_subscription(
        Vector3Stamped,
        '/t3/renamed',
        lambda m: got.renamed.append((time.monotonic(), m)),
        RELIABLE,
    )
    node.create_subscription(BatteryState, '/t3/raw', got.raw.append, RELIABLE)
    node.create_subscription(
        Clock,
        '/clock',
        lambda m: got.clock_ns.append(m.clock.sec * 10**9 + m.clock.nanosec),
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
    )
    rate = 2.0
    args = [
        '--ros-args',
        '-p',
        f'bag:={path}',
        '-p',
        f'rate:={rate}',
        '-p',
        'wait_for_subscribers_s:=15.0',
        '-p',
        'delay_s:=0.3',
    ]
    if kind == 'bare_mcap':  # topic filter and remap
        args += ['-p', 'topics:=[/t3/vec]', '-p', 'remap:=["/t3/vec:=/t3/renamed"]']
    player = start_node(PLAYER, extra_args=args)
    assert wait_exit(ros, player, 40.0) == 0, player.log_text()
    expected_raw = 0 if kind == 'bare_mcap' else len(raw_t)
    received = got.renamed if kind == 'bare_mcap' else got.vec
    ros.spin_until(
        lambda: len(received) == len(vecs) and len(got.raw) == expected_raw, MSG_TIMEOUT_S
    )
    assert len(received) == len(vecs), player.log_text()
    assert len(got.raw) == expected_raw and (kind != 'bare_mcap' or not got.vec)
    for sent, (_, m) in zip(
        vecs, received, strict=True
    ):  # in order, stamps and values as recorded
        assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (
            sent.header.stamp.sec,
            sent.header.stamp.nanosec,
            sent.header.frame_id,
        )
        assert (m.vector.x, m.vector.y, m.vector.z) == (
            sent.vector.x,
            sent.vector.y,
            sent.vector.z,
        )
    if expected_raw:
        assert [m.header.stamp.sec for m in got.raw] == [2_000 + k for k in range(len(raw_t))]
        assert list(got.raw[3].cell_voltage) == [float(np.float32(0.3))] * 16

    # rate: the 1.45 s of /t3/vec take 0.725 s at rate 2; allow scheduling jitter of about
    # ±0.2 s, which still tells rate 2 from 1 (1.45 s) and from "as fast as possible" (~0 s)
    span = received[-1][0] - received[0][0]
    assert 0.5 <= span <= 1.05, span
    # /clock: non-decreasing recorded log times, from the start of the bag to its last message
    clock = got.clock_ns
    assert clock == sorted(clock)
    last = vec_t[-1] if kind == 'bare_mcap' else max(vec_t[-1], raw_t[-1])
    assert clock[0] == T0_NS and clock[-1] == last
    assert set(vec_t) <= set(clock)  # a clock tick at every message time
    assert 'Traceback' not in player.log_text()


# --- bad input and shutdown paths ------------------------------------------------------------


def test_bad_bags_exit_2_naming_the_file(
    ros: RosHandle, start_node: StartNode, tmp_path: Path
) -> None:
    play_bag(tmp_path / 'good', kind='mcap_dir')
    data = (tmp_path / 'good' / 'good.mcap').read_bytes()
    (tmp_path / 'truncated.mcap').write_bytes(data[: len(data) // 2])
    shutil.copytree(tmp_path / 'good', tmp_path / 'unclosed')
    (tmp_path / 'unclosed' / 'metadata.yaml').unlink()
    with BagWriter(tmp_path / 'empty') as w:
        w.add_topic('/t4/x', 'std_msgs/msg/String')
    cases: dict[str, tuple[NodeProcess, str]] = {}
    for name, what in (
        ('truncated.mcap', 'truncated'),
        ('unclosed', 'metadata.yaml is missing'),
        ('absent', 'no such file'),
        ('empty', 'no message'),
    ):
        proc = start_node(PLAYER, extra_args=['--ros-args', '-p', f'bag:={tmp_path / name}'])
        cases[name] = (proc, what)
    rec = start_recorder(start_node, tmp_path / 'good')  # the output exists
    for name, (proc, what) in cases.items():
        assert wait_exit(ros, proc) == 2, proc.log_text()
        log = proc.log_text()
        fatal = [line for line in log.splitlines() if 'FATAL' in line]
        assert len(fatal) == 1 and str(tmp_path / name) in fatal[0] and what in fatal[0], log
        assert 'Traceback' not in log
    assert wait_exit(ros, rec) == 2, rec.log_text()
    assert 'exists already' in rec.log_text() and 'Traceback' not in rec.log_text()


def test_recorder_sigterm_and_max_duration(
    ros: RosHandle, start_node: StartNode, tmp_path: Path
) -> None:
    pub = ros.node.create_publisher(Vector3Stamped, '/t5/vec', RELIABLE)
    timed = start_recorder(
        start_node, tmp_path / 'timed', 'max_duration_s:=4.0', 'topics:=[/t5/vec]'
    )
    termed = start_recorder(start_node, tmp_path / 'termed', 'topics:=[/t5/vec]')
    assert ros.spin_until(
        lambda: pub.get_subscription_count() >= 2, MATCH_TIMEOUT_S
    ), termed.log_text()
    publish_paced(ros, pub, [vec_msg(i) for i in range(10)], 0.01)
    assert wait_exit(ros, timed) == 0, timed.log_text()
    assert 'max_duration_s=4 reached' in timed.log_text()
    assert termed.stop(signal.SIGTERM) == 0, termed.log_text()
    for name in ('timed', 'termed'):
        with BagReader(
            tmp_path / name, allow_empty=True
        ) as r:  # closed properly: metadata.yaml present
            assert set(r.topics) == {'/t5/vec'}


def test_player_loop_until_sigint(ros: RosHandle, start_node: StartNode, tmp_path: Path) -> None:
    # looping fast, the player is nearly always inside a publish when the signal lands
    play_bag(tmp_path / 'bag', kind='mcap_dir')
    got: list[int] = []
    ros.node.create_subscription(
        Vector3Stamped, '/t3/vec', lambda m: got.append(m.header.stamp.sec), RELIABLE
    )
    player = start_node(
        PLAYER,
        extra_args=[
            '--ros-args',
            '-p',
            f'bag:={tmp_path / "bag"}',
            '-p',
            'rate:=1000.0',
            '-p',
            'loop:=true',
            '-p',
            'topics:=[/t3/vec]',
            '-p',
            'wait_for_subscribers_s:=15.0',
            '-p',
            'delay_s:=0.0',
            '-p',
            'publish_clock:=false',
        ],
    )
    assert ros.spin_until(lambda: len(got) > 200, MSG_TIMEOUT_S), player.log_text()
    # at 1000x the test-side subscriber drops some messages, so count wrap-arounds (a stamp going
    # back), not copies of one message: 200 received out of a 30-message bag cannot be one pass
    wraps = sum(b < a for a, b in zip(got, got[1:]))
    assert wraps >= 2, got
    assert player.stop(signal.SIGINT) == 0, player.log_text()
    assert 'Traceback' not in player.log_text()
