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
rclpy utilities shared by every ``ipss_ros`` node.

* stamps: :func:`stamp_to_ns` / :func:`ns_to_stamp` (``builtin_interfaces/Time`` ↔ integer ns);
* parameters: :class:`ParamSpec` rows and :func:`declare_parameter_table`, so each node keeps
  ONE table of (name, default or type, description with unit, range, read_only) and rclpy
  enforces the ranges itself;
* QoS: :func:`sensor_input_qos` (a best-effort subscription matches reliable *and*
  best-effort publishers) and :data:`OUTPUT_QOS_DEPTH`;
* diagnostics: :func:`diagnostic_status` builds a ``diagnostic_msgs/DiagnosticStatus``;
* :func:`run`: the Jazzy ``main()`` (spin; ``KeyboardInterrupt`` / ``ExternalShutdownException``
  → exit 0; ``destroy_node`` + ``try_shutdown``), so SIGINT and SIGTERM exit 0 and a bad
  configuration exits with :data:`EXIT_CONFIG_ERROR` after one fatal log line naming the key;
  :func:`spin_waking` is its default spin.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import math
import signal
import sys
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from ipss_ros.core.errors import ConfigError
from ipss_ros.nodes import die_by_signal, restore_default_signals
from ipss_ros.params.requests import requested_values
from ipss_ros.params.spec import ParamSpec
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

NS_PER_S = 1_000_000_000

#: Exit code of a node that refused to start because of its configuration.
EXIT_CONFIG_ERROR = 2

#: Queue depth of the nodes' output publishers (reliable, KEEP_LAST).
OUTPUT_QOS_DEPTH = 10


# --- stamps ----------------------------------------------------------------------------------


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` → integer nanoseconds since the epoch."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def ns_to_stamp(stamp_ns: int) -> Time:
    """
    Integer nanoseconds since the epoch → ``builtin_interfaces/Time``.

    (floor division, so negative stamps keep ``0 <= nanosec < 1e9``).
    """
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


# --- parameters ------------------------------------------------------------------------------


#: The arguments :func:`run` gave ``rclpy.init`` (None: ``sys.argv``, as rclpy takes them).
_init_args: list[str] | None = None


def declare_parameter_table(node: Node, table: Sequence[ParamSpec]) -> dict[str, Any]:
    """
    Declare every row of ``table`` on ``node`` and return ``{name: value}``.

    Values come from the parameter overrides (``--params-file``, ``-p``) or the row's
    default. A parameter declared by type and left unset has the value ``None``.

    Then what the user asked for is checked against what the node got
    (:func:`check_requests`), and every ``*frame_id`` must be a non-empty string.

    :raises rclpy.exceptions.ParameterException: a value has the wrong type or is out of
        its range (rclpy's own check); :func:`run` turns it into a fatal log line.
    :raises ConfigError: a requested value that is not applied, or an empty frame id.
    """
    values: dict[str, Any] = {}
    for spec in table:
        node.declare_parameter(spec.name, spec.default, spec.descriptor())
        try:
            values[spec.name] = node.get_parameter(spec.name).value
        except ParameterUninitializedException:
            values[spec.name] = None
    check_requests(node, table, values, sys.argv if _init_args is None else _init_args)
    for name, value in values.items():
        if name.endswith('frame_id') and not (isinstance(value, str) and value.strip()):
            raise ConfigError(name, f'must be a non-empty frame name, got {value!r}')
    return values


def _same(a: Any, b: Any) -> bool:
    """Parameter values equal, type-aware (True is not 1; [] and NOT_SET (None) are the same)."""
    if a in ([], None) and b in ([], None):
        return True
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return isinstance(a, bool) and isinstance(b, bool) and a == b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and type(a) is type(b):
        return a == b
    return type(a) is type(b) and a == b


def check_requests(
    node: Node, table: Sequence[ParamSpec], values: Mapping[str, Any], args: Sequence[str]
) -> None:
    """
    Refuse to start unless every value the user gave ``node`` is the value it runs with.

    The values are every ``-p`` / ``--params-file`` value for a row of ``table``.

    The requests are read from ``args`` (:mod:`ipss_ros.params.requests`, rcl's precedence:
    node keys in the order they first appear, a later value under a key replacing an earlier
    one, the last matching key winning) and compared with ``values``, the
    parameters as declared from rcl's overrides. rcl drops a later value whose type differs
    from an earlier one's (``-p ipss_driver:min_current_a:=abc`` after a file giving 0.0125,
    ``seed: abc`` in a second file): that is a :class:`ConfigError` naming the key and both
    values. A later request that loses to one under a key placed after its own (a plain
    ``-p method:=eq8``, which joins ``/**``, after a file whose ``ipss_driver`` block follows its
    ``/**``) is a warning naming both values.

    :raises ConfigError: a requested value is not the one the node runs with.
    """
    requests = requested_values(args, node.get_fully_qualified_name())
    for spec in table:
        if spec.name not in requests:
            continue
        winner, all_requests = requests[spec.name]
        actual = values.get(spec.name)
        if not _same(winner.value, actual):
            raise ConfigError(
                spec.name,
                f'{winner.source} asks for {winner.value!r}, but the node would run with '
                f'{actual!r} (rcl keeps an earlier value when a later one has another type; '
                f'expected {spec.type.name.lower()})',
            )
        for r in all_requests:
            if r.order > winner.order and not _same(r.value, actual):
                hint = (
                    f'; to override it, qualify the name: -p {node.get_name()}:{spec.name}:=...'
                    if r.wildcard
                    else ''
                )
                node.get_logger().warning(
                    f'parameter {spec.name!r}: {r.source} asks for {r.value!r}, but '
                    f'{winner.source} takes precedence: running with {actual!r}{hint}'
                )


# --- QoS -------------------------------------------------------------------------------------


def sensor_input_qos(depth: int = 50) -> QoSProfile:
    """
    Subscription QoS for sensor input: BEST_EFFORT, KEEP_LAST ``depth``, VOLATILE.

    A best-effort reader matches both reliable and best-effort writers (a reliable
    reader would not match a best-effort writer). The queue absorbs scheduler stalls.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


# --- diagnostics -----------------------------------------------------------------------------


def _format_value(value: object) -> str:
    """
    Format a KeyValue.

    ``true``/``false`` for bools, ``%.6g`` for floats (``nan`` if unknown).
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return 'nan' if math.isnan(value) else f'{value:.6g}'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_format_value(v) for v in value) + ']'
    return str(value)


def diagnostic_status(
    *, name: str, hardware_id: str, level: bytes, message: str, values: Mapping[str, object]
) -> DiagnosticStatus:
    """
    Return a ``DiagnosticStatus`` with ``values`` as KeyValue pairs, in the mapping's order.

    :param level: ``DiagnosticStatus.OK``, ``WARN``, ``ERROR`` or ``STALE``.
    """
    return DiagnosticStatus(
        level=level,
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=k, value=_format_value(v)) for k, v in values.items()],
    )


# --- main ------------------------------------------------------------------------------------

#: :func:`spin_waking` returns to Python at least this often [s, wall time].
SPIN_WAKE_S = 0.5


def spin_waking(node: Node) -> None:
    """
    Spin ``node`` as ``rclpy.spin`` does, waking at least every :data:`SPIN_WAKE_S`.

    A no-op steady-clock timer wakes the wait.

    On SIGINT rclpy's handler triggers a guard condition to wake the executor's ``rcl_wait``,
    and the ``KeyboardInterrupt`` is raised once Python runs again. rmw_fastrtps 8.4.3 (the
    newest Jazzy wheel) can lose a guard-condition trigger inside ``rmw_wait``
    (ros2/rmw_fastrtps#895, fixed upstream later); an idle node then waits for ever with the
    interrupt pending (seen here: a driver that did not exit after SIGINT, about one stop in
    ten in the stack test). The timer bounds that to :data:`SPIN_WAKE_S`. (A timeout on each
    ``spin_once`` would do the same but builds a timer per callback: +0.25 ms latency.)
    """
    node.create_timer(
        SPIN_WAKE_S, lambda: None, clock=Clock(clock_type=ClockType.STEADY_TIME)
    )  # destroyed with the node
    rclpy.spin(node)


def run(
    node_factory: Callable[[], Node],
    *,
    name: str,
    args: Sequence[str] | None = None,
    spin: Callable[[Node], None] | None = None,
    fatal_errors: tuple[type[Exception], ...] = (),
) -> int:
    """
    Initialise rclpy, build the node, spin until shut down; return the exit code.

    The Jazzy pattern: ``KeyboardInterrupt`` (SIGINT before rclpy's handler is active) and
    ``ExternalShutdownException`` (rclpy's SIGINT/SIGTERM handler shut the context down)
    both end the spin normally, so the process exits 0. A :class:`ConfigError` or an
    rclpy parameter error raised while the node is built is logged once as FATAL on the
    logger ``name`` (no traceback) and gives :data:`EXIT_CONFIG_ERROR`.

    A signal can also land while a callback is inside an rcl call (publish, graph query),
    which then raises ``RCLError`` because the context is gone; that too exits 0 (an
    ``RCLError`` while the context is still valid propagates).

    ``node.destroy_node()`` runs in the ``finally`` of every path, so a node that owns a
    resource (e.g. an open bag) releases it by overriding ``destroy_node``.

    :param spin: runs the node until it is done (returning = exit 0); default :func:`spin_waking`.
        A node with its own pacing loop (e.g. a bag player) passes one.
    :param fatal_errors: further exception types (e.g. bad input data) that, raised while the
        node is built or spun, end it like a :class:`ConfigError`: one FATAL line ``str(err)``
        and :data:`EXIT_CONFIG_ERROR`.

    Use as ``sys.exit(run(MyNode, name='my_node'))``.
    """
    # from here rclpy handles SIGINT/SIGTERM (until now the quiet exit of ipss_ros.nodes)
    restore_default_signals()
    global _init_args
    _init_args = None if args is None else list(args)
    try:
        rclpy.init(args=None if args is None else list(args))
    except (
        KeyboardInterrupt
    ):  # a SIGINT before rclpy's handler is in place: quiet, with the signal's status
        die_by_signal(signal.SIGINT)
        return 128 + signal.SIGINT  # not reached
    except _rclpy.RCLError as err:  # e.g. a params file rcl cannot parse
        rclpy.logging.get_logger(name).fatal(f'invalid configuration: {err}')
        return EXIT_CONFIG_ERROR
    node: Node | None = None
    try:
        node = node_factory()
        (spin or spin_waking)(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as err:
        rclpy.logging.get_logger(name).fatal(
            f'invalid configuration: parameter {err.key!r}: {err.why}'
        )
        return EXIT_CONFIG_ERROR
    except ParameterException as err:
        rclpy.logging.get_logger(name).fatal(f'invalid configuration: {err}')
        return EXIT_CONFIG_ERROR
    except fatal_errors as err:
        rclpy.logging.get_logger(name).fatal(str(err))
        return EXIT_CONFIG_ERROR
    except _rclpy.RCLError:
        # rclpy's signal handler shuts the context down from another thread; an rcl call that
        # was in progress (a publish, a graph query) then fails: still a normal shutdown.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
