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
Writing bags.

:class:`BagWriter` (rosbag2 directory, MCAP or sqlite3), including the pass-through copy of another
MCAP file's chunks (:meth:`BagWriter.add_topics_from`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
import contextlib
from io import BytesIO
from pathlib import Path
import shutil
from types import TracebackType

from ipss_ros.bag.chunks import chunk_index, McapChunkStorage, ROS_DISTRO
from ipss_ros.bag.errors import BagError, UnknownMessageType, why
from ipss_ros.bag.msgtypes import OfferedQos, TypeRegistry
from ipss_ros.bag.reader import BagReader
from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.storage_mcap import McapReader, write_channel, write_schema
from rosbags.typesys import TypesysError
import yaml

#: Storage plugins :class:`BagWriter` can write.
STORAGES = ('mcap', 'sqlite3')
#: MCAP chunk compressions :class:`BagWriter` can write (``none`` = uncompressed chunks).
COMPRESSIONS = ('none', 'zstd', 'lz4')
#: Default MCAP chunk size [bytes, uncompressed]: small, so little is lost if the writer dies.
DEFAULT_CHUNK_SIZE_BYTES = 64 * 1024
#: rosbags closes a chunk at 1 MiB whatever is asked; larger chunk sizes are not possible.
MAX_CHUNK_SIZE_BYTES = 2**20
#: rosbag2 metadata version written (the one of ROS 2 Jazzy).
ROSBAG2_VERSION = 9


class BagWriter:
    """
    Writes one rosbag2 bag directory (see the module docstring).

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

    def __init__(
        self,
        path: Path | str,
        *,
        storage: str = 'mcap',
        compression: str = 'none',
        chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES,
        fsync: bool = False,
        registry: TypeRegistry | None = None,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        if storage not in STORAGES:
            raise ValueError(f'storage must be one of {STORAGES}, got {storage!r}')
        if compression not in COMPRESSIONS:
            raise ValueError(f'compression must be one of {COMPRESSIONS}, got {compression!r}')
        if storage == 'sqlite3' and compression != 'none':
            raise ValueError('sqlite3 storage is written uncompressed (compression must be none)')
        if not 1024 <= chunk_size_bytes <= MAX_CHUNK_SIZE_BYTES:
            raise ValueError(
                f'chunk_size_bytes must be in 1024..{MAX_CHUNK_SIZE_BYTES}, got {chunk_size_bytes}'
            )
        self.path = Path(path)
        self.storage = storage
        self.compression = compression
        self.registry = registry if registry is not None else TypeRegistry()
        if self.path.exists():
            raise BagError(self.path, 'exists already; a bag is never overwritten')
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self._writer = Writer(self.path, version=ROSBAG2_VERSION, storage_plugin=plugin)
        self._mcap: McapChunkStorage | None = None
        if storage == 'mcap':

            def make_storage(path: Path, _mode: CompressionMode) -> McapChunkStorage:
                self._mcap = McapChunkStorage(
                    path, chunk_size_bytes=chunk_size_bytes, compression=compression, fsync=fsync
                )
                return self._mcap

            # rosbags looks the storage class up in this mapping when it opens the bag
            self._writer.STORAGE_PLUGINS = {  # type: ignore[misc,dict-item]
                StoragePlugin.MCAP: make_storage
            }
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, value)
        try:
            self._writer.open()
        except (WriterError, OSError) as err:
            raise BagError(self.path, f'cannot create the bag: {err}') from None
        except BaseException:
            # interrupted (a signal) while creating it: leave a closed, empty bag if the storage
            # file got that far, else nothing (the directory is new: it did not exist above)
            if getattr(self._writer, 'storage', None) is not None:
                with contextlib.suppress(WriterError, OSError):
                    self._writer.close()
                    raise
            shutil.rmtree(self.path, ignore_errors=True)
            raise
        self._connections: dict[str, Connection] = {}
        self._counts: dict[str, int] = {}
        self._data_bytes = 0
        self._closed = False

    # --- topics ----------------------------------------------------------------------------

    def add_topic(
        self,
        topic: str,
        msgtype: str,
        *,
        msgdef: str | None = None,
        msgdef_encoding: str = 'ros2msg',
        offered_qos: Sequence[OfferedQos] = (),
    ) -> None:
        """
        Declare a topic (once; again with the same type is a no-op).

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
                raise UnknownMessageType(
                    self.path, f'topic {topic}: type {msgtype}: {err}'
                ) from None
        elif not self.registry.knows(msgtype):
            raise UnknownMessageType(
                self.path,
                f'topic {topic}: {msgtype} is not a ROS 2 Jazzy message type; pass its '
                'definition (msgdef)',
            )
        try:
            conn = self._writer.add_connection(
                topic,
                msgtype,
                typestore=self.registry.store(msgtype),
                offered_qos_profiles=[q.to_rosbags() for q in offered_qos],
            )
        except (WriterError, TypesysError) as err:
            raise UnknownMessageType(self.path, f'topic {topic}: type {msgtype}: {err}') from None
        self._connections[topic] = conn
        self._counts[topic] = 0

    def add_topics_from(
        self, reader: BagReader, *, exclude: Iterable[str] = (), pass_through: bool = False
    ) -> bool:
        """
        Declare every topic of ``reader`` except ``exclude``.

        Its type, its recorded definition when it is not a Jazzy standard type, its offered QoS.

        With ``pass_through``, also copy all of ``reader``'s messages the fast way, if the input
        allows it: every MCAP chunk of the input is written into this bag unchanged (its compressed
        bytes and message index records) and indexed in this bag's summary; no message is decoded
        or re-encoded. That needs an indexed single-file MCAP input with one channel per topic and
        none excluded, and this bag (MCAP) still without messages. The topics are then declared in
        the input's channel order, so channel and schema ids coincide, and this bag's schema and
        channel records are the input's own (MCAP: records that share an id must be identical, and
        the copied chunks may carry them). Chunks may then overlap in time with the ones written
        later; readers order messages by the index (rosbags, mcap, rosbag2 all do). A failed copy
        leaves a partial bag (close it, or remove it).

        :return: True if the messages were copied (write none of them again); False if not
            asked for or not possible, and then nothing but the topics was written.
        :raises BagError: as :meth:`add_topic`, or a failed read or write while copying.
        """
        excluded = set(exclude)
        src = (
            reader._single_mcap()
            if pass_through and self._mcap is not None and not self.message_count
            else None
        )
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
            self.add_topic(
                name,
                info.msgtype,
                msgdef=None if known else info.msgdef,
                msgdef_encoding=info.msgdef_encoding or 'ros2msg',
                offered_qos=info.offered_qos,
            )
        if src is None or not self._same_ids(src):
            return False
        self._copy_chunks(reader.path, src)
        return True

    def _same_ids(self, src: McapReader) -> bool:
        """
        Return True if this bag's channels and schemas so far are the input's.

        The same ids, topics and type names (so an excluded topic, even without messages, rules the
        copy out).
        """
        assert self._mcap is not None
        return (
            bool(src.chunks)
            and {ch.id: (ch.topic, ch.schema) for ch in self._mcap.channels}
            == {i: (ch.topic, ch.schema) for i, ch in src.channels.items()}
            and {sc.id: sc.name for sc in self._mcap.schemas}
            == {i: sc.name for i, sc in src.schemas.items()}
        )

    def _copy_chunks(self, path: Path, src: McapReader) -> None:
        """Return the pass-through of :meth:`add_topics_from` (its checks done)."""
        mc = self._mcap
        assert mc is not None
        # this bag's schema and channel records become the input's own, written before the copied
        # chunks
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
                        raise BagError(
                            path,
                            f'a chunk at byte {chunk.chunk_start_offset} ends beyond the end of '
                            'the file',
                        )
                    start = mc.bio.tell()
                    mc.bio.write(data)
                    mc.chunks.append(chunk_index(chunk, start - chunk.chunk_start_offset))
                    for cid, n in chunk.channel_count.items():
                        mc.channel_stats[cid] += n
                        self._writer.counts[cid] += n
                        self._counts[topic_of[cid]] += n
                    mc.message_start_time = min(mc.message_start_time, chunk.message_start_time)
                    mc.message_end_time = max(mc.message_end_time, chunk.message_end_time)
                    self._writer.min_timestamp = min(
                        self._writer.min_timestamp, chunk.message_start_time
                    )
                    self._writer.max_timestamp = max(
                        self._writer.max_timestamp, chunk.message_end_time
                    )
                    self._data_bytes += chunk.uncompressed_size
            mc.bio.flush()
        except (
            OSError,
            KeyError,
            OverflowError,
            MemoryError,
        ) as err:  # the summary was checked (bag.check); still
            raise BagError(self.path, f'cannot copy the chunks of {path}: {why(err)}') from None

    def has_topic(self, topic: str) -> bool:
        """Return True once :meth:`add_topic` declared ``topic``."""
        return topic in self._connections

    # --- messages --------------------------------------------------------------------------

    def write(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """
        Append one serialized (CDR) message.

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
            raise BagError(
                self.path, f'log time {log_time_ns} ns of a {topic} message is not in 0..2**63-1'
            )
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
        """
        Write the pending MCAP chunk now (if it holds a message); True if one was written.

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
        """
        Write the last chunk, the MCAP summary and metadata.yaml. Idempotent.

        :raises BagError: the final writes failed.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
            _set_ros_distro(self.path / 'metadata.yaml')
        except (WriterError, OSError, yaml.YAMLError) as err:
            raise BagError(self.path, f'cannot close the bag: {err}') from None

    # --- state -----------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        """Return True after :meth:`close`."""
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(self._counts.values())

    @property
    def data_bytes(self) -> int:
        """
        Bytes of message data written so far.

        (CDR payloads, before compression; a chunk copied by :meth:`add_topics_from` counts with
        its uncompressed size).
        """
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
        """
        Messages written but not yet in a chunk on disk.

        (lost if the process dies now; 0 for sqlite3, whose rows rosbags commits itself).
        """
        return 0 if self._mcap is None or self._closed else self._mcap.pending_messages

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(self.path, 'the bag is closed')

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _set_ros_distro(metadata_path: Path) -> None:
    """
    ``ros_distro:`` :data:`ROS_DISTRO` in a metadata.yaml rosbags wrote.

    (it writes ``rosbags``), as rosbag2 does.
    """
    doc = yaml.safe_load(metadata_path.read_text(encoding='utf-8'))
    doc['rosbag2_bagfile_information']['ros_distro'] = ROS_DISTRO
    tmp = metadata_path.with_suffix('.yaml.tmp')
    tmp.write_text(yaml.safe_dump(doc, default_flow_style=False, sort_keys=True), encoding='utf-8')
    tmp.replace(metadata_path)
