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
The bag layer of ``ipss_ros``: the one package that reads and writes rosbag2 bags and MCAP files.

Every node and tool goes through it for bags. It imports no rclpy, so the offline tools run
without DDS: ``rosbags`` provides the rosbag2 reader and writer and the ROS 2 type store,
``mcap`` the stream reader of :func:`recover`, ``zstandard`` / ``lz4`` the chunk
(de)compressors.

================  =================================================================================
module            what it holds
================  =================================================================================
:mod:`.errors`    :class:`BagError` → :class:`BagNotFound`, :class:`BagCorrupt`,
                  :class:`UnknownMessageType`, :class:`EmptyBag` (``str(err)`` is ``'<file>: <what
                  is wrong>'``); :data:`LIBRARY_READ_ERRORS`, the library exceptions that mean
                  damaged input, caught at the calls into them
:mod:`.msgtypes`  :class:`TypeRegistry` (the Jazzy standard types plus any definition found in a
                  bag or passed as ``.msg`` text; no ``rosidl_runtime_py``), :class:`OfferedQos`
:mod:`.chunks`    MCAP chunk storage: small chunks with CRCs, optionally compressed (zstd, lz4),
                  handed to the OS as soon as closed, so a writer killed by SIGKILL or a power loss
                  leaves every closed chunk on disk
:mod:`.writer`    :class:`BagWriter`: a rosbag2 bag directory, version 9 (``metadata.yaml`` +
                  ``.mcap`` with profile ``ros2``, schema encoding ``ros2msg``, message encoding
                  ``cdr``; or ``.db3``); :meth:`BagWriter.add_topics_from` copies an indexed MCAP
                  file's compressed chunks unchanged
:mod:`.reader`    :class:`BagReader`: rosbag2 directories (``mcap`` or ``sqlite3``), bare ``.mcap``
                  and ``.db3`` files; :class:`BagMessage` ``(topic, msgtype, log_time_ns, data)``
                  in log-time order
:mod:`.recover`   :func:`recover`: a valid bag from an unclosed ``.mcap`` (every complete, intact
                  chunk), command ``python -m ipss_ros.tools.bag_recover IN OUT``
:mod:`.messages`  :class:`MessageFactory` (rosbags message objects) and the numpy CDR fast paths of
                  the offline estimators
================  =================================================================================
"""

from ipss_ros.bag.errors import (
    BagCorrupt,
    BagError,
    BagNotFound,
    EmptyBag,
    LIBRARY_READ_ERRORS,
    UnknownMessageType,
)
from ipss_ros.bag.messages import MessageFactory, ODOMETRY, split_ns, stamp_ns_of, VECTOR3_STAMPED
from ipss_ros.bag.msgtypes import (
    definition_from_share,
    INFINITE_NS,
    jazzy_typestore,
    OfferedQos,
    TypeRegistry,
)
from ipss_ros.bag.reader import BagMessage, BagReader, read_messages, TopicInfo
from ipss_ros.bag.recover import recover, RecoveryReport
from ipss_ros.bag.writer import (
    BagWriter,
    COMPRESSIONS,
    DEFAULT_CHUNK_SIZE_BYTES,
    MAX_CHUNK_SIZE_BYTES,
    ROSBAG2_VERSION,
    STORAGES,
)

__all__ = [
    'BagCorrupt',
    'BagError',
    'BagMessage',
    'BagNotFound',
    'BagReader',
    'BagWriter',
    'COMPRESSIONS',
    'DEFAULT_CHUNK_SIZE_BYTES',
    'EmptyBag',
    'INFINITE_NS',
    'LIBRARY_READ_ERRORS',
    'MAX_CHUNK_SIZE_BYTES',
    'MessageFactory',
    'ODOMETRY',
    'OfferedQos',
    'ROSBAG2_VERSION',
    'RecoveryReport',
    'STORAGES',
    'TopicInfo',
    'TypeRegistry',
    'UnknownMessageType',
    'VECTOR3_STAMPED',
    'definition_from_share',
    'jazzy_typestore',
    'read_messages',
    'recover',
    'split_ns',
    'stamp_ns_of',
]
