"""Bag I/O of ``ipss_ros``: the one module that reads and writes rosbag2 bags and MCAP files.

Every node and tool of the package goes through this module for bags. It imports no rclpy, so
the offline tools run without DDS: ``rosbags`` provides the rosbag2 reader and writer and the
ROS 2 type store, ``mcap`` the stream reader of :func:`recover`, ``zstandard`` / ``lz4`` the
chunk (de)compressors.

Written (:class:`BagWriter`)
    A rosbag2 bag directory, version 9: ``<bag>/metadata.yaml`` plus ``<bag>/<bag>.mcap``
    (storage ``mcap``: profile ``ros2``, schema encoding ``ros2msg``, message encoding
    ``cdr``, each channel's ``offered_qos_profiles`` in its metadata and in metadata.yaml),
    or ``<bag>/<bag>.db3`` (storage ``sqlite3``). MCAP chunks are small
    (``chunk_size_bytes``), carry the CRC-32 of their content, may be compressed (zstd or
    lz4), and are handed to the operating system as soon as they are closed (by size, or by
    :meth:`BagWriter.flush`; optionally ``fsync``-ed). A writer killed with SIGKILL or by a
    power loss therefore leaves every closed chunk on disk; only metadata.yaml and the MCAP
    summary, written by :meth:`BagWriter.close`, are missing, and :func:`recover` rebuilds a
    valid bag from what is there. :meth:`BagWriter.add_topics_from` copies another bag's topics,
    and, from an indexed MCAP file, its compressed chunks unchanged (a day of telemetry in a
    fraction of a second, without decoding a message).

Read (:class:`BagReader`)
    rosbag2 bag directories with ``mcap`` or ``sqlite3`` storage (metadata.yaml required),
    bare ``.mcap`` files (ROS 2 profile, indexed or not) and bare ``.db3`` files. Messages come
    as :class:`BagMessage` ``(topic, msgtype, log_time_ns, data)`` with the raw CDR bytes, in
    log-time order, optionally filtered by topic and time.

Message types (:class:`TypeRegistry`)
    The ROS 2 Jazzy standard types of the rosbags type store, plus any definition found in a
    bag (MCAP schema) or passed by the caller as ``.msg`` text (:meth:`BagWriter.add_topic`,
    ``msgdef=``); no ``rosidl_runtime_py`` is needed.

Errors
    :class:`BagError` and its subclasses :class:`BagNotFound`, :class:`BagCorrupt`,
    :class:`UnknownMessageType` and :class:`EmptyBag`; ``str(err)`` is ``'<file>: <what is
    wrong>'``. The libraries' own exceptions for damaged input (the tuple
    :data:`LIBRARY_READ_ERRORS`, plus the KeyError / TypeError rosbags raises while opening a
    file with a damaged summary) are caught at the calls into them and re-raised as
    :class:`BagCorrupt`; nothing else is caught.

Recovery (:func:`recover`, command ``python -m ipss_ros.tools.bag_recover IN OUT``)
    Reads an unclosed ``.mcap`` front to back with mcap's stream reader and writes every
    complete, intact chunk's messages into a new bag.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from io import BytesIO
import os
from pathlib import Path
import shutil
import sqlite3
import struct
from types import TracebackType
from typing import Any, BinaryIO, NamedTuple
import zlib

import lz4.frame
from mcap.exceptions import InvalidMagic, McapError, RecordLengthLimitExceeded
from mcap.records import Channel as McapChannel
from mcap.records import Chunk as McapChunk
from mcap.records import Footer as McapFooter
from mcap.records import Message as McapMessage
from mcap.records import Schema as McapSchema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import McapReader, McapWriter, write_channel, write_schema, write_string, write_uint16
from rosbags.rosbag2.storage_mcap import write_uint32, write_uint64
from rosbags.rosbag2.storage_mcap import zstd as _rosbags_zstd
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore
import zstandard

from ipss_ros.core.errors import IpssError

#: Storage plugins :class:`BagWriter` can write.
STORAGES = ('mcap', 'sqlite3')
#: MCAP chunk compressions :class:`BagWriter` can write (``none`` = uncompressed chunks).
COMPRESSIONS = ('none', 'zstd', 'lz4')
#: Default MCAP chunk size [bytes, uncompressed]: small, so little is lost if the writer dies.
DEFAULT_CHUNK_SIZE_BYTES = 64 * 1024
#: rosbags closes a chunk at 1 MiB whatever is asked; larger chunk sizes are not possible.
MAX_CHUNK_SIZE_BYTES = 2**20
#: :func:`recover` treats a chunk claiming more than this uncompressed as damaged [bytes].
MAX_UNCOMPRESSED_CHUNK_BYTES = 2**30
#: rosbag2 metadata version written (the one of ROS 2 Jazzy).
ROSBAG2_VERSION = 9
#: ``RMW_DURATION_INFINITE`` [ns].
INFINITE_NS = 2**63 - 1
#: The command that :func:`recover` backs, quoted in error messages.
RECOVER_COMMAND = 'python -m ipss_ros.tools.bag_recover'

_MCAP_MAGIC = b'\x89MCAP0\r\n'
_NS_PER_S = 1_000_000_000
#: rosbag2 writes an infinite duration as the rmw_time_t {9223372036 s, 854775807 ns};
#: older writers used {2147483647 s, 4294967295 ns}. Any seconds value from INT32_MAX up is infinite.
_INFINITE_QOS_TIME = QosTime(INFINITE_NS // _NS_PER_S, INFINITE_NS % _NS_PER_S)
_LEGACY_INFINITE_SEC = 0x7FFFFFFF

#: What rosbags, mcap and the decompressors raise on damaged input, found by writing bags and
#: reading them back with flipped, overwritten and truncated bytes: rosbags' ReaderError (its
#: own checks), SerdeError (CDR), UnicodeDecodeError (a damaged string), OverflowError /
#: MemoryError (a damaged length asks for an impossible read), ValueError / OSError (a seek
#: to a damaged offset: "cannot fit 'int' into an offset-sized integer", EINVAL),
#: struct.error / EOFError (short data), the zstd error of the zstd module rosbags uses,
#: lz4's RuntimeError (lz4.frame reports a damaged frame as RuntimeError), sqlite3.Error (a
#: damaged .db3), and mcap's McapError / CRCValidationError / zstandard.ZstdError.
LIBRARY_READ_ERRORS: tuple[type[BaseException], ...] = (
    ReaderError, SerdeError, UnicodeDecodeError, OverflowError, MemoryError, ValueError, OSError, struct.error,
    EOFError, _rosbags_zstd.ZstdError, RuntimeError, sqlite3.Error, McapError, CRCValidationError,
    zstandard.ZstdError,
)


# --- errors ----------------------------------------------------------------------------------


class BagError(IpssError):
    """A bag cannot be read or written. ``str(err)`` is ``'<path>: <what is wrong>'``.

    :param path: the file or directory concerned.
    :param what: what is wrong with it, in words.
    """

    def __init__(self, path: Path | str, what: str) -> None:
        super().__init__(f'{path}: {what}')
        self.path = Path(path)
        self.what = what


class BagNotFound(BagError):
    """Nothing at the path, or nothing that is a bag (no metadata.yaml, .mcap or .db3)."""


class BagCorrupt(BagError):
    """The bytes are not a valid bag: truncated or damaged file, bad or missing metadata.yaml."""


class UnknownMessageType(BagError):
    """A message type cannot be resolved: no usable definition, or not CDR-encoded."""


class EmptyBag(BagError):
    """The bag (or file) holds no message."""


# --- QoS -------------------------------------------------------------------------------------


def _enum_names(enum: Any) -> tuple[str, ...]:
    return tuple(m.name.lower() for m in enum)


@dataclass(frozen=True)
class OfferedQos:
    """One offered QoS profile as rosbag2 records it (``offered_qos_profiles``).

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
        for name, enum in (('history', QosHistory), ('reliability', QosReliability),
                           ('durability', QosDurability), ('liveliness', QosLiveliness)):
            value = getattr(self, name)
            if value not in _enum_names(enum):
                raise ValueError(f'{name} must be one of {_enum_names(enum)}, got {value!r}')
        for name in ('deadline_ns', 'lifespan_ns', 'liveliness_lease_duration_ns', 'depth'):
            if getattr(self, name) < 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)}')

    def to_rosbags(self) -> Qos:
        """The rosbags ``Qos`` tuple of this profile."""
        return Qos(
            QosHistory[self.history.upper()], int(self.depth), QosReliability[self.reliability.upper()],
            QosDurability[self.durability.upper()], _qos_time(self.deadline_ns), _qos_time(self.lifespan_ns),
            QosLiveliness[self.liveliness.upper()], _qos_time(self.liveliness_lease_duration_ns),
            bool(self.avoid_ros_namespace_conventions))

    @classmethod
    def from_rosbags(cls, qos: Qos) -> OfferedQos:
        """The profile of a rosbags ``Qos`` tuple."""
        return cls(
            history=qos.history.name.lower(), depth=int(qos.depth), reliability=qos.reliability.name.lower(),
            durability=qos.durability.name.lower(), deadline_ns=_qos_ns(qos.deadline),
            lifespan_ns=_qos_ns(qos.lifespan), liveliness=qos.liveliness.name.lower(),
            liveliness_lease_duration_ns=_qos_ns(qos.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))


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
    """A fresh rosbags type store holding every ROS 2 Jazzy standard message type."""
    return get_typestore(Stores.ROS2_JAZZY)


class TypeRegistry:
    """Message types by name: the ROS 2 Jazzy standard types plus added definitions.

    A definition that agrees with the Jazzy one (or defines a new type) joins the shared
    store; one that conflicts with it (a type changed between ROS distributions) gets a store
    of its own, so each type serializes with the definition it was recorded with.
    """

    def __init__(self) -> None:
        self._base = jazzy_typestore()
        self._own: dict[str, Typestore] = {}

    def knows(self, msgtype: str) -> bool:
        """True if ``msgtype`` (``pkg/msg/Type``) can be (de)serialized."""
        return msgtype in self._own or msgtype in self._base.fielddefs

    def add_definition(self, msgtype: str, text: str, encoding: str = 'ros2msg') -> None:
        """Make ``msgtype`` known from its definition text.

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
                raise ValueError(f'unsupported schema encoding {encoding!r} (expected ros2msg or ros2idl)')
        except TypesysError as err:
            raise ValueError(f'the definition does not parse: {err}') from None
        if msgtype not in typs:
            raise ValueError(f'the definition does not define {msgtype} (it defines {sorted(typs)})')
        added = set(typs) - set(self._base.fielddefs)
        try:
            self._base.register(typs)
            store = self._base
        except TypesysError:
            added = set()
            # differs from the Jazzy definition: a private store with the Jazzy types as
            # fallback for dependencies the text does not carry
            store = get_typestore(Stores.EMPTY)
            store.register({**self._base.fielddefs, **typs})
            self._own[msgtype] = store
        try:
            store.generate_msgdef(msgtype, ros_version=2)
        except TypesysError as err:  # e.g. a dependency that is nowhere defined: undo the registration
            self._own.pop(msgtype, None)
            for name in added:
                self._base.fielddefs.pop(name, None)
                self._base.types.pop(name, None)
                self._base.cache.pop(name, None)
            raise ValueError(f'the definition is incomplete: {err}') from None

    def store(self, msgtype: str) -> Typestore:
        """The type store that holds ``msgtype``.

        :raises KeyError: unknown type.
        """
        if msgtype in self._own:
            return self._own[msgtype]
        if msgtype in self._base.fielddefs:
            return self._base
        raise KeyError(msgtype)

    def message_class(self, msgtype: str) -> Any:
        """The rosbags dataclass of ``msgtype``, to build messages without rclpy."""
        return self.store(msgtype).types[msgtype]

    def serialize(self, msg: object, msgtype: str) -> bytes:
        """CDR (little endian) bytes of a rosbags message object (padding bytes are zero)."""
        return bytes(self.store(msgtype).serialize_cdr(msg, msgtype))

    def deserialize(self, data: bytes | memoryview, msgtype: str) -> Any:
        """A rosbags message object from CDR bytes.

        :raises rosbags.serde.SerdeError: the bytes are not a ``msgtype``.
        """
        return self.store(msgtype).deserialize_cdr(data, msgtype)


#: Field types of ``.msg`` files that are not message types.
_MSG_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
                             'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring', 'time', 'duration'})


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


def definition_from_share(msgtype: str, share_dirs: Sequence[Path], registry: TypeRegistry) -> str | None:
    """The rosbag2-style concatenated definition of ``msgtype`` from installed ``.msg`` files.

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
        found = next((d / pkg / 'msg' / f'{base}.msg' for d in share_dirs
                      if (d / pkg / 'msg' / f'{base}.msg').is_file()), None)
        if found is None:
            return None
        texts[name] = found.read_text(encoding='utf-8')
        todo.extend(_msg_dependencies(pkg, texts[name]))
    sep = '=' * 80
    return texts[msgtype] + ''.join(f'\n{sep}\nMSG: {name}\n{text}' for name, text in texts.items() if name != msgtype)


# --- writing ---------------------------------------------------------------------------------


class _McapChunkStorage(McapWriter):
    """rosbags' MCAP storage with a chosen chunk size and compression, chunk CRCs, and every
    closed chunk pushed to the operating system (and optionally to the disk)."""

    def __init__(self, path: Path, *, chunk_size_bytes: int, compression: str, fsync: bool) -> None:
        super().__init__(path, CompressionMode.NONE)
        if compression == 'zstd':
            self.compression = 'zstd'
            self.compressor = zstandard.ZstdCompressor(level=3).compress
        elif compression == 'lz4':
            self.compression = 'lz4'
            self.compressor = lz4.frame.compress
        self._chunk_size_bytes = chunk_size_bytes
        self._fsync = fsync
        self.chunks_written = 0

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        super().write(connection, timestamp, data)
        if self.chunk.bio.tell() >= self._chunk_size_bytes:
            self.close_chunk()

    def close_chunk(self) -> None:
        # rosbags leaves the chunk CRC at 0 ("not computed"); patch it into the record after
        # it is written: opcode (1) + record length (8) + start/end time and size (24).
        crc = zlib.crc32(self.chunk.bio.getvalue())
        start = self.bio.tell()
        super().close_chunk()
        end = self.bio.tell()
        self.bio.seek(start + 1 + 8 + 24)
        self.bio.write(struct.pack('<I', crc))
        self.bio.seek(end)
        self.bio.flush()
        if self._fsync:
            os.fsync(self.bio.fileno())
        self.chunks_written += 1

    @property
    def pending_messages(self) -> int:
        """Messages in the chunk not yet written to the file."""
        return sum(len(v) for v in self.chunk.msgs.values())

    def flush_chunk(self) -> bool:
        """Close the pending chunk if it holds a message; True if one was written."""
        if not self.chunk.msgs:
            return False
        self.close_chunk()
        return True


def _chunk_index(chunk: Any, shift: int) -> BytesIO:
    """The body of the MCAP chunk index record (rosbags' in-memory form, as its ``close_chunk``
    builds it) of an input chunk copied ``shift`` bytes further into the output file."""
    rec = BytesIO()
    write_uint64(rec, chunk.message_start_time)
    write_uint64(rec, chunk.message_end_time)
    write_uint64(rec, chunk.chunk_start_offset + shift)
    write_uint64(rec, chunk.chunk_length)
    write_uint32(rec, len(chunk.message_index_offsets) * 10)
    for cid, offset in chunk.message_index_offsets.items():
        write_uint16(rec, cid)
        write_uint64(rec, offset + shift)
    write_uint64(rec, chunk.message_index_length)
    write_string(rec, chunk.compression)
    write_uint64(rec, chunk.compressed_size)
    write_uint64(rec, chunk.uncompressed_size)
    return rec


class BagWriter:
    """Writes one rosbag2 bag directory (see the module docstring).

    Use as a context manager, or call :meth:`close`; leaving the ``with`` block by an
    exception still closes the bag, so whatever was written stays readable.

    :param path: the bag directory to create; it must not exist.
    :param storage: ``mcap`` or ``sqlite3``.
    :param compression: MCAP chunk compression: ``none``, ``zstd`` or ``lz4`` (sqlite3: ``none``).
    :param chunk_size_bytes: a chunk is closed and written once its uncompressed content
        reaches this size [bytes], 1 KiB … 1 MiB.
    :param fsync: ``fsync`` the file after every chunk (survives a power loss, not only a kill).
    :param registry: message types; default: a fresh :class:`TypeRegistry`.
    :param custom_data: ``custom_data`` entries of metadata.yaml.
    :raises ValueError: an unknown storage or compression, or a chunk size out of range.
    :raises BagError: the path exists or cannot be created.
    """

    def __init__(self, path: Path | str, *, storage: str = 'mcap', compression: str = 'none',
                 chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES, fsync: bool = False,
                 registry: TypeRegistry | None = None, custom_data: Mapping[str, str] | None = None) -> None:
        if storage not in STORAGES:
            raise ValueError(f'storage must be one of {STORAGES}, got {storage!r}')
        if compression not in COMPRESSIONS:
            raise ValueError(f'compression must be one of {COMPRESSIONS}, got {compression!r}')
        if storage == 'sqlite3' and compression != 'none':
            raise ValueError('sqlite3 storage is written uncompressed (compression must be none)')
        if not 1024 <= chunk_size_bytes <= MAX_CHUNK_SIZE_BYTES:
            raise ValueError(f'chunk_size_bytes must be in 1024..{MAX_CHUNK_SIZE_BYTES}, got {chunk_size_bytes}')
        self.path = Path(path)
        self.storage = storage
        self.compression = compression
        self.registry = registry if registry is not None else TypeRegistry()
        if self.path.exists():
            raise BagError(self.path, 'exists already; a bag is never overwritten')
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self._writer = Writer(self.path, version=ROSBAG2_VERSION, storage_plugin=plugin)
        self._mcap: _McapChunkStorage | None = None
        if storage == 'mcap':
            def make_storage(path: Path, _mode: CompressionMode) -> _McapChunkStorage:
                self._mcap = _McapChunkStorage(path, chunk_size_bytes=chunk_size_bytes,
                                               compression=compression, fsync=fsync)
                return self._mcap
            # rosbags looks the storage class up in this mapping when it opens the bag
            self._writer.STORAGE_PLUGINS = {StoragePlugin.MCAP: make_storage}  # type: ignore[misc,dict-item]
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, value)
        try:
            self._writer.open()
        except (WriterError, OSError) as err:
            raise BagError(self.path, f'cannot create the bag: {err}') from None
        self._connections: dict[str, Connection] = {}
        self._counts: dict[str, int] = {}
        self._data_bytes = 0
        self._closed = False

    # --- topics ----------------------------------------------------------------------------

    def add_topic(self, topic: str, msgtype: str, *, msgdef: str | None = None, msgdef_encoding: str = 'ros2msg',
                  offered_qos: Sequence[OfferedQos] = ()) -> None:
        """Declare a topic (once; again with the same type is a no-op).

        :param topic: topic name, e.g. ``/ipss/raw``.
        :param msgtype: ``pkg/msg/Type``.
        :param msgdef: the type's definition (``.msg`` text, dependencies appended in the
            rosbag2 form); needed only for types that are not ROS 2 Jazzy standard types.
        :param msgdef_encoding: ``ros2msg`` or ``ros2idl``.
        :param offered_qos: the publishers' QoS profiles, recorded for the player.
        :raises UnknownMessageType: the type is unknown and no usable definition was given.
        :raises BagError: the topic was declared with another type, or the bag is closed.
        """
        self._check_open()
        if topic in self._connections:
            have = self._connections[topic].msgtype
            if have != msgtype:
                raise BagError(self.path, f'topic {topic} was declared as {have}, not {msgtype}')
            return
        if msgdef is not None:
            try:
                self.registry.add_definition(msgtype, msgdef, msgdef_encoding)
            except ValueError as err:
                raise UnknownMessageType(self.path, f'topic {topic}: type {msgtype}: {err}') from None
        elif not self.registry.knows(msgtype):
            raise UnknownMessageType(
                self.path, f'topic {topic}: {msgtype} is not a ROS 2 Jazzy message type; pass its definition (msgdef)')
        try:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.registry.store(msgtype),
                                               offered_qos_profiles=[q.to_rosbags() for q in offered_qos])
        except (WriterError, TypesysError) as err:
            raise UnknownMessageType(self.path, f'topic {topic}: type {msgtype}: {err}') from None
        self._connections[topic] = conn
        self._counts[topic] = 0

    def add_topics_from(self, reader: BagReader, *, exclude: Iterable[str] = (), pass_through: bool = False) -> bool:
        """Declare every topic of ``reader`` except ``exclude``: its type, its recorded definition
        when it is not a Jazzy standard type, its offered QoS.

        With ``pass_through``, also copy all of ``reader``'s messages the fast way, if the input
        allows it: every MCAP chunk of the input is written into this bag unchanged (its
        compressed bytes and message index records) and indexed in this bag's summary; no
        message is decoded or re-encoded. That needs an indexed single-file MCAP input with one
        channel per topic and none excluded, and this bag (MCAP) still without messages. The
        topics are then declared in the input's channel order, so channel and schema ids
        coincide, and this bag's schema and channel records are the input's own (MCAP: records
        that share an id must be identical, and the copied chunks may carry them). Chunks may
        then overlap in time with the ones written later; readers order messages by the index
        (rosbags, mcap, rosbag2 all do). A failed copy leaves a partial bag (close it, or remove it).

        :return: True if the messages were copied (write none of them again); False if not
            asked for or not possible, and then nothing but the topics was written.
        :raises BagError: as :meth:`add_topic`, or a failed read or write while copying.
        """
        excluded = set(exclude)
        src = reader._single_mcap() if pass_through and self._mcap is not None and not self.message_count else None
        order = list(reader.topics)
        if src is not None:
            by_topic: dict[str, list[int]] = {}
            for cid, ch in src.channels.items():
                by_topic.setdefault(ch.topic, []).append(cid)
            if all(len(ids) == 1 for ids in by_topic.values()) and set(by_topic) == set(order):
                order.sort(key=lambda t: by_topic[t][0])
            else:
                src = None
        for name in order:
            if name in excluded:
                continue
            info = reader.topics[name]
            known = self.registry.knows(info.msgtype)
            self.add_topic(name, info.msgtype, msgdef=None if known else info.msgdef,
                           msgdef_encoding=info.msgdef_encoding or 'ros2msg', offered_qos=info.offered_qos)
        if src is None or not self._same_ids(src):
            return False
        self._copy_chunks(reader.path, src)
        return True

    def _same_ids(self, src: McapReader) -> bool:
        """True if this bag's channels and schemas so far are the input's: the same ids, topics
        and type names (so an excluded topic, even without messages, rules the copy out)."""
        assert self._mcap is not None
        return (bool(src.chunks)
                and {ch.id: (ch.topic, ch.schema) for ch in self._mcap.channels} == {i: (ch.topic, ch.schema) for i, ch in src.channels.items()}
                and {sc.id: sc.name for sc in self._mcap.schemas} == {i: sc.name for i, sc in src.schemas.items()})

    def _copy_chunks(self, path: Path, src: McapReader) -> None:
        """The pass-through of :meth:`add_topics_from` (its checks done)."""
        mc = self._mcap
        assert mc is not None
        # this bag's schema and channel records become the input's own, written before the copied chunks
        mc.schemas = [src.schemas[sc.id] for sc in mc.schemas]
        mc.channels = [src.channels[ch.id] for ch in mc.channels]
        records = BytesIO()
        for sc in mc.schemas:
            write_schema(records, sc)
        for ch in mc.channels:
            write_channel(records, ch, mc.schemas)
        topic_of = {ch.id: ch.topic for ch in src.channels.values()}
        try:
            mc.bio.write(records.getvalue())
            mc.chunk.bio = BytesIO()
            with open(src.path, 'rb') as f:
                for chunk in src.chunks:
                    f.seek(chunk.chunk_start_offset)
                    size = chunk.chunk_length + chunk.message_index_length
                    data = f.read(size)
                    if len(data) != size:
                        raise BagError(path, f'a chunk at byte {chunk.chunk_start_offset} ends beyond the end of the file')
                    start = mc.bio.tell()
                    mc.bio.write(data)
                    mc.chunks.append(_chunk_index(chunk, start - chunk.chunk_start_offset))
                    for cid, n in chunk.channel_count.items():
                        mc.channel_stats[cid] += n
                        self._writer.counts[cid] += n
                        self._counts[topic_of[cid]] += n
                    mc.message_start_time = min(mc.message_start_time, chunk.message_start_time)
                    mc.message_end_time = max(mc.message_end_time, chunk.message_end_time)
                    self._writer.min_timestamp = min(self._writer.min_timestamp, chunk.message_start_time)
                    self._writer.max_timestamp = max(self._writer.max_timestamp, chunk.message_end_time)
                    self._data_bytes += chunk.uncompressed_size
            mc.bio.flush()
        except OSError as err:
            raise BagError(self.path, f'cannot copy the chunks of {path}: {err}') from None

    def has_topic(self, topic: str) -> bool:
        """True once :meth:`add_topic` declared ``topic``."""
        return topic in self._connections

    # --- messages --------------------------------------------------------------------------

    def write(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized (CDR) message.

        :param topic: a declared topic.
        :param log_time_ns: the message's log time (receive time) [ns since the epoch], >= 0.
        :param data: the CDR bytes, untouched (header stamps included).
        :raises BagError: unknown topic, bad time, closed bag or a failed write (disk full …).
        """
        self._check_open()
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(self.path, f'topic {topic} was not declared (add_topic)')
        if not 0 <= log_time_ns < 2**63:
            raise BagError(self.path, f'log time {log_time_ns} ns of a {topic} message is not in 0..2**63-1')
        try:
            self._writer.write(conn, int(log_time_ns), data)
        except (WriterError, OSError) as err:
            raise BagError(self.path, f'cannot write a {topic} message: {err}') from None
        self._counts[topic] += 1
        self._data_bytes += len(data)

    def write_message(self, topic: str, log_time_ns: int, msg: object) -> None:
        """Serialize a rosbags message object of the topic's type and :meth:`write` it."""
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(self.path, f'topic {topic} was not declared (add_topic)')
        self.write(topic, log_time_ns, self.registry.serialize(msg, conn.msgtype))

    def flush(self) -> bool:
        """Write the pending MCAP chunk now (if it holds a message); True if one was written.

        Called periodically by a recorder, so that a kill loses at most one period.
        """
        self._check_open()
        if self._mcap is None:
            return False
        try:
            return self._mcap.flush_chunk()
        except OSError as err:
            raise BagError(self.path, f'cannot write a chunk: {err}') from None

    def close(self) -> None:
        """Write the last chunk, the MCAP summary and metadata.yaml. Idempotent.

        :raises BagError: the final writes failed.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
        except (WriterError, OSError) as err:
            raise BagError(self.path, f'cannot close the bag: {err}') from None

    # --- state -----------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(self._counts.values())

    @property
    def data_bytes(self) -> int:
        """Bytes of message data written so far (CDR payloads, before compression; a chunk
        copied by :meth:`add_topics_from` counts with its uncompressed size)."""
        return self._data_bytes

    @property
    def topic_counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return dict(self._counts)

    @property
    def chunks_written(self) -> int:
        """MCAP chunks written to the file so far (0 for sqlite3)."""
        return 0 if self._mcap is None else self._mcap.chunks_written

    @property
    def unflushed_messages(self) -> int:
        """Messages written but not yet in a chunk on disk (lost if the process dies now;
        0 for sqlite3, whose rows rosbags commits itself)."""
        return 0 if self._mcap is None or self._closed else self._mcap.pending_messages

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(self.path, 'the bag is closed')

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


# --- reading ---------------------------------------------------------------------------------


class BagMessage(NamedTuple):
    """One recorded message: unpacks as ``topic, msgtype, log_time_ns, data``."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True)
class TopicInfo:
    """What a bag says about one topic.

    :param msgdef: the definition stored in the bag ('' if none; then the Jazzy type is used).
    :param msgdef_encoding: ``ros2msg``, ``ros2idl`` or '' (no definition).
    """

    topic: str
    msgtype: str
    message_count: int
    offered_qos: tuple[OfferedQos, ...] = ()
    msgdef: str = ''
    msgdef_encoding: str = ''


_MSGDEF_ENCODING = {MessageDefinitionFormat.MSG: 'ros2msg', MessageDefinitionFormat.IDL: 'ros2idl',
                    MessageDefinitionFormat.NONE: ''}


def _recover_hint(path: Path) -> str:
    return f'recover the complete chunks with: {RECOVER_COMMAND} {path} <new bag>'


def _check_mcap_file(path: Path) -> None:
    """Cheap structural checks of a bare or bagged ``.mcap`` before rosbags opens it."""
    size = path.stat().st_size
    if size == 0:
        raise EmptyBag(path, 'the file is empty (0 bytes)')
    with path.open('rb') as f:
        head = f.read(len(_MCAP_MAGIC))
        f.seek(max(0, size - len(_MCAP_MAGIC)))
        tail = f.read(len(_MCAP_MAGIC))
    if head != _MCAP_MAGIC:
        raise BagCorrupt(path, 'not an MCAP file (the magic bytes at the start are wrong)')
    if tail != _MCAP_MAGIC:
        raise BagCorrupt(path, 'truncated: the MCAP summary and footer are missing (the writer was killed or '
                               f'ran out of disk before closing it); {_recover_hint(path)}')


def _locate(path: Path) -> Path:
    """The path to hand to rosbags, after checks that give a clear error for the usual faults."""
    if not path.exists():
        raise BagNotFound(path, 'no such file or directory')
    if path.is_file() and path.name == 'metadata.yaml':
        path = path.parent
    if path.is_dir():
        mcaps = sorted(p for p in path.iterdir() if p.is_file() and p.suffix == '.mcap')
        db3s = sorted(p for p in path.iterdir() if p.is_file() and p.suffix == '.db3')
        if not (path / 'metadata.yaml').is_file():
            if mcaps:
                names = ', '.join(p.name for p in mcaps)
                raise BagCorrupt(path, f'metadata.yaml is missing (the recording was not closed: killed or out of '
                                       f'disk?); {names}: {_recover_hint(path)}')
            if db3s:
                raise BagCorrupt(path, 'metadata.yaml is missing')
            raise BagNotFound(path, 'not a bag: the directory has no metadata.yaml and no .mcap or .db3 file')
        for p in mcaps:
            _check_mcap_file(p)
        return path
    if path.suffix == '.mcap':
        _check_mcap_file(path)
        return path
    if path.suffix == '.db3':
        if path.stat().st_size == 0:
            raise EmptyBag(path, 'the file is empty (0 bytes)')
        return path
    raise BagNotFound(path, 'not a bag: expected a rosbag2 bag directory, a .mcap or a .db3 file')


class BagReader:
    """Reads a rosbag2 bag directory (mcap or sqlite3), a bare ``.mcap`` or a bare ``.db3``.

    Use as a context manager, or call :meth:`close`.

    :param path: the bag directory (or its metadata.yaml), or the file.
    :param allow_empty: accept a bag without messages instead of raising :class:`EmptyBag`.
    :raises BagNotFound: nothing (or no bag) at ``path``.
    :raises BagCorrupt: truncated or damaged file, bad or missing metadata.yaml.
    :raises EmptyBag: no message (unless ``allow_empty``), or a 0-byte file.
    :raises UnknownMessageType: a topic whose messages are not CDR.
    """

    def __init__(self, path: Path | str, *, allow_empty: bool = False) -> None:
        self.path = Path(path)
        target = _locate(self.path)
        try:
            self._reader = Reader(target)
            self._reader.open()
        except FileNotFoundError as err:  # rosbags: a storage file listed in metadata.yaml is missing
            raise BagCorrupt(self.path, str(err)) from None
        except PermissionError as err:
            raise BagError(self.path, f'cannot read: {err}') from None
        except (*LIBRARY_READ_ERRORS, KeyError, TypeError) as err:
            # KeyError / TypeError: rosbags indexing a damaged schema encoding or QoS YAML
            raise BagCorrupt(self.path, f'cannot open: {err!r}' if isinstance(err, KeyError) else
                             f'cannot open: {err}') from None
        try:
            self.topics = self._topics()
        except BagError:
            self._reader.close()
            raise
        self._registry: TypeRegistry | None = None
        self._unresolved: dict[str, str] = {}
        if self.message_count == 0 and not allow_empty:
            self._reader.close()
            raise EmptyBag(self.path, f'the bag holds no message ({len(self.topics)} topic(s) declared)')

    def _topics(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        for conn in self._reader.connections:
            encoding = getattr(conn.ext, 'serialization_format', 'cdr')
            if encoding != 'cdr':
                raise UnknownMessageType(self.path, f'topic {conn.topic} is {encoding}-encoded; only cdr is supported')
            try:
                qos = tuple(OfferedQos.from_rosbags(q) for q in getattr(conn.ext, 'offered_qos_profiles', ()))
            except (TypeError, ValueError) as err:  # e.g. a damaged number in the QoS YAML
                raise BagCorrupt(self.path, f'topic {conn.topic}: unreadable offered QoS profiles ({err})') from None
            have = topics.get(conn.topic)
            if have is None:
                topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, conn.msgcount, qos, conn.msgdef.data,
                                               _MSGDEF_ENCODING.get(conn.msgdef.format, ''))
            elif have.msgtype != conn.msgtype:
                raise BagCorrupt(self.path, f'topic {conn.topic} is recorded with two types, {have.msgtype} and '
                                            f'{conn.msgtype}; not supported')
            else:
                topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, have.message_count + conn.msgcount,
                                               have.offered_qos + qos, have.msgdef or conn.msgdef.data,
                                               have.msgdef_encoding or _MSGDEF_ENCODING.get(conn.msgdef.format, ''))
        return topics

    def _single_mcap(self) -> McapReader | None:
        """rosbags' storage reader when the bag is one indexed MCAP file (for :meth:`BagWriter.add_topics_from`)."""
        storage = self._reader.storage  # rosbags: a bag directory's DirectoryReader, or a bare file's storage reader
        storages = getattr(storage, 'storages', [storage])
        if len(storages) == 1 and isinstance(storages[0], McapReader) and storages[0].chunks:
            return storages[0]
        return None

    # --- summary ---------------------------------------------------------------------------

    @property
    def message_count(self) -> int:
        """Number of messages in the bag."""
        return int(self._reader.message_count)

    @property
    def start_ns(self) -> int:
        """Log time of the first message [ns] (0 for an empty bag)."""
        return int(self._reader.start_time) if self.message_count else 0

    @property
    def end_ns(self) -> int:
        """Log time of the last message [ns] (inclusive; 0 for an empty bag)."""
        return int(self._reader.end_time) - 1 if self.message_count else 0

    @property
    def duration_ns(self) -> int:
        """``end_ns - start_ns`` [ns]."""
        return self.end_ns - self.start_ns

    # --- messages --------------------------------------------------------------------------

    def messages(self, topics: Iterable[str] | None = None, *, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[BagMessage]:
        """The messages in log-time order.

        :param topics: only these topics (names not in the bag select nothing); None = all.
        :param start_ns: only log times >= this [ns].
        :param end_ns: only log times < this [ns].
        :raises BagCorrupt: damaged data met while reading (the messages before it were yielded).
        """
        wanted = None if topics is None else set(topics)
        conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        if not conns:  # rosbags reads every connection when given none
            return
        it = self._reader.messages(connections=conns, start=start_ns, stop=end_ns)
        while True:
            try:
                conn, stamp, data = next(it)
            except StopIteration:
                return
            except LIBRARY_READ_ERRORS as err:
                raise BagCorrupt(self.path, f'damaged data while reading messages: {err}') from None
            yield BagMessage(conn.topic, conn.msgtype, int(stamp), data if isinstance(data, bytes) else bytes(data))

    # --- types -----------------------------------------------------------------------------

    @property
    def registry(self) -> TypeRegistry:
        """Jazzy types plus the definitions stored in the bag (those win: they are what was recorded)."""
        if self._registry is None:
            registry = TypeRegistry()
            for info in self.topics.values():
                if info.msgdef.strip():
                    try:
                        registry.add_definition(info.msgtype, info.msgdef, info.msgdef_encoding or 'ros2msg')
                    except ValueError as err:
                        self._unresolved[info.msgtype] = f'its definition in the bag is unusable: {err}'
            self._registry = registry
        return self._registry

    def check_types(self, topics: Iterable[str] | None = None) -> None:
        """Make sure every (selected) topic's type can be deserialized.

        :raises UnknownMessageType: naming the bag, the topic and the type.
        """
        registry = self.registry
        for name in (self.topics if topics is None else topics):
            info = self.topics.get(name)
            if info is None or registry.knows(info.msgtype):
                continue
            why = self._unresolved.get(info.msgtype, 'the bag holds no definition of it and it is not a ROS 2 '
                                                     'Jazzy message type')
            raise UnknownMessageType(self.path, f'topic {name}: type {info.msgtype}: {why}')

    def deserialize(self, message: BagMessage) -> Any:
        """The rosbags message object of ``message``.

        :raises UnknownMessageType: the type cannot be resolved.
        :raises BagCorrupt: the bytes are not a valid message of that type.
        """
        registry = self.registry
        if not registry.knows(message.msgtype):
            self.check_types([message.topic])
            raise UnknownMessageType(self.path, f'topic {message.topic}: type {message.msgtype} is unknown')
        try:
            return registry.deserialize(message.data, message.msgtype)
        except SerdeError as err:
            raise BagCorrupt(self.path, f'a {message.topic} message at log time {message.log_time_ns} ns is not a '
                                        f'valid {message.msgtype}: {err}') from None

    def close(self) -> None:
        """Close the files. Idempotent."""
        if self._reader.is_open:
            self._reader.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def read_messages(path: Path | str, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Every message of the bag at ``path`` (optionally only ``topics``), in log-time order.

    Opens and closes the bag around the iteration; errors as for :class:`BagReader`.
    """
    with BagReader(path) as reader:
        yield from reader.messages(topics)


# --- recovery --------------------------------------------------------------------------------


class _Truncated(Exception):
    """A read hit the end of the file before the record was complete."""

    def __init__(self, offset: int, wanted: int, got: int) -> None:
        super().__init__(f'{wanted} bytes wanted at byte {offset}, {got} left')
        self.offset = offset
        self.got = got


class _ExactReads:
    """File wrapper for mcap's StreamReader: a short read raises :class:`_Truncated`.

    (mcap's stream returns short reads as they are, which would turn the last partial
    record of a killed recording into a bogus record.)
    """

    def __init__(self, f: BinaryIO, size: int) -> None:
        self._f = f
        self._size = size
        self.offset = 0

    def read(self, n: int) -> bytes:
        if n > self._size - self.offset:  # also keeps a damaged length from asking for terabytes
            raise _Truncated(self.offset, n, self._size - self.offset)
        data = self._f.read(n)
        if len(data) != n:
            raise _Truncated(self.offset, n, len(data))
        self.offset += n
        return data


class _BadChunk(Exception):
    """A complete chunk record whose content is damaged."""


def _chunk_records(chunk: McapChunk) -> list[Any]:
    """Schema, Channel and Message records of one chunk, after decompression and CRC check."""
    data: bytes
    if not 0 <= chunk.uncompressed_size <= MAX_UNCOMPRESSED_CHUNK_BYTES:
        raise _BadChunk(f'implausible uncompressed size {chunk.uncompressed_size}')
    if chunk.compression == '':
        data = chunk.data
    elif chunk.compression == 'zstd':
        try:
            data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        except zstandard.ZstdError as err:
            raise _BadChunk(f'zstd: {err}') from None
    elif chunk.compression == 'lz4':
        try:
            data = lz4.frame.decompress(chunk.data)
        except RuntimeError as err:  # how lz4.frame reports a damaged frame
            raise _BadChunk(f'lz4: {err}') from None
    else:
        raise _BadChunk(f'unknown compression {chunk.compression!r}')
    if len(data) != chunk.uncompressed_size:
        raise _BadChunk(f'{len(data)} bytes after decompression, the record says {chunk.uncompressed_size}')
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _BadChunk('CRC mismatch')
    plain = McapChunk(compression='', data=data, message_end_time=chunk.message_end_time,
                      message_start_time=chunk.message_start_time, uncompressed_crc=0, uncompressed_size=len(data))
    try:
        return breakup_chunk(plain)
    except (McapError, struct.error, UnicodeDecodeError) as err:
        raise _BadChunk(f'damaged records: {err}') from None


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` found and wrote.

    :param sources: the ``.mcap`` files read.
    :param output: the bag written.
    :param messages: messages recovered.
    :param topics: messages recovered per topic.
    :param chunks: complete, intact chunks read.
    :param chunks_skipped: complete chunk records with damaged content (CRC, decompression).
    :param messages_skipped: messages of channels that could not be written (unknown channel,
        non-CDR encoding, unusable type definition).
    :param bytes_dropped: bytes after the last complete record (the torn tail of a kill).
    :param notes: one line per file on where and why reading stopped, plus skipped channels.
    """

    sources: tuple[Path, ...]
    output: Path
    messages: int
    topics: dict[str, int]
    chunks: int
    chunks_skipped: int
    messages_skipped: int
    bytes_dropped: int
    notes: tuple[str, ...] = field(default=())

    def summary(self) -> str:
        """A few lines for a terminal."""
        lines = [f'recovered {self.messages} messages on {len(self.topics)} topics from {self.chunks} complete chunks '
                 f'of {", ".join(str(s) for s in self.sources)}']
        lines += [f'  {topic}: {n}' for topic, n in sorted(self.topics.items())]
        if self.chunks_skipped:
            lines.append(f'  {self.chunks_skipped} damaged chunk(s) skipped')
        if self.messages_skipped:
            lines.append(f'  {self.messages_skipped} message(s) skipped (see notes)')
        lines += [f'  {note}' for note in self.notes]
        lines.append(f'wrote {self.output}')
        return '\n'.join(lines)


def _recovery_sources(path: Path) -> list[Path]:
    if not path.exists():
        raise BagNotFound(path, 'no such file or directory')
    if path.is_dir():
        mcaps = sorted(p for p in path.iterdir() if p.is_file() and p.suffix == '.mcap')
        if not mcaps:
            raise BagNotFound(path, 'nothing to recover: no .mcap file in the directory (only MCAP storage is '
                                    'recoverable)')
        return mcaps
    if path.suffix != '.mcap':
        raise BagNotFound(path, 'nothing to recover: expected a .mcap file or a bag directory holding one')
    return [path]


class _Recovery:
    """State of one :func:`recover` run: channels seen, the output writer (made on demand)."""

    def __init__(self, path_out: Path, make_writer: Callable[[], BagWriter]) -> None:
        self.path_out = path_out
        self._make_writer = make_writer
        self.writer: BagWriter | None = None
        self.skipped_channels: dict[str, str] = {}
        self.messages_skipped = 0

    def write(self, schemas: Mapping[int, McapSchema], channels: Mapping[int, McapChannel],
              message: McapMessage) -> None:
        channel = channels.get(message.channel_id)
        if channel is None:
            self.messages_skipped += 1
            self.skipped_channels.setdefault(f'channel {message.channel_id}', 'no channel record before its messages')
            return
        topic = channel.topic
        if topic in self.skipped_channels:
            self.messages_skipped += 1
            return
        if self.writer is None:
            self.writer = self._make_writer()
        if not self.writer.has_topic(topic):
            why = self._declare(self.writer, schemas, channel)
            if why:
                self.skipped_channels[topic] = why
                self.messages_skipped += 1
                return
        self.writer.write(topic, message.log_time, message.data)

    @staticmethod
    def _declare(writer: BagWriter, schemas: Mapping[int, McapSchema], channel: McapChannel) -> str:
        """Declare ``channel`` on ``writer``; returns why it cannot be, or ''."""
        if channel.message_encoding != 'cdr':
            return f'message encoding {channel.message_encoding!r} is not cdr'
        schema = schemas.get(channel.schema_id)
        if schema is None:
            return f'no schema record {channel.schema_id} before the channel'
        try:
            qos = tuple(OfferedQos.from_rosbags(q) for q in parse_qos(channel.metadata.get('offered_qos_profiles', '')))
        except (ReaderError, ValueError, KeyError, TypeError):  # unreadable QoS YAML: keep the messages without it
            qos = ()
        try:
            text = schema.data.decode('utf-8')
        except UnicodeDecodeError:
            return 'the schema text is not UTF-8'
        try:
            writer.add_topic(channel.topic, schema.name, msgdef=text if text.strip() else None,
                             msgdef_encoding=schema.encoding, offered_qos=qos)
        except UnknownMessageType as err:
            return err.what
        return ''


def recover(path_in: Path | str, path_out: Path | str, *, compression: str = 'none',
            chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES) -> RecoveryReport:
    """Rebuild a valid bag from a truncated or unclosed MCAP recording.

    Reads the ``.mcap`` file(s) of ``path_in`` front to back with mcap's stream reader (no
    index needed): every complete chunk whose content is intact (length, decompression,
    CRC) and every complete message outside chunks is kept; a damaged chunk is skipped;
    reading stops cleanly at the first truncated or unreadable record (the torn tail of a
    kill). The messages are written, with their log times, topics, types, definitions and
    offered QoS, into a new bag directory ``path_out``.

    :param path_in: a ``.mcap`` file, or a bag directory (metadata.yaml may be missing).
    :param path_out: the bag directory to create (must not exist).
    :param compression: chunk compression of the output (``none``, ``zstd``, ``lz4``).
    :param chunk_size_bytes: chunk size of the output [bytes].
    :raises BagNotFound: no ``.mcap`` at ``path_in``.
    :raises BagCorrupt: a file that is not MCAP at all.
    :raises EmptyBag: no complete message anywhere.
    :raises BagError: ``path_out`` exists or cannot be written.
    """
    path_in, path_out = Path(path_in), Path(path_out)
    sources = _recovery_sources(path_in)
    if path_out.exists():
        raise BagError(path_out, 'exists already; a bag is never overwritten')
    state = _Recovery(path_out, lambda: BagWriter(path_out, compression=compression, chunk_size_bytes=chunk_size_bytes))
    chunks = chunks_skipped = bytes_dropped = 0
    notes: list[str] = []
    try:
        for source in sources:
            size = source.stat().st_size
            schemas: dict[int, McapSchema] = {}
            channels: dict[int, McapChannel] = {}
            with source.open('rb') as f:
                guard = _ExactReads(f, size)
                good_end = 0
                stop = 'end of file'
                try:
                    for record in StreamReader(guard, emit_chunks=True, record_size_limit=size).records:  # type: ignore[arg-type]
                        good_end = guard.offset
                        inner: Sequence[Any] = [record]
                        if isinstance(record, McapChunk):
                            try:
                                inner = _chunk_records(record)
                            except _BadChunk as err:
                                chunks_skipped += 1
                                notes.append(f'{source.name}: chunk ending at byte {good_end} skipped: {err}')
                                continue
                            chunks += 1
                        for rec in inner:
                            if isinstance(rec, McapSchema):
                                schemas.setdefault(rec.id, rec)
                            elif isinstance(rec, McapChannel):
                                channels.setdefault(rec.id, rec)
                            elif isinstance(rec, McapMessage):
                                state.write(schemas, channels, rec)
                        if isinstance(record, McapFooter):
                            stop = 'complete file (footer found)'
                except _Truncated as err:
                    clean_cut = err.got == 0 and err.offset == good_end
                    stop = 'end of file after the last complete record' if clean_cut else (
                        f'truncated record at byte {good_end}')
                except RecordLengthLimitExceeded:
                    stop = f'truncated record at byte {good_end} (its length field runs past the end of the file)'
                except InvalidMagic as err:
                    if good_end == 0:
                        raise BagCorrupt(source, f'not an MCAP file: {err}') from None
                    stop = f'damaged record after byte {good_end}: {err}'
                except (McapError, struct.error, UnicodeDecodeError) as err:
                    stop = f'damaged record after byte {good_end}: {err}'
                dropped = size - good_end if not stop.startswith('complete') else 0
                bytes_dropped += dropped
                notes.append(f'{source.name}: {stop}' + (f'; {dropped} trailing bytes dropped' if dropped else ''))
    except BaseException:
        if state.writer is not None:
            state.writer.close()
        raise
    notes += [f'skipped {name}: {why}' for name, why in state.skipped_channels.items()]
    writer = state.writer
    if writer is None or writer.message_count == 0:
        if writer is not None:  # only skipped channels: remove the empty bag this run created
            writer.close()
            shutil.rmtree(path_out)
        raise EmptyBag(path_in, 'nothing to recover: no complete message (' + '; '.join(notes) + ')')
    writer.close()
    return RecoveryReport(sources=tuple(sources), output=path_out, messages=writer.message_count,
                          topics=writer.topic_counts, chunks=chunks, chunks_skipped=chunks_skipped,
                          messages_skipped=state.messages_skipped, bytes_dropped=bytes_dropped, notes=tuple(notes))
