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
Message types and QoS of the bag layer.

:class:`TypeRegistry` (the Jazzy standard types of the rosbags type store plus definitions found in
bags) and :class:`OfferedQos`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.typesys import (
    get_types_from_idl,
    get_types_from_msg,
    get_typestore,
    Stores,
    TypesysError,
)
from rosbags.typesys.store import Typestore

#: ``RMW_DURATION_INFINITE`` [ns].
INFINITE_NS = 2**63 - 1
_NS_PER_S = 1_000_000_000
#: rosbag2 writes an infinite duration as the rmw_time_t {9223372036 s, 854775807 ns}; older
#: writers used {2147483647 s, 4294967295 ns}. Any seconds value from INT32_MAX up is infinite.
_INFINITE_QOS_TIME = QosTime(INFINITE_NS // _NS_PER_S, INFINITE_NS % _NS_PER_S)
_LEGACY_INFINITE_SEC = 0x7FFFFFFF


def _enum_names(enum: Any) -> tuple[str, ...]:
    return tuple(m.name.lower() for m in enum)


@dataclass(frozen=True)
class OfferedQos:
    """
    One offered QoS profile as rosbag2 records it (``offered_qos_profiles``).

    Policy names are the lower-case rclpy / rosbag2-v9 names; durations are in ns with
    :data:`INFINITE_NS` for "infinite". Discovery does not carry the history of a remote
    publisher, so recorded profiles usually say ``history='unknown'``, ``depth=0``.
    """

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, enum in (
            ('history', QosHistory),
            ('reliability', QosReliability),
            ('durability', QosDurability),
            ('liveliness', QosLiveliness),
        ):
            value = getattr(self, name)
            if value not in _enum_names(enum):
                raise ValueError(f'{name} must be one of {_enum_names(enum)}, got {value!r}')
        for name in ('deadline_ns', 'lifespan_ns', 'liveliness_lease_duration_ns', 'depth'):
            if getattr(self, name) < 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)}')

    def to_rosbags(self) -> Qos:
        """Return the rosbags ``Qos`` tuple of this profile."""
        return Qos(
            QosHistory[self.history.upper()],
            int(self.depth),
            QosReliability[self.reliability.upper()],
            QosDurability[self.durability.upper()],
            _qos_time(self.deadline_ns),
            _qos_time(self.lifespan_ns),
            QosLiveliness[self.liveliness.upper()],
            _qos_time(self.liveliness_lease_duration_ns),
            bool(self.avoid_ros_namespace_conventions),
        )

    @classmethod
    def from_rosbags(cls, qos: Qos) -> OfferedQos:
        """Return the profile of a rosbags ``Qos`` tuple."""
        return cls(
            history=qos.history.name.lower(),
            depth=int(qos.depth),
            reliability=qos.reliability.name.lower(),
            durability=qos.durability.name.lower(),
            deadline_ns=_qos_ns(qos.deadline),
            lifespan_ns=_qos_ns(qos.lifespan),
            liveliness=qos.liveliness.name.lower(),
            liveliness_lease_duration_ns=_qos_ns(qos.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
        )


def _qos_time(ns: int) -> QosTime:
    if ns >= INFINITE_NS:
        return _INFINITE_QOS_TIME
    sec, nsec = divmod(int(ns), _NS_PER_S)
    return QosTime(sec, nsec)


def _qos_ns(t: QosTime) -> int:
    if t.sec >= _LEGACY_INFINITE_SEC:
        return INFINITE_NS
    return min(INFINITE_NS, int(t.sec) * _NS_PER_S + int(t.nsec))


# --- message types ---------------------------------------------------------------------------


def jazzy_typestore() -> Typestore:
    """Return a fresh rosbags type store holding every ROS 2 Jazzy standard message type."""
    return get_typestore(Stores.ROS2_JAZZY)


class TypeRegistry:
    """
    Message types by name: the ROS 2 Jazzy standard types plus added definitions.

    A definition that agrees with the Jazzy one (or defines a new type) joins the shared
    store; one that conflicts with it (a type changed between ROS distributions) gets a store
    of its own, so each type serializes with the definition it was recorded with.
    """

    def __init__(self) -> None:
        self._base = jazzy_typestore()
        self._own: dict[str, Typestore] = {}

    def knows(self, msgtype: str) -> bool:
        """Return True if ``msgtype`` (``pkg/msg/Type``) can be (de)serialized."""
        return msgtype in self._own or msgtype in self._base.fielddefs

    def add_definition(self, msgtype: str, text: str, encoding: str = 'ros2msg') -> None:
        """
        Make ``msgtype`` known from its definition text.

        :param msgtype: ``pkg/msg/Type``.
        :param text: ``.msg`` text, optionally followed by its dependencies in the rosbag2 /
            MCAP concatenated form (``=====`` lines and ``MSG: pkg/msg/Dep`` headers); or IDL.
        :param encoding: ``ros2msg`` (``.msg``) or ``ros2idl`` / ``omgidl`` (IDL).
        :raises ValueError: empty, unparsable or incomplete definition, or unknown encoding.
        """
        if not text.strip():
            raise ValueError('the definition is empty')
        try:
            if encoding == 'ros2msg':
                typs = get_types_from_msg(text, msgtype)
            elif encoding in ('ros2idl', 'omgidl'):
                sep = '=' * 80 + '\n'
                typs = {}
                parts = text.split(sep)[1:] if text.startswith(sep + 'IDL: ') else ['\n' + text]
                for part in parts:
                    typs.update(get_types_from_idl(part.split('\n', 1)[1]))
            else:
                raise ValueError(
                    f'unsupported schema encoding {encoding!r} (expected ros2msg or ros2idl)'
                )
        except TypesysError as err:
            raise ValueError(f'the definition does not parse: {err}') from None
        if msgtype not in typs:
            raise ValueError(
                f'the definition does not define {msgtype} (it defines {sorted(typs)})'
            )
        added = set(typs) - set(self._base.fielddefs)
        try:
            self._base.register(typs)
            store = self._base
        except TypesysError:
            added = set()
            # differs from the Jazzy definition: a private store with the Jazzy types as
            # fallback for dependencies the text does not carry
            store = get_typestore(Stores.EMPTY)
            try:
                store.register({**self._base.fielddefs, **typs})
            except TypesysError as err:  # e.g. a damaged copy of a dependency's definition
                raise ValueError(
                    f'the definition conflicts with itself or its dependencies: {err}'
                ) from None
            self._own[msgtype] = store
        try:
            store.generate_msgdef(msgtype, ros_version=2)
        except (
            TypesysError
        ) as err:  # e.g. a dependency that is nowhere defined: undo the registration
            self._own.pop(msgtype, None)
            for name in added:
                self._base.fielddefs.pop(name, None)
                self._base.types.pop(name, None)
                self._base.cache.pop(name, None)
            raise ValueError(f'the definition is incomplete: {err}') from None

    def store(self, msgtype: str) -> Typestore:
        """
        Return the type store that holds ``msgtype``.

        :raises KeyError: unknown type.
        """
        if msgtype in self._own:
            return self._own[msgtype]
        if msgtype in self._base.fielddefs:
            return self._base
        raise KeyError(msgtype)

    def message_class(self, msgtype: str) -> Any:
        """Return the rosbags dataclass of ``msgtype``, to build messages without rclpy."""
        return self.store(msgtype).types[msgtype]

    def serialize(self, msg: object, msgtype: str) -> bytes:
        """CDR (little endian) bytes of a rosbags message object (padding bytes are zero)."""
        return bytes(self.store(msgtype).serialize_cdr(msg, msgtype))

    def deserialize(self, data: bytes | memoryview, msgtype: str) -> Any:
        """
        Return a rosbags message object from CDR bytes.

        :raises rosbags.serde.SerdeError: the bytes are not a ``msgtype``.
        """
        return self.store(msgtype).deserialize_cdr(data, msgtype)


#: Field types of ``.msg`` files that are not message types.
_MSG_PRIMITIVES = frozenset(
    {
        'bool',
        'byte',
        'char',
        'float32',
        'float64',
        'int8',
        'uint8',
        'int16',
        'uint16',
        'int32',
        'uint32',
        'int64',
        'uint64',
        'string',
        'wstring',
        'time',
        'duration',
    }
)


def _msg_dependencies(pkg: str, text: str) -> list[str]:
    """``pkg/msg/Type`` names of the message-typed fields of a ``.msg`` text."""
    deps = []
    for line in text.splitlines():
        words = line.split('#', 1)[0].split()
        if len(words) < 2 or '=' in words[1]:  # blank, comment, or a constant
            continue
        base = words[0].split('[', 1)[0].split('<=', 1)[0]
        if base in _MSG_PRIMITIVES:
            continue
        if base == 'Header':
            deps.append('std_msgs/msg/Header')
        elif '/' in base:
            parts = base.split('/')
            deps.append(f'{parts[0]}/msg/{parts[-1]}')
        else:
            deps.append(f'{pkg}/msg/{base}')
    return deps


def definition_from_share(
    msgtype: str, share_dirs: Sequence[Path], registry: TypeRegistry
) -> str | None:
    """
    Return the rosbag2-style concatenated definition of ``msgtype`` from installed ``.msg`` files.

    Looks for ``<share>/<pkg>/msg/<Type>.msg`` (and the same for every dependency that
    ``registry`` does not know) in ``share_dirs``, e.g. ``$AMENT_PREFIX_PATH/*/share``.

    :param msgtype: ``pkg/msg/Type``.
    :return: the text for :meth:`TypeRegistry.add_definition`, or None if a file is missing.
    """
    texts: dict[str, str] = {}
    todo = [msgtype]
    while todo:
        name = todo.pop()
        if name in texts or (name != msgtype and registry.knows(name)):
            continue
        parts = name.split('/')
        if len(parts) != 3:
            return None
        pkg, _, base = parts
        found = next(
            (
                d / pkg / 'msg' / f'{base}.msg'
                for d in share_dirs
                if (d / pkg / 'msg' / f'{base}.msg').is_file()
            ),
            None,
        )
        if found is None:
            return None
        texts[name] = found.read_text(encoding='utf-8')
        todo.extend(_msg_dependencies(pkg, texts[name]))
    sep = '=' * 80
    return texts[msgtype] + ''.join(
        f'\n{sep}\nMSG: {name}\n{text}' for name, text in texts.items() if name != msgtype
    )
