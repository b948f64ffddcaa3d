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
Errors of the bag layer.

:class:`BagError` and its subclasses, and the library exceptions that mean damaged input
(:data:`LIBRARY_READ_ERRORS`).
"""

from __future__ import annotations

from pathlib import Path
import sqlite3
import struct

from ipss_ros.core.errors import IpssError
from mcap.exceptions import McapError
from mcap.stream_reader import CRCValidationError
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.storage_mcap import zstd as _rosbags_zstd
from rosbags.serde import SerdeError
import zstandard

#: What rosbags, mcap and the decompressors raise on damaged input, found by writing bags and
#: reading them back with flipped, overwritten and truncated bytes: rosbags' ReaderError (its
#: own checks), SerdeError (CDR), UnicodeDecodeError (a damaged string), OverflowError /
#: MemoryError (a damaged length asks for an impossible read), ValueError / OSError (a seek
#: to a damaged offset: "cannot fit 'int' into an offset-sized integer", EINVAL),
#: struct.error / EOFError (short data), the zstd error of the zstd module rosbags uses,
#: lz4's RuntimeError (lz4.frame reports a damaged frame as RuntimeError), sqlite3.Error (a
#: damaged .db3), and mcap's McapError / CRCValidationError / zstandard.ZstdError.
LIBRARY_READ_ERRORS: tuple[type[BaseException], ...] = (
    ReaderError,
    SerdeError,
    UnicodeDecodeError,
    OverflowError,
    MemoryError,
    ValueError,
    OSError,
    struct.error,
    EOFError,
    _rosbags_zstd.ZstdError,
    RuntimeError,
    sqlite3.Error,
    McapError,
    CRCValidationError,
    zstandard.ZstdError,
)


def why(err: BaseException) -> str:
    """``str(err)``, or what a library exception without a message means (never empty)."""
    text = str(err)
    if isinstance(err, MemoryError):
        return (
            'a damaged length asks for an impossible read '
            f'(MemoryError{": " + text if text else ""})'
        )
    if isinstance(err, OverflowError):
        return f'a damaged size or offset is out of range (OverflowError: {text})'
    if isinstance(err, KeyError):
        return f'a record refers to an id the file does not declare ({err!r})'
    return text or type(err).__name__


# --- errors ----------------------------------------------------------------------------------


class BagError(IpssError):
    """
    A bag cannot be read or written. ``str(err)`` is ``'<path>: <what is wrong>'``.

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
