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
``bag_recorder``: records topics into a rosbag2 bag as serialized CDR (no rosbag2 needed).

A thin node over :class:`ipss_ros.bag.BagWriter`: every recorded topic gets a
``raw=True`` subscription, and each message's bytes go to the bag untouched (header
stamps included) with log time = receive time on the node clock (so with
``use_sim_time:=true`` the log times follow ``/clock``). Messages that arrive before the
first ``/clock`` are held and logged at the first clock time.

Topics
    All topics of the graph (``get_topic_names_and_types``), or only those in ``topics``,
    never those in ``exclude``; hidden topics (a name part starting with ``_``) are skipped.
    A periodic graph poll (``poll_period_s``) picks up topics that appear later. A topic is
    subscribed once it has a publisher; its type comes from the graph, its definition from
    the ROS 2 Jazzy type store or, for other types, from the installed ``.msg`` files
    (``$AMENT_PREFIX_PATH/*/share``); a topic whose type has no Python package or no
    definition is skipped with a warning (counted in ``skipped_topics``).

QoS
    The publishers' QoS profiles (``get_publishers_info_by_topic``) are recorded as the
    topic's ``offered_qos_profiles``. The subscription is RELIABLE if every publisher is
    reliable, else BEST_EFFORT (which matches both); TRANSIENT_LOCAL if every publisher is,
    else VOLATILE; KEEP_LAST ``qos_depth``. Both are fixed when the topic is first seen: a
    publisher that joins later with a weaker QoS (best effort on a reliable subscription)
    does not match, and rclpy logs the incompatibility.

Crash safety
    MCAP chunks are written as they fill (``chunk_size_bytes``) and at least every
    ``flush_period_s``, and ``fsync``-ed if ``fsync``; after a SIGKILL or a power loss,
    ``python -m ipss_ros.tools.bag_recover <bag> <new bag>`` recovers them. On SIGINT /
    SIGTERM (or after ``max_duration_s``) the bag is closed properly (summary and
    metadata.yaml) in ``destroy_node``, which :func:`ipss_ros.nodes.common.run` calls in its
    ``finally``; the process exits 0.

``/diagnostics`` (every ``diagnostics_period_s``) One status ``<node>: recording`` (``<node>`` =
the fully qualified node name without the leading ``/``, e.g. ``bag_recorder``; hardware_id
``bag_recorder``): bag, totals (``messages``, ``data_bytes``, ``chunks_written``,
``unflushed_messages`` — not yet on disk —, ``write_rate_hz``), per topic ``msgs.<topic>`` and
``drops.<topic>``. Drops are counted where they can be detected: gaps in the publisher's sequence
numbers (only while a topic has one publisher) and the middleware's "message lost" events. Level
WARN while nothing is recorded, after a drop in the last :data:`RECENT_PROBLEM_S` or with skipped
topics; ERROR after a failed write; OK otherwise.

Parameters: the table :data:`PARAMETERS`; all read-only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
import functools
import importlib
import os
from pathlib import Path
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ipss_ros.bag import (
    BagError,
    BagWriter,
    COMPRESSIONS,
    definition_from_share,
    OfferedQos,
    STORAGES,
    UnknownMessageType,
)
from ipss_ros.core.errors import ConfigError
from ipss_ros.nodes.common import (
    declare_parameter_table,
    diagnostic_status,
    OUTPUT_QOS_DEPTH,
    ParamSpec,
    run,
)
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import QoSMessageLostInfo, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

NODE_NAME = 'bag_recorder'
#: The /diagnostics status is named ``<fully qualified node name without the leading />:
#: recording`` (:data:`DIAGNOSTIC_NAME` for the node ``/bag_recorder``): two recorders do not
#: collide.
DIAGNOSTIC_TASK = 'recording'
DIAGNOSTIC_NAME = f'{NODE_NAME}: {DIAGNOSTIC_TASK}'
#: A drop in the last this many seconds keeps the diagnostics at WARN [s].
RECENT_PROBLEM_S = 5.0
#: Warnings are throttled to one per this many seconds per call site [s].
WARN_THROTTLE_S = 5.0
#: At most this many messages are held while waiting for the first /clock.
MAX_PENDING_BEFORE_CLOCK = 100_000

_RO = True

#: The node's parameters (all read-only: the bag is opened once at start-up).
PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec(
        'output',
        '',
        'bag directory to create (must not exist); empty = bags/recording_<UTC time> under '
        'the working directory [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'topics',
        Parameter.Type.STRING_ARRAY,
        'topics to record; [] = every topic [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'exclude', ['/rosout', '/parameter_events'], 'topics never recorded [-]', read_only=_RO
    ),
    ParamSpec(
        'storage',
        'mcap',
        'storage plugin; only mcap is recoverable after a kill [-]',
        read_only=_RO,
        constraints='one of: ' + ', '.join(STORAGES),
    ),
    ParamSpec(
        'compression',
        'none',
        'MCAP chunk compression [-]',
        read_only=_RO,
        constraints='one of: ' + ', '.join(COMPRESSIONS),
    ),
    ParamSpec(
        'chunk_size_bytes',
        65536,
        'a chunk is written once its content reaches this size [bytes]',
        (1024, 1048576),
        _RO,
    ),
    ParamSpec(
        'flush_period_s',
        1.0,
        'the pending chunk is written at least this often: a kill loses at most ' 'this much [s]',
        (0.01, 3600.0),
        _RO,
    ),
    ParamSpec(
        'fsync',
        True,
        'fsync the bag file after each chunk (survives a power loss, not only a kill) [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'poll_period_s',
        1.0,
        'period of the graph poll that finds new topics [s]',
        (0.05, 60.0),
        _RO,
    ),
    ParamSpec(
        'max_duration_s',
        0.0,
        'stop and close the bag after this much wall-clock time; 0 = unlimited [s]',
        (0.0, 1e9),
        _RO,
    ),
    ParamSpec(
        'qos_depth',
        1000,
        'KEEP_LAST depth of the recording subscriptions [messages]',
        (1, 1_000_000),
        _RO,
    ),
    ParamSpec(
        'diagnostics_period_s', 1.0, 'period of the /diagnostics status [s]', (0.05, 60.0), _RO
    ),
)


# --- rclpy side of the bag format (shared with bag_player) -------------------------------------


def message_class(msgtype: str) -> Any:
    """
    Return the rclpy message class of ``pkg/msg/Type`` (or ``pkg/Type``), through importlib.

    :raises ValueError: not a message type name.
    :raises ImportError: no Python package for it is installed.
    :raises AttributeError: the package has no such message.
    """
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts) or parts[1] != 'msg':
        raise ValueError(f'not a message type name: {msgtype!r}')
    return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])


def offered_qos(profile: QoSProfile) -> OfferedQos:
    """Return the rosbag2 record of an rclpy QoS profile (e.g. of a discovered publisher)."""
    return OfferedQos(
        history=profile.history.name.lower(),
        depth=int(profile.depth),
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        deadline_ns=profile.deadline.nanoseconds,
        lifespan_ns=profile.lifespan.nanoseconds,
        liveliness=profile.liveliness.name.lower(),
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def matching_qos(offered: Sequence[OfferedQos], depth: int) -> QoSProfile:
    """
    Return a QoS that matches every offered profile.

    RELIABLE only if all are (else BEST_EFFORT), TRANSIENT_LOCAL only if all are (else VOLATILE),
    KEEP_LAST ``depth``.

    Used for the recorder's subscriptions and, from the recorded profiles, the player's
    publishers (no profile recorded: RELIABLE, VOLATILE).
    """
    reliable = all(q.reliability == 'reliable' for q in offered)
    transient = bool(offered) and all(q.durability == 'transient_local' for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
    )


def share_dirs() -> list[Path]:
    """``share`` directories of the ament prefixes (``AMENT_PREFIX_PATH``) and of this Python."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    dirs = [Path(p) / 'share' for p in prefixes] + [Path(sys.prefix) / 'share']
    return [d for d in dict.fromkeys(dirs) if d.is_dir()]


# --- the node ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecorderConfig:
    """The recorder's settings, validated once from the parameters."""

    output: Path
    topics: tuple[str, ...]
    exclude: tuple[str, ...]
    storage: str
    compression: str
    chunk_size_bytes: int
    flush_period_s: float
    fsync: bool
    poll_period_s: float
    max_duration_s: float
    qos_depth: int
    diagnostics_period_s: float


def build_config(values: dict[str, Any], resolve: Any) -> RecorderConfig:
    """
    :class:`RecorderConfig` from parameter values; topic names resolved with ``resolve``.

    :raises ConfigError: naming the key (bad storage/compression, an existing output).
    """
    storage = str(values['storage'])
    if storage not in STORAGES:
        raise ConfigError('storage', f'must be one of {", ".join(STORAGES)}, got {storage!r}')
    compression = str(values['compression'])
    if compression not in COMPRESSIONS:
        raise ConfigError(
            'compression', f'must be one of {", ".join(COMPRESSIONS)}, got {compression!r}'
        )
    if storage == 'sqlite3' and compression != 'none':
        raise ConfigError('compression', 'sqlite3 storage is written uncompressed: use none')
    output = str(values['output'])
    if output:
        path = Path(output)
    else:
        path = Path.cwd() / 'bags' / f'recording_{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}'
    if path.exists():
        raise ConfigError('output', f'{path} exists already; a bag is never overwritten')
    names = []
    for key in ('topics', 'exclude'):
        try:
            names.append(tuple(resolve(t) for t in (values[key] or ()) if t))
        except ValueError as err:  # rclpy: invalid topic name
            raise ConfigError(key, str(err)) from None
    return RecorderConfig(
        output=path,
        topics=names[0],
        exclude=names[1],
        storage=storage,
        compression=compression,
        chunk_size_bytes=int(values['chunk_size_bytes']),
        flush_period_s=float(values['flush_period_s']),
        fsync=bool(values['fsync']),
        poll_period_s=float(values['poll_period_s']),
        max_duration_s=float(values['max_duration_s']),
        qos_depth=int(values['qos_depth']),
        diagnostics_period_s=float(values['diagnostics_period_s']),
    )


@dataclass
class _Recorded:
    """Book-keeping of one recorded topic."""

    msgtype: str
    subscription: Any
    publishers: int
    messages: int = 0
    data_bytes: int = 0
    drops: int = 0
    last_seq: int | None = None
    seq_trusted: bool = (
        True  # False after a sequence reset, until the next poll sees one publisher
    )


class BagRecorder(Node):
    """Records the graph's topics into a bag (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._writer: BagWriter | None = None
        try:
            self._cfg = build_config(
                declare_parameter_table(self, PARAMETERS), self.resolve_topic_name
            )
            cfg = self._cfg
            try:
                self._writer = BagWriter(
                    cfg.output,
                    storage=cfg.storage,
                    compression=cfg.compression,
                    chunk_size_bytes=cfg.chunk_size_bytes,
                    fsync=cfg.fsync,
                )
            except BagError as err:
                raise ConfigError('output', str(err)) from None
            self._start(cfg)
        except BaseException as err:
            # stopped (SIGINT/SIGTERM) or failed while starting: run() gets no node to destroy, so
            # the bag is closed here (readable, possibly empty) or the log says that none was
            # opened
            writer, self._writer = self._writer, None
            try:
                Node.destroy_node(self)  # its rosout publisher first, as in destroy_node
            finally:
                log = rclpy.logging.get_logger(NODE_NAME)
                if writer is not None:
                    log.warning('stopped during start-up; closing the bag')
                    self._close(writer)
                elif not isinstance(err, (ConfigError, ParameterException)):
                    log.warning(
                        'stopped during start-up, before the bag was opened: nothing recorded'
                    )
            raise

    def _start(self, cfg: RecorderConfig) -> None:
        """Everything of the start-up after the bag is open."""
        self._share_dirs = share_dirs()
        self._recorded: dict[str, _Recorded] = {}
        self._skipped: dict[str, str] = {}
        self._pending: list[tuple[str, bytes]] = []
        self._dropped_before_clock = 0
        self._write_errors = 0
        self._last_drop_s = -1e9
        self._t0 = time.monotonic()
        self._last_diag_s = self._t0
        self._last_diag_count = 0

        steady = Clock(clock_type=ClockType.STEADY_TIME)  # timers keep running without /clock
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', OUTPUT_QOS_DEPTH)
        self.create_timer(cfg.poll_period_s, self._poll, clock=steady)
        self.create_timer(cfg.flush_period_s, self._flush, clock=steady)
        self.create_timer(cfg.diagnostics_period_s, self._publish_diagnostics, clock=steady)
        if cfg.max_duration_s > 0:
            self.create_timer(min(cfg.max_duration_s, 0.1), self._check_duration, clock=steady)
        self.get_logger().info(
            f'recording to {cfg.output} (storage {cfg.storage}, compression {cfg.compression}, '
            'chunks of '
            f'{cfg.chunk_size_bytes} B flushed every {cfg.flush_period_s:g} s); topics: '
            f'{", ".join(cfg.topics) if cfg.topics else "all"}; excluded: '
            f'{", ".join(cfg.exclude) or "none"}'
        )
        self._poll()

    # --- topics ----------------------------------------------------------------------------

    def _wanted(self, topic: str) -> bool:
        if topic in self._cfg.exclude:
            return False
        if self._cfg.topics:
            return topic in self._cfg.topics
        return not any(part.startswith('_') for part in topic.split('/'))

    def _poll(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            rec = self._recorded.get(topic)
            if rec is not None:
                rec.publishers = self.count_publishers(topic)
                if rec.publishers == 1 and not rec.seq_trusted:
                    rec.seq_trusted, rec.last_seq = True, None
                continue
            if topic in self._skipped or not self._wanted(topic):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if infos:  # a topic with only subscribers has no type/QoS to record yet
                self._subscribe(topic, types, infos)

    def _skip(self, topic: str, why: str) -> None:
        self._skipped[topic] = why
        self.get_logger().warning(f'not recording {topic}: {why}')

    def _subscribe(self, topic: str, types: Sequence[str], infos: Sequence[Any]) -> None:
        assert self._writer is not None
        msgtype = types[0]
        if len(types) > 1:
            self.get_logger().warning(
                f'{topic} has several types {list(types)}; recording {msgtype}'
            )
        try:
            cls = message_class(msgtype)
        except (ValueError, ImportError, AttributeError) as err:
            self._skip(topic, f'no Python message package for {msgtype} ({err})')
            return
        msgdef = None
        if not self._writer.registry.knows(msgtype):
            msgdef = definition_from_share(msgtype, self._share_dirs, self._writer.registry)
            if msgdef is None:
                self._skip(
                    topic, f'{msgtype} is not a ROS 2 Jazzy type and no .msg file for it was found'
                )
                return
        offered = [offered_qos(i.qos_profile) for i in infos]
        try:
            self._writer.add_topic(topic, msgtype, msgdef=msgdef, offered_qos=offered)
        except UnknownMessageType as err:
            self._skip(topic, err.what)
            return
        qos = matching_qos(offered, self._cfg.qos_depth)
        sub = self.create_subscription(
            cls,
            topic,
            functools.partial(self._on_message, topic),
            qos,
            raw=True,
            event_callbacks=SubscriptionEventCallbacks(
                message_lost=functools.partial(self._on_lost, topic)
            ),
        )
        self._recorded[topic] = _Recorded(msgtype=msgtype, subscription=sub, publishers=len(infos))
        self.get_logger().info(
            f'recording {topic} ({msgtype}, {qos.reliability.name.lower()}, '
            f'{qos.durability.name.lower()}, {len(infos)} publisher(s))'
        )

    # --- messages --------------------------------------------------------------------------

    def _on_message(self, topic: str, data: bytes, info: dict[str, Any]) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if now_ns == 0:  # use_sim_time and no /clock yet
            if len(self._pending) < MAX_PENDING_BEFORE_CLOCK:
                self._pending.append((topic, data))
            else:
                self._dropped_before_clock += 1
            return
        if self._pending:
            pending, self._pending = self._pending, []
            for t, d in pending:
                self._write(t, now_ns, d)
        rec = self._recorded[topic]
        seq = info.get('publication_sequence_number')
        if isinstance(seq, int) and rec.seq_trusted:
            if rec.last_seq is not None and seq <= rec.last_seq:
                # another or a restarted publisher: gaps are ambiguous until the next poll
                rec.seq_trusted = False
            elif rec.last_seq is not None and seq > rec.last_seq + 1 and rec.publishers == 1:
                self._count_drop(rec, seq - rec.last_seq - 1)
            rec.last_seq = seq
        self._write(topic, now_ns, data)

    def _write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        assert self._writer is not None
        try:
            self._writer.write(topic, log_time_ns, data)
        except BagError as err:
            self._write_errors += 1
            self.get_logger().error(f'cannot record: {err}', throttle_duration_sec=WARN_THROTTLE_S)
            return
        rec = self._recorded[topic]
        rec.messages += 1
        rec.data_bytes += len(data)

    def _on_lost(self, topic: str, info: QoSMessageLostInfo) -> None:
        self._count_drop(self._recorded[topic], int(info.total_count_change))

    def _count_drop(self, rec: _Recorded, n: int) -> None:
        rec.drops += n
        self._last_drop_s = time.monotonic()
        self.get_logger().warning(
            f'{n} message(s) of a recorded topic lost before they reached the recorder',
            throttle_duration_sec=WARN_THROTTLE_S,
        )

    def _flush(self) -> None:
        if self._writer is None:
            return
        try:
            self._writer.flush()
        except BagError as err:
            self._write_errors += 1
            self.get_logger().error(
                f'cannot write a chunk: {err}', throttle_duration_sec=WARN_THROTTLE_S
            )

    def _check_duration(self) -> None:
        if time.monotonic() - self._t0 >= self._cfg.max_duration_s:
            self.get_logger().info(
                f'max_duration_s={self._cfg.max_duration_s:g} reached; stopping'
            )
            self.context.try_shutdown()

    # --- diagnostics -----------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        assert self._writer is not None
        now = time.monotonic()
        total = sum(r.messages for r in self._recorded.values())
        drops = sum(r.drops for r in self._recorded.values())
        rate = (total - self._last_diag_count) / max(now - self._last_diag_s, 1e-9)
        self._last_diag_s, self._last_diag_count = now, total
        level, parts = DiagnosticStatus.OK, []
        if self._write_errors:
            level = DiagnosticStatus.ERROR
            parts.append(f'{self._write_errors} failed write(s)')
        if not self._recorded:
            level = max(level, DiagnosticStatus.WARN)
            parts.append('no topic to record yet')
        if now - self._last_drop_s <= RECENT_PROBLEM_S:
            level = max(level, DiagnosticStatus.WARN)
            parts.append(f'drops in the last {RECENT_PROBLEM_S:g} s')
        if self._skipped:
            level = max(level, DiagnosticStatus.WARN)
            parts.append(f'{len(self._skipped)} topic(s) skipped')
        if not parts:
            parts.append(f'recording {len(self._recorded)} topic(s)')
        values: dict[str, object] = {
            'bag': str(self._cfg.output),
            'topics': len(self._recorded),
            'messages': total,
            'data_bytes': sum(r.data_bytes for r in self._recorded.values()),
            'chunks_written': self._writer.chunks_written,
            'unflushed_messages': self._writer.unflushed_messages,
            'write_rate_hz': rate,
            'drops': drops,
            'write_errors': self._write_errors,
            'waiting_for_clock': len(self._pending),
            'skipped_topics': ', '.join(sorted(self._skipped)),
        }
        for topic, rec in sorted(self._recorded.items()):
            values[f'msgs.{topic}'] = rec.messages
            values[f'drops.{topic}'] = rec.drops
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [
            diagnostic_status(
                name=f'{self.get_fully_qualified_name().lstrip("/")}: {DIAGNOSTIC_TASK}',
                hardware_id=NODE_NAME,
                level=level,
                message='; '.join(parts),
                values=values,
            )
        ]
        self._diag_pub.publish(array)

    # --- shutdown --------------------------------------------------------------------------

    def destroy_node(self) -> None:
        """Destroy the node, then close the bag (last chunk, summary, metadata.yaml)."""
        writer, self._writer = self._writer, None
        try:
            super().destroy_node()
        finally:
            if writer is not None:
                self._close(writer)

    def _close(self, writer: BagWriter) -> None:
        # logged after destroy_node: after SIGINT/SIGTERM the context is gone, and a node
        # logger would still try its /rosout publisher
        log = rclpy.logging.get_logger(NODE_NAME)
        if self._pending or self._dropped_before_clock:
            log.warning(
                f'{len(self._pending) + self._dropped_before_clock} message(s) received before '
                'the first '
                '/clock were not recorded (no log time)'
            )
        try:
            writer.close()
        except BagError as err:
            log.error(f'cannot close the bag: {err}')
            return
        log.info(
            f'closed {writer.path}: {writer.message_count} messages on '
            f'{len(writer.topic_counts)} topic(s), '
            f'{writer.data_bytes} bytes'
        )


def main(args: Sequence[str] | None = None) -> int:
    """
    Console script ``bag_recorder``.

    Record until SIGINT/SIGTERM or ``max_duration_s`` (exit 0).
    """
    return run(BagRecorder, name=NODE_NAME, args=args)


if __name__ == '__main__':
    sys.exit(main())
