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
``bag_player``.

Replays a bag with its recorded timing and publishes ``/clock`` (no rosbag2 needed).

Reads a rosbag2 bag directory (MCAP or sqlite3 storage) or a bare ``.mcap`` / ``.db3``
through :class:`ipss_ros.bag.BagReader` and publishes every selected topic's messages
as the recorded CDR bytes, so header stamps and every other field are exactly as
recorded. A message with log time ``t`` is published at wall time
``start + (t - t_first - start_offset_s) / rate``.

Clock
    With ``publish_clock`` the recorded log time goes out on ``clock_topic``
    (``rosgraph_msgs/Clock``) before each message with a new log time, and between
    messages every ``1 / clock_rate_hz`` of wall time (interpolated, never past the next
    message), so nodes run with ``use_sim_time:=true`` on the bag's time. A recorded
    ``/clock`` topic is then not replayed (it would be a second clock source).

Topics and QoS
    ``topics`` selects by recorded name ([] = all), ``remap`` renames (``from:=to``).
    Each publisher's QoS follows the recorded offered profiles
    (:func:`ipss_ros.nodes.bag_recorder.matching_qos`: RELIABLE / TRANSIENT_LOCAL only if
    every recorded publisher was) with KEEP_LAST ``qos_depth``. Before the first message
    the player waits up to ``wait_for_subscribers_s`` for a subscriber on every topic, then
    ``delay_s`` more (a best-effort reader drops what arrives before it has matched).

End
    After the last message (unless ``loop``) the player waits for reliable subscribers to
    acknowledge, logs what it played and exits 0; SIGINT / SIGTERM exit 0 too. A missing,
    truncated, corrupted or empty bag, or a topic type with no installed Python message
    package, stops it with one FATAL line naming the file and what is wrong (exit 2).

Parameters: the table :data:`PARAMETERS`; all read-only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import math
import sys
import time
from typing import Any

from ipss_ros.bag import BagError, BagReader, UnknownMessageType
from ipss_ros.core.errors import ConfigError
from ipss_ros.nodes.bag_recorder import matching_qos, message_class
from ipss_ros.nodes.common import declare_parameter_table, ns_to_stamp, ParamSpec, run
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock

NODE_NAME = 'bag_player'
#: At the end, wait this long per reliable topic for subscribers to acknowledge [s].
FINAL_ACK_TIMEOUT_S = 5.0
#: Progress is logged this often during playback [s of wall time].
PROGRESS_PERIOD_S = 10.0

_RO = True

#: The node's parameters (all read-only: the bag is opened once at start-up).
PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec(
        'bag',
        '',
        'bag to play: rosbag2 directory (mcap or sqlite3 storage) or a .mcap / .db3 file [-]',
        read_only=_RO,
        constraints='non-empty',
    ),
    ParamSpec(
        'rate', 1.0, 'playback speed: bag seconds per wall-clock second [-]', (0.001, 1e9), _RO
    ),
    ParamSpec(
        'start_offset_s',
        0.0,
        'skip this much of the bag, counted from its first message [s]',
        (0.0, 1e10),
        _RO,
    ),
    ParamSpec(
        'loop', False, 'play again from the start after the last message [-]', read_only=_RO
    ),
    ParamSpec(
        'topics',
        Parameter.Type.STRING_ARRAY,
        'recorded topics to play; [] = all [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'remap',
        Parameter.Type.STRING_ARRAY,
        'topic renames, each "from:=to" (recorded name := published ' 'name) [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'publish_clock',
        True,
        'publish the recorded log time on clock_topic (for use_sim_time) [-]',
        read_only=_RO,
    ),
    ParamSpec('clock_topic', '/clock', 'topic of the published clock [-]', read_only=_RO),
    ParamSpec(
        'clock_rate_hz',
        20.0,
        'between messages the clock is also published this often; 0 = only with ' 'messages [Hz]',
        (0.0, 10000.0),
        _RO,
    ),
    ParamSpec(
        'qos_depth', 100, 'KEEP_LAST depth of the publishers [messages]', (1, 1_000_000), _RO
    ),
    ParamSpec(
        'wait_for_subscribers_s',
        3.0,
        'before playing, wait up to this long for a subscriber on every ' 'topic [s]',
        (0.0, 3600.0),
        _RO,
    ),
    ParamSpec(
        'delay_s', 0.5, 'then wait this much more before the first message [s]', (0.0, 3600.0), _RO
    ),
)


@dataclass(frozen=True)
class PlayerConfig:
    """The player's settings, validated once from the parameters."""

    bag: str
    rate: float
    start_offset_ns: int
    loop: bool
    topics: tuple[str, ...]
    remap: dict[str, str]
    publish_clock: bool
    clock_topic: str
    clock_rate_hz: float
    qos_depth: int
    wait_for_subscribers_s: float
    delay_s: float


def parse_remap(entries: Sequence[str]) -> dict[str, str]:
    """
    ``["from:=to", ...]`` → ``{from: to}``; names without a leading ``/`` get one.

    :raises ConfigError: an entry without ``:=`` or with an empty side, or a repeated source.
    """
    remap: dict[str, str] = {}
    for entry in entries:
        src, sep, dst = entry.partition(':=')
        src, dst = src.strip(), dst.strip()
        if not sep or not src or not dst:
            raise ConfigError('remap', f'{entry!r} is not "from:=to"')
        src = src if src.startswith('/') else '/' + src
        if src in remap:
            raise ConfigError('remap', f'{src} is remapped twice')
        remap[src] = dst if dst.startswith('/') else '/' + dst
    return remap


def build_config(values: dict[str, Any]) -> PlayerConfig:
    """
    :class:`PlayerConfig` from parameter values.

    :raises ConfigError: naming the key.
    """
    bag = str(values['bag'])
    if not bag:
        raise ConfigError('bag', 'no bag given (-p bag:=<bag directory or .mcap file>)')
    clock_topic = str(values['clock_topic'])
    if not clock_topic:
        raise ConfigError('clock_topic', 'must not be empty')
    topics = tuple(t if t.startswith('/') else '/' + t for t in (values['topics'] or ()) if t)
    return PlayerConfig(
        bag=bag,
        rate=float(values['rate']),
        start_offset_ns=round(float(values['start_offset_s']) * 1e9),
        loop=bool(values['loop']),
        topics=topics,
        remap=parse_remap(values['remap'] or ()),
        publish_clock=bool(values['publish_clock']),
        clock_topic=clock_topic,
        clock_rate_hz=float(values['clock_rate_hz']),
        qos_depth=int(values['qos_depth']),
        wait_for_subscribers_s=float(values['wait_for_subscribers_s']),
        delay_s=float(values['delay_s']),
    )


class BagPlayer(Node):
    """Publishes a bag's messages with their recorded timing (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._cfg = build_config(declare_parameter_table(self, PARAMETERS))
        cfg = self._cfg
        self._reader: BagReader | None = BagReader(cfg.bag)
        reader = self._reader
        for warning in reader.warnings:
            self.get_logger().warning(warning)
        missing = [t for t in cfg.topics if t not in reader.topics]
        if missing:
            self.get_logger().warning(f'not in {cfg.bag}: {", ".join(missing)}')
        selected = [t for t in (cfg.topics or tuple(reader.topics)) if t in reader.topics]
        if cfg.publish_clock and cfg.clock_topic in selected:
            selected.remove(cfg.clock_topic)
            self.get_logger().info(
                f'the recorded {cfg.clock_topic} is not replayed: the player publishes the clock'
            )
        if not selected:
            raise ConfigError(
                'topics',
                f'nothing to play: none of {list(cfg.topics) or "its topics"} is in {cfg.bag}',
            )
        self._topic_pubs: dict[str, Any] = {}
        for topic in selected:
            info = reader.topics[topic]
            try:
                cls = message_class(info.msgtype)
            except (ValueError, ImportError, AttributeError):
                raise UnknownMessageType(
                    reader.path,
                    f'topic {topic}: type {info.msgtype} has no installed Python '
                    'message package',
                ) from None
            out = cfg.remap.get(topic, topic)
            self._topic_pubs[topic] = self.create_publisher(
                cls, out, matching_qos(info.offered_qos, cfg.qos_depth)
            )
        self._clock_pub = (
            self.create_publisher(Clock, cfg.clock_topic, 10) if cfg.publish_clock else None
        )
        self._selected = tuple(selected)
        self._played = 0
        self._last_clock_ns = -1
        self._last_clock_wall = 0.0
        self._executor: SingleThreadedExecutor | None = None
        count = sum(reader.topics[t].message_count for t in selected)
        self.get_logger().info(
            f'{cfg.bag}: {count} messages on {len(selected)} topic(s), '
            f'{reader.duration_ns / 1e9:.3f} s from '
            f'{reader.start_ns} ns; rate {cfg.rate:g}, start offset '
            f'{cfg.start_offset_ns / 1e9:g} s'
            f'{", loop" if cfg.loop else ""}'
            f'{", clock on " + cfg.clock_topic if cfg.publish_clock else ""}'
        )

    # --- pacing ----------------------------------------------------------------------------

    def _spin_for(self, seconds: float) -> None:
        """Serve the node's callbacks for ``seconds`` of wall time."""
        assert self._executor is not None
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self._executor.spin_once(timeout_sec=min(left, 0.05))
            if not self.context.ok():
                raise ExternalShutdownException()

    def _publish_clock(self, stamp_ns: int) -> None:
        if self._clock_pub is not None and stamp_ns > self._last_clock_ns:
            self._clock_pub.publish(Clock(clock=ns_to_stamp(stamp_ns)))
            self._last_clock_ns = stamp_ns
            self._last_clock_wall = time.monotonic()

    def _wait_until(
        self, wall_target: float, *, origin_ns: int, wall0: float, next_ns: int
    ) -> None:
        """Spin until ``wall_target``, publishing the interpolated clock at ``clock_rate_hz``."""
        assert self._executor is not None
        cfg = self._cfg
        period = (
            1.0 / cfg.clock_rate_hz if cfg.publish_clock and cfg.clock_rate_hz > 0 else math.inf
        )
        while (left := wall_target - time.monotonic()) > 0:
            self._executor.spin_once(timeout_sec=min(left, period, 0.1))
            if not self.context.ok():
                raise ExternalShutdownException()
            now = time.monotonic()
            if now - self._last_clock_wall >= period:
                self._publish_clock(
                    min(next_ns - 1, origin_ns + round((now - wall0) * cfg.rate * 1e9))
                )

    def _wait_for_subscribers(self) -> None:
        cfg = self._cfg
        end = time.monotonic() + cfg.wait_for_subscribers_s
        while time.monotonic() < end and not all(
            p.get_subscription_count() > 0 for p in self._topic_pubs.values()
        ):
            self._spin_for(0.05)
        lonely = [t for t, p in self._topic_pubs.items() if p.get_subscription_count() == 0]
        if lonely:
            self.get_logger().info(f'no subscriber (yet) on: {", ".join(lonely)}')
        self._spin_for(cfg.delay_s)

    # --- playback --------------------------------------------------------------------------

    def play(self) -> None:
        """Play the bag (repeatedly with ``loop``); returns at the end."""
        assert self._reader is not None
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)
        cfg = self._cfg
        self._wait_for_subscribers()
        t_start = time.monotonic()
        first = True
        while first or cfg.loop:
            if not first:
                self.get_logger().info('looping: the clock jumps back to the start of the bag')
                self._last_clock_ns = -1
            first = False
            self._play_once()
        reliable = [
            p
            for p in self._topic_pubs.values()
            if p.qos_profile.reliability == ReliabilityPolicy.RELIABLE
        ]
        acked = all(p.wait_for_all_acked(Duration(seconds=FINAL_ACK_TIMEOUT_S)) for p in reliable)
        self.get_logger().info(
            f'played {self._played} messages in {time.monotonic() - t_start:.3f} s'
            f'{"" if acked else " (not all acknowledged by reliable subscribers)"}'
        )

    def _play_once(self) -> None:
        assert self._reader is not None
        cfg = self._cfg
        origin_ns = self._reader.start_ns + cfg.start_offset_ns
        wall0 = time.monotonic()
        next_progress = wall0 + PROGRESS_PERIOD_S
        self._publish_clock(origin_ns)
        for msg in self._reader.messages(self._selected, start_ns=origin_ns):
            target = wall0 + (msg.log_time_ns - origin_ns) / 1e9 / cfg.rate
            if target > time.monotonic():
                self._wait_until(target, origin_ns=origin_ns, wall0=wall0, next_ns=msg.log_time_ns)
            elif not self.context.ok():
                raise ExternalShutdownException()
            self._publish_clock(msg.log_time_ns)
            self._topic_pubs[msg.topic].publish(msg.data)
            self._played += 1
            if time.monotonic() >= next_progress:
                next_progress += PROGRESS_PERIOD_S
                done = (msg.log_time_ns - origin_ns) / max(self._reader.end_ns - origin_ns, 1)
                self.get_logger().info(
                    f'{self._played} messages played ({100 * done:.0f} % of the bag time)'
                )

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()
        if self._executor is not None:
            self._executor.shutdown()
        super().destroy_node()


def _play(node: Node) -> None:
    assert isinstance(node, BagPlayer)
    node.play()


def main(args: Sequence[str] | None = None) -> int:
    """
    Console script ``bag_player``: play the bag.

    Exit 0 at the end or on SIGINT/SIGTERM, 2 with one FATAL line for a bad bag or configuration.
    """
    return run(BagPlayer, name=NODE_NAME, args=args, spin=_play, fatal_errors=(BagError,))


if __name__ == '__main__':
    sys.exit(main())
