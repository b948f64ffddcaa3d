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
Integration tests of the ``ipss_driver`` node (the launch_testing pattern without launch_testing).

The driver runs as a subprocess with ``config/qsat.yaml`` (started once for the module); a
test-side rclpy node on a private ``Context`` publishes ``ipss/raw`` frames from the seeded
truth generator (``test/truth.py``: the core cell model, per-cell temperatures −25…60 °C,
5 mV noise) and checks ``ipss/sun_vector``, ``ipss/sun_quality`` and ``/diagnostics``.
Every wait is for a condition (matching, a message), never a fixed sleep; the one timed
loop paces the 10 Hz frames of the diagnostics-ERROR check. A second driver (renamed, on
``dis/…`` topics) checks a ``-p disabled_cells`` override, the ERROR level and SIGTERM;
bad configurations are started in parallel and must exit 2 naming the key.

Accuracy bound: the angle between the published vector and the truth must be at most
5 × the Cramér–Rao RMS bound of that sample, computed in the test from the forward model
(``truth.crlb_direction_cov_rad2``, nothing of the estimator reused). The RMS bound is the
√trace of the 2-D tangent-plane covariance, so even if all the variance lay on one axis an
efficient estimator exceeds 5× it with probability 6e-7 (|N(0, 1)| > 5); noise is seeded, so
the test is deterministic anyway. The reported 1σ (``sun_quality.z``) must agree with the
same bound within −30 %/+40 % (it is evaluated at the estimate instead of the truth, and
cells near ``min_current_a`` may enter or leave the fit).
"""

from __future__ import annotations

import array
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
import math
from pathlib import Path
import signal
import sys
import time
from typing import Any

from conftest import assert_exit_2_naming_the_key, node_env, NodeProcess, REPO_ROOT, spin_until
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from ipss_ros.core.sun.cell_model import photocurrent_a
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import ListParameters, SetParameters
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import BatteryState
from std_msgs.msg import String
from truth import (
    angular_error_rad,
    cell_params,
    crlb_direction_cov_rad2,
    crlb_rms_rad,
    driver_parameters,
    make_truth,
)
import yaml

CONFIG = REPO_ROOT / 'config' / 'qsat.yaml'
PARAMS = driver_parameters(CONFIG)
CELLS = cell_params(PARAMS)
N_CELLS = 16
NOISE_V = 0.005  # Table 2: 5 mV, the value of voltage_noise_v in qsat.yaml
SIGMA_I_A = NOISE_V / PARAMS['sense_resistance_ohm']
MIN_CURRENT_A = PARAMS['min_current_a']
DIAG_NAME = 'ipss_driver: sun vector'
#: Discovery can take about 3 s; everything else answers within a diagnostics period or two.
MATCH_TIMEOUT_S = 15.0
MSG_TIMEOUT_S = 10.0
EXIT_TIMEOUT_S = 20.0
#: Parameters rclpy declares on every node by itself.
RCLPY_BUILTIN_PARAMS = {'use_sim_time', 'start_type_description_service'}
T0_NS = 1_700_000_000 * 1_000_000_000
STAMP_STEP_NS = 10_000_000


# --- test-side plumbing ------------------------------------------------------------------


@dataclass
class Endpoint:
    """Publishers/subscriptions of the test node for one driver (topics under ``prefix``)."""

    node: Any
    prefix: str = ''
    diag_name: str = (
        DIAG_NAME  # the driver names its status after itself: '<node name>: sun vector'
    )
    sun: dict[int, list[Vector3Stamped]] = field(default_factory=lambda: defaultdict(list))
    quality: dict[int, list[Vector3Stamped]] = field(default_factory=lambda: defaultdict(list))
    diags: list[dict[str, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        p = self.prefix
        self.raw_pub = self.node.create_publisher(
            BatteryState,
            p + 'ipss/raw',
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
        )
        self.raw_pub_be = self.node.create_publisher(
            BatteryState,
            p + 'ipss/raw',
            QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT),
        )
        self.subs = [
            self.node.create_subscription(
                Vector3Stamped, p + 'ipss/sun_vector', lambda m: self.sun[_ns(m)].append(m), 100
            ),
            self.node.create_subscription(
                Vector3Stamped,
                p + 'ipss/sun_quality',
                lambda m: self.quality[_ns(m)].append(m),
                100,
            ),
            self.node.create_subscription(
                DiagnosticArray,
                '/' + p + 'diagnostics' if p else '/diagnostics',
                self._on_diag,
                10,
            ),
        ]

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == self.diag_name:
                d = {kv.key: kv.value for kv in status.values}
                d['_level'] = str(status.level[0])
                d['_message'] = status.message
                d['_hardware_id'] = status.hardware_id
                self.diags.append(d)

    def matched(self) -> bool:
        return (
            self.raw_pub.get_subscription_count() > 0
            and self.raw_pub_be.get_subscription_count() > 0
            and all(s.get_publisher_count() > 0 for s in self.subs)
        )


@dataclass
class Rig:
    """The running driver plus the test node talking to it."""

    proc: NodeProcess
    node: Any
    executor: Any
    main: Endpoint
    last_stamp_ns: int = T0_NS

    def spin_until(self, cond: Callable[[], object], timeout: float = MSG_TIMEOUT_S) -> bool:
        return spin_until(self.executor, cond, timeout)

    def next_stamp(self) -> int:
        self.last_stamp_ns += STAMP_STEP_NS
        return self.last_stamp_ns

    def wait_diag(
        self, ep: Endpoint, pred: Callable[[dict[str, str]], bool], timeout: float = MSG_TIMEOUT_S
    ) -> dict[str, str]:
        """First diagnostics status (arriving from now on) that satisfies ``pred``."""
        start = len(ep.diags)
        found: list[dict[str, str]] = []

        def cond() -> bool:
            found[:] = [d for d in ep.diags[start:] if pred(d)]
            return bool(found)

        assert self.spin_until(
            cond, timeout
        ), f'no matching diagnostics; last: {ep.diags[-1] if ep.diags else None}'
        return found[0]

    def prime(self, ep: Endpoint) -> int:
        """
        Send good frames every 0.1 s until one is answered; returns the number sent.

        Our writer may see the driver's reader before the reader sees our writer; a
        best-effort reader drops what it receives in that window.
        """
        truth = make_truth(CELLS, n=100, seed=1, noise_v=NOISE_V)
        for i in range(100):
            stamp = self.next_stamp()
            ep.raw_pub.publish(frame(truth.voltage_v[i], truth.temp_c[i], stamp))
            if self.spin_until(lambda: ep.sun[stamp], 0.1):
                return i + 1
        raise AssertionError('driver never answered')


def _ns(msg: Any) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def frame(voltage_v: Sequence[float], temp_c: Sequence[float], stamp_ns: int) -> BatteryState:
    msg = BatteryState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.cell_voltage = array.array('f', [float(v) for v in voltage_v])
    msg.cell_temperature = array.array('f', [float(t) for t in temp_c])
    return msg


def publish(
    rig: Rig,
    ep: Endpoint,
    voltage_v: Sequence[float],
    temp_c: Sequence[float],
    stamp_ns: int,
    *,
    best_effort: bool = False,
) -> None:
    (ep.raw_pub_be if best_effort else ep.raw_pub).publish(frame(voltage_v, temp_c, stamp_ns))
    rig.executor.spin_once(timeout_sec=0.002)  # paces the sender and drains the replies


def vec(msg: Vector3Stamped) -> np.ndarray:
    return np.array([msg.vector.x, msg.vector.y, msg.vector.z])


#: The rig's driver runs with albedo culling off (-p ipss_driver:albedo_cull_angle_deg:=0.0):
#: its truth frames come from sun directions all over the sphere, including near nadir, where
#: an Earth-pointing satellite is never sunlit. Culling itself is tested separately below.
NO_CULL = 'albedo_cull_angle_deg:=0.0'


def crlb_rad(sun_b: np.ndarray, temp_c: np.ndarray, enabled: np.ndarray | None = None) -> float:
    cov = crlb_direction_cov_rad2(
        CELLS,
        sun_b=sun_b[None, :],
        temp_c=temp_c[None, :],
        noise_v=NOISE_V,
        min_current_a=MIN_CURRENT_A,
        estimate_irradiance=PARAMS['estimate_irradiance'],
        enabled=enabled,
    )
    return float(crlb_rms_rad(cov)[0])


def check_output(
    ep: Endpoint,
    stamp_ns: int,
    sun_b: np.ndarray,
    temp_c: np.ndarray,
    *,
    enabled: np.ndarray | None = None,
) -> tuple[float, float, float]:
    """
    Assert on the one sun vector + quality for ``stamp_ns``.

    Returns (error, reported σ, CRLB) [rad].
    """
    assert len(ep.sun[stamp_ns]) == 1 and len(ep.quality[stamp_ns]) == 1
    sun, quality = ep.sun[stamp_ns][0], ep.quality[stamp_ns][0]
    v = vec(sun)
    assert np.all(np.isfinite(v)) and abs(np.linalg.norm(v) - 1.0) < 1e-9
    assert (
        sun.header.frame_id == PARAMS['frame_id'] and quality.header.frame_id == PARAMS['frame_id']
    )
    assert quality.header.stamp == sun.header.stamp
    err = float(angular_error_rad(v, sun_b))
    bound = crlb_rad(sun_b, temp_c, enabled)
    assert (
        err <= 5.0 * bound
    ), f'error {math.degrees(err):.3f} deg > 5 x CRLB {math.degrees(bound):.3f} deg'
    cells_used, residual_a, sigma_rad = quality.vector.x, quality.vector.y, quality.vector.z
    assert cells_used == int(cells_used) and 3 <= cells_used <= N_CELLS
    # cells surely above / surely below the current threshold (4σ of the current noise away)
    true_i = photocurrent_a(CELLS, cos_incidence=CELLS.normals_b @ sun_b, temp_c=temp_c)
    on = true_i >= MIN_CURRENT_A + 4 * SIGMA_I_A
    maybe = true_i >= MIN_CURRENT_A - 4 * SIGMA_I_A
    if enabled is not None:
        on &= enabled
        maybe &= enabled
    assert on.sum() <= cells_used <= maybe.sum()
    # RMS post-fit residual of n cells and 3 parameters: E = σ_I √((n−3)/n) < σ_I; 2.5 σ_I is
    # beyond any χ² tail of ≤ 13 degrees of freedom that matters here.
    assert 0.0 < residual_a < 2.5 * SIGMA_I_A
    # the reported σ is a-posteriori: the information-matrix σ times √max(1, χ²/dof) of the
    # residuals; with 1–4 degrees of freedom that factor stays below 3 (√ of χ²₁'s 99.7 % point)
    assert 0.7 * bound <= sigma_rad <= 3.0 * bound, f'reported sigma {sigma_rad} vs CRLB {bound}'
    return err, sigma_rad, bound


@pytest.fixture(scope='module')
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    log = tmp_path_factory.mktemp('driver') / 'ipss_driver.log'
    proc = NodeProcess(
        [
            sys.executable,
            '-m',
            'ipss_ros.nodes.ipss_driver',
            '--ros-args',
            '--params-file',
            str(CONFIG),
            '-p',
            'ipss_driver:' + NO_CULL,
        ],
        env=node_env(),
        cwd=REPO_ROOT,
        log_path=log,
    )
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('test_ipss_driver_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        rig = Rig(proc=proc, node=node, executor=executor, main=Endpoint(node))
        assert rig.spin_until(
            rig.main.matched, MATCH_TIMEOUT_S
        ), f'driver did not come up:\n{proc.log_text()}'
        yield rig
    finally:
        proc.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def counters(d: dict[str, str]) -> dict[str, int]:
    return {
        k: int(v)
        for k, v in d.items()
        if k.startswith(('drop.', 'masked.')) or k in ('samples_in', 'published')
    }


# --- tests (file order matters: the first runs before any frame, the last stops the driver) ---


def test_waiting_for_first_frame(rig: Rig) -> None:
    d = rig.wait_diag(rig.main, lambda d: True)
    assert d['samples_in'] == '0' and d['published'] == '0'
    assert 'waiting for ipss/raw' in d['_message'] and d['_level'] == str(DiagnosticStatus.WARN[0])
    assert (
        d['_hardware_id'] == 'ipss' and d['method'] == PARAMS['method'] and d['eclipse'] == 'false'
    )
    assert d['disabled_cells'] == '[]' and d['averaging_window'] == str(PARAMS['averaging_window'])


def test_declared_parameters_equal_yaml_and_are_read_only(rig: Rig) -> None:
    lister = rig.node.create_client(ListParameters, '/ipss_driver/list_parameters')
    setter = rig.node.create_client(SetParameters, '/ipss_driver/set_parameters')
    assert rig.spin_until(
        lambda: lister.service_is_ready() and setter.service_is_ready(), MATCH_TIMEOUT_S
    )
    fut = lister.call_async(ListParameters.Request())
    assert rig.spin_until(fut.done)
    assert set(fut.result().result.names) - RCLPY_BUILTIN_PARAMS == set(PARAMS)
    change = ParameterMsg(
        name='min_current_a',
        value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=0.02),
    )
    fut = setter.call_async(SetParameters.Request(parameters=[change]))
    assert rig.spin_until(fut.done)
    result = fut.result().results[0]
    assert not result.successful and 'read-only' in result.reason


def test_truth_frames_accuracy_stamp_and_quality(rig: Rig) -> None:
    truth = make_truth(CELLS, n=40, seed=20221, noise_v=NOISE_V)
    stamps = []
    for i in range(40):
        stamp = rig.next_stamp() + 123_457  # a stamp with a non-round nanosecond part
        rig.last_stamp_ns = stamp
        stamps.append(stamp)
        publish(rig, rig.main, truth.voltage_v[i], truth.temp_c[i], stamp)
    assert rig.spin_until(
        lambda: all(rig.main.sun[s] and rig.main.quality[s] for s in stamps)
    ), f'{sum(bool(rig.main.sun[s]) for s in stamps)}/40 sun vectors'
    errs, sigmas = [], []
    for i, stamp in enumerate(stamps):
        msg = rig.main.sun[stamp][0]
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(
            stamp, 1_000_000_000
        )  # copied exactly
        err, sigma, _ = check_output(rig.main, stamp, truth.sun_b[i], truth.temp_c[i])
        errs.append(err)
        sigmas.append(sigma)
    # The reported σ is an honest 1σ: the RMS error over 40 samples (χ² of ~80 degrees of
    # freedom, ±35 % at 3σ) is within a factor 0.6…1.5 of the RMS reported σ.
    ratio = math.sqrt(np.mean(np.square(errs))) / math.sqrt(np.mean(np.square(sigmas)))
    assert 0.6 <= ratio <= 1.5, ratio
    d = rig.wait_diag(rig.main, lambda d: int(d['samples_in']) == 40)
    assert int(d['published']) == 40 and d['_level'] == str(DiagnosticStatus.OK[0]), d
    last_q = rig.main.quality[stamps[-1]][0].vector
    assert int(d['cells_used']) == int(last_q.x)
    assert math.isclose(float(d['sigma_deg']), math.degrees(last_q.z), rel_tol=1e-5)
    assert math.isclose(float(d['residual_a']), last_q.y, rel_tol=1e-5)
    assert float(d['callback_mean_us']) > 0.0


def test_eclipse_frame(rig: Rig) -> None:
    before = counters(rig.wait_diag(rig.main, lambda d: True))
    stamp = rig.next_stamp()
    publish(rig, rig.main, [0.0] * N_CELLS, [0.0] * N_CELLS, stamp)  # the all-zero frame
    d = rig.wait_diag(rig.main, lambda d: int(d['samples_in']) == before['samples_in'] + 1)
    assert (
        d['eclipse'] == 'true'
        and 'eclipse' in d['_message']
        and d['_level'] == str(DiagnosticStatus.WARN[0])
    )
    assert (
        int(d['drop.eclipse']) == before['drop.eclipse'] + 1
        and int(d['published']) == before['published']
    )
    assert not rig.main.sun[stamp]
    truth = make_truth(CELLS, n=1, seed=7, noise_v=NOISE_V)
    good = rig.next_stamp()
    publish(rig, rig.main, truth.voltage_v[0], truth.temp_c[0], good)
    assert rig.spin_until(lambda: rig.main.sun[good] and rig.main.quality[good])
    check_output(rig.main, good, truth.sun_b[0], truth.temp_c[0])
    d = rig.wait_diag(rig.main, lambda d: int(d['samples_in']) == before['samples_in'] + 2)
    assert d['eclipse'] == 'false'


def test_queued_frames_are_all_answered_in_order(rig: Rig) -> None:
    # 45 frames at once (below the input queue depth of 50, above the 20 one callback takes):
    # the driver works off the queue and answers every frame once, in stamp order
    before = counters(rig.wait_diag(rig.main, lambda d: True))
    truth = make_truth(CELLS, n=45, seed=515, noise_v=NOISE_V)
    stamps = [rig.next_stamp() for _ in range(45)]
    for i, stamp in enumerate(stamps):
        rig.main.raw_pub.publish(frame(truth.voltage_v[i], truth.temp_c[i], stamp))
    assert rig.spin_until(
        lambda: all(rig.main.sun[s] and rig.main.quality[s] for s in stamps)
    ), f'{sum(bool(rig.main.sun[s]) for s in stamps)}/45 sun vectors'
    wanted = set(stamps)
    assert [s for s in rig.main.sun if s in wanted] == stamps
    assert all(len(rig.main.sun[s]) == 1 and len(rig.main.quality[s]) == 1 for s in stamps)
    for i, stamp in enumerate(stamps):
        check_output(rig.main, stamp, truth.sun_b[i], truth.temp_c[i])
    d = rig.wait_diag(rig.main, lambda d: int(d['samples_in']) == before['samples_in'] + 45)
    assert int(d['published']) == before['published'] + 45


def test_bad_inputs_are_counted_and_never_published(rig: Rig) -> None:
    rng = np.random.default_rng(99)
    truth = make_truth(CELLS, n=40, seed=4242, noise_v=NOISE_V)
    k = 0

    def good() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nonlocal k
        k += 1
        return truth.voltage_v[k].copy(), truth.temp_c[k].copy(), truth.sun_b[k]

    def lit_cell(v: np.ndarray) -> int:
        return int(np.argmax(v))

    def dark_cell(v: np.ndarray) -> int:
        return int(np.argmin(v))

    before = counters(rig.wait_diag(rig.main, lambda d: True))
    expected: dict[str, int] = defaultdict(int)
    dont_care: set[str] = set()
    n_sent = 0
    # (name, make(voltage, temp) -> (voltage, temp, stamp or None = fresh), expected counter bumps,
    # output?)
    cases: list[
        tuple[
            str,
            Callable[[np.ndarray, np.ndarray], tuple[Any, Any, int | None]],
            dict[str, int],
            bool,
        ]
    ] = [
        ('15 voltages', lambda v, t: (v[:15], t, None), {'drop.bad_voltage_length': 1}, False),
        (
            '17 voltages',
            lambda v, t: (np.append(v, 0.1), t, None),
            {'drop.bad_voltage_length': 1},
            False,
        ),
        (
            '15 temperatures',
            lambda v, t: (v, t[:15], None),
            {'drop.bad_temperature_length': 1},
            False,
        ),
        (
            'missing temperatures',
            lambda v, t: (v, [], None),
            {'drop.bad_temperature_length': 1},
            False,
        ),
        (
            'NaN voltage on the brightest cell',
            lambda v, t: (_set(v, lit_cell(v), math.nan), t, None),
            {'masked.nonfinite_voltage': 1},
            True,
        ),
        (
            '+Inf voltage',
            lambda v, t: (_set(v, lit_cell(v), math.inf), t, None),
            {'masked.nonfinite_voltage': 1},
            True,
        ),
        (
            '-Inf voltage',
            lambda v, t: (_set(v, dark_cell(v), -math.inf), t, None),
            {'masked.nonfinite_voltage': 1},
            True,
        ),
        (
            'negative voltage beyond noise',
            lambda v, t: (_set(v, lit_cell(v), -0.1), t, None),
            {'masked.negative_voltage': 1},
            True,
        ),
        (
            'saturated 3.3 V on a dark cell',
            lambda v, t: (_set(v, dark_cell(v), 3.3), t, None),
            {'masked.voltage_out_of_range': 1},
            True,
        ),
        (
            'NaN temperature',
            lambda v, t: (v, _set(t, lit_cell(v), math.nan), None),
            {'masked.nonfinite_temperature': 1},
            True,
        ),
        (
            'impossible temperature',
            lambda v, t: (v, _set(t, lit_cell(v), 1000.0), None),
            {'masked.temperature_out_of_range': 1},
            True,
        ),
        (
            'all temperatures NaN',
            lambda v, t: (v, np.full(N_CELLS, math.nan), None),
            {'masked.nonfinite_temperature': N_CELLS, 'drop.no_usable_cells': 1},
            False,
        ),
        (
            'all voltages NaN',
            lambda v, t: (np.full(N_CELLS, math.nan), t, None),
            {'masked.nonfinite_voltage': N_CELLS, 'drop.no_usable_cells': 1},
            False,
        ),
        (
            'all saturated (garbage words)',
            lambda v, t: (np.full(N_CELLS, 3.3), t, None),
            {'masked.voltage_out_of_range': N_CELLS, 'drop.no_usable_cells': 1},
            False,
        ),
        (
            'random garbage words',
            lambda v, t: (rng.uniform(-5.0, 5.0, N_CELLS), t, None),
            {},
            False,
        ),
        (
            'duplicate stamp',
            lambda v, t: (v, t, rig.last_stamp_ns),
            {'drop.duplicate_stamp': 1},
            False,
        ),
        (
            'out-of-order stamp',
            lambda v, t: (v, t, rig.last_stamp_ns - STAMP_STEP_NS // 2),
            {'drop.out_of_order_stamp': 1},
            False,
        ),
        ('zero stamp', lambda v, t: (v, t, 0), {'drop.zero_stamp': 1}, False),
        (
            'all-zero frame',
            lambda v, t: (np.zeros(N_CELLS), np.zeros(N_CELLS), None),
            {'drop.eclipse': 1},
            False,
        ),
    ]
    checked = 0
    for name, make, bumps, has_output in cases:
        v, t, sun_b = good()
        bad_v, bad_t, stamp = make(v, t)
        fresh = stamp is None
        if fresh:
            stamp = rig.next_stamp()
        outputs_before = len(rig.main.sun[stamp])
        publish(rig, rig.main, bad_v, bad_t, stamp)
        n_sent += 1
        for key, n in bumps.items():
            expected[key] += n
        if name == 'random garbage words':
            dont_care |= {
                'masked.negative_voltage',
                'masked.voltage_out_of_range',
                'drop.eclipse',
                'drop.too_few_cells',
                'drop.degenerate_geometry',
                'drop.no_usable_cells',
                'published',
            }
        # a good frame right after: still answered, and it proves the bad one was processed
        sv, st, ss = good()
        sentinel = rig.next_stamp()
        publish(rig, rig.main, sv, st, sentinel)
        n_sent += 1
        assert rig.spin_until(
            lambda: rig.main.sun[sentinel] and rig.main.quality[sentinel]
        ), f'{name}: no answer to the next good frame'
        check_output(rig.main, sentinel, ss, st)
        if has_output:
            expected['published'] += 1
            enabled = (
                np.isfinite(bad_v)
                & np.isfinite(bad_t)
                & (bad_v >= PARAMS['min_voltage_v'])
                & (bad_v <= PARAMS['max_voltage_v'])
                & (bad_t >= PARAMS['min_temp_c'])
                & (bad_t <= PARAMS['max_temp_c'])
            )
            check_output(rig.main, stamp, sun_b, t, enabled=enabled)
            checked += 1
        elif name == 'random garbage words':
            for msg in rig.main.sun[stamp]:  # whatever comes out is at least a finite unit vector
                assert abs(np.linalg.norm(vec(msg)) - 1.0) < 1e-9
        else:
            assert len(rig.main.sun[stamp]) == outputs_before, f'{name}: published'
        expected['published'] += 1  # the sentinel
    assert checked == 7
    d = rig.wait_diag(rig.main, lambda d: int(d['samples_in']) == before['samples_in'] + n_sent)
    after = counters(d)
    for key in after:
        if key in dont_care or key == 'samples_in':
            continue
        assert after[key] - before[key] == expected.get(key, 0), (
            key,
            after[key] - before[key],
            expected.get(key, 0),
        )
    assert d['_level'] == str(DiagnosticStatus.WARN[0]) and 'in the last' in d['_message']
    for stamp, msgs in rig.main.sun.items():
        for msg in msgs:
            assert np.all(np.isfinite(vec(msg))) and abs(np.linalg.norm(vec(msg)) - 1.0) < 1e-9
    assert not rig.main.sun[0]
    assert rig.proc.proc.poll() is None, 'driver died'
    assert 'dropped' in rig.proc.log_text() and 'Traceback' not in rig.proc.log_text()


def _set(a: np.ndarray, i: int, value: float) -> np.ndarray:
    b = np.array(a, dtype=float)
    b[i] = value
    return b


def test_best_effort_publisher(rig: Rig) -> None:
    truth = make_truth(CELLS, n=10, seed=31337, noise_v=NOISE_V)
    stamps = []
    for i in range(10):
        stamps.append(rig.next_stamp())
        publish(rig, rig.main, truth.voltage_v[i], truth.temp_c[i], stamps[-1], best_effort=True)
    assert rig.spin_until(lambda: all(rig.main.sun[s] and rig.main.quality[s] for s in stamps))
    for i, stamp in enumerate(stamps):
        check_output(rig.main, stamp, truth.sun_b[i], truth.temp_c[i])


def test_disabled_cell_override_error_level_and_sigterm(rig: Rig, tmp_path: Path) -> None:
    # A second driver, renamed and on its own topics; its parameters come from a copy of the
    # qsat.yaml block under the new node name, and the disabled cell from a -p override.
    sun_b = CELLS.normals_b[6] + 0.2 * CELLS.normals_b[0]
    sun_b /= np.linalg.norm(sun_b)
    brightest = int(np.argmax(CELLS.normals_b @ sun_b))
    assert brightest == 6
    params = tmp_path / 'params.yaml'
    doc = yaml.safe_load(CONFIG.read_text())
    params.write_text(
        yaml.safe_dump({'/**': doc['/**'], 'ipss_driver_dis': doc['/**/ipss_driver']})
    )
    proc = NodeProcess(
        [
            sys.executable,
            '-m',
            'ipss_ros.nodes.ipss_driver',
            '--ros-args',
            '--params-file',
            str(params),
            '-r',
            '__node:=ipss_driver_dis',
            '-p',
            f'ipss_driver_dis:disabled_cells:=[{brightest}]',
            '-p',
            'ipss_driver_dis:' + NO_CULL,
            '-r',
            'ipss/raw:=dis/ipss/raw',
            '-r',
            'ipss/sun_vector:=dis/ipss/sun_vector',
            '-r',
            'ipss/sun_quality:=dis/ipss/sun_quality',
            '-r',
            '/diagnostics:=/dis/diagnostics',
        ],
        env=node_env(),
        cwd=REPO_ROOT,
        log_path=tmp_path / 'dis.log',
    )
    try:
        ep = Endpoint(rig.node, 'dis/', 'ipss_driver_dis: sun vector')
        assert rig.spin_until(ep.matched, MATCH_TIMEOUT_S), proc.log_text()
        rig.prime(ep)
        truth = make_truth(CELLS, n=1, seed=5, noise_v=NOISE_V, sun_b=sun_b[None, :])
        v, t = truth.voltage_v[0].copy(), truth.temp_c[0]
        v[brightest] = (
            0.0  # the failed cell reads nothing: a disabled cell must not pull the estimate
        )
        stamp = rig.next_stamp()
        publish(rig, ep, v, t, stamp)
        assert rig.spin_until(lambda: ep.sun[stamp] and ep.quality[stamp]), proc.log_text()
        enabled = np.ones(N_CELLS, dtype=bool)
        enabled[brightest] = False
        check_output(ep, stamp, sun_b, t, enabled=enabled)
        d = rig.wait_diag(ep, lambda d: int(d['published']) >= 2)  # the priming frame(s) and ours
        assert d['disabled_cells'] == f'[{brightest}]' and d['_level'] == str(
            DiagnosticStatus.WARN[0]
        )
        assert f'disabled cells [{brightest}]' in d['_message']
        # frames keep coming but none can be solved (2 lit cells) for > 5 s: diagnostics ERROR
        two_cells = np.zeros(N_CELLS)
        two_cells[[0, 1]] = 0.2
        start = len(ep.diags)
        deadline = time.monotonic() + 12.0
        while time.monotonic() < deadline and not any(
            d['_level'] == str(DiagnosticStatus.ERROR[0]) for d in ep.diags[start:]
        ):
            publish(rig, ep, two_cells, t, rig.next_stamp())
            rig.spin_until(lambda: False, 0.1)  # 10 Hz pacing
        errors = [d for d in ep.diags[start:] if d['_level'] == str(DiagnosticStatus.ERROR[0])]
        assert errors, ep.diags[-1]
        assert (
            'no valid sun vector' in errors[0]['_message']
            and 'too_few_cells' in errors[0]['_message']
        )
        assert int(errors[0]['drop.too_few_cells']) > 0 and int(errors[0]['published']) == int(
            d['published']
        )
        assert proc.stop(signal.SIGTERM, timeout=EXIT_TIMEOUT_S) == 0, proc.log_text()
        assert 'Traceback' not in proc.log_text()
    finally:
        proc.close()


def _normals_arg(normals: np.ndarray) -> str:
    return (
        'cell_normals:=['
        + ', '.join(f'{x:.9f}' for x in np.asarray(normals, dtype=float).ravel())
        + ']'
    )


def test_bad_configuration_stops_the_node(tmp_path: Path) -> None:
    normals = np.asarray(PARAMS['cell_normals'], dtype=float).reshape(N_CELLS, 3)
    non_unit = normals.copy()
    non_unit[3] *= 1.1
    ring = np.array(
        [
            [math.cos(a), math.sin(a), 0.0]
            for a in np.linspace(0.0, 2 * math.pi, N_CELLS, endpoint=False)
        ]
    )
    # node-qualified overrides (-p ipss_driver:key:=value): they match /ipss_driver and come after
    # the params file's blocks, so they win (as a plain -p would: it joins qsat.yaml's /** block,
    # the last)
    cases = {  # override -> text the log must contain (the key)
        _normals_arg(normals[:15]): 'cell_normals',  # 45 values
        _normals_arg(non_unit): 'cell_normals',  # cell 3 not unit length
        _normals_arg(ring): 'cell_normals',  # coplanar ring: the poles see no cell
        'method:=foo': 'method',
        'disabled_cells:=[16]': 'disabled_cells',
        'sense_resistance_ohm:=-2.0': 'sense_resistance_ohm',  # rclpy's own range check
        'averaging_window:=0': 'averaging_window',
    }
    procs = [
        (
            override,
            key,
            NodeProcess(
                [
                    sys.executable,
                    '-m',
                    'ipss_ros.nodes.ipss_driver',
                    '--ros-args',
                    '--params-file',
                    str(CONFIG),
                    '-p',
                    'ipss_driver:' + override,
                ],
                env=node_env(),
                cwd=REPO_ROOT,
                log_path=tmp_path / f'bad{i}.log',
            ),
        )
        for i, (override, key) in enumerate(cases.items())
    ]
    assert_exit_2_naming_the_key(procs)


def test_future_stamp_does_not_blind_the_driver(rig: Rig) -> None:
    """
    Issue 14.1: one otherwise valid frame stamped sec = 2**31 - 1.

    (2038), then frames with normal increasing stamps: every one of them is answered; the future
    frame is dropped as future_stamp (judged against the node clock, wall time here) and never
    becomes the gate's reference. A year-2100 stamp wrapped into the int32 seconds is a
    negative_stamp.
    """
    truth = make_truth(CELLS, n=22, seed=5150, noise_v=NOISE_V)
    before = counters(rig.wait_diag(rig.main, lambda d: True))
    future = (2**31 - 1) * 1_000_000_000
    publish(rig, rig.main, truth.voltage_v[0], truth.temp_c[0], future)
    wrapped = (4_102_444_800 - 2**32) * 1_000_000_000  # 2100-01-01 as an int32 sec
    publish(rig, rig.main, truth.voltage_v[1], truth.temp_c[1], wrapped)
    stamps = []
    for i in range(2, 22):
        stamps.append(rig.next_stamp())
        publish(rig, rig.main, truth.voltage_v[i], truth.temp_c[i], stamps[-1])
    assert rig.spin_until(
        lambda: all(rig.main.sun[s] for s in stamps)
    ), f'{sum(1 for s in stamps if rig.main.sun[s])} of 20 frames after the future stamp answered'
    assert not rig.main.sun[future] and not rig.main.sun[wrapped]
    d = rig.wait_diag(rig.main, lambda d: int(d['samples_in']) >= before['samples_in'] + 22)
    assert int(d['drop.future_stamp']) == before['drop.future_stamp'] + 1, d
    assert int(d['drop.negative_stamp']) == before['drop.negative_stamp'] + 1, d
    assert int(d['drop.zero_stamp']) == before['drop.zero_stamp'], d


def test_stuck_cell_exclusions_in_diagnostics(rig: Rig) -> None:
    """
    Issue 14.6: a dark cell stuck at an in-range value.

    (0.2 V, 0.45 V) is excluded by the residual test; /diagnostics counts it per cell and names it
    as a suspect. Frames with at least 5 healthy lit cells are used (the test can then single out
    one bad cell); the expectation is the cell the test broke, and the published vector stays
    within the accuracy bound of the healthy cells.
    """
    truth = make_truth(CELLS, n=60, seed=616, noise_v=NOISE_V)
    threshold_v = MIN_CURRENT_A * PARAMS['sense_resistance_ohm']
    culled = np.zeros(
        N_CELLS, dtype=bool
    )  # the rig's driver runs without albedo culling (NO_CULL)
    before = rig.wait_diag(rig.main, lambda d: True)
    excluded_before = [int(x) for x in before['excluded_by_cell'].strip('[]').split(',')]
    expected = list(excluded_before)
    sent = 0
    for i in range(60):
        v, t = truth.voltage_v[i].copy(), truth.temp_c[i]
        healthy_lit = np.flatnonzero(~culled & (v >= threshold_v))
        dark = np.flatnonzero(~culled & (v < 0.01))
        if healthy_lit.size < 5 or dark.size == 0:
            continue
        cell = int(dark[sent % dark.size])
        v[cell] = (0.2, 0.45)[sent % 2]
        stamp = rig.next_stamp()
        publish(rig, rig.main, v, t, stamp)
        assert rig.spin_until(
            lambda: rig.main.sun[stamp] and rig.main.quality[stamp]
        ), f'frame {i}: no answer'
        enabled = np.ones(N_CELLS, dtype=bool)
        enabled[cell] = False
        check_output(rig.main, stamp, truth.sun_b[i], t, enabled=enabled)
        expected[cell] += 1
        sent += 1
        if sent == 6:
            break
    assert sent == 6
    d = rig.wait_diag(
        rig.main,
        lambda d: [int(x) for x in d['excluded_by_cell'].strip('[]').split(',')] == expected,
    )
    assert int(d['excluded_total']) == sum(expected), d
    suspects = {int(x) for x in d['suspect_cells'].strip('[]').split(',') if x.strip()}
    assert suspects and suspects <= {
        i for i in range(N_CELLS) if expected[i] > excluded_before[i]
    }, d
    assert 'suspect cells' in d['_message'] and d['_level'] == str(DiagnosticStatus.WARN[0]), d


def _odometry(stamp_ns: int, frame_id: str, child_frame_id: str) -> Odometry:
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.header.frame_id, msg.child_frame_id = frame_id, child_frame_id
    return msg


def test_attitude_aided_albedo_model_and_geometric_eclipse(rig: Rig) -> None:
    # Attitude and position in: the driver predicts each cell's albedo (the built-in zonal map of
    # qsat.yaml, albedo_map_file "") and fits it ("modelled"). The frames are made from the same
    # geometry: the Sun as the attitude puts it in the body frame, plus the albedo current the
    # predictor gives for that state (this checks the plumbing, not the map); the accuracy bound
    # is the module's 5 x CRLB. A position opposite the Sun is the umbra: eclipse from the orbit
    # geometry although cells carry current. A wrong frame is dropped and counted.
    from ipss_ros.core.sun.albedo_aid import AlbedoPredictor
    from ipss_ros.core.sun.cell_model import i_max_a
    from ipss_ros.core.world import ephemeris
    from ipss_ros.core.world.albedo import fallback_map

    node = rig.node
    att_pub = node.create_publisher(Odometry, 'attitude', 10)
    gnss_pub = node.create_publisher(Odometry, 'gnss/odom', 10)
    modes: list[str] = []
    latched = QoSProfile(
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
    node.create_subscription(String, 'ipss/albedo_mode', lambda m: modes.append(m.data), latched)
    assert rig.spin_until(
        lambda: att_pub.get_subscription_count() > 0 and gnss_pub.get_subscription_count() > 0,
        MATCH_TIMEOUT_S,
    )
    rig.prime(
        rig.main
    )  # a frame without aiding: the threshold mode (latched, also from earlier tests)
    assert rig.spin_until(lambda: modes, MSG_TIMEOUT_S) and modes[-1] == 'threshold', modes
    q_ib = np.array([0.3, -0.2, 0.1, 0.9])
    q_ib /= np.linalg.norm(q_ib)
    stamp = rig.next_stamp()
    sun_i = ephemeris.sun_direction_i(np.array([stamp]))[0]
    # over the terminator side: 60 deg from the subsolar point, so the disc is partly sunlit
    axis = np.cross(sun_i, [0.0, 0.0, 1.0])
    axis /= np.linalg.norm(axis)
    r_hat = math.cos(math.radians(60.0)) * sun_i + math.sin(math.radians(60.0)) * np.cross(
        axis, sun_i
    )
    r_i = 6_871e3 * r_hat
    predictor = AlbedoPredictor(CELLS, fallback_map())

    def send_aid(stamp_ns: int, r_m: np.ndarray, att_frame: str = 'eci') -> None:
        g = _odometry(stamp_ns, 'eci', 'qsat_gnss')
        g.pose.pose.position.x, g.pose.pose.position.y, g.pose.pose.position.z = (
            float(x) for x in r_m
        )
        gnss_pub.publish(g)
        a = _odometry(stamp_ns, att_frame, 'qsat_body')
        o = a.pose.pose.orientation
        o.x, o.y, o.z, o.w = (float(x) for x in q_ib)
        att_pub.publish(a)
        rig.executor.spin_once(timeout_sec=0.05)

    before = rig.wait_diag(rig.main, lambda d: True)
    send_aid(stamp, r_i)
    view = predictor.view(stamp_ns=stamp, r_i_m=r_i, q_ib=q_ib)
    assert view.albedo_ratio.max() > 0.02  # the Earth is in view and partly sunlit
    sun_b = view.sun_b
    rng = np.random.default_rng(33)
    temp_c = rng.uniform(-25.0, 60.0, N_CELLS)
    direct = photocurrent_a(CELLS, cos_incidence=CELLS.normals_b @ sun_b, temp_c=temp_c)
    current = direct + view.albedo_ratio * i_max_a(CELLS, temp_c)
    stamps = []
    for _ in range(5):
        time.sleep(0.2)  # the aiding messages must arrive before the frames
        s = rig.next_stamp()
        stamps.append(s)
        v = current * CELLS.sense_resistance_ohm + NOISE_V * rng.normal(size=N_CELLS)
        publish(rig, rig.main, v, temp_c, s)
    assert rig.spin_until(lambda: all(rig.main.sun[s] for s in stamps[1:]))
    assert rig.spin_until(lambda: modes and modes[-1] == 'modelled'), modes
    err = float(angular_error_rad(vec(rig.main.sun[stamps[-1]][0]), sun_b))
    assert err <= 5.0 * crlb_rad(sun_b, temp_c), math.degrees(err)
    d = rig.wait_diag(rig.main, lambda d: int(d['albedo_mode.modelled']) >= 4)
    assert d['albedo_mode'] == 'modelled' and float(d['sun_visible_fraction']) == 1.0

    # umbra: the same frames, the position opposite the Sun, more than albedo_update_period_s
    # (1 s) later, so the driver recomputes its view
    rig.last_stamp_ns += 1_100_000_000
    night = rig.next_stamp()
    send_aid(night, -6_871e3 * sun_i)
    time.sleep(0.2)
    dark = rig.next_stamp()
    publish(rig, rig.main, current * CELLS.sense_resistance_ohm, temp_c, dark)
    d = rig.wait_diag(rig.main, lambda d: int(d['drop.eclipse']) > int(before['drop.eclipse']))
    assert (
        d['eclipse'] == 'true'
        and float(d['sun_visible_fraction']) == 0.0
        and not rig.main.sun[dark]
    )

    # an attitude in the wrong frame is dropped and counted
    send_aid(rig.next_stamp(), r_i, att_frame='qsat_body')
    d = rig.wait_diag(rig.main, lambda d: int(d.get('aid_drop.attitude.wrong_frame', 0)) >= 1)
    assert d['_level'] == str(DiagnosticStatus.WARN[0])


def test_stuck_cell_is_excluded_reported_and_logged(rig: Rig) -> None:
    """
    Check that a cell stuck at I_max frame after frame.

    The driver's cell health excludes it (within the issue's 60 frames), says so on /diagnostics
    (state, evidence, exclusion set, WARN) and in one log line, and from then on publishes the fit
    without it.
    """
    stuck = 9
    # frames later than any attitude or position an earlier test sent (stale for the albedo aiding)
    rig.last_stamp_ns += int((PARAMS['position_timeout_s'] + 1.0) * 1e9)
    truth = make_truth(CELLS, n=80, seed=1515, noise_v=NOISE_V)
    rng = np.random.default_rng(1515)
    imax_v = (
        CELLS.i_max_t0_a - CELLS.temp_coeff_a_per_c * (truth.temp_c - CELLS.t0_c)
    ) * CELLS.sense_resistance_ohm
    stamps = []
    for i in range(80):
        v = truth.voltage_v[i].copy()
        v[stuck] = imax_v[i, stuck] + NOISE_V * rng.normal()
        stamps.append(rig.next_stamp())
        publish(rig, rig.main, v, truth.temp_c[i], stamps[-1])
        rig.spin_until(lambda: rig.main.sun[stamps[-1]], 0.05)
    d = rig.wait_diag(
        rig.main, lambda d: d.get('fdi.excluded_cells') == f'[{stuck}]', timeout=10.0
    )
    states = d['fdi.cell_state'].strip('[]').split(', ')
    assert len(states) == N_CELLS and states[stuck] == 'failed' and states.count('failed') == 1, d
    evidence = [float(x) for x in d['fdi.evidence'].strip('[]').split(', ')]
    assert evidence[stuck] >= float(PARAMS['fdi_fail_evidence'])
    assert d['fdi'] == 'true' and int(d['fdi.changes']) == 1
    assert (
        d['_level'] == str(DiagnosticStatus.WARN[0])
        and f'failed cells [{stuck}] excluded' in d['_message']
    )
    log = rig.proc.log_text()
    assert log.count(f'cell {stuck} declared failed') == 1, log
    # the last frames: published, and each the fit without the stuck cell (accurate, cell not
    # counted)
    enabled = np.ones(N_CELLS, dtype=bool)
    enabled[stuck] = False
    late = [(i, s) for i, s in enumerate(stamps[60:], start=60) if rig.main.sun[s]]
    assert len(late) >= 18, f'{len(late)} of the last 20 frames answered'
    for i, s in late:
        check_output(rig.main, s, truth.sun_b[i], truth.temp_c[i], enabled=enabled)


def test_sigint_exits_zero(rig: Rig) -> None:
    assert rig.proc.proc.poll() is None
    assert rig.proc.stop(signal.SIGINT, timeout=EXIT_TIMEOUT_S) == 0, rig.proc.log_text()
    assert 'Traceback' not in rig.proc.log_text()
