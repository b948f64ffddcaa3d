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
Shared pytest set-up: local-only DDS, the repo on ``sys.path``, and ROS fixtures.

The DDS environment is fixed here, at import time, before any test module imports
rclpy: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` keeps discovery on the loopback
interface, and a per-process ``ROS_DOMAIN_ID`` (0-101; higher ids collide with the
ephemeral port range) keeps parallel test runs apart. Values already set (e.g. by
``make test`` or ``.ci/run``) are kept. Node subprocesses inherit both.

Fixtures for integration tests (the launch_testing pattern without launch_testing):

``ros``
    A test-side node on a private rclpy ``Context`` with its own
    ``SingleThreadedExecutor``; rclpy's signal handlers are not installed.
``start_node``
    Factory that launches a node as ``sys.executable -m <module>`` (or any argv) with
    the repo on ``PYTHONPATH``; output goes to a log file; teardown sends SIGINT, waits
    10 s, then kills.
``spin_until``
    :func:`spin_until` (also importable: ``from conftest import spin_until``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, IO

import pytest

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

#: Seconds a node gets to exit after SIGINT before it is killed.
STOP_TIMEOUT_S = 10.0


def spin_until(executor: Any, cond: Callable[[], object], timeout: float) -> bool:
    """
    Spin ``executor`` in 50 ms steps until ``cond()`` is truthy or ``timeout`` s pass.

    :param executor: an rclpy executor (e.g. the one of the ``ros`` fixture).
    :param cond: predicate evaluated between spins.
    :param timeout: upper bound in seconds; discovery alone can take about 3 s.
    :return: the final truth value of ``cond()``.
    """
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return bool(cond())


def pytest_sessionstart(session: pytest.Session) -> None:
    # Compile the sun estimator's kernels once (numba caches them beside their module): every
    # ipss_driver and bag_process process the tests start then loads them instead of compiling.
    from ipss_ros.core.sun.estimator import warm_up
    from ipss_ros.core.sun.health import CellHealth
    from ipss_ros.core.sun.health import warm_up as warm_up_health
    import truth

    warm_up(truth.estimator_config(), batch=True)
    # the same for the attitude filter's compiled steps (sun_mag_attitude loads them at start-up)
    from ipss_ros.core.attitude.pipeline import warm_up as warm_up_attitude
    from ipss_ros.params.attitude import build_config
    from ipss_ros.params.files import DEFAULT_PARAMS, node_values

    warm_up_attitude(build_config(node_values(DEFAULT_PARAMS, 'sun_mag_attitude')))
    from ipss_ros.core.sun.health import estimate_sequence

    warm_up_health(CellHealth(truth.estimator_config()))  # the driver's cell health: per frame ...
    estimate_sequence(
        truth.estimator_config(), voltage_v=[[0.0] * 16], temp_c=[[25.0] * 16]
    )  # ... and bag_process's pass


@pytest.fixture(name='spin_until')
def _spin_until_fixture() -> Callable[[Any, Callable[[], object], float], bool]:
    """:func:`spin_until` as a fixture, for test modules that prefer not to import conftest."""
    return spin_until


@dataclass(frozen=True)
class RosHandle:
    """What the ``ros`` fixture yields; unpacks as ``node, executor = ros``."""

    node: Any
    executor: Any
    context: Any

    def __iter__(self) -> Iterator[Any]:
        return iter((self.node, self.executor))

    def spin_until(self, cond: Callable[[], object], timeout: float) -> bool:
        """:func:`spin_until` on this handle's executor."""
        return spin_until(self.executor, cond, timeout)


@pytest.fixture
def ros() -> Iterator[RosHandle]:
    """Return a test-side rclpy node on a private context (fresh per test, no signal handlers)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'test_probe_{os.getpid()}', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield RosHandle(node=node, executor=executor, context=context)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


class NodeProcess:
    """A node running as a subprocess; output is written to ``log_path``."""

    def __init__(
        self, argv: Sequence[str], *, env: Mapping[str, str], cwd: Path, log_path: Path
    ) -> None:
        self.argv = list(argv)
        self.log_path = log_path
        self._log: IO[bytes] = open(log_path, 'wb')
        self.proc = subprocess.Popen(
            self.argv,
            env=dict(env),
            cwd=str(cwd),
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )

    def log_text(self) -> str:
        """Everything the node printed so far (stdout and stderr)."""
        self._log.flush()
        return self.log_path.read_text(encoding='utf-8', errors='replace')

    def stop(self, sig: int = signal.SIGINT, timeout: float = STOP_TIMEOUT_S) -> int:
        """Send ``sig``, wait up to ``timeout`` s, kill if still running; return the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def close(self) -> None:
        """Stop the process (SIGINT, then kill) and close the log file."""
        try:
            self.stop()
        finally:
            self._log.close()


StartNode = Callable[..., NodeProcess]


def node_env(
    extra: Mapping[str, str] | None = None, *, pythonpath: Sequence[Path] = (REPO_ROOT,)
) -> dict[str, str]:
    """
    Environment for a node subprocess.

    This process's env (DDS settings included), ``pythonpath`` in front of ``PYTHONPATH``,
    unbuffered output, plus ``extra``.
    """
    env = dict(os.environ)
    parts = [str(p) for p in pythonpath]
    if env.get('PYTHONPATH'):
        parts.append(env['PYTHONPATH'])
    env['PYTHONPATH'] = os.pathsep.join(parts)
    env['PYTHONUNBUFFERED'] = '1'
    if extra:
        env.update(extra)
    return env


@pytest.fixture
def start_node(tmp_path: Path) -> Iterator[StartNode]:
    """
    Return a factory that starts nodes as subprocesses.

    Called as ``start_node(target, params_file=None, extra_args=(), env=None)``.

    ``target`` is a module name (run as ``sys.executable -m target``) or a full argv
    sequence (an executable and its arguments). ``params_file`` adds
    ``--ros-args --params-file <file>``; ``extra_args`` are appended after it (put
    ``-p name:=value`` items there, after ``--ros-args``). Every started node is
    stopped at teardown: SIGINT, 10 s grace, then SIGKILL.
    """
    started: list[NodeProcess] = []

    def _start(
        target: str | Sequence[str],
        *,
        params_file: Path | str | None = None,
        extra_args: Sequence[str] = (),
        env: Mapping[str, str] | None = None,
        cwd: Path = REPO_ROOT,
    ) -> NodeProcess:
        if isinstance(target, str):
            argv = [sys.executable, '-m', target]
            name = target.rsplit('.', 1)[-1]
        else:
            argv = [str(a) for a in target]
            name = Path(argv[0]).name
        ros_args = list(extra_args)
        if params_file is not None:
            pf = ['--params-file', str(params_file)]
            if '--ros-args' in ros_args:
                at = ros_args.index('--ros-args') + 1
                ros_args[at:at] = pf
            else:
                ros_args = ['--ros-args', *pf, *ros_args]
        log_path = tmp_path / f'{name}_{len(started)}.log'
        node = NodeProcess([*argv, *ros_args], env=node_env(env), cwd=cwd, log_path=log_path)
        started.append(node)
        return node

    try:
        yield _start
    finally:
        for node in reversed(started):
            node.close()


def assert_exit_2_naming_the_key(
    procs: Sequence[tuple[str, str, NodeProcess]], timeout_s: float = 60.0
) -> None:
    """
    Each ``(override, key, process)`` must stop with exit code 2 and one FATAL line naming ``key``.

    (a bad configuration), without a traceback; the processes are closed afterwards.
    """
    try:
        deadline = time.monotonic() + timeout_s
        for override, key, proc in procs:
            code = proc.proc.wait(timeout=max(deadline - time.monotonic(), 1.0))
            text = proc.log_text()
            assert code == 2, (override[:40], code, text)
            assert 'FATAL' in text and key in text and 'Traceback' not in text, text
    finally:
        for _, _, proc in procs:
            proc.close()
