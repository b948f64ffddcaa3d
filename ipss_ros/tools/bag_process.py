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
       copied byte for byte (QoS and definitions kept; from an indexed MCAP input the
       compressed chunks themselves, :meth:`~ipss_ros.bag_io.BagWriter.add_topics_from`, and
       then only the estimators' inputs are decoded), plus

       * ``ipss/sun_vector`` and ``ipss/sun_quality`` (``geometry_msgs/msg/Vector3Stamped``),
         exactly as ``ipss_driver`` publishes them: ``header.stamp`` copied from the frame,
         ``header.frame_id`` = the driver's ``frame_id``, quality ``x`` = cells used,
         ``y`` = RMS residual [A], ``z`` = a-posteriori 1σ [rad]; only valid, unit vectors;
       * with ``--attitude``: ``attitude`` (``nav_msgs/msg/Odometry``) and
         ``attitude/euler_orbit`` (``Vector3Stamped``) as ``sun_mag_attitude`` publishes them.

       An output message gets the log time of the input that produced it (the frame; for the
       attitude, the latest input of its stamp). Input topics with the name of an output
       topic (a bag recorded from the live stack) are replaced, not copied. The copied
       inputs, the sun vectors and the attitude are written one group after the other, so
       their chunks overlap in time; readers order the messages by the MCAP index. The
       attitude filter runs in a thread while the sun vectors are written (its compiled loop
       releases the GIL); a failed run removes the partial output.

Topic names are matched with or without the leading ``/``; the outputs follow the input's
style (``/ipss/raw`` → ``/ipss/sun_vector``).

Errors: an unreadable, empty or corrupt bag, a bag without ``ipss/raw``, an existing output
path or a bad params file print one line naming the file and exit 2.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
import queue
import shutil
import struct
import sys
import threading
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm
import yaml

from ipss_ros.bag_io import COMPRESSIONS, BagError, BagReader, BagWriter, TypeRegistry
from ipss_ros.core.adc_frame import CELL_OK, moving_average_batch, screen_cells
from ipss_ros.core.errors import ConfigError, IpssError
from ipss_ros.core.frames import covariance_6x6_rows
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
#: The attitude filter hands its outputs over in blocks of this many epochs (written while it computes the next).
ATTITUDE_BLOCK_EPOCHS = 10_000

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


def decode_stamped_doubles(data: bytes, count: int, *, strings_after_header: int = 0) -> tuple[int, NDArray[np.float64]] | None:
    """Fast path: ``(stamp_ns, the first count float64 after the header)`` of a little-endian CDR
    message that starts with a ``std_msgs/Header``, skipping ``strings_after_header`` strings
    first (``nav_msgs/Odometry``: its ``child_frame_id``). The readers of ``_run_attitude`` use it
    for ``magnetometer`` (vector: 3 doubles), ``magnetorquer/dipole`` (3) and ``gnss/odom``
    (pose 7 + covariance 36 + twist 6).

    :return: None if the bytes are not plain little-endian CDR of that shape (the caller falls
        back to the full deserializer, which also reports corrupt data).
    """
    if len(data) < 16 or data[:4] != _CDR_LE:
        return None
    try:
        sec, nanosec, n_id = struct.unpack_from('<iII', data, 4)
        off = 16 + n_id
        for _ in range(strings_after_header):
            off += -(off - 4) % 4
            (n_s,) = struct.unpack_from('<I', data, off)
            off += 4 + n_s
        off += -(off - 4) % 8  # float64 alignment (offsets count from the end of the encapsulation header)
        values = np.frombuffer(data, dtype='<f8', count=count, offset=off)
    except (struct.error, ValueError):
        return None
    return sec * _NS_PER_S + nanosec, values


def _cdr_strings(*strings: str) -> bytes:
    """The CDR bytes between a header's stamp and the first float64 of a message whose header
    ``frame_id`` is followed by ``strings[1:]``: each string 4-aligned (length + text + NUL),
    then padding to the float64 alignment (offsets count from the end of the encapsulation)."""
    out = b''
    for text in strings:
        out += b'\x00' * (-(12 + len(out) - 4) % 4)
        name = text.encode() + b'\x00'
        out += struct.pack('<I', len(name)) + name
    return out + b'\x00' * (-(12 + len(out) - 4) % 8)


def encode_stamped_rows(stamp_ns: ArrayLike, strings: Sequence[str], values: ArrayLike) -> list[bytes]:
    """Little-endian CDR of messages that are a ``std_msgs/Header``, further strings, then float64s
    only, one per row of ``values`` (n × m) with the stamps ``stamp_ns`` [ns]: the rosbags
    serializer's bytes, built with numpy for a whole output topic at once
    (``geometry_msgs/Vector3Stamped``: ``strings`` = frame id, 3 values; ``nav_msgs/Odometry``:
    frame id and child frame id, pose 43 and twist 42 values)."""
    stamps = np.asarray(stamp_ns, dtype=np.int64).reshape(-1)
    vals = np.asarray(values, dtype='<f8').reshape(stamps.size, -1)
    const = np.frombuffer(_cdr_strings(*strings), dtype=np.uint8)
    n, head = stamps.size, 12 + const.size
    size = head + 8 * vals.shape[1]
    buf = np.empty((n, size), dtype=np.uint8)
    buf[:, :4] = np.frombuffer(_CDR_LE, dtype=np.uint8)
    sec, nanosec = np.divmod(stamps, _NS_PER_S)  # floor division, as split_ns
    buf[:, 4:8] = sec.astype('<i4').view(np.uint8).reshape(n, 4)
    buf[:, 8:12] = nanosec.astype('<u4').view(np.uint8).reshape(n, 4)
    buf[:, 12:head] = const
    buf[:, head:] = np.ascontiguousarray(vals).view(np.uint8).reshape(n, size - head)
    raw = buf.tobytes()
    return [raw[i:i + size] for i in range(0, n * size, size)]


def encode_odometry(stamp_ns: int, frame_id: str, child_frame_id: str, pose: Sequence[float], twist: Sequence[float]) -> bytes:
    """Little-endian CDR of a ``nav_msgs/msg/Odometry``: ``pose`` = position 3, orientation 4,
    covariance 36; ``twist`` = linear 3, angular 3, covariance 36 (:func:`encode_stamped_rows`)."""
    return encode_stamped_rows([stamp_ns], (frame_id, child_frame_id), [[*pose, *twist]])[0]


def encode_vector3_stamped(stamp_ns: int, frame_id: str, v: Sequence[float]) -> bytes:
    """Little-endian CDR of a ``geometry_msgs/msg/Vector3Stamped`` (:func:`encode_stamped_rows`;
    the output side's counterpart of :func:`decode_raw_frame`)."""
    return encode_stamped_rows([stamp_ns], (frame_id,), [v])[0]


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

        try:
            with BagWriter(bag_out, compression=compression) as writer:
                # the input's messages: their chunks copied unchanged when the input allows it, else one by one below
                passed = writer.add_topics_from(reader, exclude=replaced, pass_through=True)
                report = _process(reader, writer, driver, pipe_cfg, frames_att, raw_topic, out_topics,
                                  keep=None if passed else set(reader.topics) - replaced, show=show)
        except BaseException:
            shutil.rmtree(bag_out, ignore_errors=True)  # a failed run leaves no partial bag
            raise
    return report


def _process(reader: BagReader, writer: BagWriter, driver: Any, pipe_cfg: Any, frames_att: tuple[str, str, str], raw_topic: str,
             out_topics: dict[str, str], *, keep: set[str] | None, show: bool) -> ProcessReport:
    """The body of :func:`process_bag`: one pass over the input, the estimators, the output topics.
    ``keep``: the input topics to copy message by message (None: their chunks were copied)."""
    # one pass over the input: the messages to copy kept (bytes), the frames decoded
    in_log: list[int] = []
    in_topic: list[str] = []
    in_data: list[bytes] = []
    stamps: list[int] = []
    logs: list[int] = []
    volts: list[Any] = []
    temps: list[Any] = []
    # the attitude step's inputs, kept from this one pass (re-reading a topic decompresses the whole bag)
    attitude_topics: dict[str, list[Any]] = {}
    if pipe_cfg is not None:
        attitude_topics = {t: [] for t in (_resolve(reader.topics, n) for n in (GNSS_TOPIC, MAG_TOPIC, DIPOLE_TOPIC)) if t}
    read = None if keep is not None else {raw_topic, *attitude_topics}
    total = reader.message_count if read is None else sum(reader.topics[t].message_count for t in read)
    for m in tqdm(reader.messages(read), total=total, desc='read', unit='msg', disable=not show, leave=False):
        if m.topic in attitude_topics:
            attitude_topics[m.topic].append(m)
        if m.topic == raw_topic:
            fast = decode_raw_frame(m.data)
            if fast is None:
                msg = reader.deserialize(m)
                fast = (stamp_ns_of(msg), msg.cell_voltage, msg.cell_temperature)
            stamps.append(fast[0])
            logs.append(m.log_time_ns)
            volts.append(fast[1])
            temps.append(fast[2])
        if keep is not None and m.topic in keep:
            in_log.append(m.log_time_ns)
            in_topic.append(m.topic)
            in_data.append(m.data)
    frames = gate_frames(stamps, logs, volts, temps, n_cells=driver.estimator.cells.n_cells)
    del volts, temps
    res, publish = estimate_frames(driver, frames)

    # written one group after the other, each in log-time order (MCAP chunks may overlap in time;
    # readers order by the index): the inputs copied one by one, the sun vectors and their quality,
    # the attitude and its Euler angles. The attitude filter runs in a thread meanwhile, block by
    # block: its compiled loop (mekf_kernel.run_epochs) releases the GIL while the sun vectors and
    # the previous attitude block are written.
    for name, topic in out_topics.items():
        writer.add_topic(topic, ODOMETRY if name == ATTITUDE_TOPIC else VECTOR3_STAMPED)
    copied = len(in_log) if keep is not None else sum(writer.topic_counts.values())
    _write_in_order(writer, np.asarray(in_log, dtype=np.int64), in_topic, in_data, show)
    del in_topic, in_data
    rows = np.flatnonzero(publish)
    attitude = _Ahead(_run_attitude(reader, attitude_topics, pipe_cfg, frames, res, rows, frames_att)) if pipe_cfg is not None else None
    n_att = 0
    try:
        sun_stamps = frames.stamp_ns[rows]
        quality = np.stack([res.cells_used.astype(np.float64), res.residual_a, res.sigma_post_rad], axis=1)
        _write_pairs(writer, frames.log_ns[rows], (out_topics[SUN_TOPIC], encode_stamped_rows(sun_stamps, (driver.frame_id,), res.sun_b[rows])),
                     (out_topics[QUALITY_TOPIC], encode_stamped_rows(sun_stamps, (driver.frame_id,), quality[rows])), show)
        for att_logs, odom, euler in attitude or ():
            _write_pairs(writer, att_logs, (out_topics[ATTITUDE_TOPIC], odom), (out_topics[EULER_TOPIC], euler), show)
            n_att += len(odom)
    finally:
        if attitude is not None:
            attitude.close()
    reasons: dict[str, int] = {}
    from ipss_ros.core.sun_estimator import REASONS
    for code, n in zip(*np.unique(res.reason, return_counts=True)):
        reasons[REASONS[int(code)]] = int(n)
    return ProcessReport(out=writer.path, frames=len(frames.stamp_ns), drops=frames.drops, sun_vectors=int(publish.sum()), reasons=reasons,
                         attitude_outputs=n_att, copied_messages=copied, topic_counts=writer.topic_counts)


def _write_in_order(writer: BagWriter, log_ns: NDArray[np.int64], topics: Sequence[str], data: Sequence[bytes], show: bool) -> None:
    """Write messages in log-time order (ties: in the given order)."""
    for i in tqdm(np.argsort(log_ns, kind='stable').tolist(), desc='write', unit='msg', disable=not show or not len(topics), leave=False):
        writer.write(topics[i], int(log_ns[i]), data[i])


def _write_pairs(writer: BagWriter, log_ns: NDArray[np.int64], first: tuple[str, list[bytes]], second: tuple[str, list[bytes]],
                 show: bool) -> None:
    """Two output topics with the same log times, in log-time order, the first's message before the second's."""
    data: list[bytes] = [b''] * (2 * len(first[1]))
    data[0::2], data[1::2] = first[1], second[1]
    _write_in_order(writer, np.repeat(log_ns, 2), [first[0], second[0]] * len(first[1]), data, show)


def _read_stamped(reader: BagReader, records: list[Any], count: int, strings: int, fields: Any) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray]:
    """``(stamps, log times, values)`` of a topic's messages: :func:`decode_stamped_doubles`, or the
    full deserializer (``fields(msg)`` → the same doubles) for bytes that are not plain little-endian CDR."""
    stamps: list[int] = []
    logs: list[int] = []
    values: list[Any] = []
    for m in records:
        fast = decode_stamped_doubles(m.data, count, strings_after_header=strings)
        if fast is None:
            msg = reader.deserialize(m)
            fast = (stamp_ns_of(msg), np.asarray(fields(msg), dtype=np.float64))
        stamps.append(fast[0])
        logs.append(m.log_time_ns)
        values.append(fast[1])
    return (np.asarray(stamps, dtype=np.int64), np.asarray(logs, dtype=np.int64),
            np.asarray(values, dtype=np.float64).reshape(len(values), count))


def _odometry_doubles(m: Any) -> list[float]:
    p, q, t = m.pose.pose, m.pose.covariance, m.twist.twist
    return [p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w,
            *q, t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z, *m.twist.covariance]


def _run_attitude(reader: BagReader, records: dict[str, list[Any]], pipe_cfg: Any, frames: RawFrames, res: SunEstimateBatch,
                  rows: NDArray[np.int64], frame_ids: tuple[str, str, str]) -> Iterator[tuple[NDArray[np.int64], list[bytes], list[bytes]]]:
    """The attitude pipeline over the bag's fixes, fields, commands and the new sun vectors, in
    stamp order (:func:`ipss_ros.core.attitude_batch.iter_batch`), in blocks of
    :data:`ATTITUDE_BLOCK_EPOCHS` epochs: per block the outputs' log times, and their
    ``attitude`` and ``attitude/euler_orbit`` CDR."""
    from ipss_ros.core.attitude_batch import BatchInputs, fix_checks, iter_batch
    from ipss_ros.core.frames import quat_to_dcm

    inertial, body, orbit = frame_ids
    gnss_topic = _resolve(reader.topics, GNSS_TOPIC)
    mag_topic = _resolve(reader.topics, MAG_TOPIC)
    dipole_topic = _resolve(reader.topics, DIPOLE_TOPIC)
    reader.check_types([t for t in (gnss_topic, mag_topic, dipole_topic) if t is not None])
    ct, cl, cmd = _read_stamped(reader, records.get(dipole_topic, []), 3, 0, lambda m: [m.vector.x, m.vector.y, m.vector.z])
    gt, gl, odo = _read_stamped(reader, records.get(gnss_topic, []), 85, 1, _odometry_doubles)
    mt, ml, mag = _read_stamped(reader, records.get(mag_topic, []), 3, 0,
                                lambda m: [m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z])
    st, sl = frames.stamp_ns[rows], frames.log_ns[rows]
    # the events of a stamp go in together (as bag_process always did): sort each kind by stamp, ties by log time
    def by_stamp(t: NDArray[np.int64], lt: NDArray[np.int64]) -> NDArray[np.int64]:
        return np.lexsort((lt, t))
    oc, og, om, os_ = by_stamp(ct, cl), by_stamp(gt, gl), by_stamp(mt, ml), by_stamp(st, sl)
    inputs = BatchInputs(fix_stamp_ns=gt[og], fix_r_i_m=odo[og, 0:3], fix_v_i_m_s=odo[og, 43:46], cmd_stamp_ns=ct[oc], cmd_dipole_b_am2=cmd[oc],
                         sun_stamp_ns=st[os_], sun_b=res.sun_b[rows][os_], sun_sigma_rad=res.sigma_post_rad[rows][os_],
                         mag_stamp_ns=mt[om], mag_b_t=mag[om])
    # the log time of an output: the latest input of its stamp; the GNSS variance: the latest usable one
    all_t = np.concatenate([ct, gt, mt, st])
    all_l = np.concatenate([cl, gl, ml, sl])
    order = np.lexsort((all_l, all_t))
    all_t, all_l = all_t[order], all_l[order]
    gnss_var = odo[og, 7]
    accepted = fix_checks(gt[og], odo[og, 0:3], odo[og, 43:46])[2]
    usable_var = np.flatnonzero(np.isfinite(gnss_var) & (gnss_var > 0.0) & accepted)  # the variance of an accepted fix
    var_t, var_m2 = gt[og][usable_var], gnss_var[usable_var]
    for batch in iter_batch(pipe_cfg, inputs, block_epochs=ATTITUDE_BLOCK_EPOCHS):
        last_of_stamp = np.searchsorted(all_t, batch.stamp_ns, side='right') - 1
        k_var = np.searchsorted(var_t, batch.stamp_ns, side='right') - 1
        var = np.where(k_var >= 0, var_m2[np.maximum(k_var, 0)] if var_m2.size else 25.0, 25.0)
        good = (np.all(np.isfinite(batch.q_ib), axis=1) & (np.abs(np.linalg.norm(batch.q_ib, axis=1) - 1.0) < 1e-9)
                & np.all(np.isfinite(batch.omega_b_rad_s), axis=1))
        batch.stats.drops['nonfinite_output'] += int(np.count_nonzero(~good))
        linear = np.einsum('nji,nj->ni', quat_to_dcm(batch.q_ib), batch.v_i_m_s) if len(good) else np.zeros((0, 3))
        ok = np.flatnonzero(good)
        pose = np.concatenate([batch.r_i_m[ok], batch.q_ib[ok], covariance_6x6_rows(var[ok], batch.cov_att_i_rad2[ok])], axis=1)
        twist = np.concatenate([linear[ok], batch.omega_b_rad_s[ok], covariance_6x6_rows(np.ones(ok.size), batch.cov_rate_rad2_s2[ok])],
                               axis=1)
        stamps = batch.stamp_ns[ok]
        yield (all_l[last_of_stamp[ok]], encode_stamped_rows(stamps, (inertial, body), np.concatenate([pose, twist], axis=1)),
               encode_stamped_rows(stamps, (orbit,), batch.euler_orbit_rad[ok]))


class _Ahead:
    """An iterator run in a thread from construction on, up to two items ahead of the caller:
    the caller handles an item while the next ones are computed. Iterate it once; an exception
    of the iterator is re-raised to the caller; :meth:`close` (also at the end of the iteration)
    lets the thread end without its items being taken."""

    def __init__(self, items: Iterator[Any]) -> None:
        self._queue: queue.Queue[tuple[bool, Any]] = queue.Queue(maxsize=2)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, args=(items,), name='bag_process attitude', daemon=True)
        self._thread.start()

    def _put(self, entry: tuple[bool, Any]) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(entry, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _work(self, items: Iterator[Any]) -> None:
        try:
            for item in items:
                if not self._put((True, item)):
                    return
            self._put((False, None))
        except BaseException as err:  # handed to the caller
            self._put((False, err))

    def __iter__(self) -> Iterator[Any]:
        try:
            while True:
                more, item = self._queue.get()
                if not more:
                    if item is not None:
                        raise item
                    return
                yield item
        finally:
            self.close()

    def close(self) -> None:
        """Stop taking items; the thread ends after the item it is computing."""
        self._stop.set()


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
