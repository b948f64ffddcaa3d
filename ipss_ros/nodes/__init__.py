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
The rclpy nodes of ``ipss_ros``, one per module (``common`` holds what they share).

Importing this package from a node's console script (or ``python -m ipss_ros.nodes.<node>``)
makes SIGINT and SIGTERM end the process quietly, with the signal's own exit status, until
:func:`ipss_ros.nodes.common.run` hands the signals to rclpy: a stop during the imports (numpy,
numba, rclpy take a second or more) gives no ``KeyboardInterrupt`` traceback.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from types import FrameType

#: The console scripts whose start-up is covered (setup.py's nodes).
NODE_SCRIPTS = frozenset(
    {'ipss_driver', 'relay', 'truth_sim', 'sun_mag_attitude', 'bag_recorder', 'bag_player'}
)


def die_by_signal(signum: int, frame: FrameType | None = None) -> None:
    """
    End the process now by ``signum`` with its default action.

    (exit status 128 + signum in a shell).
    """
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def restore_default_signals() -> None:
    """Python's own SIGINT (``KeyboardInterrupt``) and SIGTERM handling, for rclpy to chain to."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _started_as_node() -> bool:
    argv0 = sys.argv[0] if sys.argv else ''
    return argv0 == '-m' or os.path.basename(argv0) in NODE_SCRIPTS


if _started_as_node() and threading.current_thread() is threading.main_thread():
    signal.signal(signal.SIGINT, die_by_signal)
    signal.signal(signal.SIGTERM, die_by_signal)
