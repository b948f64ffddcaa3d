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
MCAP chunk storage.

Rosbags' MCAP writer with a chosen chunk size and compression, chunk CRCs, every closed chunk
handed to the operating system, channels with rosbag2's ``topic_type_hash``, ``ros_distro: jazzy``,
and the chunk-index records of a copied chunk.
"""

from __future__ import annotations

from io import BytesIO
import os
from pathlib import Path
import struct
from typing import Any
import zlib

import lz4.frame
from rosbags.interfaces import Connection, ConnectionExtRosbag2
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.storage_mcap import (
    Channel,
    McapWriter,
    write_channel,
    write_string,
    write_uint16,
    write_uint32,
    write_uint64,
)
import yaml
import zstandard

#: ``ros_distro`` written into a bag's metadata (rosbag2 writes its ``ROS_DISTRO``).
ROS_DISTRO = 'jazzy'


class McapChunkStorage(McapWriter):
    """
    rosbags' MCAP storage with chunk size, compression and CRCs of our choice.

    Every closed chunk is pushed to the operating system (and optionally to the disk).
    """

    def __init__(
        self, path: Path, *, chunk_size_bytes: int, compression: str, fsync: bool
    ) -> None:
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

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        """
        Return the channel of a topic, with the metadata rosbag2 (Jazzy) writes.

        ``offered_qos_profiles`` and ``topic_type_hash`` (the type's RIHS01 hash, as in
        metadata.yaml's ``type_description_hash``).
        """
        metadata = BytesIO()
        write_string(metadata, 'offered_qos_profiles')
        write_string(metadata, offered_qos_profiles)
        write_string(metadata, 'topic_type_hash')
        write_string(metadata, connection.digest)
        ext = connection.ext
        assert isinstance(ext, ConnectionExtRosbag2)
        self.channels.append(
            Channel(
                connection.id,
                connection.msgtype,
                connection.topic,
                ext.serialization_format,
                metadata.getvalue(),
            )
        )
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    def close(self, version: int, metadata: str) -> None:
        """Close as rosbags does, with the metadata's ``ros_distro`` set to :data:`ROS_DISTRO`."""
        doc = yaml.safe_load(metadata)
        doc['ros_distro'] = ROS_DISTRO
        super().close(
            version, yaml.safe_dump(doc, default_flow_style=False, sort_keys=True).strip()
        )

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


def chunk_index(chunk: Any, shift: int) -> BytesIO:
    """
    Return the body of the MCAP chunk index record.

    (rosbags' in-memory form, as its ``close_chunk`` builds it) of an input chunk copied ``shift``
    bytes further into the output file.
    """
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
