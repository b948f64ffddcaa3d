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
Recovery of a recording cut short.

:func:`recover` reads an unclosed ``.mcap`` front to back with mcap's stream reader and writes
every complete, intact chunk's messages into a new bag.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
import shutil
import struct
from typing import Any, BinaryIO
import zlib

from ipss_ros.bag.errors import BagCorrupt, BagError, BagNotFound, EmptyBag, UnknownMessageType
from ipss_ros.bag.msgtypes import OfferedQos
from ipss_ros.bag.writer import BagWriter, DEFAULT_CHUNK_SIZE_BYTES
import lz4.frame
from mcap.exceptions import InvalidMagic, McapError, RecordLengthLimitExceeded
from mcap.records import Channel as McapChannel
from mcap.records import Chunk as McapChunk
from mcap.records import Footer as McapFooter
from mcap.records import Message as McapMessage
from mcap.records import Schema as McapSchema
from mcap.stream_reader import breakup_chunk, StreamReader
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.metadata import parse_qos
import zstandard

#: :func:`recover` treats a chunk claiming more than this uncompressed as damaged [bytes].
MAX_UNCOMPRESSED_CHUNK_BYTES = 2**30


class _Truncated(Exception):
    """A read hit the end of the file before the record was complete."""

    def __init__(self, offset: int, wanted: int, got: int) -> None:
        super().__init__(f'{wanted} bytes wanted at byte {offset}, {got} left')
        self.offset = offset
        self.got = got


class _ExactReads:
    """
    File wrapper for mcap's StreamReader: a short read raises :class:`_Truncated`.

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
    """Return the Schema, Channel and Message records of one chunk (decompressed, CRC checked)."""
    data: bytes
    if not 0 <= chunk.uncompressed_size <= MAX_UNCOMPRESSED_CHUNK_BYTES:
        raise _BadChunk(f'implausible uncompressed size {chunk.uncompressed_size}')
    if chunk.compression == '':
        data = chunk.data
    elif chunk.compression == 'zstd':
        try:
            data = zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size
            )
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
        raise _BadChunk(
            f'{len(data)} bytes after decompression, the record says {chunk.uncompressed_size}'
        )
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _BadChunk('CRC mismatch')
    plain = McapChunk(
        compression='',
        data=data,
        message_end_time=chunk.message_end_time,
        message_start_time=chunk.message_start_time,
        uncompressed_crc=0,
        uncompressed_size=len(data),
    )
    try:
        return breakup_chunk(plain)
    except (McapError, struct.error, UnicodeDecodeError) as err:
        raise _BadChunk(f'damaged records: {err}') from None


@dataclass(frozen=True)
class RecoveryReport:
    """
    What :func:`recover` found and wrote.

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
        """Return a few lines for a terminal."""
        lines = [
            f'recovered {self.messages} messages on {len(self.topics)} topics from {self.chunks} '
            'complete chunks '
            f'of {", ".join(str(s) for s in self.sources)}'
        ]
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
            raise BagNotFound(
                path,
                'nothing to recover: no .mcap file in the directory (only MCAP storage is '
                'recoverable)',
            )
        return mcaps
    if path.suffix != '.mcap':
        raise BagNotFound(
            path, 'nothing to recover: expected a .mcap file or a bag directory holding one'
        )
    return [path]


class _Recovery:
    """State of one :func:`recover` run: channels seen, the output writer (made on demand)."""

    def __init__(self, path_out: Path, make_writer: Callable[[], BagWriter]) -> None:
        self.path_out = path_out
        self._make_writer = make_writer
        self.writer: BagWriter | None = None
        self.skipped_channels: dict[str, str] = {}
        self.messages_skipped = 0

    def write(
        self,
        schemas: Mapping[int, McapSchema],
        channels: Mapping[int, McapChannel],
        message: McapMessage,
    ) -> None:
        channel = channels.get(message.channel_id)
        if channel is None:
            self.messages_skipped += 1
            self.skipped_channels.setdefault(
                f'channel {message.channel_id}', 'no channel record before its messages'
            )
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
    def _declare(
        writer: BagWriter, schemas: Mapping[int, McapSchema], channel: McapChannel
    ) -> str:
        """Declare ``channel`` on ``writer``; returns why it cannot be, or ''."""
        if channel.message_encoding != 'cdr':
            return f'message encoding {channel.message_encoding!r} is not cdr'
        schema = schemas.get(channel.schema_id)
        if schema is None:
            return f'no schema record {channel.schema_id} before the channel'
        try:
            qos = tuple(
                OfferedQos.from_rosbags(q)
                for q in parse_qos(channel.metadata.get('offered_qos_profiles', ''))
            )
        except (
            ReaderError,
            ValueError,
            KeyError,
            TypeError,
        ):  # unreadable QoS YAML: keep the messages without it
            qos = ()
        try:
            text = schema.data.decode('utf-8')
        except UnicodeDecodeError:
            return 'the schema text is not UTF-8'
        try:
            writer.add_topic(
                channel.topic,
                schema.name,
                msgdef=text if text.strip() else None,
                msgdef_encoding=schema.encoding,
                offered_qos=qos,
            )
        except UnknownMessageType as err:
            return err.what
        return ''


def recover(
    path_in: Path | str,
    path_out: Path | str,
    *,
    compression: str = 'none',
    chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES,
) -> RecoveryReport:
    """
    Rebuild a valid bag from a truncated or unclosed MCAP recording.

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
    state = _Recovery(
        path_out,
        lambda: BagWriter(path_out, compression=compression, chunk_size_bytes=chunk_size_bytes),
    )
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
                    records = StreamReader(  # type: ignore[arg-type]
                        guard, emit_chunks=True, record_size_limit=size
                    ).records
                    for record in records:
                        good_end = guard.offset
                        inner: Sequence[Any] = [record]
                        if isinstance(record, McapChunk):
                            try:
                                inner = _chunk_records(record)
                            except _BadChunk as err:
                                chunks_skipped += 1
                                notes.append(
                                    f'{source.name}: chunk ending at byte {good_end} skipped: '
                                    f'{err}'
                                )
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
                    stop = (
                        'end of file after the last complete record'
                        if clean_cut
                        else (f'truncated record at byte {good_end}')
                    )
                except RecordLengthLimitExceeded:
                    stop = (
                        f'truncated record at byte {good_end} (its length field runs past the '
                        'end of the file)'
                    )
                except InvalidMagic as err:
                    if good_end == 0:
                        raise BagCorrupt(source, f'not an MCAP file: {err}') from None
                    stop = f'damaged record after byte {good_end}: {err}'
                except (McapError, struct.error, UnicodeDecodeError) as err:
                    stop = f'damaged record after byte {good_end}: {err}'
                dropped = size - good_end if not stop.startswith('complete') else 0
                bytes_dropped += dropped
                notes.append(
                    f'{source.name}: {stop}'
                    + (f'; {dropped} trailing bytes dropped' if dropped else '')
                )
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
        raise EmptyBag(
            path_in, 'nothing to recover: no complete message (' + '; '.join(notes) + ')'
        )
    writer.close()
    return RecoveryReport(
        sources=tuple(sources),
        output=path_out,
        messages=writer.message_count,
        topics=writer.topic_counts,
        chunks=chunks,
        chunks_skipped=chunks_skipped,
        messages_skipped=state.messages_skipped,
        bytes_dropped=bytes_dropped,
        notes=tuple(notes),
    )
