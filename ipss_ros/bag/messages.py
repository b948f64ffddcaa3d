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
Messages of the bag layer without rclpy.

:class:`MessageFactory` builds rosbags message objects of the types the tools write, and the fast
CDR paths read and write the few types the offline estimators handle (``sensor_msgs/BatteryState``
frames in, ``Vector3Stamped`` / ``Odometry`` out) with numpy instead of the rosbags (de)serializer.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
import struct
from typing import Any

from ipss_ros.bag.msgtypes import TypeRegistry
import numpy as np
from numpy.typing import ArrayLike, NDArray

VECTOR3_STAMPED = 'geometry_msgs/msg/Vector3Stamped'
ODOMETRY = 'nav_msgs/msg/Odometry'
_NS_PER_S = 1_000_000_000


def split_ns(stamp_ns: int) -> tuple[int, int]:
    """
    Integer ns since the epoch → (sec, nanosec) of ``builtin_interfaces/Time``.

    (floor division).
    """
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

    def odometry(
        self,
        stamp_ns: int,
        frame_id: str,
        child_frame_id: str,
        *,
        position: Iterable[float],
        q_xyzw: Iterable[float],
        pose_cov: Iterable[float],
        linear: Iterable[float],
        angular: Iterable[float],
        twist_cov: Iterable[float],
    ) -> Any:
        """``nav_msgs/Odometry`` (quaternion scalar-last, covariances row-major 6×6)."""
        px, py, pz = (float(c) for c in position)
        qx, qy, qz, qw = (float(c) for c in q_xyzw)
        pose = self._pose_cov(
            pose=self._pose(
                position=self._point(x=px, y=py, z=pz),
                orientation=self._quat(x=qx, y=qy, z=qz, w=qw),
            ),
            covariance=np.asarray(list(pose_cov), dtype=np.float64).reshape(36),
        )
        twist = self._twist_cov(
            twist=self._twist(linear=self.vector3(linear), angular=self.vector3(angular)),
            covariance=np.asarray(list(twist_cov), dtype=np.float64).reshape(36),
        )
        return self._odom(
            header=self.header(stamp_ns, frame_id),
            child_frame_id=child_frame_id,
            pose=pose,
            twist=twist,
        )


_CDR_LE = b'\x00\x01\x00\x00'


def decode_raw_frame(data: bytes) -> tuple[int, NDArray[np.float32], NDArray[np.float32]] | None:
    """
    Decode ``(stamp_ns, cell_voltage, cell_temperature)`` of a CDR BatteryState in place.

    Fast path for a little-endian CDR ``sensor_msgs/msg/BatteryState``, read with numpy (the
    rosbags deserializer builds every field and costs ~30 µs a frame; at 86 400 frames that is most
    of the budget).

    :return: None if the bytes are not plain little-endian CDR (the caller falls back to the
        full deserializer, which also reports corrupt data).
    """
    if len(data) < 16 or data[:4] != _CDR_LE:
        return None
    try:
        sec, nanosec, n_id = struct.unpack_from('<iII', data, 4)
        off = 16 + n_id  # header.frame_id: uint32 length (with the NUL) + bytes
        off += -(off - 4) % 4  # align 4 (offsets count from the end of the encapsulation header)
        off += (
            7 * 4 + 4
        )  # voltage … percentage (float32), status, health, technology (uint8), present (bool)
        (n_v,) = struct.unpack_from('<I', data, off)
        voltage = np.frombuffer(data, dtype='<f4', count=n_v, offset=off + 4)
        off += 4 + 4 * n_v
        (n_t,) = struct.unpack_from('<I', data, off)
        temp = np.frombuffer(data, dtype='<f4', count=n_t, offset=off + 4)
    except (struct.error, ValueError):
        return None
    return sec * _NS_PER_S + nanosec, voltage, temp


def decode_stamped_doubles(
    data: bytes, count: int, *, strings_after_header: int = 0
) -> tuple[int, NDArray[np.float64]] | None:
    """
    Decode ``(stamp_ns, the first count float64 after the header)`` of a stamped CDR message.

    :func:`decode_stamped` without the strings.
    """
    got = decode_stamped(data, count, strings_after_header=strings_after_header)
    return None if got is None else (got[0], got[2])


def decode_stamped(
    data: bytes, count: int, *, strings_after_header: int = 0
) -> tuple[int, tuple[str, ...], NDArray[np.float64]] | None:
    """
    Decode ``(stamp_ns, strings, the first count float64 after them)`` of a stamped message.

    Fast path for a little-endian CDR message that starts with a ``std_msgs/Header``;
    ``strings`` are the header's ``frame_id`` and the ``strings_after_header`` strings that
    follow it (``nav_msgs/Odometry``: its ``child_frame_id``). ``bag_process`` reads
    ``magnetometer`` (vector: 3 doubles), ``magnetorquer/dipole`` (3), ``gnss/odom`` and
    ``attitude`` (pose 7 + covariance 36 + twist 6) with it.

    :return: None if the bytes are not plain little-endian CDR of that shape (the caller falls
        back to the full deserializer, which also reports corrupt data).
    """
    if len(data) < 16 or data[:4] != _CDR_LE:
        return None
    try:
        sec, nanosec, n_id = struct.unpack_from('<iII', data, 4)
        strings = [data[16: 16 + n_id - 1]]
        off = 16 + n_id
        for _ in range(strings_after_header):
            off += -(off - 4) % 4
            (n_s,) = struct.unpack_from('<I', data, off)
            strings.append(data[off + 4: off + 3 + n_s])
            off += 4 + n_s
        # float64 alignment (offsets count from the end of the encapsulation header)
        off += -(off - 4) % 8
        values = np.frombuffer(data, dtype='<f8', count=count, offset=off)
        text = tuple(b.decode() for b in strings)
    except (struct.error, ValueError, UnicodeDecodeError):
        return None
    return sec * _NS_PER_S + nanosec, text, values


def _cdr_strings(*strings: str) -> bytes:
    """
    Return the CDR bytes between a header's stamp and the first float64 of a message.

    The header's ``frame_id`` is followed by ``strings[1:]``: each string 4-aligned (length + text
    + NUL), then padding to the float64 alignment (offsets count from the end of the
    encapsulation).
    """
    out = b''
    for text in strings:
        out += b'\x00' * (-(12 + len(out) - 4) % 4)
        name = text.encode() + b'\x00'
        out += struct.pack('<I', len(name)) + name
    return out + b'\x00' * (-(12 + len(out) - 4) % 8)


def encode_stamped_rows(
    stamp_ns: ArrayLike, strings: Sequence[str], values: ArrayLike
) -> list[bytes]:
    """
    Encode stamped float64 rows as little-endian CDR messages, one per row.

    The messages are a ``std_msgs/Header``, further strings, then float64s only, one per row of
    ``values`` (n × m) with the stamps ``stamp_ns`` [ns]: the rosbags serializer's bytes, built
    with numpy for a whole output topic at once (``geometry_msgs/Vector3Stamped``: ``strings`` =
    frame id, 3 values; ``nav_msgs/Odometry``: frame id and child frame id, pose 43 and twist 42
    values).
    """
    stamps = np.asarray(stamp_ns, dtype=np.int64).reshape(-1)
    if stamps.size == 0:  # no rows (a bag without one published sun vector, say)
        return []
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
    return [raw[i: i + size] for i in range(0, n * size, size)]


def encode_odometry(
    stamp_ns: int,
    frame_id: str,
    child_frame_id: str,
    pose: Sequence[float],
    twist: Sequence[float],
) -> bytes:
    """
    Little-endian CDR of a ``nav_msgs/msg/Odometry``.

    ``pose`` = position 3, orientation 4, covariance 36; ``twist`` = linear 3, angular 3,
    covariance 36 (:func:`encode_stamped_rows`).
    """
    return encode_stamped_rows([stamp_ns], (frame_id, child_frame_id), [[*pose, *twist]])[0]


def encode_vector3_stamped(stamp_ns: int, frame_id: str, v: Sequence[float]) -> bytes:
    """
    Little-endian CDR of a ``geometry_msgs/msg/Vector3Stamped``.

    (:func:`encode_stamped_rows`; the output side's counterpart of :func:`decode_raw_frame`).
    """
    return encode_stamped_rows([stamp_ns], (frame_id,), [v])[0]
