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
Recover a recording that was not closed (SIGKILL, power loss, full disk) into a valid bag.

Usage::

    python -m ipss_ros.tools.bag_recover IN OUT [--compression none|zstd|lz4]

``IN`` is the bag directory (its metadata.yaml may be missing) or the ``.mcap`` file
itself; ``OUT`` is the bag directory to create. Every complete, intact MCAP chunk (and
every complete message outside chunks) is read front to back with mcap's stream reader,
up to the first truncated record, and written into ``OUT`` with its topics, types,
definitions, offered QoS and log times (:func:`ipss_ros.bag.recover`). The command
prints what it recovered and exits 0, or prints one error line naming the file and exits 2
(nothing recoverable, not an MCAP file, ``OUT`` exists).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import sys

from ipss_ros.bag import BagError, COMPRESSIONS, recover

#: Exit code when nothing could be recovered or the arguments are unusable.
EXIT_ERROR = 2


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; returns the exit code."""
    parser = argparse.ArgumentParser(
        prog='python -m ipss_ros.tools.bag_recover',
        description='Rebuild a valid rosbag2 bag (MCAP) from a recording whose writer was killed: '
        'every complete chunk up to the first truncated record is kept.',
    )
    parser.add_argument('input', help='the unclosed bag directory, or its .mcap file')
    parser.add_argument('output', help='the bag directory to create (must not exist)')
    parser.add_argument(
        '--compression', choices=COMPRESSIONS, default='none', help='chunk compression of OUT'
    )
    args = parser.parse_args(argv)
    try:
        report = recover(args.input, args.output, compression=args.compression)
    except BagError as err:
        print(f'bag_recover: error: {err}', file=sys.stderr)
        return EXIT_ERROR
    print(report.summary())
    return 0


if __name__ == '__main__':
    sys.exit(main())
