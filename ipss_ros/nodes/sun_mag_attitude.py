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
``sun_mag_attitude``: three-axis attitude from the IPSS sun vector and a magnetometer.

A thin node around :class:`ipss_ros.core.attitude.pipeline.AttitudePipeline` (gyro-free
MEKF initialised from QUEST; its module docstring states the synchronisation policy).

Topics ``ipss/sun_vector`` (``geometry_msgs/Vector3Stamped``, unit, body frame) and, when present,
``ipss/sun_quality`` (``Vector3Stamped``: ``vector.z`` = the driver's 1σ [rad]) — matched by stamp;
``magnetometer`` (``sensor_msgs/MagneticField``, tesla, body frame or the magnetometer's frame
``magnetometer_frame_id``, rotated by ``magnetometer_q_bm``); ``gnss/odom`` (``nav_msgs/Odometry``:
position and velocity of the satellite in the inertial frame or in ECEF ``ecef_frame_id``,
converted; ``child_frame_id`` = ``gnss_frame_id``, axes parallel to ``frame_id``);
``magnetorquer/dipole`` (``geometry_msgs/Vector3Stamped``, A·m², body frame: the dipole the
controller commands from the stamp until the next), which lets the filter model the control torque
(the pipeline's "Magnetorquer commands"; without it the control torque is followed as a
disturbance, with a larger random walk). All subscriptions are best effort, so reliable and
best-effort publishers both match.

    ``attitude`` (``nav_msgs/Odometry``): ``frame_id`` = inertial frame, ``child_frame_id`` =
    body frame; ``pose.pose.orientation`` = q_ib (body w.r.t. inertial), its covariance in the
    rotation block of ``pose.covariance`` (rotation about the inertial axes, rad²),
    ``pose.pose.position`` = the orbit position used [m]; ``twist.twist.angular`` = body rate
    w.r.t. inertial in body axes [rad/s] with its covariance, ``twist.twist.linear`` = the
    orbital velocity in body axes [m/s]. One message per processed stamp.

    ``attitude/euler_orbit`` (``geometry_msgs/Vector3Stamped``, ``frame_id`` = orbit frame):
    ``vector.x/y/z`` = roll, pitch, yaw [rad], the 3-2-1 Euler angles of the body w.r.t. the
    orbit frame (Fig. 19).

    ``/diagnostics``: filter state, innovations (last NIS per sensor), accepted/rejected
    updates, drops by reason, (re-)initialisations, eclipse, time since the last sun/field.

Every input's ``header.frame_id`` is checked (:mod:`ipss_ros.core.attitude.input_frames`); an
input in another frame is dropped and counted as ``drop.wrong_frame``.

Forms: :class:`SunMagAttitude` (``sun_mag_attitude``, active from the start) and
:class:`SunMagAttitudeManaged` (``sun_mag_attitude_managed``, a lifecycle node,
:mod:`ipss_ros.nodes.lifecycle`), one logic (:class:`SunMagAttitudeLogic`).

A stamp is processed as soon as both its sun vector and its field reading are in, or
``max_wait_s`` (wall time, also with use_sim_time) after its first message — e.g. in eclipse
— and stamps are processed in order. Once ``ipss/sun_quality`` has been seen, a sun vector
waits (at most ``max_wait_s`` from its own arrival) for the quality of its stamp, which the
driver publishes right after it, and its stamp waits for it.

Every input's stamp goes through the gate of :mod:`ipss_ros.core.stamps` before it is
used: ``invalid_stamp`` (nanosec ≥ 1e9), ``zero_stamp``, ``negative_stamp`` (a time after
2038 wrapped into int32), ``future_stamp`` — more than ``max_future_s`` ahead of the node
clock (wall time, ``/clock`` with use_sim_time; not judged before the first ``/clock``) —,
for every topic including ``gnss/odom`` and ``magnetorquer/dipole``, so a rejected stamp never
becomes the reference later data is compared with. Measurements older than the filter time
are dropped as ``stale_measurement``; the orbit buffer's own gate replaces a fix stamped ahead
of a run of later fixes (:class:`~ipss_ros.core.attitude.references.OrbitBuffer`). Impossible
values are dropped with a reason: a GNSS state outside an Earth orbit or faster than the
escape speed (``implausible_orbit``), a field stronger than the geomagnetic one
(``implausible_field``).

Diagnostics report what the node publishes: ERROR when inputs arrive but no attitude was
published for :data:`NO_OUTPUT_ERROR_S` (wall time), naming the most frequent recent drop.
"""

from __future__ import annotations

import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from ipss_ros.core.attitude.mekf import Mekf
from ipss_ros.core.attitude.pipeline import AttitudeOutput, AttitudePipeline, warm_up
from ipss_ros.core.attitude.references import check_field_b_t
from ipss_ros.core.errors import InputError
from ipss_ros.core.frames import covariance_6x6, quat_to_dcm
from ipss_ros.core.stamps import check_stamp_value, checked_stamp_ns, REANCHOR_AFTER
from ipss_ros.nodes.common import (
    declare_parameter_table,
    diagnostic_status,
    ns_to_stamp,
    OUTPUT_QOS_DEPTH,
    run,
    sensor_input_qos,
)
from ipss_ros.nodes.lifecycle import ManagedNode, NodeLogic
from ipss_ros.params.attitude import build_config, build_input_frames, PARAMETERS
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import MagneticField

NODE_NAME = 'sun_mag_attitude'
#: The /diagnostics status is named ``<fully qualified node name without the leading />: attitude``
#: (:data:`DIAGNOSTIC_NAME` for the node ``/sun_mag_attitude``).
DIAGNOSTIC_TASK = 'attitude'
DIAGNOSTIC_NAME = f'{NODE_NAME}: {DIAGNOSTIC_TASK}'
#: No sun vector for this long while the field flows → reported as eclipse [s of stamp time].
ECLIPSE_AFTER_S = 5.0
#: Sun-quality messages kept for matching by stamp.
QUALITY_MEMORY = 64
WARN_THROTTLE_S = 5.0
#: Inputs arrive but no attitude was published for this long [s, wall time] → diagnostics ERROR.
NO_OUTPUT_ERROR_S = 5.0


class SunMagAttitudeLogic(NodeLogic):
    """
    See the module docstring.

    The logic of both node forms, :class:`SunMagAttitude` and :class:`SunMagAttitudeManaged`.
    """

    def _declare(self) -> None:
        self.values = declare_parameter_table(self, PARAMETERS)  # type: ignore[arg-type]

    def _configure(self) -> None:
        self.cfg = build_config(self.values)
        self.frames = build_input_frames(self.values)
        self.pipe = AttitudePipeline(self.cfg)
        # load (or, first on a machine, compile) the filter's compiled steps before the first
        # message
        warm_up(self.cfg)
        self.max_future_ns = int(self.values['max_future_s'] * 1e9)
        self.max_wait_s = self.values['max_wait_s']
        # the status name carries the node's real name: two instances (namespaces, renamed) do not
        # collide
        self._diag_name = f"{self.get_fully_qualified_name().lstrip('/')}: {DIAGNOSTIC_TASK}"
        self._quality: dict[int, float] = {}
        self._first_seen: dict[int, float] = {}  # stamp -> wall time of its first message
        self._kinds: dict[int, set[str]] = {}  # stamp -> the kinds queued for it
        # sun vectors waiting for their ipss/sun_quality: stamp -> (vector, wall time parked)
        self._parked_sun: dict[int, tuple[np.ndarray, float]] = {}
        self._quality_seen = False
        self._published = 0
        self._last_output: AttitudeOutput | None = None
        self._gnss_var_m2 = 25.0
        self._last_input_s: float | None = None  # wall (monotonic) time of the last input message
        self._first_input_s: float | None = None
        self._stale_run: list[int] = (
            []
        )  # distinct, increasing stamps of consecutive stale_measurement drops
        self._filter_restarts = 0
        self._last_publish_s: float | None = None  # ... of the last published attitude
        self._drops_at_publish: dict[str, int] = (
            {}
        )  # drop counters when the last attitude was published
        self.att_pub = self._publisher(Odometry, 'attitude', OUTPUT_QOS_DEPTH)
        self.euler_pub = self._publisher(Vector3Stamped, 'attitude/euler_orbit', OUTPUT_QOS_DEPTH)
        self.diag_pub = self._publisher(DiagnosticArray, '/diagnostics', OUTPUT_QOS_DEPTH)

    def _start(self) -> None:
        qos = sensor_input_qos()
        # creation order = the executor's order for messages that are ready together: the
        # command, the orbit fix and the sun quality of a stamp are in before its measurements
        # complete it
        self._subscription(Vector3Stamped, 'magnetorquer/dipole', self._on_dipole, qos)
        self._subscription(Odometry, 'gnss/odom', self._on_gnss, qos)
        self._subscription(Vector3Stamped, 'ipss/sun_quality', self._on_quality, qos)
        self._subscription(Vector3Stamped, 'ipss/sun_vector', self._on_sun, qos)
        self._subscription(MagneticField, 'magnetometer', self._on_mag, qos)
        # max_wait_s is wall time: with use_sim_time a ROS-time timer would stall while /clock
        # pauses (e.g. after the last epoch of a simulation) and hold the newest stamp back
        self._timer(0.05, self._flush_ready, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._timer(self.values['diagnostics_period_s'], self._publish_diagnostics)

    # --- input ------------------------------------------------------------------------------

    def _stamp(self, msg_stamp: object, what: str) -> int:
        """
        Return the checked stamp [ns] of an input.

        (:mod:`ipss_ros.core.stamps`), or :class:`InputError`.
        """
        self._last_input_s = time.monotonic()
        if self._first_input_s is None:
            self._first_input_s = self._last_input_s
        stamp = checked_stamp_ns(msg_stamp.sec, msg_stamp.nanosec)  # type: ignore[attr-defined]
        check_stamp_value(
            stamp,
            now_ns=self.get_clock().now().nanoseconds,
            max_future_ns=self.max_future_ns,
            what=what,
        )
        return stamp

    def _on_quality(self, msg: Vector3Stamped) -> None:
        if not self.active:
            return
        try:
            self.frames.check_body('ipss/sun_quality', msg.header.frame_id)
        except InputError as err:
            self._drop(err)
            return
        # only a key to match a sun vector by: a bad stamp matches nothing (the vector's own
        # stamp is checked) and a non-finite or non-positive 1σ is replaced by sun_sigma_rad
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self._quality[stamp] = float(msg.vector.z)
        self._quality_seen = True
        while len(self._quality) > QUALITY_MEMORY:
            self._quality.pop(next(iter(self._quality)))
        parked = self._parked_sun.pop(stamp, None)
        if parked is not None:
            self._measure('sun', stamp, parked[0], self._quality[stamp])

    def _on_dipole(self, msg: Vector3Stamped) -> None:
        if not self.active:
            return
        d = msg.vector
        try:
            self.frames.check_body('magnetorquer/dipole', msg.header.frame_id)
            stamp = self._stamp(msg.header.stamp, 'magnetorquer/dipole stamp')
            self.pipe.submit_dipole(stamp_ns=stamp, dipole_b_am2=np.array([d.x, d.y, d.z]))
        except InputError as err:
            self._drop(err)

    def _on_gnss(self, msg: Odometry) -> None:
        if not self.active:
            return
        p, v = msg.pose.pose.position, msg.twist.twist.linear
        try:
            stamp = self._stamp(msg.header.stamp, 'gnss/odom stamp')
            r_i, v_i = self.frames.orbit_fix_to_inertial(
                stamp_ns=stamp,
                frame_id=msg.header.frame_id,
                child_frame_id=msg.child_frame_id,
                r_m=[p.x, p.y, p.z],
                v_m_s=[v.x, v.y, v.z],
            )
            self.pipe.add_orbit_fix(stamp_ns=stamp, r_i_m=r_i, v_i_m_s=v_i)
        except InputError as err:
            self._drop(err)
            return
        var = float(msg.pose.covariance[0])
        if math.isfinite(var) and var > 0.0:
            self._gnss_var_m2 = var

    def _on_sun(self, msg: Vector3Stamped) -> None:
        if not self.active:
            return
        try:
            self.frames.check_body('ipss/sun_vector', msg.header.frame_id)
            stamp = self._stamp(msg.header.stamp, 'ipss/sun_vector stamp')
        except InputError as err:
            self._drop(err)
            return
        vector = np.array([msg.vector.x, msg.vector.y, msg.vector.z])
        if self._quality_seen and stamp not in self._quality:
            # the driver publishes the quality right after the vector: hold the vector for it
            # (at most max_wait_s from its own arrival, then it goes in with sun_sigma_rad)
            self._parked_sun[stamp] = (vector, time.monotonic())
            self._first_seen.setdefault(stamp, time.monotonic())
            return
        self._measure('sun', stamp, vector, self._quality.get(stamp))

    def _on_mag(self, msg: MagneticField) -> None:
        if not self.active:
            return
        f = msg.magnetic_field
        try:
            stamp = self._stamp(msg.header.stamp, 'magnetometer stamp')
            field_b_t = self.frames.field_to_body(msg.header.frame_id, [f.x, f.y, f.z])
            check_field_b_t(field_b_t)
        except InputError as err:
            self._drop(err)
            return
        self._measure('mag', stamp, field_b_t, None)

    def _measure(self, kind: str, stamp: int, vector: np.ndarray, sigma: float | None) -> None:
        if self._submit(kind, stamp, vector, sigma):
            self._flush_ready()

    def _submit(self, kind: str, stamp: int, vector: np.ndarray, sigma: float | None) -> bool:
        try:
            # a parked sun vector was checked on arrival: the clock has only advanced since
            self.pipe.submit(kind, stamp_ns=stamp, vector_b=vector, sigma_rad=sigma)
        except InputError as err:
            self._drop(err)
            if err.reason == 'stale_measurement':
                self._note_stale(stamp)
            return False
        self._stale_run.clear()
        self._first_seen.setdefault(stamp, time.monotonic())
        self._kinds.setdefault(stamp, set()).add(kind)
        return True

    def _note_stale(self, stamp: int) -> None:
        """
        Count a stale stamp; restart the filter after REANCHOR_AFTER of them.

        REANCHOR_AFTER consecutive stale stamps, increasing among themselves, mean the filter time
        was set by an outlier (a stamp ahead that no clock could judge, e.g. replayed data on the
        wall clock) or the source's time went back: the filter restarts and re-initialises from
        QUEST at the next stamp, instead of refusing everything after.
        """
        run = self._stale_run
        if run and stamp < run[-1]:
            run.clear()
        if not run or stamp > run[-1]:
            run.append(stamp)
        if len(run) < REANCHOR_AFTER:
            return
        t_ns = self.pipe.filter.t_ns
        self.get_logger().warning(
            f'{len(run)} consecutive measurements older than the filter time {t_ns} ns (the '
            'newest '
            f'{(t_ns - run[-1]) / 1e9 if t_ns is not None else math.nan:.3f} s before it): the '
            'filter time came from an '
            "outlier stamp or the input's time went back; the filter restarts from QUEST"
        )
        self.pipe.filter = Mekf(self.cfg.mekf)  # as the pipeline does after a divergence
        self._filter_restarts += 1
        run.clear()

    def _flush_ready(self) -> None:
        """
        Process the oldest waiting stamps, in order, while each is complete.

        (sun and field) or has waited max_wait_s. A newer stamp does not close an older one: the
        sun vector comes through the driver and may arrive after the next epoch's field.
        """
        if not self.active:
            return
        now = time.monotonic()
        for s in [s for s, (_, t) in self._parked_sun.items() if now - t >= self.max_wait_s]:
            self._submit('sun', s, self._parked_sun.pop(s)[0], None)  # its quality did not come
        ready = None
        for s in self.pipe.pending_stamps():
            if s in self._parked_sun or not (
                self._kinds.get(s, set()) >= {'sun', 'mag'}
                or now - self._first_seen.get(s, 0.0) >= self.max_wait_s
            ):
                break  # (a parked sun vector goes in within max_wait_s of its arrival)
            ready = s
        if ready is not None:
            self._emit(self.pipe.flush(ready))

    def _drop(self, err: InputError) -> None:
        self.pipe.stats.drops[err.reason] += 1
        self.get_logger().warning(f'dropped: {err}', throttle_duration_sec=WARN_THROTTLE_S)

    # --- output -----------------------------------------------------------------------------

    def _emit(self, outputs: list[AttitudeOutput]) -> None:
        for o in outputs:
            if not (
                np.all(np.isfinite(o.q_ib))
                and abs(float(np.linalg.norm(o.q_ib)) - 1.0) < 1e-9
                and np.all(np.isfinite(o.omega_b_rad_s))
            ):
                self.pipe.stats.drops['nonfinite_output'] += 1
                continue
            self._publish(o)
        pending = set(self.pipe.pending_stamps()) | set(self._parked_sun)
        self._first_seen = {s: t for s, t in self._first_seen.items() if s in pending}
        self._kinds = {s: k for s, k in self._kinds.items() if s in pending}

    def _publish(self, o: AttitudeOutput) -> None:
        msg = Odometry()
        msg.header.stamp = ns_to_stamp(o.stamp_ns)
        msg.header.frame_id = self.values['inertial_frame_id']
        msg.child_frame_id = self.values['body_frame_id']
        pp = msg.pose.pose
        pp.position.x, pp.position.y, pp.position.z = (float(x) for x in o.r_i_m)
        pp.orientation.x, pp.orientation.y, pp.orientation.z, pp.orientation.w = (
            float(x) for x in o.q_ib
        )
        msg.pose.covariance = covariance_6x6(self._gnss_var_m2, o.cov_att_i_rad2)
        tw = msg.twist.twist
        tw.angular.x, tw.angular.y, tw.angular.z = (float(x) for x in o.omega_b_rad_s)
        tw.linear.x, tw.linear.y, tw.linear.z = (
            float(x) for x in quat_to_dcm(o.q_ib).T @ o.v_i_m_s
        )
        msg.twist.covariance = covariance_6x6(1.0, o.cov_rate_rad2_s2)
        self.att_pub.publish(msg)
        e = Vector3Stamped()
        e.header.stamp = msg.header.stamp
        e.header.frame_id = self.values['orbit_frame_id']
        e.vector.x, e.vector.y, e.vector.z = (float(x) for x in o.euler_orbit_rad)
        self.euler_pub.publish(e)
        self._published += 1
        self._last_output = o
        self._last_publish_s = time.monotonic()
        self._drops_at_publish = dict(self.pipe.stats.drops)

    def _first_input_age(self, wall: float) -> float:
        """Wall time since the first input message [s] (0 before it)."""
        if self._first_input_s is None:
            return 0.0
        return wall - self._first_input_s

    def _publish_diagnostics(self) -> None:
        if not self.active:
            return
        st = self.pipe.stats
        f = self.pipe.filter
        last = st.last_stamp_ns
        now = max(last.values(), default=0)
        since = {k: (now - last[k]) / 1e9 if k in last else math.inf for k in ('sun', 'mag')}
        eclipse = 'mag' in last and since['sun'] > ECLIPSE_AFTER_S
        initialised = f.initialised or self.cfg.estimator == 'quest'
        values: dict[str, object] = {
            'estimator': self.cfg.estimator,
            'initialised': initialised,
            'published': self._published,
            'initialisations': st.initialisations,
            'divergences': st.divergences,
            'eclipse': eclipse,
            'time_since_sun_s': since['sun'],
            'time_since_mag_s': since['mag'],
            'dipole_commands': st.dipole_commands,
            'filter_restarts': self._filter_restarts,
            'orbit_reanchors': self.pipe.orbit.reanchors,
        }
        for label in ('sun', 'mag'):
            values[f'accepted.{label}'] = st.accepted[label]
            values[f'rejected.{label}'] = st.rejected[label]
            values[f'last_nis.{label}'] = st.last_nis.get(label, math.nan)
        for reason, n in sorted(st.drops.items()):
            values[f'drop.{reason}'] = n
        if f.initialised:
            cov = f.state.attitude_cov_rad2()
            values['attitude_sigma_deg'] = math.degrees(
                math.sqrt(max(float(np.linalg.eigvalsh(cov)[-1]), 0.0))
            )
            m_r = f.state.residual_dipole_b_am2
            if m_r is not None:
                values['residual_dipole_am2'] = f'{m_r[0]:.4f} {m_r[1]:.4f} {m_r[2]:.4f}'
        wall = time.monotonic()
        values['time_since_output_s'] = (
            math.inf if self._last_publish_s is None else wall - self._last_publish_s
        )
        # what the node outputs, first: inputs flow (the last NO_OUTPUT_ERROR_S) but no attitude is
        # published
        silent = (
            self._last_input_s is not None
            and wall - self._last_input_s <= NO_OUTPUT_ERROR_S
            and (self._last_publish_s is None or wall - self._last_publish_s > NO_OUTPUT_ERROR_S)
            and (
                self._last_publish_s is not None or self._first_input_age(wall) > NO_OUTPUT_ERROR_S
            )
        )
        if silent:
            recent = {r: n - self._drops_at_publish.get(r, 0) for r, n in st.drops.items()}
            recent = {r: n for r, n in recent.items() if n > 0}
            why = (
                ' (dropped since: '
                f"{', '.join(f'{r} {n}' for r, n in sorted(recent.items(), key=lambda x: -x[1]))})"
                if recent
                else ''
            )
            level, message = (
                DiagnosticStatus.ERROR,
                'inputs arrive but no attitude published for '
                f"{values['time_since_output_s']:.1f} s{why}",
            )
        elif not last:
            level, message = DiagnosticStatus.WARN, 'waiting for ipss/sun_vector and magnetometer'
        elif not initialised:
            level, message = (
                DiagnosticStatus.WARN,
                'waiting for a sun vector and a field reading to initialise',
            )
        elif since['mag'] > ECLIPSE_AFTER_S:
            level, message = DiagnosticStatus.ERROR, f"no magnetometer for {since['mag']:.1f} s"
        elif eclipse:
            level, message = DiagnosticStatus.WARN, 'eclipse: magnetometer-only updates'
        else:
            level, message = DiagnosticStatus.OK, 'tracking'
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [
            diagnostic_status(
                name=self._diag_name,
                hardware_id=self.values['hardware_id'],
                level=level,
                message=message,
                values=values,
            )
        ]
        self.diag_pub.publish(arr)


class SunMagAttitude(SunMagAttitudeLogic, Node):
    """The attitude node as a plain node: configured and active from the start."""

    def __init__(self) -> None:
        Node.__init__(self, NODE_NAME)
        self._bring_up()


class SunMagAttitudeManaged(SunMagAttitudeLogic, ManagedNode):
    """The attitude node as a managed (lifecycle) node: see :mod:`ipss_ros.nodes.lifecycle`."""

    def __init__(self) -> None:
        ManagedNode.__init__(self, NODE_NAME)


def main(args: list[str] | None = None) -> None:
    """Console-script entry point (``ros2 run ipss_ros sun_mag_attitude``)."""
    sys.exit(run(SunMagAttitude, name=NODE_NAME, args=args))


def main_managed(args: list[str] | None = None) -> None:
    """
    Console-script entry point (``ros2 run ipss_ros sun_mag_attitude_managed``).

    The lifecycle node.
    """
    sys.exit(run(SunMagAttitudeManaged, name=NODE_NAME, args=args))


if __name__ == '__main__':
    main()
