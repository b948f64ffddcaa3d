"""Offline processing of a bag without DDS: the driver's batch estimator (and the attitude filter).

Usage::

    python -m ipss_ros.tools.bag_process IN_BAG OUT_BAG [--attitude] [--params-file config/qsat.yaml]
        [--compression none|zstd|lz4]

What it does
    1. Reads every ``ipss/raw`` frame (``sensor_msgs/msg/BatteryState``, the ``ipss_driver``
       input convention) of ``IN_BAG`` through :class:`ipss_ros.bag_io.BagReader`.
    2. Applies the driver's per-frame rules to all frames at once: the stamp gate (zero,
       duplicate and out-of-order stamps dropped, in log-time order), array lengths,
       per-cell screening (:func:`ipss_ros.core.adc_frame.screen_cells`), the optional
       moving average, then one vectorised :func:`ipss_ros.core.sun_estimator.estimate_batch`
       (paper eqs. 3–10) with the ``ipss_driver`` configuration of the params file
       (:func:`ipss_ros.nodes.ipss_driver.build_config`: albedo culling, disabled cells …).
    3. With ``--attitude``: runs :class:`ipss_ros.core.attitude_pipeline.AttitudePipeline`
       (the ``sun_mag_attitude`` configuration of the params file) over ``gnss/odom``,
       the new sun vectors (with their a-posteriori 1σ), ``magnetometer`` and, when the bag
       has it, ``magnetorquer/dipole`` (the commanded dipole), in stamp order; per stamp the
       orbit fix and the command go in first, then the sun vector and the field, then the
       stamp is flushed (the node's synchronisation with every measurement on time).
    4. Writes ``OUT_BAG`` (:class:`ipss_ros.bag_io.BagWriter`, MCAP): every input topic
       copied byte for byte (QoS and definitions kept), plus

       * ``ipss/sun_vector`` and ``ipss/sun_quality`` (``geometry_msgs/msg/Vector3Stamped``),
         exactly as ``ipss_driver`` publishes them: ``header.stamp`` copied from the frame,
         ``header.frame_id`` = the driver's ``frame_id``, quality ``x`` = cells used,
         ``y`` = RMS residual [A], ``z`` = a-posteriori 1σ [rad]; only valid, unit vectors;
       * with ``--attitude``: ``attitude`` (``nav_msgs/msg/Odometry``) and
         ``attitude/euler_orbit`` (``Vector3Stamped``) as ``sun_mag_attitude`` publishes them.

       An output message gets the log time of the input that produced it (the frame; for the
       attitude, the latest input of its stamp). Input topics with the name of an output
       topic (a bag recorded from the live stack) are replaced, not copied.

Topic names are matched with or without the leading ``/``; the outputs follow the input's
style (``/ipss/raw`` → ``/ipss/sun_vector``).

Errors: an unreadable, empty or corrupt bag, a bag without ``ipss/raw``, an existing output
path or a bad params file print one line naming the file and exit 2.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
import heapq
import math
from pathlib import Path
import struct
import sys
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm
import yaml

from ipss_ros.bag_io import COMPRESSIONS, BagError, BagReader, BagWriter, TypeRegistry
from ipss_ros.core.adc_frame import CELL_OK, moving_average_batch, screen_cells
from ipss_ros.core.errors import ConfigError, InputError, IpssError
from ipss_ros.core.frames import covariance_6x6
from ipss_ros.core.sun_estimator import SunEstimateBatch, estimate_batch

#: Exit code for malformed input, an unusable output path or a bad params file.
EXIT_INPUT_ERROR = 2
RAW_TOPIC = 'ipss/raw'
MAG_TOPIC = 'magnetometer'
GNSS_TOPIC = 'gnss/odom'
DIPOLE_TOPIC = 'magnetorquer/dipole'
SUN_TOPIC = 'ipss/sun_vector'
QUALITY_TOPIC = 'ipss/sun_quality'
ATTITUDE_TOPIC = 'attitude'
EULER_TOPIC = 'attitude/euler_orbit'
VECTOR3_STAMPED = 'geometry_msgs/msg/Vector3Stamped'
ODOMETRY = 'nav_msgs/msg/Odometry'
#: Largest accepted deviation of an output vector's norm from 1 (as ``ipss_driver``).
UNIT_NORM_TOL = 1e-9
#: The params file shipped with the package (repo-relative).
DEFAULT_PARAMS = Path(__file__).resolve().parents[2] / 'config' / 'qsat.yaml'
#: Show progress bars from this many messages on.
PROGRESS_MIN_MESSAGES = 20_000

_NS_PER_S = 1_000_000_000
FloatArray = NDArray[np.float64]


# --- parameters ------------------------------------------------------------------------------


def node_values(params_file: Path | str, node: str) -> dict[str, Any]:
    """What a ROS params file gives ``node``: ``/**`` overlaid by the node's block; ``[]`` → None.

    :raises ConfigError: the file cannot be read or has no block for ``node``.
    """
    path = Path(params_file)
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError('params_file', f'{path}: cannot read: {err}') from None
    if not isinstance(doc, dict) or not isinstance(doc.get(node), dict) or 'ros__parameters' not in doc[node]:
        raise ConfigError('params_file', f'{path}: no {node}: ros__parameters block')
    common = (doc.get('/**') or {}).get('ros__parameters') or {}
    values = {**common, **doc[node]['ros__parameters']}
    return {k: (None if v == [] else v) for k, v in values.items()}


# --- messages (rosbags type store, no rclpy) -------------------------------------------------


def split_ns(stamp_ns: int) -> tuple[int, int]:
    """Integer ns since the epoch → (sec, nanosec) of ``builtin_interfaces/Time`` (floor division)."""
    return divmod(int(stamp_ns), _NS_PER_S)


def stamp_ns_of(msg: Any) -> int:
    """``header.stamp`` of a rosbags message → integer ns since the epoch."""
    return int(msg.header.stamp.sec) * _NS_PER_S + int(msg.header.stamp.nanosec)


class MessageFactory:
    """Builds rosbags message objects of the types the tools write (field-complete)."""

    def __init__(self, registry: TypeRegistry) -> None:
        self.registry = registry
        self._time = registry.message_class('builtin_interfaces/msg/Time')
        self._header = registry.message_class('std_msgs/msg/Header')
        self._vector3 = registry.message_class('geometry_msgs/msg/Vector3')
        self._v3s = registry.message_class(VECTOR3_STAMPED)
        self._point = registry.message_class('geometry_msgs/msg/Point')
        self._quat = registry.message_class('geometry_msgs/msg/Quaternion')
        self._pose = registry.message_class('geometry_msgs/msg/Pose')
        self._pose_cov = registry.message_class('geometry_msgs/msg/PoseWithCovariance')
        self._twist = registry.message_class('geometry_msgs/msg/Twist')
        self._twist_cov = registry.message_class('geometry_msgs/msg/TwistWithCovariance')
        self._odom = registry.message_class(ODOMETRY)

    def header(self, stamp_ns: int, frame_id: str) -> Any:
        """``std_msgs/Header`` with the stamp [ns since the epoch]."""
        sec, nanosec = split_ns(stamp_ns)
        return self._header(stamp=self._time(sec=sec, nanosec=nanosec), frame_id=frame_id)

    def vector3(self, v: Iterable[float]) -> Any:
        """``geometry_msgs/Vector3``."""
        x, y, z = (float(c) for c in v)
        return self._vector3(x=x, y=y, z=z)

    def vector3_stamped(self, stamp_ns: int, frame_id: str, v: Iterable[float]) -> Any:
        """``geometry_msgs/Vector3Stamped``."""
        return self._v3s(header=self.header(stamp_ns, frame_id), vector=self.vector3(v))

    def odometry(self, stamp_ns: int, frame_id: str, child_frame_id: str, *, position: Iterable[float],
                 q_xyzw: Iterable[float], pose_cov: Iterable[float], linear: Iterable[float],
                 angular: Iterable[float], twist_cov: Iterable[float]) -> Any:
        """``nav_msgs/Odometry`` (quaternion scalar-last, covariances row-major 6×6)."""
        px, py, pz = (float(c) for c in position)
        qx, qy, qz, qw = (float(c) for c in q_xyzw)
        pose = self._pose_cov(pose=self._pose(position=self._point(x=px, y=py, z=pz), orientation=self._quat(x=qx, y=qy, z=qz, w=qw)),
                              covariance=np.asarray(list(pose_cov), dtype=np.float64).reshape(36))
        twist = self._twist_cov(twist=self._twist(linear=self.vector3(linear), angular=self.vector3(angular)),
                                covariance=np.asarray(list(twist_cov), dtype=np.float64).reshape(36))
        return self._odom(header=self.header(stamp_ns, frame_id), child_frame_id=child_frame_id, pose=pose, twist=twist)


# --- processing ------------------------------------------------------------------------------


@dataclass(frozen=True)
class RawFrames:
    """The ``ipss/raw`` frames accepted by the stamp gate and the length check, in log order.

    :ivar stamp_ns: ``(N,)`` header stamps [ns]; ``log_ns``: their log times [ns].
    :ivar voltage_v, temp_c: ``(N, 16)`` readings [V], [°C].
    :ivar drops: frames dropped, by the driver's reason names.
    """

    stamp_ns: NDArray[np.int64]
    log_ns: NDArray[np.int64]
    voltage_v: FloatArray
    temp_c: FloatArray
    drops: dict[str, int]


def gate_frames(stamps_ns: Sequence[int], log_ns: Sequence[int], voltages: Sequence[Sequence[float]],
                temps: Sequence[Sequence[float]], *, n_cells: int) -> RawFrames:
    """The driver's frame checks over all frames: stamp gate (:class:`~ipss_ros.core.adc_frame.StampGate`
    rules: zero, duplicate, out of order) and array lengths, in the given (log-time) order."""
    drops: dict[str, int] = {}
    keep: list[int] = []
    last: int | None = None
    for i, s in enumerate(stamps_ns):
        reason = None
        if s <= 0:
            reason = 'zero_stamp'
        elif last is not None and s == last:
            reason = 'duplicate_stamp'
        elif last is not None and s < last:
            reason = 'out_of_order_stamp'
        elif len(voltages[i]) != n_cells:
            reason = 'bad_voltage_length'
        elif len(temps[i]) != n_cells:
            reason = 'bad_temperature_length'
        if reason is not None:
            drops[reason] = drops.get(reason, 0) + 1
            continue
        last = s  # the gate accepts the stamp once the lengths are fine (as the node)
        keep.append(i)
    v = np.array([voltages[i] for i in keep], dtype=np.float64).reshape(len(keep), n_cells)
    t = np.array([temps[i] for i in keep], dtype=np.float64).reshape(len(keep), n_cells)
    return RawFrames(np.asarray([stamps_ns[i] for i in keep], dtype=np.int64), np.asarray([log_ns[i] for i in keep], dtype=np.int64),
                     v, t, drops)


def estimate_frames(driver: Any, frames: RawFrames) -> tuple[SunEstimateBatch, NDArray[np.bool_]]:
    """Screening + moving average + :func:`estimate_batch` over all frames (``driver``: a
    :class:`~ipss_ros.nodes.ipss_driver.DriverConfig`).

    :return: the batch result and the mask of rows that ``ipss_driver`` would publish
        (valid, finite, unit norm within :data:`UNIT_NORM_TOL`).
    """
    v, t = frames.voltage_v, frames.temp_c
    usable = screen_cells(driver.limits, v, t) == CELL_OK
    if driver.averaging_window > 1:
        v, t, usable = moving_average_batch(v, t, usable, driver.averaging_window)
    res = estimate_batch(driver.estimator, voltage_v=v, temp_c=t, usable=usable)
    with np.errstate(invalid='ignore'):
        norm = np.linalg.norm(res.sun_b, axis=1)
        publish = res.valid & np.isfinite(norm) & (np.abs(norm - 1.0) < UNIT_NORM_TOL)
    return res, publish


@dataclass(frozen=True)
class ProcessReport:
    """What :func:`process_bag` did."""

    out: Path
    frames: int
    drops: dict[str, int]
    sun_vectors: int
    reasons: dict[str, int]
    attitude_outputs: int
    copied_messages: int
    topic_counts: dict[str, int]


def _resolve(topics: Iterable[str], name: str) -> str | None:
    for t in topics:
        if t.lstrip('/') == name:
            return t
    return None


def _deserialize_all(reader: BagReader, topic: str | None, progress: bool, desc: str) -> list[tuple[int, Any]]:
    if topic is None:
        return []
    n = reader.topics[topic].message_count
    out = []
    for m in tqdm(reader.messages([topic]), total=n, desc=desc, unit='msg', disable=not progress, leave=False):
        out.append((m.log_time_ns, reader.deserialize(m)))
    return out


_CDR_LE = b'\x00\x01\x00\x00'


def decode_raw_frame(data: bytes) -> tuple[int, NDArray[np.float32], NDArray[np.float32]] | None:
    """Fast path: ``(stamp_ns, cell_voltage, cell_temperature)`` of a little-endian CDR
    ``sensor_msgs/msg/BatteryState``, read in place with numpy (the rosbags deserializer
    builds every field and costs ~30 µs a frame; at 86 400 frames that is most of the budget).

    :return: None if the bytes are not plain little-endian CDR (the caller falls back to the
        full deserializer, which also reports corrupt data).
    """
    if len(data) < 16 or data[:4] != _CDR_LE:
        return None
    try:
        sec, nanosec, n_id = struct.unpack_from('<iII', data, 4)
        off = 16 + n_id  # header.frame_id: uint32 length (with the NUL) + bytes
        off += -(off - 4) % 4  # align 4 (offsets count from the end of the encapsulation header)
        off += 7 * 4 + 4  # voltage … percentage (float32), status, health, technology (uint8), present (bool)
        (n_v,) = struct.unpack_from('<I', data, off)
        voltage = np.frombuffer(data, dtype='<f4', count=n_v, offset=off + 4)
        off += 4 + 4 * n_v
        (n_t,) = struct.unpack_from('<I', data, off)
        temp = np.frombuffer(data, dtype='<f4', count=n_t, offset=off + 4)
    except (struct.error, ValueError):
        return None
    return sec * _NS_PER_S + nanosec, voltage, temp


def encode_vector3_stamped(stamp_ns: int, frame_id: str, v: Sequence[float]) -> bytes:
    """Little-endian CDR of a ``geometry_msgs/msg/Vector3Stamped`` (the rosbags serializer's
    bytes, written with :mod:`struct`: the output side's counterpart of :func:`decode_raw_frame`)."""
    sec, nanosec = split_ns(stamp_ns)
    name = frame_id.encode() + b'\x00'
    head = _CDR_LE + struct.pack('<iII', sec, nanosec, len(name)) + name
    head += b'\x00' * (-(len(head) - 4) % 8)  # float64 alignment
    return head + struct.pack('<3d', *v)


def process_bag(bag_in: Path | str, bag_out: Path | str, *, attitude: bool = False, params_file: Path | str = DEFAULT_PARAMS,
                compression: str = 'zstd', progress: bool | None = None) -> ProcessReport:
    """Run the driver's batch estimator (and with ``attitude`` the attitude pipeline) over
    ``bag_in`` and write ``bag_out`` (module docstring).

    :param progress: progress bars on stderr; None = only for inputs of
        :data:`PROGRESS_MIN_MESSAGES` messages or more.
    :raises BagError: unreadable / empty / corrupt input, no ``ipss/raw``, unusable output.
    :raises ConfigError: a bad params file (the key is named).
    """
    # the nodes' own parameter → configuration mappings (imported here: they import rclpy's
    # parameter types, but nothing here starts ROS or DDS)
    from ipss_ros.nodes.ipss_driver import build_config as driver_config

    driver = driver_config(node_values(params_file, 'ipss_driver'))
    pipe_cfg = None
    frames_att: tuple[str, str, str] = ('eci', 'qsat_body', 'orbit')
    if attitude:
        from ipss_ros.nodes.sun_mag_attitude import build_config as attitude_config
        att_values = node_values(params_file, 'sun_mag_attitude')
        pipe_cfg = attitude_config(att_values)
        frames_att = (str(att_values['inertial_frame_id']), str(att_values['body_frame_id']), str(att_values['orbit_frame_id']))
    bag_in = Path(bag_in)
    bag_out = Path(bag_out)
    if bag_out.exists():
        raise BagError(bag_out, 'exists already; a bag is never overwritten')
    with BagReader(bag_in) as reader:
        show = (reader.message_count >= PROGRESS_MIN_MESSAGES) if progress is None else progress
        raw_topic = _resolve(reader.topics, RAW_TOPIC)
        if raw_topic is None:
            raise BagError(bag_in, f'no {RAW_TOPIC} topic (topics: {", ".join(sorted(reader.topics)) or "none"})')
        if reader.topics[raw_topic].msgtype != 'sensor_msgs/msg/BatteryState':
            raise BagError(bag_in, f'{raw_topic} is {reader.topics[raw_topic].msgtype}, expected sensor_msgs/msg/BatteryState')
        prefix = '/' if raw_topic.startswith('/') else ''
        out_names = [SUN_TOPIC, QUALITY_TOPIC] + ([ATTITUDE_TOPIC, EULER_TOPIC] if attitude else [])
        out_topics = {name: prefix + name for name in out_names}
        replaced = {t for t in reader.topics if t.lstrip('/') in out_names}
        reader.check_types([raw_topic])

        # one pass over the input: every message kept (bytes) for the copy, the frames decoded
        inputs: list[tuple[int, int, str, bytes]] = []
        stamps: list[int] = []
        logs: list[int] = []
        volts: list[Any] = []
        temps: list[Any] = []
        for m in tqdm(reader.messages(), total=reader.message_count, desc='read', unit='msg', disable=not show, leave=False):
            if m.topic == raw_topic:
                fast = decode_raw_frame(m.data)
                if fast is None:
                    msg = reader.deserialize(m)
                    fast = (stamp_ns_of(msg), msg.cell_voltage, msg.cell_temperature)
                stamps.append(fast[0])
                logs.append(m.log_time_ns)
                volts.append(fast[1])
                temps.append(fast[2])
            if m.topic not in replaced:
                inputs.append((m.log_time_ns, -1, m.topic, m.data))
        frames = gate_frames(stamps, logs, volts, temps, n_cells=driver.estimator.cells.n_cells)
        del volts, temps
        res, publish = estimate_frames(driver, frames)

        with BagWriter(bag_out, compression=compression) as writer:
            make = MessageFactory(writer.registry)
            outputs: list[tuple[int, int, str, bytes]] = []  # (log time, sequence, topic, cdr)
            serialize = writer.registry.serialize
            seq = 0
            rows = np.flatnonzero(publish)
            sun_topic, quality_topic = out_topics[SUN_TOPIC], out_topics[QUALITY_TOPIC]
            quality = np.stack([res.cells_used.astype(np.float64), res.residual_a, res.sigma_post_rad], axis=1)
            for i in rows.tolist():
                s, lt = int(frames.stamp_ns[i]), int(frames.log_ns[i])
                outputs.append((lt, seq, sun_topic, encode_vector3_stamped(s, driver.frame_id, res.sun_b[i].tolist())))
                outputs.append((lt, seq + 1, quality_topic, encode_vector3_stamped(s, driver.frame_id, quality[i].tolist())))
                seq += 2
            n_att = 0
            if pipe_cfg is not None:
                att_msgs = _run_attitude(reader, pipe_cfg, frames, res, rows, make, frames_att, show)
                for lt, (odom, euler) in att_msgs:
                    outputs.append((lt, seq, out_topics[ATTITUDE_TOPIC], serialize(odom, ODOMETRY)))
                    outputs.append((lt, seq + 1, out_topics[EULER_TOPIC], serialize(euler, VECTOR3_STAMPED)))
                    seq += 2
                n_att = len(att_msgs)
            outputs.sort()

            for name, info in reader.topics.items():
                if name in replaced:
                    continue
                known = writer.registry.knows(info.msgtype)
                writer.add_topic(name, info.msgtype, msgdef=None if known else info.msgdef,
                                 msgdef_encoding=info.msgdef_encoding or 'ros2msg', offered_qos=info.offered_qos)
            for name in out_names:
                writer.add_topic(out_topics[name], ODOMETRY if name == ATTITUDE_TOPIC else VECTOR3_STAMPED)
            copied = 0
            total = len(inputs) + len(outputs)
            # inputs first at equal log times (sequence -1), then the outputs in creation order
            for lt, sq, topic, data in tqdm(heapq.merge(inputs, outputs), total=total, desc='write', unit='msg',
                                            disable=not show, leave=False):
                writer.write(topic, lt, data)
                copied += sq < 0
            counts = writer.topic_counts
    reasons: dict[str, int] = {}
    from ipss_ros.core.sun_estimator import REASONS
    for code, n in zip(*np.unique(res.reason, return_counts=True)):
        reasons[REASONS[int(code)]] = int(n)
    return ProcessReport(out=bag_out, frames=len(frames.stamp_ns), drops=frames.drops, sun_vectors=int(publish.sum()), reasons=reasons,
                         attitude_outputs=n_att, copied_messages=copied, topic_counts=counts)


def _run_attitude(reader: BagReader, pipe_cfg: Any, frames: RawFrames, res: SunEstimateBatch, rows: NDArray[np.int64],
                  make: MessageFactory, frame_ids: tuple[str, str, str], show: bool) -> list[tuple[int, tuple[Any, Any]]]:
    """The attitude pipeline over the bag's fixes, fields and the new sun vectors, in stamp order."""
    from ipss_ros.core.attitude_pipeline import AttitudePipeline
    from ipss_ros.core.frames import quat_to_dcm

    inertial, body, orbit = frame_ids
    gnss_topic = _resolve(reader.topics, GNSS_TOPIC)
    mag_topic = _resolve(reader.topics, MAG_TOPIC)
    dipole_topic = _resolve(reader.topics, DIPOLE_TOPIC)
    reader.check_types([t for t in (gnss_topic, mag_topic, dipole_topic) if t is not None])
    # events: (stamp, kind order, log time, payload); per stamp: orbit fix, command, sun, field
    events: list[tuple[int, int, int, Any]] = []
    for lt, m in _deserialize_all(reader, dipole_topic, show, 'read magnetorquer/dipole'):
        d = m.vector
        events.append((stamp_ns_of(m), -1, lt, np.array([d.x, d.y, d.z])))
    for lt, m in _deserialize_all(reader, gnss_topic, show, 'read gnss/odom'):
        p, v = m.pose.pose.position, m.twist.twist.linear
        events.append((stamp_ns_of(m), 0, lt, (np.array([p.x, p.y, p.z]), np.array([v.x, v.y, v.z]), float(m.pose.covariance[0]))))
    for i in rows.tolist():
        events.append((int(frames.stamp_ns[i]), 1, int(frames.log_ns[i]), (res.sun_b[i].copy(), float(res.sigma_post_rad[i]))))
    for lt, m in _deserialize_all(reader, mag_topic, show, 'read magnetometer'):
        f = m.magnetic_field
        events.append((stamp_ns_of(m), 2, lt, np.array([f.x, f.y, f.z])))
    events.sort(key=lambda e: (e[0], e[1], e[2]))
    pipe = AttitudePipeline(pipe_cfg)
    gnss_var = 25.0
    latest_log: dict[int, int] = {}
    out: list[tuple[int, tuple[Any, Any]]] = []
    for k in tqdm(range(len(events)), desc='attitude', unit='msg', disable=not show, leave=False):
        stamp, kind, lt, payload = events[k]
        latest_log[stamp] = max(latest_log.get(stamp, 0), lt)
        try:
            if kind == -1:
                pipe.submit_dipole(stamp_ns=stamp, dipole_b_am2=payload)
            elif kind == 0:
                r, v, var = payload
                pipe.add_orbit_fix(stamp_ns=stamp, r_i_m=r, v_i_m_s=v)
                if math.isfinite(var) and var > 0.0:
                    gnss_var = var
            elif kind == 1:
                pipe.submit('sun', stamp_ns=stamp, vector_b=payload[0], sigma_rad=payload[1])
            else:
                pipe.submit('mag', stamp_ns=stamp, vector_b=payload)
        except InputError as err:
            pipe.stats.drops[err.reason] += 1
        if k + 1 < len(events) and events[k + 1][0] == stamp:
            continue  # the stamp is complete once all its events are in
        for o in pipe.flush(stamp):
            if not (np.all(np.isfinite(o.q_ib)) and abs(float(np.linalg.norm(o.q_ib)) - 1.0) < 1e-9 and np.all(np.isfinite(o.omega_b_rad_s))):
                pipe.stats.drops['nonfinite_output'] += 1
                continue
            odom = make.odometry(o.stamp_ns, inertial, body, position=o.r_i_m, q_xyzw=o.q_ib, pose_cov=covariance_6x6(gnss_var, o.cov_att_i_rad2),
                                 linear=quat_to_dcm(o.q_ib).T @ o.v_i_m_s, angular=o.omega_b_rad_s,
                                 twist_cov=covariance_6x6(1.0, o.cov_rate_rad2_s2))
            euler = make.vector3_stamped(o.stamp_ns, orbit, o.euler_orbit_rad)
            out.append((latest_log.get(o.stamp_ns, lt), (odom, euler)))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; returns the exit code (0, or 2 for bad input / output / params)."""
    parser = argparse.ArgumentParser(prog='python -m ipss_ros.tools.bag_process', description=(__doc__ or '').split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('bag_in', help='input bag (rosbag2 directory, .mcap or .db3) with ipss/raw')
    parser.add_argument('bag_out', help='output bag directory to create (must not exist)')
    parser.add_argument('--attitude', action='store_true', help='also run the sun + magnetometer attitude filter '
                        '(needs magnetometer and gnss/odom in the input)')
    parser.add_argument('--params-file', default=str(DEFAULT_PARAMS), help='ROS params YAML (default: the package\'s config/qsat.yaml)')
    parser.add_argument('--compression', choices=COMPRESSIONS, default='zstd', help='MCAP chunk compression of the output (default zstd)')
    args = parser.parse_args(argv)
    try:
        rep = process_bag(args.bag_in, args.bag_out, attitude=args.attitude, params_file=args.params_file,
                          compression=args.compression, progress=None)
    except BagError as err:
        print(f'bag_process: error: {err}', file=sys.stderr)
        return EXIT_INPUT_ERROR
    except ConfigError as err:
        print(f'bag_process: error: {args.params_file}: {err}', file=sys.stderr)
        return EXIT_INPUT_ERROR
    except IpssError as err:
        print(f'bag_process: error: {args.bag_in}: {err}', file=sys.stderr)
        return EXIT_INPUT_ERROR
    drops = ', '.join(f'{k} {v}' for k, v in sorted(rep.drops.items())) or 'none'
    reasons = ', '.join(f'{k} {v}' for k, v in sorted(rep.reasons.items()))
    print(f'wrote {rep.out}: {rep.frames} frames, {rep.sun_vectors} sun vectors ({reasons}; frames dropped: {drops})'
          + (f', {rep.attitude_outputs} attitude outputs' if args.attitude else '') + f', {rep.copied_messages} input messages copied')
    return 0


if __name__ == '__main__':
    sys.exit(main())
