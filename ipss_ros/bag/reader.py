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
Reading bags.

:class:`BagReader` (rosbag2 directories with MCAP or sqlite3 storage, bare ``.mcap`` and ``.db3``
files) and :func:`read_messages`.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

from ipss_ros.bag.check import summary_problem
from ipss_ros.bag.errors import (
    BagCorrupt,
    BagError,
    BagNotFound,
    EmptyBag,
    LIBRARY_READ_ERRORS,
    UnknownMessageType,
    why,
)
from ipss_ros.bag.msgtypes import OfferedQos, TypeRegistry
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.serde import SerdeError

#: The command that :func:`recover` backs, quoted in error messages.
RECOVER_COMMAND = 'python -m ipss_ros.tools.bag_recover'
_MCAP_MAGIC = b'\x89MCAP0\r\n'


class BagMessage(NamedTuple):
    """One recorded message: unpacks as ``topic, msgtype, log_time_ns, data``."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True)
class TopicInfo:
    """
    What a bag says about one topic.

    :param msgdef: the definition stored in the bag ('' if none; then the Jazzy type is used).
    :param msgdef_encoding: ``ros2msg``, ``ros2idl`` or '' (no definition).
    """

    topic: str
    msgtype: str
    message_count: int
    offered_qos: tuple[OfferedQos, ...] = ()
    msgdef: str = ''
    msgdef_encoding: str = ''


_MSGDEF_ENCODING = {
    MessageDefinitionFormat.MSG: 'ros2msg',
    MessageDefinitionFormat.IDL: 'ros2idl',
    MessageDefinitionFormat.NONE: '',
}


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
        raise BagCorrupt(
            path,
            'truncated: the MCAP summary and footer are missing (the writer was killed or '
            f'ran out of disk before closing it); {_recover_hint(path)}',
        )


def _locate(path: Path) -> Path:
    """
    Return the path to hand to rosbags.

    Checks first, so that the usual faults give a clear error.
    """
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
                raise BagCorrupt(
                    path,
                    f'metadata.yaml is missing (the recording was not closed: killed or out of '
                    f'disk?); {names}: {_recover_hint(path)}',
                )
            if db3s:
                raise BagCorrupt(path, 'metadata.yaml is missing')
            raise BagNotFound(
                path, 'not a bag: the directory has no metadata.yaml and no .mcap or .db3 file'
            )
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
    """
    Reads a rosbag2 bag directory (mcap or sqlite3), a bare ``.mcap`` or a bare ``.db3``.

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
        except (
            FileNotFoundError
        ) as err:  # rosbags: a storage file listed in metadata.yaml is missing
            raise BagCorrupt(self.path, str(err)) from None
        except PermissionError as err:
            raise BagError(self.path, f'cannot read: {err}') from None
        except (*LIBRARY_READ_ERRORS, KeyError, TypeError) as err:
            # KeyError / TypeError: rosbags indexing a damaged schema encoding or QoS YAML
            raise BagCorrupt(
                self.path, f'cannot open (damaged file?): {why(err)}; {_recover_hint(self.path)}'
            ) from None
        #: what was wrong but worked around (e.g. a summary read past by a linear scan), for the
        #: caller to report
        self.warnings: list[str] = []
        self._scan_counts: dict[str, int] | None = (
            None  # per topic, when the MCAP files are read by a linear scan
        )
        self._scan_times: tuple[int, int] = (0, 0)
        try:
            self._check_summaries()
            self.topics = self._topics()
        except BagError:
            self._reader.close()
            raise
        self._registry: TypeRegistry | None = None
        self._unresolved: dict[str, str] = {}
        if self.message_count == 0 and not allow_empty:
            self._reader.close()
            raise EmptyBag(
                self.path, f'the bag holds no message ({len(self.topics)} topic(s) declared)'
            )

    def _mcap_storages(self) -> list[McapReader]:
        storage = (
            self._reader.storage
        )  # rosbags: a bag directory's DirectoryReader, or a bare file's storage reader
        return [st for st in getattr(storage, 'storages', [storage]) if isinstance(st, McapReader)]

    def _check_summaries(self) -> None:
        """
        Compare every MCAP file's summary with its data (:func:`summary_problem`).

        If one disagrees, read all of them by a linear scan (one pass now for the counts), with a
        warning.
        """
        storages = self._mcap_storages()
        if storages and len(storages) == len(
            getattr(self._reader.storage, 'storages', ())
        ):  # a bag directory, all MCAP
            have = {(c.topic, c.msgtype) for st in storages for c in st.connections}
            for conn in self._reader.connections:
                if conn.msgcount and (conn.topic, conn.msgtype) not in have:
                    raise BagCorrupt(
                        self.path,
                        f'metadata.yaml declares {conn.msgcount} messages on {conn.topic} '
                        f'({conn.msgtype}) but no channel of the MCAP files is that topic and '
                        'type '
                        f'(a damaged channel or schema record?); {_recover_hint(self.path)}',
                    )
        problems = [(st, why) for st in storages if (why := summary_problem(st)) is not None]
        if not problems:
            return
        for st, problem in problems:
            self.warnings.append(
                f'{st.path}: the MCAP summary disagrees with the data ({problem}); '
                'reading the file by a linear scan instead of its index'
            )
        counts: dict[str, int] = {}
        first, last = None, None
        for conn, stamp, _ in self._scan():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            first = stamp if first is None else min(first, stamp)
            last = stamp if last is None else max(last, stamp)
        self._scan_counts = counts
        self._scan_times = (first or 0, last or 0)

    def _scan(
        self, topics: set[str] | None = None, start: int | None = None, stop: int | None = None
    ) -> Iterator[tuple[Any, int, bytes]]:
        """
        Yield ``(connection, log time, data)`` of every MCAP file by a linear scan.

        (file order).
        """
        for st in self._mcap_storages():
            conns = [c for c in st.connections if topics is None or c.topic in topics]
            if not conns:
                continue
            try:
                yield from st.messages_scan(conns, start, stop)
            except LIBRARY_READ_ERRORS as err:
                raise BagCorrupt(
                    self.path,
                    f'{st.path}: damaged data in the linear scan: {why(err)}; '
                    f'{_recover_hint(self.path)}',
                ) from None

    def _topics(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        for conn in self._reader.connections:
            encoding = getattr(conn.ext, 'serialization_format', 'cdr')
            if encoding != 'cdr':
                raise UnknownMessageType(
                    self.path, f'topic {conn.topic} is {encoding}-encoded; only cdr is supported'
                )
            try:
                qos = tuple(
                    OfferedQos.from_rosbags(q)
                    for q in getattr(conn.ext, 'offered_qos_profiles', ())
                )
            except (TypeError, ValueError) as err:  # e.g. a damaged number in the QoS YAML
                raise BagCorrupt(
                    self.path, f'topic {conn.topic}: unreadable offered QoS profiles ({err})'
                ) from None
            have = topics.get(conn.topic)
            count = conn.msgcount if self._scan_counts is None else 0
            if have is None:
                topics[conn.topic] = TopicInfo(
                    conn.topic,
                    conn.msgtype,
                    count,
                    qos,
                    conn.msgdef.data,
                    _MSGDEF_ENCODING.get(conn.msgdef.format, ''),
                )
            elif have.msgtype != conn.msgtype:
                raise BagCorrupt(
                    self.path,
                    f'topic {conn.topic} is recorded with two types, {have.msgtype} and '
                    f'{conn.msgtype}; not supported',
                )
            else:
                topics[conn.topic] = TopicInfo(
                    conn.topic,
                    conn.msgtype,
                    have.message_count + count,
                    have.offered_qos + qos,
                    have.msgdef or conn.msgdef.data,
                    have.msgdef_encoding or _MSGDEF_ENCODING.get(conn.msgdef.format, ''),
                )
        if self._scan_counts is not None:
            unknown = set(self._scan_counts) - set(topics)
            if unknown:
                raise BagCorrupt(
                    self.path,
                    f'the data holds messages of channels the bag does not declare '
                    f'({", ".join(sorted(unknown))})',
                )
            topics = {
                t: TopicInfo(
                    i.topic,
                    i.msgtype,
                    self._scan_counts.get(t, 0),
                    i.offered_qos,
                    i.msgdef,
                    i.msgdef_encoding,
                )
                for t, i in topics.items()
            }
        return topics

    def _single_mcap(self) -> McapReader | None:
        """
        Return rosbags' storage reader when the bag is one indexed MCAP file.

        (for :meth:`BagWriter.add_topics_from`).
        """
        if self._scan_counts is not None:  # the index is not to be trusted
            return None
        storage = (
            self._reader.storage
        )  # rosbags: a bag directory's DirectoryReader, or a bare file's storage reader
        storages = getattr(storage, 'storages', [storage])
        if len(storages) == 1 and isinstance(storages[0], McapReader) and storages[0].chunks:
            return storages[0]
        return None

    # --- summary ---------------------------------------------------------------------------

    @property
    def message_count(self) -> int:
        """Return the number of messages in the bag."""
        if self._scan_counts is not None:
            return sum(self._scan_counts.values())
        return int(self._reader.message_count)

    @property
    def start_ns(self) -> int:
        """Log time of the first message [ns] (0 for an empty bag)."""
        if self._scan_counts is not None:
            return self._scan_times[0]
        return int(self._reader.start_time) if self.message_count else 0

    @property
    def end_ns(self) -> int:
        """Log time of the last message [ns] (inclusive; 0 for an empty bag)."""
        if self._scan_counts is not None:
            return self._scan_times[1]
        return int(self._reader.end_time) - 1 if self.message_count else 0

    @property
    def duration_ns(self) -> int:
        """``end_ns - start_ns`` [ns]."""
        return self.end_ns - self.start_ns

    # --- messages --------------------------------------------------------------------------

    def messages(
        self,
        topics: Iterable[str] | None = None,
        *,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[BagMessage]:
        """
        Return the messages in log-time order.

        :param topics: only these topics (names not in the bag select nothing); None = all.
        :param start_ns: only log times >= this [ns].
        :param end_ns: only log times < this [ns].
        :raises BagCorrupt: damaged data met while reading (the messages before it were yielded),
            or, reading everything of the selected topics, fewer or more messages than the bag
            announces (the partial read is never a success).
        """
        wanted = None if topics is None else set(topics)
        conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        if not conns:  # rosbags reads every connection when given none
            return
        if self._scan_counts is not None:
            it: Iterator[tuple[Any, int, Any]] = iter(
                sorted(self._scan(wanted, start_ns, end_ns), key=lambda m: m[1])
            )
        else:
            it = self._reader.messages(connections=conns, start=start_ns, stop=end_ns)
        expected = (
            sum(self.topics[t].message_count for t in {c.topic for c in conns})
            if (start_ns is None or start_ns <= self.start_ns) and end_ns is None
            else None
        )
        n = 0
        while True:
            try:
                conn, stamp, data = next(it)
            except StopIteration:
                break
            except LIBRARY_READ_ERRORS as err:
                raise BagCorrupt(
                    self.path,
                    f'damaged data while reading messages (after {n} of them): {why(err)}; '
                    f'{_recover_hint(self.path)}',
                ) from None
            n += 1
            yield BagMessage(
                conn.topic,
                conn.msgtype,
                int(stamp),
                data if isinstance(data, bytes) else bytes(data),
            )
        if expected is not None and n != expected:
            raise BagCorrupt(
                self.path,
                f'read {n} messages of the {expected} the bag announces: its index or '
                f'metadata.yaml disagrees with the data; {_recover_hint(self.path)}',
            )

    # --- types -----------------------------------------------------------------------------

    @property
    def registry(self) -> TypeRegistry:
        """
        Jazzy types plus the definitions stored in the bag.

        (those win: they are what was recorded).
        """
        if self._registry is None:
            registry = TypeRegistry()
            for info in self.topics.values():
                if info.msgdef.strip():
                    try:
                        registry.add_definition(
                            info.msgtype, info.msgdef, info.msgdef_encoding or 'ros2msg'
                        )
                    except ValueError as err:
                        self._unresolved[info.msgtype] = (
                            f'its definition in the bag is unusable: {err}'
                        )
            self._registry = registry
        return self._registry

    def check_types(self, topics: Iterable[str] | None = None) -> None:
        """
        Make sure every (selected) topic's type can be deserialized.

        :raises UnknownMessageType: naming the bag, the topic and the type.
        """
        registry = self.registry
        for name in (self.topics if topics is None else topics):
            info = self.topics.get(name)
            if info is None or registry.knows(info.msgtype):
                continue
            why = self._unresolved.get(
                info.msgtype,
                'the bag holds no definition of it and it is not a ROS 2 ' 'Jazzy message type',
            )
            raise UnknownMessageType(self.path, f'topic {name}: type {info.msgtype}: {why}')

    def deserialize(self, message: BagMessage) -> Any:
        """
        Return the rosbags message object of ``message``.

        :raises UnknownMessageType: the type cannot be resolved.
        :raises BagCorrupt: the bytes are not a valid message of that type.
        """
        registry = self.registry
        if not registry.knows(message.msgtype):
            self.check_types([message.topic])
            raise UnknownMessageType(
                self.path, f'topic {message.topic}: type {message.msgtype} is unknown'
            )
        try:
            return registry.deserialize(message.data, message.msgtype)
        except SerdeError as err:
            raise BagCorrupt(
                self.path,
                f'a {message.topic} message at log time {message.log_time_ns} ns is not a '
                f'valid {message.msgtype}: {err}',
            ) from None

    def close(self) -> None:
        """Close the files. Idempotent."""
        if self._reader.is_open:
            self._reader.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def read_messages(path: Path | str, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """
    Every message of the bag at ``path`` (optionally only ``topics``), in log-time order.

    Opens and closes the bag around the iteration; errors as for :class:`BagReader`.
    """
    with BagReader(path) as reader:
        yield from reader.messages(topics)
