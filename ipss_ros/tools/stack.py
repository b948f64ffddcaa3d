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
Start and stop the package's nodes as subprocesses (the part of ``ros2 launch`` we need).

There is no ``launch`` package on these machines, so the demo, the integration tests and the
benchmarks start nodes through :class:`Stack`: each node is ``python -m ipss_ros.nodes.<name>
--ros-args --params-file <qsat.yaml> ...`` with its output in a log file, and :meth:`Stack.stop`
sends SIGINT to every node. A node still running after the timeout gets SIGABRT: the nodes run with
``PYTHONFAULTHANDLER=1``, so the Python traceback of each of its threads (where it hangs) lands in
its log; SIGKILL follows if even that does not end it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path
import signal
import subprocess
import sys
from types import TracebackType

from ipss_ros.params.files import DEFAULT_PARAMS

#: The source tree's ``config/qsat.yaml``.


def local_dds_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment with DDS kept on this machine (LOCALHOST discovery, a domain id set)."""
    env = dict(os.environ if base is None else base)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
    env['PYTHONUNBUFFERED'] = '1'
    env['PYTHONFAULTHANDLER'] = (
        '1'  # fatal signals (SIGABRT from Stack.stop) print the Python tracebacks
    )
    root = str(Path(__file__).resolve().parents[2])
    env['PYTHONPATH'] = os.pathsep.join([root, *filter(None, [env.get('PYTHONPATH')])])
    return env


@dataclass
class NodeHandle:
    """One running node process."""

    name: str
    proc: subprocess.Popen[bytes]
    log_path: Path

    def log_text(self) -> str:
        """Everything the node printed so far."""
        return self.log_path.read_text(encoding='utf-8', errors='replace')


@dataclass
class Stack:
    """
    A set of node processes sharing one environment and one log directory.

    :param log_dir: where ``<node>.log`` files go.
    :param params_file: the ``--params-file`` of every node.
    """

    log_dir: Path
    params_file: Path = DEFAULT_PARAMS
    env: dict[str, str] = field(default_factory=local_dds_env)
    nodes: list[NodeHandle] = field(default_factory=list)

    def start(self, node: str, *overrides: str, use_sim_time: bool = False) -> NodeHandle:
        """Start ``ipss_ros.nodes.<node>``; ``overrides`` are ``key:=value`` for that node."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f'{node}.log'
        args = [
            sys.executable,
            '-m',
            f'ipss_ros.nodes.{node}',
            '--ros-args',
            '--params-file',
            str(self.params_file),
        ]
        # node-qualified (the stack runs in the root namespace); a plain -p would do as well: it
        # joins the /** block, which config/qsat.yaml puts after the node blocks
        for o in (*overrides, f"use_sim_time:={'true' if use_sim_time else 'false'}"):
            args += ['-p', f'{node}:{o}']
        with open(log_path, 'wb') as log:
            proc = subprocess.Popen(
                args, env=self.env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT
            )
        handle = NodeHandle(node, proc, log_path)
        self.nodes.append(handle)
        return handle

    def failed(self) -> list[NodeHandle]:
        """Nodes that have exited with a non-zero code."""
        return [n for n in self.nodes if n.proc.poll() not in (None, 0)]

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        """
        SIGINT every running node, wait.

        SIGABRT (traceback to the log), then SIGKILL, for stragglers; returns exit codes by node.
        """
        for n in self.nodes:
            if n.proc.poll() is None:
                n.proc.send_signal(signal.SIGINT)
        codes = {}
        for n in self.nodes:
            try:
                codes[n.name] = n.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                n.proc.send_signal(signal.SIGABRT)
                try:
                    codes[n.name] = n.proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    n.proc.kill()
                    codes[n.name] = n.proc.wait()
        return codes

    def __enter__(self) -> 'Stack':
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
