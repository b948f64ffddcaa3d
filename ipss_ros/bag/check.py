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
Consistency of an MCAP file's summary with its data (:func:`summary_problem`).

The summary section at the end of an MCAP file (chunk indexes, statistics, the schema and
channel records repeated) is what indexed readers trust: rosbags reads a chunk at the offset
an index gives, for the time range and the channels the index gives, and sizes its reads by
the index's lengths. One damaged bit there reads past the file, asks for an impossible
allocation, or silently skips messages. Every offset, size and time of every chunk index is
therefore compared with the chunk record it points at, and the counts with the statistics,
before the index is used.
"""

from __future__ import annotations

import struct

from rosbags.rosbag2.storage_mcap import McapReader

#: opcode (1) + record length (8) + message_start_time, message_end_time, uncompressed_size (3 x 8)
#: + crc (4)
_CHUNK_FIXED = struct.Struct('<BQQQQI')
_CHUNK_OPCODE = 0x06
#: opcode, length, fixed fields, the compression string's length and compressed_size: the least a
#: chunk record takes
_MIN_CHUNK_LENGTH = _CHUNK_FIXED.size + 4 + 8
_MAX_COMPRESSION_NAME = 16


def summary_problem(storage: McapReader) -> str | None:
    """
    Return what in an open McapReader's summary disagrees with the file, or None.

    The reader is rosbags' :class:`McapReader`.

    Checked for each chunk index, in file order: the chunk and its message indexes lie in the
    data section and do not overlap the previous chunk; the bytes at the offset are a chunk
    record whose length, times, uncompressed size, compression and compressed size are the
    index's; every message-index offset lies in the chunk's message-index block and names a
    known channel. Then the statistics' message counts (in all and per channel) equal the
    chunk indexes' (rosbags derives those from the message indexes and skips a chunk whose
    count for a channel is 0).
    Reads only the fixed head of each chunk record.
    """
    chunks = sorted(storage.chunks, key=lambda c: c.chunk_start_offset)
    if not chunks:
        return None
    data_start, data_end = int(storage.data_start), int(storage.data_end)
    channels = set(storage.channels)
    previous_end = data_start
    total = 0
    per_channel: dict[int, int] = {}
    with storage.path.open('rb') as f:
        for c in chunks:
            start, length, index_length = (
                c.chunk_start_offset,
                c.chunk_length,
                c.message_index_length,
            )
            where = f'chunk index at byte {start}'
            if not (
                previous_end <= start
                and length >= _MIN_CHUNK_LENGTH
                and index_length >= 0
                and start + length + index_length <= data_end
            ):
                return (
                    f'{where}: a chunk of {length} bytes + {index_length} bytes of message '
                    'indexes does not fit '
                    f'between the previous chunk (ends at byte {previous_end}) and the summary '
                    f'(byte {data_end})'
                )
            f.seek(start)
            head = f.read(_CHUNK_FIXED.size + 4)
            opcode, record_length, t0, t1, usize, _crc = _CHUNK_FIXED.unpack_from(head)
            if opcode != _CHUNK_OPCODE or record_length != length - 9:
                return (
                    f'{where}: no chunk record of {length} bytes there (opcode 0x{opcode:02x}, '
                    f'length {record_length + 9})'
                )
            if (t0, t1, usize) != (c.message_start_time, c.message_end_time, c.uncompressed_size):
                return (
                    f'{where}: the index says times {c.message_start_time}..{c.message_end_time} '
                    'ns and '
                    f'{c.uncompressed_size} bytes uncompressed, the chunk {t0}..{t1} ns and '
                    f'{usize} bytes'
                )
            (name_length,) = struct.unpack_from('<I', head, _CHUNK_FIXED.size)
            if name_length > _MAX_COMPRESSION_NAME or _MIN_CHUNK_LENGTH + name_length > length:
                return (
                    f'{where}: the chunk record is damaged (compression name of {name_length} '
                    'bytes)'
                )
            tail = f.read(name_length + 8)
            compression = tail[:name_length].decode('ascii', errors='replace')
            (compressed_size,) = struct.unpack_from('<Q', tail, name_length)
            if (
                compression != c.compression
                or compressed_size != c.compressed_size
                or _MIN_CHUNK_LENGTH + name_length + compressed_size != length
            ):
                return (
                    f'{where}: the index says {c.compression or "no"} compression, '
                    f'{c.compressed_size} bytes; '
                    f'the chunk {compression or "no"} compression, {compressed_size} bytes'
                )
            end = start + length
            for cid, offset in c.message_index_offsets.items():
                if cid not in channels:
                    return (
                        f'{where}: a message index of channel {cid}, which the file does not '
                        'declare'
                    )
                if not end <= offset < end + index_length:
                    return (
                        f'{where}: the message index of channel {cid} at byte {offset} is '
                        "outside the chunk's indexes"
                    )
            if any(cid not in channels or n < 0 for cid, n in c.channel_count.items()):
                return f'{where}: message counts for channels the file does not declare'
            total += sum(c.channel_count.values())
            for cid, n in c.channel_count.items():
                per_channel[cid] = per_channel.get(cid, 0) + n
            previous_end = end + index_length
    stats = storage.statistics
    if stats is not None and stats.message_count != total:
        return (
            f'the statistics record counts {stats.message_count} messages, the chunk indexes '
            f'{total}'
        )
    if stats is not None and stats.channel_message_counts:
        counted = {cid: n for cid, n in stats.channel_message_counts.items() if n}
        if counted != per_channel:
            bad = sorted(
                cid
                for cid in set(counted) | set(per_channel)
                if counted.get(cid, 0) != per_channel.get(cid, 0)
            )
            return (
                f'channel {bad[0]}: the statistics record counts {counted.get(bad[0], 0)} '
                'messages, '
                f"the chunks' message indexes {per_channel.get(bad[0], 0)}"
            )
    return None
