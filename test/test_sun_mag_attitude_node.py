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
Integration tests of the ``sun_mag_attitude`` node.

(the launch_testing pattern without launch_testing).

The node runs as a subprocess with ``config/qsat.yaml`` (started once for the module, on the
wall clock: no ``use_sim_time``). A test-side rclpy node on a private ``Context`` publishes
synthetic but physically consistent inputs, taken from one seeded run of the core
:class:`~ipss_ros.core.sim.simulator.Simulator` (scenario ``equinox_ltdn18``, albedo off,
computed at import): ``gnss/odom`` (the simulator's noisy GNSS fix), ``magnetometer`` (its
250 nT measurement), ``ipss/sun_vector`` (the TRUE body sun vector plus seeded
:data:`SUN_NOISE_RAD` noise) and ``ipss/sun_quality`` (``vector.z`` = that 1σ), all with the
epoch's stamp. Scenario stamps are in 2021, well behind the node's wall clock.

Checks: stamps, frame ids, unit quaternion, covariance, accuracy against the truth and the
Euler angles against :func:`~ipss_ros.core.frames.euler321_from_dcm` of the truth; the
synchronisation policy (sun and field of one stamp fused into one output, in either arrival
order); each bad input counted in ``/diagnostics`` under ``drop.<reason>`` with the node
alive and no bad output; eclipse (field only), magnetometer dropout and a missing orbit;
bad configurations (exit 2, key in the log); SIGINT and SIGTERM (exit 0); and, with
``use_sim_time``, the future-stamp check following a test-published ``/clock``.

Flow control: the node's subscriptions are best effort with a 50-deep queue, so the test
keeps at most :data:`WINDOW` epochs in flight (sent but not answered); every wait is for a
condition, never a fixed sleep, except the 20 ms gap that makes the arrival order of the
two halves of one epoch deterministic.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterator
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
from ipss_ros.core.frames import euler321_from_dcm, orbit_frame_dcm, quat_angle_rad, quat_to_dcm
from ipss_ros.core.sim.simulator import SimStep, Simulator
from ipss_ros.core.stamps import REANCHOR_AFTER
from ipss_ros.nodes.common import ns_to_stamp, stamp_to_ns
from ipss_ros.nodes.sun_mag_attitude import NO_OUTPUT_ERROR_S
from ipss_ros.params.truth_sim import build_sim_config
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import MagneticField
from truth import node_parameters
import yaml

CONFIG = REPO_ROOT / 'config' / 'qsat.yaml'
PARAMS = yaml.safe_load(CONFIG.read_text(encoding='utf-8'))['/**/sun_mag_attitude'][
    'ros__parameters'
]
NODE = 'ipss_ros.nodes.sun_mag_attitude'
DIAG_NAME = 'sun_mag_attitude: attitude'
NS = 1_000_000_000
SCENARIO = 'equinox_ltdn18'
N_EPOCHS = (
    560  # 420 for the tracking and bad-input tests, the rest for the outlier and silence tests
)
#: 1σ of the noise added to the true sun vector per tangent axis [rad] (0.2°: the IPSS
#: driver's noise-only 1σ at a well-lit attitude).
SUN_NOISE_RAD = math.radians(0.2)
MAG_NOISE_T = PARAMS['magnetometer_noise_t']
#: Epochs sent but not yet answered (the node's input queues hold 50 per topic).
WINDOW = 5
#: Gap between the two halves of one epoch in the arrival-order test [s] (< max_wait_s = 0.2 s).
HALF_GAP_S = 0.02
MATCH_TIMEOUT_S = 20.0
MSG_TIMEOUT_S = 10.0
EXIT_TIMEOUT_S = 20.0
#: Stamp time the filter gets to converge from QUEST before accuracy is asserted [s].
SETTLE_S = 60
#: Gyro-free, the rate is observed only through the attitude's change and converges more slowly:
#: from LATE_S on, the filter reports a rate 1σ (√trace) of about 0.01 °/s (and an offline run of
#: the same pipeline on this scenario has a mean error of 0.003–0.008 °/s per minute); the mean
#: error must stay below 1.5 × that 1σ.
LATE_S = 120
RATE_MEAN_DEG_S = 0.015
RELIABLE = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=200, reliability=ReliabilityPolicy.RELIABLE
)
LEVEL = {
    'OK': str(DiagnosticStatus.OK[0]),
    'WARN': str(DiagnosticStatus.WARN[0]),
    'ERROR': str(DiagnosticStatus.ERROR[0]),
}


def _simulate() -> list[SimStep]:
    values = {k: (None if v == [] else v) for k, v in node_parameters('truth_sim', CONFIG).items()}
    values.update(scenario=SCENARIO, albedo=False, duration_s=float(N_EPOCHS - 1))
    return list(Simulator(build_sim_config(values)))


TRUTH = _simulate()
STAMPS = [s.stamp_ns for s in TRUTH]
BY_STAMP = {s.stamp_ns: s for s in TRUTH}
_rng = np.random.default_rng(20240604)
SUN_MEAS = []
for _s in TRUTH:
    _v = _s.sun_b + _rng.normal(
        scale=SUN_NOISE_RAD, size=3
    )  # ~σ per tangent axis for a unit vector
    SUN_MEAS.append(_v / np.linalg.norm(_v))

# Accuracy bound after convergence. Per epoch the field direction carries σ_B/|B| per tangent
# axis (250 nT over the weakest field of the run), the sun 0.2°: the attitude from one epoch's
# pair (QUEST) has a per-axis 1σ of about the larger of the two. The filter averages many
# epochs of these measurements (whatever weight it gives each sensor), so its error is smaller.
# Bounds: every epoch after convergence within 3 × that single-frame 1σ (a single frame's 3-D
# error exceeds 3σ_max with probability < 1 %), the mean within 1 × (offline: about 0.4 ×).
MIN_FIELD_T = min(float(np.linalg.norm(s.mag_b_t)) for s in TRUTH)
MAG_SIGMA_RAD = MAG_NOISE_T / MIN_FIELD_T
ATT_MAX_RAD = 3.0 * max(MAG_SIGMA_RAD, SUN_NOISE_RAD)
ATT_MEAN_RAD = max(MAG_SIGMA_RAD, SUN_NOISE_RAD)


# --- test-side plumbing ------------------------------------------------------------------


@dataclass
class Rig:
    """The running node plus the test node talking to it."""

    proc: NodeProcess
    node: Any
    executor: Any
    att: dict[int, list[Odometry]] = field(default_factory=lambda: defaultdict(list))
    euler: dict[int, list[Vector3Stamped]] = field(default_factory=lambda: defaultdict(list))
    diags: list[dict[str, str]] = field(default_factory=list)
    diag_stamps: list[int] = field(default_factory=list)
    k: int = 0  # next TRUTH epoch to use
    last_good: int = 0  # the newest stamp with an output

    def __post_init__(self) -> None:
        n = self.node
        self.gnss_pub = n.create_publisher(Odometry, 'gnss/odom', RELIABLE)
        self.mag_pub = n.create_publisher(MagneticField, 'magnetometer', RELIABLE)
        self.sun_pub = n.create_publisher(Vector3Stamped, 'ipss/sun_vector', RELIABLE)
        self.quality_pub = n.create_publisher(Vector3Stamped, 'ipss/sun_quality', RELIABLE)
        self.dipole_pub = n.create_publisher(Vector3Stamped, 'magnetorquer/dipole', RELIABLE)
        self.clock_pub = n.create_publisher(Clock, '/clock', RELIABLE)
        self.subs = [
            n.create_subscription(
                Odometry,
                'attitude',
                lambda m: self.att[stamp_to_ns(m.header.stamp)].append(m),
                RELIABLE,
            ),
            n.create_subscription(
                Vector3Stamped,
                'attitude/euler_orbit',
                lambda m: self.euler[stamp_to_ns(m.header.stamp)].append(m),
                RELIABLE,
            ),
            n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50),
        ]

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == DIAG_NAME:
                d = {kv.key: kv.value for kv in status.values}
                d['_level'] = str(status.level[0])
                d['_message'] = status.message
                d['_hardware_id'] = status.hardware_id
                self.diags.append(d)
                self.diag_stamps.append(stamp_to_ns(msg.header.stamp))

    def destroy(self) -> None:
        """Remove this rig's endpoints from the probe node."""
        for sub in self.subs:
            self.node.destroy_subscription(sub)
        for pub in (
            self.gnss_pub,
            self.mag_pub,
            self.sun_pub,
            self.quality_pub,
            self.dipole_pub,
            self.clock_pub,
        ):
            self.node.destroy_publisher(pub)

    def matched(self) -> bool:
        pubs = (self.gnss_pub, self.mag_pub, self.sun_pub, self.quality_pub, self.dipole_pub)
        return all(p.get_subscription_count() > 0 for p in pubs) and all(
            s.get_publisher_count() > 0 for s in self.subs
        )

    def spin_until(self, cond: Callable[[], object], timeout: float = MSG_TIMEOUT_S) -> bool:
        return spin_until(self.executor, cond, timeout)

    def wait_diag(
        self, pred: Callable[[dict[str, str]], bool], timeout: float = MSG_TIMEOUT_S
    ) -> dict[str, str]:
        """First diagnostics status (arriving from now on) that satisfies ``pred``."""
        start = len(self.diags)
        found: list[dict[str, str]] = []

        def cond() -> bool:
            found[:] = [d for d in self.diags[start:] if pred(d)]
            return bool(found)

        assert self.spin_until(
            cond, timeout
        ), (
            f'no matching diagnostics; last: {self.diags[-1] if self.diags else None}\n'
            f'{self.proc.log_text()[-2000:]}'
        )
        return found[0]

    # -- sending ---------------------------------------------------------------------------

    def send(
        self,
        k: int,
        *,
        stamp: int | None = None,
        gnss: bool = True,
        mag: bool = True,
        sun: bool = True,
        mag_b_t: np.ndarray | None = None,
        sun_b: np.ndarray | None = None,
        gnss_r_i_m: np.ndarray | None = None,
        order: str = 'together',
    ) -> int:
        """
        Publish epoch ``k`` of the truth (or parts of it, or altered); returns the stamp used.

        ``order``: ``together`` (back to back), ``mag_first`` or ``sun_first`` (the second half
        :data:`HALF_GAP_S` after the first).
        """
        s = TRUTH[k]
        st = ns_to_stamp(s.stamp_ns if stamp is None else stamp)
        if gnss:
            self.gnss_pub.publish(
                gnss_msg(st, s.gnss_r_i_m if gnss_r_i_m is None else gnss_r_i_m, s.gnss_v_i_m_s)
            )

        def send_mag() -> None:
            if mag:
                m = MagneticField()
                m.header.stamp, m.header.frame_id = st, 'qsat_body'
                b = s.mag_meas_b_t if mag_b_t is None else mag_b_t
                m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z = (float(x) for x in b)
                m.magnetic_field_covariance = [
                    MAG_NOISE_T**2 if i in (0, 4, 8) else 0.0 for i in range(9)
                ]
                self.mag_pub.publish(m)

        def send_sun() -> None:
            if sun:
                q = vector_msg(
                    st, np.array([8.0, 1e-3, SUN_NOISE_RAD])
                )  # cells used, residual [A], 1σ [rad]
                self.quality_pub.publish(q)
                self.sun_pub.publish(vector_msg(st, SUN_MEAS[k] if sun_b is None else sun_b))

        first, second = (send_sun, send_mag) if order == 'sun_first' else (send_mag, send_sun)
        first()
        if order != 'together':
            self.spin_until(lambda: False, HALF_GAP_S)
        second()
        self.executor.spin_once(timeout_sec=0.001)
        return stamp_to_ns(st)

    def feed(self, n: int, *, expect_output: bool = True, **kw: Any) -> list[int]:
        """
        Send the next ``n`` epochs (``kw`` as for :meth:`send`) keeping ≤ WINDOW in flight.

        With ``expect_output`` wait for the answer to each; returns the stamps.
        """
        stamps: list[int] = []
        for _ in range(n):
            stamps.append(self.send(self.k, **kw))
            self.k += 1
            if expect_output and len(stamps) > WINDOW:
                waiting = stamps[-WINDOW - 1]
                assert self.spin_until(
                    lambda: self.att[waiting]
                ), f'no output for stamp {waiting}\n{self.proc.log_text()[-2000:]}'
            elif not expect_output:
                self.spin_until(lambda: False, 0.01)
        if expect_output:
            # a complete epoch is processed at once, an incomplete one max_wait_s after its first
            # message
            assert self.spin_until(
                lambda: all(self.att[s] and self.euler[s] for s in stamps)
            ), (
                f'{sum(bool(self.att[s]) for s in stamps)}/{n} outputs; '
                f'last diagnostics {self.diags[-1:]}\n{self.proc.log_text()[-2000:]}'
            )
            self.last_good = stamps[-1]
        return stamps

    def prime(self) -> int:
        """
        Send epochs every 0.4 s until the node answers one; returns the number sent.

        Our writer may see the node's reader before the reader sees our writer; a
        best-effort reader drops what it receives in that window.
        """
        for i in range(100):
            stamp = self.send(self.k)
            self.k += 1
            if self.spin_until(lambda: self.att[stamp], 0.4):
                self.last_good = stamp
                return i + 1
        raise AssertionError(f'node never answered\n{self.proc.log_text()}')

    def n_outputs(self) -> int:
        """Attitude messages received so far."""
        return sum(len(v) for v in self.att.values())

    def counters(self) -> dict[str, float]:
        d = self.wait_diag(lambda d: True)
        return numeric(d)


def numeric(d: dict[str, str]) -> dict[str, float]:
    return {
        k: float(v)
        for k, v in d.items()
        if k.startswith(('drop.', 'accepted.', 'rejected.'))
        or k
        in ('published', 'initialisations', 'divergences', 'orbit_reanchors', 'filter_restarts')
    }


def gnss_msg(stamp: Any, r_i_m: np.ndarray, v_i_m_s: np.ndarray) -> Odometry:
    m = Odometry()
    m.header.stamp, m.header.frame_id, m.child_frame_id = (
        stamp,
        'eci',
        'qsat_gnss',
    )  # twist in the child frame: eci axes
    p, v = m.pose.pose.position, m.twist.twist.linear
    p.x, p.y, p.z = (float(x) for x in r_i_m)
    v.x, v.y, v.z = (float(x) for x in v_i_m_s)
    m.pose.pose.orientation.w = 1.0
    m.pose.covariance = [(25.0 if i < 3 else 1e9) if i % 7 == 0 else 0.0 for i in range(36)]
    return m


def vector_msg(stamp: Any, v: np.ndarray) -> Vector3Stamped:
    m = Vector3Stamped()
    m.header.stamp, m.header.frame_id = stamp, 'qsat_body'
    m.vector.x, m.vector.y, m.vector.z = (float(x) for x in v)
    return m


def quat(msg: Odometry) -> np.ndarray:
    o = msg.pose.pose.orientation
    return np.array([o.x, o.y, o.z, o.w])


def att_error_rad(msg: Odometry) -> float:
    return float(quat_angle_rad(quat(msg), BY_STAMP[stamp_to_ns(msg.header.stamp)].q_ib))


def truth_euler(s: SimStep) -> np.ndarray:
    """3-2-1 Euler angles of the TRUE body w.r.t. the TRUE orbit frame."""
    return euler321_from_dcm(quat_to_dcm(s.q_ib).T @ orbit_frame_dcm(s.r_i_m, s.v_i_m_s).T)


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def check_sane(msg: Odometry) -> None:
    """Return what must hold for every output, good input or bad."""
    q = quat(msg)
    assert np.all(np.isfinite(q)) and abs(float(np.linalg.norm(q)) - 1.0) < 1e-9, q
    cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
    rot = cov[3:, 3:]
    assert np.all(np.isfinite(cov)) and np.allclose(rot, rot.T, rtol=0.0, atol=1e-15)
    assert float(np.linalg.eigvalsh(rot)[0]) >= -1e-15 and float(np.trace(rot)) > 0.0
    w = msg.twist.twist.angular
    assert all(math.isfinite(x) for x in (w.x, w.y, w.z))
    assert np.all(np.isfinite(np.asarray(msg.twist.covariance, dtype=float)))
    assert (
        msg.header.frame_id == PARAMS['inertial_frame_id']
        and msg.child_frame_id == PARAMS['body_frame_id']
    )


def start_node(log_path: Path, *overrides: str) -> NodeProcess:
    args = [sys.executable, '-m', NODE, '--ros-args', '--params-file', str(CONFIG)]
    for o in overrides:
        args += [
            '-p',
            f'sun_mag_attitude:{o}',
        ]  # node-qualified: matches /sun_mag_attitude, after the file's blocks
    return NodeProcess(args, env=node_env(), cwd=REPO_ROOT, log_path=log_path)


@pytest.fixture(scope='module')
def probe() -> Iterator[tuple[Any, Any]]:
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('test_sun_mag_attitude_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.fixture(scope='module')
def rig(probe: tuple[Any, Any], tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    proc = start_node(tmp_path_factory.mktemp('attitude') / 'sun_mag_attitude.log')
    node, executor = probe
    rig = Rig(proc=proc, node=node, executor=executor)
    try:
        assert rig.spin_until(
            rig.matched, MATCH_TIMEOUT_S
        ), f'node did not come up:\n{proc.log_text()}'
        yield rig
    finally:
        proc.close()
        rig.destroy()


# --- tests (file order matters: the first runs before any input, SIGINT stops the node) ---


def test_waiting_for_input(rig: Rig) -> None:
    d = rig.wait_diag(lambda d: True)
    assert d['_level'] == LEVEL['WARN'] and 'waiting for' in d['_message'], d
    assert (
        d['initialised'] == 'false'
        and d['published'] == '0'
        and d['estimator'] == PARAMS['estimator']
    )
    assert d['_hardware_id'] == 'sun_mag_attitude'


def test_converges_and_tracks_the_truth(rig: Rig) -> None:
    rig.prime()
    first = rig.last_good
    # (priming may lose any message to discovery: e.g. sun and field before the first GNSS fix)
    primed = rig.counters()
    stamps = rig.feed(SETTLE_S + 180)
    # every stamp sent after the node first answered has exactly one output of each kind, at that
    # stamp
    for s in stamps:
        assert len(rig.att[s]) == 1 and len(rig.euler[s]) == 1, (
            s,
            len(rig.att[s]),
            len(rig.euler[s]),
        )
    assert set(rig.att) <= set(STAMPS) and set(rig.euler) <= set(STAMPS)
    errors, rate_errors, sigmas, rate_sigmas, late = [], [], [], [], []
    for s in stamps:
        msg, eul = rig.att[s][0], rig.euler[s][0]
        check_sane(msg)
        assert (
            eul.header.frame_id == PARAMS['orbit_frame_id']
            and eul.header.stamp == msg.header.stamp
        )
        truth = BY_STAMP[s]
        err = att_error_rad(msg)
        if s - first < SETTLE_S * NS:
            continue
        errors.append(err)
        w = msg.twist.twist.angular
        rate_errors.append(float(np.linalg.norm(np.array([w.x, w.y, w.z]) - truth.omega_b_rad_s)))
        rate_sigmas.append(
            math.sqrt(float(np.trace(np.asarray(msg.twist.covariance).reshape(6, 6)[3:, 3:])))
        )
        late.append(s - first >= LATE_S * NS)
        cov = np.asarray(msg.pose.covariance).reshape(6, 6)[3:, 3:]
        sigmas.append(math.sqrt(float(np.trace(cov))))
        # Euler angles: (a) exactly those of the published quaternion in the published orbit
        # frame (position + velocity, the latter back from body axes), (b) those of the truth
        # to within the attitude error (for these near-zero angles the 3-2-1 angles are, to
        # first order, the components of the rotation vector, so each differs from the
        # truth's by at most the rotation angle; 1.1x for the few-degree offsets).
        e = np.array([eul.vector.x, eul.vector.y, eul.vector.z])
        r = np.array(
            [msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z]
        )
        v_b = np.array(
            [msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z]
        )
        r_q = quat_to_dcm(quat(msg))
        own = euler321_from_dcm(r_q.T @ orbit_frame_dcm(r, r_q @ v_b).T)
        assert np.allclose(wrap(e - own), 0.0, atol=1e-9), (e, own)
        assert np.all(np.abs(wrap(e - truth_euler(truth))) <= 1.1 * err + 1e-6), (
            np.degrees(e),
            np.degrees(truth_euler(truth)),
            math.degrees(err),
        )
    errors_a, rate_a, late_a = np.array(errors), np.array(rate_errors), np.array(late)
    print(
        f'\nattitude error after {SETTLE_S} s: mean {np.degrees(errors_a.mean()):.3f} deg, max '
        f'{np.degrees(errors_a.max()):.3f} deg '
        f'(bounds {math.degrees(ATT_MEAN_RAD):.3f} / {math.degrees(ATT_MAX_RAD):.3f}), reported '
        'sqrt(trace) mean '
        f'{np.degrees(np.mean(sigmas)):.3f} deg; rate error after {LATE_S} s mean '
        f'{np.degrees(rate_a[late_a].mean()):.5f} deg/s '
        f'(bound {RATE_MEAN_DEG_S}), reported sqrt(trace) '
        f'{np.degrees(np.mean(np.array(rate_sigmas)[late_a])):.5f} deg/s'
    )
    assert errors_a.max() < ATT_MAX_RAD and errors_a.mean() < ATT_MEAN_RAD
    # the covariances are honest: even if all of it lay on one axis, |error| > 4 sqrt(trace P)
    # has probability P(chi2_1 > 16) = 6e-5 for a consistent filter
    assert np.all(errors_a < 4.0 * np.array(sigmas))
    assert np.all(rate_a < 4.0 * np.array(rate_sigmas))
    assert np.degrees(rate_a[late_a].mean()) < RATE_MEAN_DEG_S
    d = rig.wait_diag(
        lambda d: int(d['published']) == rig.n_outputs()
        and float(d['accepted.mag']) >= len(stamps)
    )
    assert (
        d['initialised'] == 'true' and d['_level'] == LEVEL['OK'] and d['_message'] == 'tracking'
    ), d
    assert (
        d['eclipse'] == 'false' and int(d['initialisations']) == 1 and int(d['divergences']) == 0
    )
    assert float(d['time_since_sun_s']) == 0.0 and float(d['time_since_mag_s']) == 0.0
    assert int(d['accepted.sun']) + int(d['rejected.sun']) == int(d['accepted.mag']) + int(
        d['rejected.mag']
    )
    assert int(d['rejected.sun']) + int(d['rejected.mag']) <= 0.01 * len(
        stamps
    )  # gate at chi2 99.9 %
    assert math.isfinite(float(d['last_nis.sun'])) and math.isfinite(float(d['last_nis.mag']))
    assert 0.0 < float(d['attitude_sigma_deg']) < math.degrees(ATT_MAX_RAD)
    drops = {
        k: v for k, v in numeric(d).items() if k.startswith('drop.') and v != primed.get(k, 0)
    }
    assert not drops, (drops, primed)


def test_either_arrival_order_gives_one_fused_output(rig: Rig) -> None:
    before = rig.counters()
    stamps = []
    for i in range(6):
        stamps += rig.feed(1, order='mag_first' if i % 2 == 0 else 'sun_first')
    d = rig.wait_diag(lambda d: int(d['published']) == before['published'] + len(stamps))
    after = numeric(d)
    for s in stamps:
        assert len(rig.att[s]) == 1 and len(rig.euler[s]) == 1
        check_sane(rig.att[s][0])
    # one output per stamp, and both halves of each epoch went into it
    for kind in ('sun', 'mag'):
        assert after[f'accepted.{kind}'] + after[f'rejected.{kind}'] - before[
            f'accepted.{kind}'
        ] - before[f'rejected.{kind}'] == len(stamps)
    assert {k: v for k, v in after.items() if k.startswith('drop.')} == {
        k: v for k, v in before.items() if k.startswith('drop.')
    }


def _rotated(v: np.ndarray, angle_rad: float) -> np.ndarray:
    """``v`` turned by ``angle_rad`` about an axis normal to it."""
    axis = np.cross(v, [0.0, 0.0, 1.0] if abs(v[2]) < 0.9 else [1.0, 0.0, 0.0])
    axis /= np.linalg.norm(axis)
    return v * math.cos(angle_rad) + np.cross(axis, v) * math.sin(angle_rad)


def test_sun_quality_is_matched_by_stamp_in_either_order(rig: Rig) -> None:
    # A sun vector off the truth by an angle whose tangent residual sin(angle) is √(3 gate) times
    # the fallback 1σ, hypot(sun_sigma_rad, sun_model_error_rad), that the filter uses when no
    # quality matches: NIS ≈ 3 × gate_nis (the prior attitude σ of a few tenths of a degree
    # adds little to S), rejected. With a driver 1σ of 3 × sin(angle) the NIS is ≈ 1/9 of one:
    # accepted. So the outcome shows whether the quality of the stamp was used, whichever of
    # the two messages arrived first.
    fallback = math.hypot(PARAMS['sun_sigma_rad'], PARAMS['sun_model_error_rad'])
    residual = fallback * math.sqrt(3.0 * PARAMS['gate_nis'])
    assert residual < 0.9
    off = math.asin(residual)
    big_sigma = 3.0 * residual
    for order, quality_used in (
        ('quality_after', True),
        ('quality_first', True),
        ('no_quality', False),
    ):
        rig.feed(3)  # settle on good epochs
        before = rig.counters()
        k = rig.k
        rig.k += 1
        st = ns_to_stamp(STAMPS[k])
        rig.gnss_pub.publish(gnss_msg(st, TRUTH[k].gnss_r_i_m, TRUTH[k].gnss_v_i_m_s))
        m = MagneticField()
        m.header.stamp = st
        m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z = (
            float(x) for x in TRUTH[k].mag_meas_b_t
        )
        rig.mag_pub.publish(m)
        sun = vector_msg(st, _rotated(SUN_MEAS[k], off))
        quality = vector_msg(st, np.array([8.0, 1e-3, big_sigma]))
        if order == 'quality_first':
            rig.quality_pub.publish(quality)
            rig.spin_until(lambda: False, HALF_GAP_S)
        rig.sun_pub.publish(sun)
        if order == 'quality_after':  # the driver's order: vector, then quality
            rig.spin_until(lambda: False, HALF_GAP_S)
            rig.quality_pub.publish(quality)
        assert rig.spin_until(lambda: rig.att[STAMPS[k]] and rig.euler[STAMPS[k]]), order
        d = rig.wait_diag(lambda d: int(d['published']) == rig.n_outputs())
        after = numeric(d)
        assert len(rig.att[STAMPS[k]]) == 1
        assert after['accepted.sun'] - before['accepted.sun'] == (1 if quality_used else 0), order
        assert after['rejected.sun'] - before['rejected.sun'] == (0 if quality_used else 1), order
        if quality_used:
            assert float(d['last_nis.sun']) < 0.5, (order, d['last_nis.sun'])
        assert att_error_rad(rig.att[STAMPS[k]][0]) < ATT_MAX_RAD, order
    rig.last_good = STAMPS[rig.k - 1]
    rig.feed(2)


def test_bad_inputs_are_counted_and_survived(rig: Rig) -> None:
    before = rig.counters()
    expected: dict[str, int] = defaultdict(int)
    wall_ns = time.time_ns()
    cases: list[tuple[str, dict[str, Any], dict[str, int], bool]] = [
        # (name, send() keywords, expected drop counters, output at the stamp?)
        (
            'NaN sun vector',
            {'sun_b': np.array([math.nan, 0.0, 1.0])},
            {'drop.invalid_vector': 1},
            True,
        ),
        ('zero-norm magnetometer', {'mag_b_t': np.zeros(3)}, {'drop.invalid_vector': 1}, True),
        (
            'Inf magnetometer',
            {'mag_b_t': np.array([math.inf, 0.0, 0.0])},
            {'drop.invalid_vector': 1},
            True,
        ),
        (
            'non-unit sun vector',
            {'sun_b': 1.1 * SUN_MEAS[rig.k]},
            {'drop.invalid_vector': 1},
            True,
        ),
        ('zero stamp', {'stamp': 0, 'gnss': False}, {'drop.zero_stamp': 2}, False),
        ('stale stamp', {'stamp': -NS // 2, 'gnss': False}, {'drop.stale_measurement': 2}, False),
        (
            'future stamp',
            {'stamp': wall_ns + 60 * NS, 'gnss': False},
            {'drop.future_stamp': 2},
            False,
        ),
        (
            'NaN GNSS fix',
            {'gnss_r_i_m': np.array([math.nan, 0.0, 0.0])},
            {'drop.nonfinite_orbit': 1},
            True,
        ),
    ]
    for name, kw, bumps, has_output in cases:
        if kw.get('stamp') is not None and kw['stamp'] < 0:
            kw = {**kw, 'stamp': rig.last_good + kw['stamp']}  # before the filter time
        if has_output:
            (stamp,) = rig.feed(1, **kw)
            check_sane(rig.att[stamp][0])
            assert att_error_rad(rig.att[stamp][0]) < ATT_MAX_RAD, name
        else:
            stamp = rig.send(rig.k, **kw)
        for key, n in bumps.items():
            expected[key] += n
        # a good epoch right after: answered, and it proves the bad one was processed
        (good,) = rig.feed(1)
        assert len(rig.att[good]) == 1 and att_error_rad(rig.att[good][0]) < ATT_MAX_RAD, name
        if not has_output:
            assert not rig.att.get(stamp), f'{name}: published'
    d = rig.wait_diag(lambda d: int(d['published']) == rig.n_outputs())
    after = numeric(d)
    for key in set(after) | set(expected):
        if key.startswith('drop.'):
            assert after.get(key, 0) - before.get(key, 0) == expected.get(key, 0), (
                key,
                after.get(key, 0) - before.get(key, 0),
            )
    for msgs in rig.att.values():
        for msg in msgs:
            check_sane(msg)
    assert rig.proc.proc.poll() is None, 'node died'
    log = rig.proc.log_text()
    assert 'dropped' in log and 'Traceback' not in log


def test_dipole_commands_are_used_and_bad_ones_dropped(rig: Rig) -> None:
    # the rig sends no commands elsewhere (the filter follows the control torque as a
    # disturbance); here a valid command, then a NaN, an impossible (200 A*m^2) and an
    # out-of-order one: the valid one is counted, the others dropped by reason, outputs sane
    before = rig.wait_diag(lambda d: True)
    s = TRUTH[rig.k]
    rig.dipole_pub.publish(vector_msg(ns_to_stamp(s.stamp_ns), s.dipole_b_am2))
    rig.dipole_pub.publish(
        vector_msg(ns_to_stamp(s.stamp_ns + NS // 2), np.array([math.nan, 0.0, 0.0]))
    )
    rig.dipole_pub.publish(
        vector_msg(ns_to_stamp(s.stamp_ns + NS // 2), np.array([200.0, 0.0, 0.0]))
    )
    rig.dipole_pub.publish(vector_msg(ns_to_stamp(s.stamp_ns - NS // 2), s.dipole_b_am2))
    for stamp in rig.feed(3):
        check_sane(rig.att[stamp][0])
        assert att_error_rad(rig.att[stamp][0]) < ATT_MAX_RAD
    d = rig.wait_diag(lambda d: int(d['dipole_commands']) > int(before['dipole_commands']))
    assert int(d['dipole_commands']) - int(before['dipole_commands']) == 1, d
    d = rig.wait_diag(lambda d: float(d.get('drop.out_of_order_dipole', 0)) >= 1)
    assert float(d['drop.invalid_dipole']) - float(before.get('drop.invalid_dipole', 0)) == 2, d
    assert (
        float(d['drop.out_of_order_dipole']) - float(before.get('drop.out_of_order_dipole', 0))
        == 1
    ), d
    assert 'residual_dipole_am2' in d and rig.proc.proc.poll() is None


def test_eclipse_field_only(rig: Rig) -> None:
    # no sun for 8 s of stamps (> 5 s): eclipse, and the field keeps the outputs coming
    stamps = rig.feed(8, sun=False)
    for s in stamps:
        assert len(rig.att[s]) == 1
        check_sane(rig.att[s][0])
        assert att_error_rad(rig.att[s][0]) < ATT_MAX_RAD
    d = rig.wait_diag(lambda d: d['eclipse'] == 'true')
    assert (
        d['_level'] == LEVEL['WARN']
        and 'eclipse' in d['_message']
        and float(d['time_since_sun_s']) >= 5.0
    ), d
    rig.feed(2)
    d = rig.wait_diag(lambda d: d['eclipse'] == 'false')
    assert d['_level'] == LEVEL['OK'] and d['_message'] == 'tracking', d


def test_magnetometer_dropout_is_an_error(rig: Rig) -> None:
    # sun only for 7 s of stamps: outputs continue (sun updates), diagnostics ERROR after 5 s
    stamps = rig.feed(7, mag=False)
    for s in stamps:
        check_sane(rig.att[s][0])
    d = rig.wait_diag(lambda d: d['_level'] == LEVEL['ERROR'])
    assert 'no magnetometer' in d['_message'] and float(d['time_since_mag_s']) > 5.0, d
    rig.feed(2)
    d = rig.wait_diag(lambda d: d['_level'] == LEVEL['OK'])
    assert d['_message'] == 'tracking'


def test_missing_orbit(rig: Rig) -> None:
    limit = int(PARAMS['orbit_max_extrapolation_s'])
    before = rig.counters()
    last_fix = rig.last_good
    # without GNSS the orbit is extrapolated for orbit_max_extrapolation_s, then missing
    covered = rig.feed(limit, gnss=False)
    assert covered[-1] - last_fix == limit * NS
    missing = rig.feed(5, gnss=False, expect_output=False)
    # every missing stamp is dropped (the newest by the max_wait_s flush) before GNSS resumes:
    # a fix arriving first would put the waiting stamp back within reach of the extrapolation
    d = rig.wait_diag(
        lambda d: numeric(d).get('drop.missing_orbit', 0) - before.get('drop.missing_orbit', 0)
        == 2 * len(missing)
    )
    (resumed,) = rig.feed(1)
    assert all(len(rig.att[s]) == 1 for s in covered) and not any(rig.att.get(s) for s in missing)
    check_sane(rig.att[resumed][0])
    assert att_error_rad(rig.att[resumed][0]) < ATT_MAX_RAD
    d = rig.wait_diag(lambda d: int(d['published']) == rig.n_outputs())
    assert numeric(d)['drop.missing_orbit'] - before.get('drop.missing_orbit', 0) == 2 * len(
        missing
    )  # sun + field


def test_future_stamped_fix_or_epoch_does_not_blind_the_node(rig: Rig) -> None:
    """
    Issue 14.1: one ``gnss/odom`` stamped +3600 s while good data flows, later one whole epoch.

    (fix, field, sun) stamped +2 h. The node's wall clock (2026) cannot judge stamps of 2021 data,
    so the outliers are taken; the next REANCHOR_AFTER epochs show they were the outliers (their
    fixes re-anchor the orbit buffer's gate, their stale measurements restart the filter) and every
    epoch after them is answered again — also beyond orbit_max_extrapolation_s of the last good
    fix, where a blocked orbit buffer dropped everything as missing_orbit. (+2 h for the whole
    epoch: beyond max_outage_s; one QUEST solution does not restart a filter that fits
    init_epochs of them, so the epochs after the outlier are answered.).
    """
    n_after = int(PARAMS['orbit_max_extrapolation_s']) + 10
    before = rig.counters()
    st = ns_to_stamp(rig.last_good + 3600 * NS)
    rig.gnss_pub.publish(gnss_msg(st, TRUTH[rig.k].gnss_r_i_m, TRUTH[rig.k].gnss_v_i_m_s))
    answered = rig.feed(
        n_after
    )  # the first two fixes after it are refused, the extrapolation bridges them
    check_sane(rig.att[answered[-1]][0])
    assert att_error_rad(rig.att[answered[-1]][0]) < ATT_MAX_RAD
    d = rig.wait_diag(lambda d: int(d['published']) == rig.n_outputs())
    after = numeric(d)
    assert (
        after['drop.out_of_order_orbit'] - before.get('drop.out_of_order_orbit', 0)
        == REANCHOR_AFTER - 1
    ), d
    assert after.get('drop.missing_orbit', 0) == before.get('drop.missing_orbit', 0), d
    assert after['orbit_reanchors'] - before['orbit_reanchors'] == 1, d

    before = after
    rig.send(rig.k, stamp=rig.last_good + 7200 * NS)
    rig.k += 1
    # the +2 h epoch is beyond max_outage_s, but its QUEST is only one of the init_epochs
    # solutions a restart fits: the filter is not restarted there, so the epochs after it are
    # not stale and are answered (the orbit extrapolated over the refused fixes)
    rig.feed(REANCHOR_AFTER)
    answered = rig.feed(n_after)
    check_sane(rig.att[answered[-1]][0])
    assert att_error_rad(rig.att[answered[-1]][0]) < ATT_MAX_RAD
    d = rig.wait_diag(lambda d: int(d['published']) == rig.n_outputs())
    after = numeric(d)
    assert (
        after['drop.out_of_order_orbit'] - before['drop.out_of_order_orbit'] == REANCHOR_AFTER - 1
    ), d
    assert after.get('drop.missing_orbit', 0) == before.get('drop.missing_orbit', 0), d
    # the orbit buffer re-anchors on the outlier's fix as before; the filter is not restarted
    assert (
        after['orbit_reanchors'] - before['orbit_reanchors'] == 1
        and after['filter_restarts'] - before['filter_restarts'] == 0
    ), d


def test_diagnostics_say_error_while_nothing_is_published(rig: Rig) -> None:
    """
    Issue 14.1: inputs flow but every stamp is dropped.

    (no orbit: GNSS stops and the stamps jump beyond the extrapolation limit) for longer than
    NO_OUTPUT_ERROR_S of wall time: the diagnostics say ERROR naming the drop, not "tracking"; once
    GNSS is back, attitude resumes.
    """
    before = rig.counters()
    published = int(before['published'])
    rig.k += int(PARAMS['orbit_max_extrapolation_s']) + 5
    t_end = time.monotonic() + NO_OUTPUT_ERROR_S + 2.0
    sent = []
    while time.monotonic() < t_end:
        sent.append(rig.send(rig.k, gnss=False))
        rig.k += 1
        rig.spin_until(lambda: False, 0.2)
    d = rig.wait_diag(lambda d: d['_level'] == LEVEL['ERROR'])
    assert 'no attitude published' in d['_message'] and 'missing_orbit' in d['_message'], d
    assert int(d['published']) == published and not any(rig.att.get(s) for s in sent), d
    rig.prime()
    rig.feed(3)
    d = rig.wait_diag(lambda d: d['_level'] == LEVEL['OK'])
    assert d['_message'] == 'tracking', d


def test_bad_configuration_exits_2(tmp_path: Path) -> None:
    cases = {  # override -> the key the log must name
        'estimator:=foo': 'estimator',
        # 8 values
        'inertia_b_kg_m2:=[0.6349, 0.0, 0.0, 0.0, 0.796, 0.0, 0.0, 0.0]': 'inertia_b_kg_m2',
        'wheel_axis_b:=[0.0, -2.0, 0.0]': 'wheel_axis_b',  # not unit
        'gate_nis:=0.0': 'gate_nis',  # rclpy's own range check
    }
    procs = [
        (o, key, start_node(tmp_path / f'bad{i}.log', o))
        for i, (o, key) in enumerate(cases.items())
    ]
    assert_exit_2_naming_the_key(procs)


def test_sigint_exits_zero(rig: Rig) -> None:
    assert rig.proc.proc.poll() is None
    assert rig.proc.stop(signal.SIGINT, timeout=EXIT_TIMEOUT_S) == 0, rig.proc.log_text()
    assert 'Traceback' not in rig.proc.log_text()


def test_use_sim_time_future_check_follows_clock_and_sigterm(
    probe: tuple[Any, Any], tmp_path: Path
) -> None:
    node, executor = probe
    proc = start_node(tmp_path / 'sim_time.log', 'use_sim_time:=true')
    rig = Rig(proc=proc, node=node, executor=executor)
    try:
        assert rig.spin_until(
            lambda: rig.matched() and rig.clock_pub.get_subscription_count() > 0, MATCH_TIMEOUT_S
        ), proc.log_text()

        def clock(stamp: int) -> None:
            rig.clock_pub.publish(Clock(clock=ns_to_stamp(stamp)))

        # the node's clock follows /clock: its diagnostics come stamped with our times (the
        # clock subscription is best effort, so keep publishing until it has matched)
        sent_clock: set[int] = set()
        warmup = STAMPS[0] - 10 * NS
        for j in range(100):
            sent_clock.add(warmup + j * NS // 4)
            clock(warmup + j * NS // 4)
            if rig.spin_until(lambda: sent_clock & set(rig.diag_stamps), 0.1):
                break
        assert sent_clock & set(rig.diag_stamps), proc.log_text()
        for i in range(100):  # prime, the clock one step ahead of the data
            clock(STAMPS[rig.k])
            stamp = rig.send(rig.k)
            rig.k += 1
            if rig.spin_until(lambda: rig.att[stamp], 0.4):
                break
        assert rig.att[stamp], proc.log_text()
        for _ in range(10):
            clock(STAMPS[rig.k])
            rig.feed(1)
        # 20 s ahead of the sim clock (though 5 years behind the wall clock): dropped
        now = STAMPS[rig.k - 1]
        ahead = STAMPS[rig.k + 19]
        assert ahead - now > PARAMS['max_future_s'] * NS
        rig.send(rig.k + 19, gnss=False)
        clock(now + 2 * NS)  # more than a diagnostics period later
        d = rig.wait_diag(lambda d: float(d.get('drop.future_stamp', 0)) == 2)
        assert not rig.att.get(ahead) and int(d['published']) == rig.n_outputs(), d
        # within max_future_s of the clock: accepted; then the same epoch once the clock has caught
        # up
        near = rig.send(rig.k + 4)
        assert rig.spin_until(lambda: rig.att[near]), proc.log_text()
        clock(ahead)
        rig.send(
            rig.k + 19
        )  # the clock stays here: the max_wait_s flush must not need /clock to move
        # (both outputs of the stamp in before the signal: it must not land between them)
        assert rig.spin_until(lambda: rig.att[ahead] and rig.euler[ahead]), proc.log_text()
        check_sane(rig.att[ahead][0])
        assert att_error_rad(rig.att[ahead][0]) < ATT_MAX_RAD
        assert proc.stop(signal.SIGTERM, timeout=EXIT_TIMEOUT_S) == 0, proc.log_text()
        assert 'Traceback' not in proc.log_text()
    finally:
        proc.close()
        rig.destroy()
