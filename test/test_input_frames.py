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
Input frames of ``sun_mag_attitude``.

(:mod:`ipss_ros.core.attitude.input_frames`) and the node's checks.

Core, against independent expectations:

* an ECEF (ITRS) GNSS fix is converted to the inertial frame with the simulator's Earth-rotation
  model. The oracle is skyfield's own frame machinery: the inertial state is turned into ITRS
  position and velocity with ``ICRF.frame_xyz_and_velocity(itrs)`` (skyfield's rotation and its
  time derivative, an implementation independent of our ``ω⊕ × r``), and the conversion must give
  the inertial state back. Tolerances: position 5 cm — our rotation uses the truncated IAU 2000B
  nutation (ephemeris: ~1 mas from the full IAU 2000A that the oracle's time object uses; 1 mas at
  7000 km is 3.4 cm); velocity 1 mm/s — skyfield's dR/dt also holds the precession–nutation rate
  and the polar-motion tilt of the pole, both neglected in ``ω⊕ × r`` (≲ 1e-4 m/s at 7000 km),
  while the ``ω⊕ × r`` term itself is ~500 m/s, so a conversion without it fails by five orders of
  magnitude;
* a magnetometer reading in the sensor frame is rotated by the mounting quaternion (checked
  against scipy's ``Rotation``, an independent quaternion implementation);
* every other frame raises ``wrong_frame``; a bad mounting quaternion or colliding frame ids are
  configuration errors naming the key.

Node: ``sun_mag_attitude`` fed a simulated pass with ``gnss/odom`` in ECEF and the magnetometer in
its own, rotated frame tracks the true attitude as closely as the single-frame bound allows (as
``test_sun_mag_attitude_node`` with inertial / body inputs); inputs in other frames are dropped,
counted as ``drop.wrong_frame``, and the node keeps publishing.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator
import math
import sys
from typing import Any

from conftest import REPO_ROOT, RosHandle, StartNode
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from ipss_ros.core.attitude.input_frames import InputFrames
from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import quat_angle_rad
from ipss_ros.core.sim.simulator import Simulator
from ipss_ros.core.world import ephemeris
from ipss_ros.nodes.common import ns_to_stamp, stamp_to_ns
from ipss_ros.params.files import node_values
from ipss_ros.params.truth_sim import build_sim_config
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import MagneticField

CONFIG = REPO_ROOT / 'config' / 'qsat.yaml'
AU_M = 149_597_870_700.0
DAY_S = 86_400.0
#: A mounting that is far from the identity (a reading left unrotated is off by ~100°).
Q_BM = Rotation.from_euler('zyx', [100.0, -30.0, 45.0], degrees=True).as_quat()  # x, y, z, w


def frames(**kw: Any) -> InputFrames:
    args = {
        'body_frame_id': 'qsat_body',
        'inertial_frame_id': 'eci',
        'ecef_frame_id': 'ecef',
        'gnss_frame_id': 'qsat_gnss',
        'magnetometer_frame_id': 'qsat_magnetometer',
        'magnetometer_q_bm': tuple(Q_BM),
    }
    args.update(kw)
    return InputFrames(**args)


def skyfield_ecef(
    stamp_ns: int, r_i_m: np.ndarray, v_i_m_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """
    ITRS position [m] and velocity w.r.t. ITRS [m/s] of an inertial.

    (GCRS-axes) state, by skyfield.
    """
    from skyfield.framelib import itrs
    from skyfield.positionlib import ICRF

    t = ephemeris.skyfield_time(np.array([stamp_ns]))
    t = t[0] if t.shape else t
    pos = ICRF(r_i_m / AU_M, v_i_m_s / AU_M * DAY_S, t, center=399)
    r, v = pos.frame_xyz_and_velocity(itrs)
    return np.asarray(r.m), np.asarray(v.km_per_s) * 1e3


@pytest.mark.parametrize('stamp_ns', [1_616_641_485_000_000_000, 1_711_000_000_000_000_000])
def test_ecef_fix_is_converted_with_the_earth_rotation_and_its_velocity_term(
    stamp_ns: int,
) -> None:
    r_i = np.array([3.1e6, -5.2e6, 3.4e6])
    v_i = np.array([4.1e3, 3.9e3, 2.2e3])
    r_e, v_e = skyfield_ecef(stamp_ns, r_i, v_i)
    got_r, got_v = frames().orbit_fix_to_inertial(
        stamp_ns=stamp_ns, frame_id='ecef', child_frame_id='qsat_gnss', r_m=r_e, v_m_s=v_e
    )
    np.testing.assert_allclose(
        got_r, r_i, rtol=0, atol=0.05
    )  # IAU 2000B vs 2000A nutation (docstring)
    np.testing.assert_allclose(got_v, v_i, rtol=0, atol=1e-3)
    assert np.linalg.norm(v_e - v_i) > 100.0  # the frames really differ (rotation + ω × r)
    # an inertial fix passes unchanged
    same_r, same_v = frames().orbit_fix_to_inertial(
        stamp_ns=stamp_ns, frame_id='eci', child_frame_id='qsat_gnss', r_m=r_i, v_m_s=v_i
    )
    assert same_r.tolist() == r_i.tolist() and same_v.tolist() == v_i.tolist()


def test_magnetometer_frame_is_rotated_by_the_mounting() -> None:
    b_b = np.array([1.2e-5, -3.1e-5, 2.0e-5])
    b_m = Rotation.from_quat(Q_BM).inv().apply(b_b)  # what the sensor reads
    np.testing.assert_allclose(
        frames().field_to_body('qsat_magnetometer', b_m), b_b, rtol=0, atol=1e-18
    )
    assert frames().field_to_body('qsat_body', b_b).tolist() == b_b.tolist()


@pytest.mark.parametrize(
    ('call', 'text'),
    [
        (lambda f: f.field_to_body('imu_link', [1e-5, 0, 0]), "magnetometer: frame_id 'imu_link'"),
        (lambda f: f.field_to_body('', [1e-5, 0, 0]), "magnetometer: frame_id ''"),
        (
            lambda f: f.check_body('ipss/sun_vector', 'camera'),
            "ipss/sun_vector: frame_id 'camera'",
        ),
        (
            lambda f: f.orbit_fix_to_inertial(
                stamp_ns=1,
                frame_id='map',
                child_frame_id='qsat_gnss',
                r_m=[7e6, 0, 0],
                v_m_s=[0, 7e3, 0],
            ),
            "gnss/odom: frame_id 'map'",
        ),
        (
            lambda f: f.orbit_fix_to_inertial(
                stamp_ns=1,
                frame_id='eci',
                child_frame_id='qsat_body',
                r_m=[7e6, 0, 0],
                v_m_s=[0, 7e3, 0],
            ),
            "child_frame_id 'qsat_body'",
        ),
    ],
)
def test_other_frames_are_wrong_frame(call: Any, text: str) -> None:
    with pytest.raises(InputError, match='wrong_frame') as err:
        call(frames())
    assert err.value.reason == 'wrong_frame' and text in str(err.value)


def test_ecef_and_sensor_frame_can_be_switched_off() -> None:
    f = frames(ecef_frame_id='', magnetometer_frame_id='')
    with pytest.raises(InputError, match='wrong_frame'):
        f.orbit_fix_to_inertial(
            stamp_ns=1,
            frame_id='ecef',
            child_frame_id='qsat_gnss',
            r_m=[7e6, 0, 0],
            v_m_s=[0, 7e3, 0],
        )
    with pytest.raises(InputError, match='wrong_frame'):
        f.field_to_body('qsat_magnetometer', [1e-5, 0, 0])


@pytest.mark.parametrize(
    ('kw', 'key'),
    [
        ({'magnetometer_q_bm': (0.0, 0.0, 0.0, 2.0)}, 'magnetometer_q_bm'),
        ({'magnetometer_q_bm': (math.nan, 0.0, 0.0, 1.0)}, 'magnetometer_q_bm'),
        ({'gnss_frame_id': ''}, 'gnss_frame_id'),
        ({'ecef_frame_id': 'eci'}, 'inertial_frame_id'),
        ({'magnetometer_frame_id': 'qsat_body'}, 'body_frame_id'),
    ],
)
def test_bad_frame_configuration_names_the_key(kw: dict[str, Any], key: str) -> None:
    with pytest.raises(ConfigError) as err:
        frames(**kw)
    assert err.value.key == key


# --- the node ----------------------------------------------------------------------------------

N_EPOCHS = 150
SETTLE_S = 60
SUN_NOISE_RAD = math.radians(0.2)
RELIABLE = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=200, reliability=ReliabilityPolicy.RELIABLE
)
UP_TIMEOUT_S = 30.0
MSG_TIMEOUT_S = 10.0


@pytest.fixture(scope='module')
def truth() -> list[Any]:
    values = node_values(CONFIG, 'truth_sim')
    values.update(scenario='equinox_ltdn18', albedo=False, duration_s=float(N_EPOCHS - 1))
    return list(Simulator(build_sim_config(values)))


class Feeder:
    """Publishes the simulated epochs to the node in chosen frames and collects its outputs."""

    def __init__(self, ros: RosHandle) -> None:
        n = ros.node
        self.ros = ros
        self.gnss = n.create_publisher(Odometry, 'gnss/odom', RELIABLE)
        self.mag = n.create_publisher(MagneticField, 'magnetometer', RELIABLE)
        self.sun = n.create_publisher(Vector3Stamped, 'ipss/sun_vector', RELIABLE)
        self.att: dict[int, list[Odometry]] = defaultdict(list)
        self.diags: list[dict[str, str]] = []
        self.subs = [
            n.create_subscription(
                Odometry,
                'attitude',
                lambda m: self.att[stamp_to_ns(m.header.stamp)].append(m),
                RELIABLE,
            ),
            n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50),
        ]
        self.rng = np.random.default_rng(7)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.diags += [
            {kv.key: kv.value for kv in s.values}
            for s in msg.status
            if s.name == 'sun_mag_attitude: attitude'
        ]

    def matched(self) -> bool:
        return all(
            p.get_subscription_count() > 0 for p in (self.gnss, self.mag, self.sun)
        ) and all(s.get_publisher_count() > 0 for s in self.subs)

    def send(
        self,
        s: Any,
        *,
        gnss_frame: tuple[str, str] = ('ecef', 'qsat_gnss'),
        mag_frame: str = 'qsat_magnetometer',
        sun_frame: str = 'qsat_body',
    ) -> int:
        st = ns_to_stamp(s.stamp_ns)
        g = Odometry()
        g.header.stamp, (g.header.frame_id, g.child_frame_id) = st, gnss_frame
        r, v = (
            skyfield_ecef(s.stamp_ns, s.gnss_r_i_m, s.gnss_v_i_m_s)
            if gnss_frame[0] == 'ecef'
            else (s.gnss_r_i_m, s.gnss_v_i_m_s)
        )
        g.pose.pose.position.x, g.pose.pose.position.y, g.pose.pose.position.z = (
            float(x) for x in r
        )
        g.twist.twist.linear.x, g.twist.twist.linear.y, g.twist.twist.linear.z = (
            float(x) for x in v
        )
        g.pose.pose.orientation.w = 1.0
        self.gnss.publish(g)
        m = MagneticField()
        m.header.stamp, m.header.frame_id = st, mag_frame
        b = (
            Rotation.from_quat(Q_BM).inv().apply(s.mag_meas_b_t)
            if mag_frame == 'qsat_magnetometer'
            else s.mag_meas_b_t
        )
        m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z = (float(x) for x in b)
        self.mag.publish(m)
        sv = s.sun_b + self.rng.normal(scale=SUN_NOISE_RAD, size=3)
        sun = Vector3Stamped()
        sun.header.stamp, sun.header.frame_id = st, sun_frame
        sun.vector.x, sun.vector.y, sun.vector.z = (float(x) for x in sv / np.linalg.norm(sv))
        self.sun.publish(sun)
        self.ros.executor.spin_once(timeout_sec=0.001)
        return s.stamp_ns


@pytest.fixture
def node_and_feeder(start_node: StartNode, ros: RosHandle) -> Iterator[tuple[Any, Feeder]]:
    q = ','.join(f'{x:.12f}' for x in Q_BM)
    proc = start_node(
        [sys.executable, '-m', 'ipss_ros.nodes.sun_mag_attitude'],
        params_file=CONFIG,
        extra_args=['--ros-args', '-p', f'magnetometer_q_bm:=[{q}]'],
    )
    feeder = Feeder(ros)
    assert ros.spin_until(feeder.matched, UP_TIMEOUT_S), proc.log_text()
    yield proc, feeder


def test_node_tracks_with_ecef_gnss_and_a_rotated_magnetometer(
    truth: list[Any], node_and_feeder: tuple[Any, Feeder], ros: RosHandle
) -> None:
    proc, feeder = node_and_feeder
    first = None
    for s in truth[
        :40
    ]:  # until the node answers (a best-effort reader drops what comes before matching)
        stamp = feeder.send(s)
        if ros.spin_until(lambda: feeder.att[stamp], 0.4):
            first = stamp
            break
    assert first is not None, proc.log_text()[-3000:]
    rest = [s for s in truth if s.stamp_ns > first]
    for i, s in enumerate(rest):
        feeder.send(s)
        if i >= 5:
            waiting = rest[i - 5].stamp_ns
            assert ros.spin_until(lambda: feeder.att[waiting], MSG_TIMEOUT_S), proc.log_text()[
                -3000:
            ]
    last = rest[-1].stamp_ns
    assert ros.spin_until(lambda: feeder.att[last], MSG_TIMEOUT_S)
    # after convergence every epoch within 3 x the single-frame 1-sigma (as
    # test_sun_mag_attitude_node): the larger of the sun's 0.2 deg and the field's 250 nT / |B|
    by_stamp = {s.stamp_ns: s for s in truth}
    mag_sigma = 250e-9 / min(float(np.linalg.norm(s.mag_b_t)) for s in truth)
    bound = 3.0 * max(mag_sigma, SUN_NOISE_RAD)
    late = [st for st in feeder.att if st >= truth[0].stamp_ns + SETTLE_S * 1_000_000_000]
    assert len(late) >= N_EPOCHS - SETTLE_S - 10
    errors = [
        float(
            quat_angle_rad(
                [
                    feeder.att[st][0].pose.pose.orientation.x,
                    feeder.att[st][0].pose.pose.orientation.y,
                    feeder.att[st][0].pose.pose.orientation.z,
                    feeder.att[st][0].pose.pose.orientation.w,
                ],
                by_stamp[st].q_ib,
            )
        )
        for st in late
    ]
    assert max(errors) < bound, (math.degrees(max(errors)), math.degrees(bound))
    n_diags = len(feeder.diags)  # a status from after the last epoch (the node reports at 1 Hz)
    assert ros.spin_until(lambda: len(feeder.diags) > n_diags, 5.0), proc.log_text()[-3000:]
    assert feeder.diags[-1].get('drop.wrong_frame', '0') == '0', feeder.diags[-1]


def test_node_drops_inputs_in_other_frames_and_keeps_going(
    truth: list[Any], node_and_feeder: tuple[Any, Feeder], ros: RosHandle
) -> None:
    proc, feeder = node_and_feeder
    k = 0
    while True:  # prime with good inputs
        stamp = feeder.send(truth[k])
        k += 1
        if ros.spin_until(lambda: feeder.att[stamp], 0.4):
            break
        assert k < 40, proc.log_text()[-3000:]
    wrong = [
        {'gnss_frame': ('eci', 'qsat_body')},
        {'gnss_frame': ('map', 'qsat_gnss')},
        {'mag_frame': 'imu_link'},
        {'sun_frame': 'camera'},
    ]
    for kw in wrong:  # one wrong input per epoch (the other inputs of the epoch are fine)
        feeder.send(truth[k], **kw)
        k += 1
    want = len(wrong)
    assert ros.spin_until(
        lambda: feeder.diags and int(feeder.diags[-1].get('drop.wrong_frame', 0)) >= want,
        MSG_TIMEOUT_S,
    ), (feeder.diags[-1:], proc.log_text()[-3000:])
    assert int(feeder.diags[-1]['drop.wrong_frame']) == want
    good = feeder.send(truth[k])
    assert ros.spin_until(lambda: feeder.att[good], MSG_TIMEOUT_S), proc.log_text()[-3000:]
    assert proc.proc.poll() is None
    assert 'wrong_frame' in proc.log_text()
