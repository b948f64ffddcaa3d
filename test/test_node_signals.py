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
Signals during a node's start-up (issue 14.4 and 14.7), sent at a known phase of it.

* During the imports of a node module (numpy, numba, rclpy: a second or more), after the
  package ``ipss_ros.nodes`` is in, and before rclpy is up: SIGINT / SIGTERM end the process
  quietly — no ``KeyboardInterrupt`` traceback — with the signal's own status (return code
  ``-signal``). The phase is recognised from ``/proc/<pid>/maps`` (numpy's extension module
  mapped, rclpy's not yet initialised: that happens after all imports).
* ``bag_recorder`` stopped right after its bag file appears (the window between opening the
  bag and spinning: the share-directory scan and the first graph poll) leaves a closed,
  readable bag: metadata.yaml and a valid MCAP, possibly empty — or, stopped while the bag
  itself was being created, no bag and a log line saying that nothing was recorded.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
import signal
import subprocess
import sys
import time

from conftest import node_env, REPO_ROOT
from ipss_ros.bag import BagReader
import pytest

REPEATS = 3


def _start(argv: list[str], log: Path) -> tuple[subprocess.Popen[bytes], object]:
    f = open(log, 'wb')
    return (
        subprocess.Popen(
            argv,
            env=node_env(),
            cwd=str(REPO_ROOT),
            stdin=subprocess.DEVNULL,
            stdout=f,
            stderr=subprocess.STDOUT,
        ),
        f,
    )


def _signal_when(
    proc: subprocess.Popen[bytes], ready: Callable[[], bool], sig: int, timeout_s: float = 60.0
) -> None:
    t_end = time.monotonic() + timeout_s
    while not ready():
        assert proc.poll() is None, 'exited before the phase was reached'
        assert time.monotonic() < t_end, 'phase not reached'
        time.sleep(0.001)
    proc.send_signal(sig)


def _mapped(pid: int, name: str) -> bool:
    try:
        return name in Path(f'/proc/{pid}/maps').read_text()
    except OSError:
        return False


@pytest.mark.skipif(not Path('/proc/self/maps').exists(), reason='needs /proc')
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_during_the_imports_is_quiet(tmp_path: Path, sig: int) -> None:
    argv = [
        sys.executable,
        '-m',
        'ipss_ros.nodes.ipss_driver',
        '--ros-args',
        '--params-file',
        str(REPO_ROOT / 'config' / 'qsat.yaml'),
    ]
    for i in range(REPEATS):
        proc, f = _start(argv, tmp_path / f'd{i}.log')
        _signal_when(proc, lambda: _mapped(proc.pid, '_multiarray_umath'), sig)
        rc = proc.wait(timeout=60)
        f.close()  # type: ignore[attr-defined]
        text = (tmp_path / f'd{i}.log').read_text(encoding='utf-8', errors='replace')
        assert 'Traceback' not in text and 'KeyboardInterrupt' not in text, text
        assert rc == -sig, (rc, text)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_recorder_stopped_as_its_bag_appears_leaves_a_readable_bag(
    tmp_path: Path, sig: int
) -> None:
    for i in range(REPEATS):
        out = tmp_path / f'bag{i}'
        proc, f = _start(
            [
                sys.executable,
                '-m',
                'ipss_ros.nodes.bag_recorder',
                '--ros-args',
                '-p',
                f'output:={out}',
            ],
            tmp_path / f'r{i}.log',
        )
        _signal_when(proc, lambda: any(out.glob('*.mcap')), sig)
        rc = proc.wait(timeout=60)
        f.close()  # type: ignore[attr-defined]
        text = (tmp_path / f'r{i}.log').read_text(encoding='utf-8', errors='replace')
        assert rc == 0 and 'Traceback' not in text, (rc, text)
        if (
            not out.exists()
        ):  # stopped inside the bag's creation, before its storage file was complete
            assert 'nothing recorded' in text, text
            continue
        assert (out / 'metadata.yaml').is_file(), (sorted(p.name for p in out.iterdir()), text)
        with BagReader(out, allow_empty=True) as r:
            assert not r.warnings
        assert f'closed {out}' in text, text
