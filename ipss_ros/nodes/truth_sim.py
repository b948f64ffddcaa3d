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
``truth_sim``: a simulated Q-SAT in orbit, publishing sensor telemetry, truth and ``/clock``.

A thin node around :class:`ipss_ros.core.sim.simulator.Simulator`: each simulated epoch is
turned into messages. The simulator's stamps are UTC epoch times of the scenario, and
``/clock`` carries the same time, so downstream nodes run with ``use_sim_time:=true``.

Measurements (what a real Q-SAT would send)
    ``ipss/raw`` (``sensor_msgs/BatteryState``): the IPSS ADC frame of ``ipss_driver``
    (``cell_voltage`` [V], ``cell_temperature`` [°C], 16 each; other fields NaN).
    ``magnetometer`` (``sensor_msgs/MagneticField``): field in the body frame [T], covariance σ².
    ``gnss/odom`` (``nav_msgs/Odometry``): ``frame_id`` = the inertial frame, ``child_frame_id``
    = ``gnss_frame_id``, the GNSS fix frame: at the satellite, axes parallel to the inertial
    frame. Position [m] and velocity [m/s] of the satellite in the inertial frame; the
    Odometry twist is expressed in the child frame, whose axes are the inertial ones, so
    ``twist.linear`` is the inertial velocity in inertial axes (a GNSS fix carries no
    attitude: orientation identity — the child frame's axes — with covariance 1e9).
    ``magnetorquer/dipole`` (``geometry_msgs/Vector3Stamped``): the magnetorquer dipole the
    on-board controller commands from this stamp until the next [A·m²], body frame — what
    the ADCS computer knows of its own actuation (the satellite's residual dipole, which
    also acts, is not in it).
Truth
    ``truth/sun_vector`` (``geometry_msgs/Vector3Stamped``): unit satellite→Sun direction, body
    frame.
    ``truth/attitude`` (``nav_msgs/Odometry``): ``frame_id`` inertial, ``child_frame_id`` body;
    orientation q_ib (body w.r.t. inertial), ``twist.angular`` the body rate w.r.t. inertial in
    body axes [rad/s], position in the inertial frame, ``twist.linear`` velocity in body axes.
    ``truth/magnetic_field`` (``sensor_msgs/MagneticField``): true field, body frame [T].
    ``truth/illuminance`` (``sensor_msgs/Illuminance``): direct solar illuminance at the
    satellite [lx] (128 klx × (1 AU/r)² × visible fraction of the disc; 0 in umbra).
    ``truth/cell_voltage`` (``sensor_msgs/BatteryState``): noise-free sense voltages from the
    true currents [V] and the true cell temperatures [°C].
    ``truth/albedo_voltage`` (``sensor_msgs/BatteryState``): the Earth-albedo part of those
    voltages [V].
``/clock`` (``rosgraph_msgs/Clock``) for every epoch.

Pacing: ``real_time_factor`` = 1 follows the wall clock, N > 1 runs N times faster, 0 as
fast as possible. Outputs are RELIABLE with a deep KEEP_LAST queue. Discovery takes a few
seconds: with ``wait_for_subscribers`` = N the first epoch waits until each measurement
topic has N subscribers, so consumers started beforehand receive every epoch.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

from geometry_msgs.msg import Vector3Stamped
from ipss_ros.core.frames import covariance_6x6, quat_to_dcm
from ipss_ros.core.sim.simulator import (
    SimConfig,
    SimStep,
    Simulator,
    SOLAR_ILLUMINANCE_LX,
    ZONAL_MAP,
)
from ipss_ros.nodes.common import declare_parameter_table, ns_to_stamp, run
from ipss_ros.params.truth_sim import build_sim_config, PARAMETERS
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import BatteryState, Illuminance, MagneticField

NODE_NAME = 'truth_sim'
#: Output queue depth: deep enough that a fast simulation does not overwrite unread samples.
QOS_DEPTH = 200
#: At the end, wait this long per topic for subscribers to acknowledge the last samples [s].
FINAL_ACK_TIMEOUT_S = 5.0


def _battery_state(
    stamp: Any, frame_id: str, voltage_v: np.ndarray, temp_c: np.ndarray
) -> BatteryState:
    msg = BatteryState()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    nan = math.nan
    msg.voltage = msg.temperature = msg.current = msg.charge = msg.capacity = (
        msg.design_capacity
    ) = msg.percentage = nan
    msg.present = True
    msg.cell_voltage = [float(v) for v in voltage_v]
    msg.cell_temperature = [float(t) for t in temp_c]
    return msg


def _vector(stamp: Any, frame_id: str, v: np.ndarray) -> Vector3Stamped:
    msg = Vector3Stamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.vector.x, msg.vector.y, msg.vector.z = (float(x) for x in v)
    return msg


def _magnetic(stamp: Any, frame_id: str, b_t: np.ndarray, sigma_t: float) -> MagneticField:
    msg = MagneticField()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (float(x) for x in b_t)
    msg.magnetic_field_covariance = [sigma_t**2 if i in (0, 4, 8) else 0.0 for i in range(9)]
    return msg


class TruthSim(Node):
    """Publishes one simulated epoch per tick (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.values = declare_parameter_table(self, PARAMETERS)
        self.cfg = build_sim_config(self.values)
        self.sim = Simulator(self.cfg)
        self.body = self.values['body_frame_id']
        self.inertial = self.values['inertial_frame_id']
        self.gnss_frame = self.values['gnss_frame_id']
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=QOS_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE,
        )
        self.pub = {
            'raw': self.create_publisher(BatteryState, 'ipss/raw', qos),
            'mag': self.create_publisher(MagneticField, 'magnetometer', qos),
            'gnss': self.create_publisher(Odometry, 'gnss/odom', qos),
            'dipole': self.create_publisher(Vector3Stamped, 'magnetorquer/dipole', qos),
            'sun': self.create_publisher(Vector3Stamped, 'truth/sun_vector', qos),
            'att': self.create_publisher(Odometry, 'truth/attitude', qos),
            'field': self.create_publisher(MagneticField, 'truth/magnetic_field', qos),
            'lux': self.create_publisher(Illuminance, 'truth/illuminance', qos),
            'cellv': self.create_publisher(BatteryState, 'truth/cell_voltage', qos),
            'albv': self.create_publisher(BatteryState, 'truth/albedo_voltage', qos),
        }
        self.clock_pub = self.create_publisher(Clock, '/clock', qos)
        self.k = 0
        self.wall0 = time.monotonic()
        sc = self.cfg.scenario
        self.get_logger().info(
            f'scenario {sc.name!r}: {sc.epoch_utc} + {sc.duration_s:g} s, {len(self.sim)} epochs '
            f'at {1 / sc.step_s:g} Hz, '
            f'LTDN {sc.ltdn_hours:g} h, attitude {sc.attitude_mode}, albedo '
            f'{_albedo_source(self.cfg)}, seed {self.cfg.seed}; '
            f"truth-only perturbations: {', '.join(self.cfg.perturbations.changed()) or 'none'}"
        )
        self.timer = self.create_timer(0.001, self._tick)

    def _waiting(self) -> bool:
        """
        Return True while ``wait_for_subscribers`` holds the start.

        (logged every few seconds).
        """
        need = self.values['wait_for_subscribers']
        if self.k > 0 or need == 0:
            return False
        missing = [
            t for t in ('raw', 'mag', 'gnss') if self.pub[t].get_subscription_count() < need
        ]
        if missing:
            self.get_logger().info(
                f"waiting for subscribers on {', '.join(self.pub[t].topic_name for t in missing)}",
                throttle_duration_sec=5.0,
            )
            self.wall0 = time.monotonic()
            return True
        return False

    def _due(self) -> int:
        """Epochs that should have been published by now (all of them when as fast as possible)."""
        rtf = self.get_parameter('real_time_factor').value
        if rtf <= 0.0:
            return min(len(self.sim), self.k + 20)
        sim_s = (time.monotonic() - self.wall0) * rtf
        return min(len(self.sim), int(sim_s / self.cfg.scenario.step_s) + 1)

    def _tick(self) -> None:
        if self._waiting():
            return
        due = self._due()
        while self.k < due:
            self._publish(self.sim.step(self.k))
            self.k += 1
        if self.k >= len(self.sim) and self.values['exit_when_done']:
            self.timer.cancel()
            # reliable delivery of the last samples before the process goes away
            acked = all(
                p.wait_for_all_acked(Duration(seconds=FINAL_ACK_TIMEOUT_S))
                for p in (*self.pub.values(), self.clock_pub)
            )
            self.get_logger().info(
                f'scenario complete: {self.k} epochs '
                f"published{'' if acked else ' (not all acknowledged)'}"
            )
            self.context.try_shutdown()

    def _publish(self, s: SimStep) -> None:
        stamp = ns_to_stamp(s.stamp_ns)
        self.clock_pub.publish(Clock(clock=stamp))
        self.pub['raw'].publish(_battery_state(stamp, self.body, s.voltage_v, s.temp_meas_c))
        self.pub['mag'].publish(
            _magnetic(stamp, self.body, s.mag_meas_b_t, self.cfg.magnetometer.noise_t)
        )
        gnss = Odometry()
        gnss.header.stamp = stamp
        gnss.header.frame_id = self.inertial
        gnss.child_frame_id = self.gnss_frame
        p = gnss.pose.pose.position
        p.x, p.y, p.z = (float(x) for x in s.gnss_r_i_m)
        gnss.pose.pose.orientation.w = 1.0
        gnss.pose.covariance = covariance_6x6(self.cfg.gnss_position_noise_m**2, 1e9)
        v = gnss.twist.twist.linear
        v.x, v.y, v.z = (float(x) for x in s.gnss_v_i_m_s)
        gnss.twist.covariance = covariance_6x6(self.cfg.gnss_velocity_noise_m_s**2, 1e9)
        self.pub['gnss'].publish(gnss)
        self.pub['dipole'].publish(_vector(stamp, self.body, s.dipole_b_am2))
        self.pub['sun'].publish(_vector(stamp, self.body, s.sun_b))
        att = Odometry()
        att.header.stamp = stamp
        att.header.frame_id = self.inertial
        att.child_frame_id = self.body
        p = att.pose.pose.position
        p.x, p.y, p.z = (float(x) for x in s.r_i_m)
        o = att.pose.pose.orientation
        o.x, o.y, o.z, o.w = (float(x) for x in s.q_ib)
        w = att.twist.twist.angular
        w.x, w.y, w.z = (float(x) for x in s.omega_b_rad_s)
        vb = att.twist.twist.linear
        vb.x, vb.y, vb.z = (float(x) for x in _to_body(s.q_ib, s.v_i_m_s))
        self.pub['att'].publish(att)
        self.pub['field'].publish(_magnetic(stamp, self.body, s.mag_b_t, 0.0))
        lux = Illuminance()
        lux.header.stamp = stamp
        lux.header.frame_id = self.body
        lux.illuminance = SOLAR_ILLUMINANCE_LX * s.irradiance_ratio
        self.pub['lux'].publish(lux)
        r_p = self.sim.true_cells.sense_resistance_ohm
        self.pub['cellv'].publish(
            _battery_state(stamp, self.body, s.current_true_a * r_p, s.temp_true_c)
        )
        self.pub['albv'].publish(
            _battery_state(stamp, self.body, s.albedo_current_a * r_p, s.temp_true_c)
        )


def _albedo_source(cfg: SimConfig) -> str:
    if not cfg.albedo:
        return 'off'
    source = {'': 'TOMS map (shipped)', ZONAL_MAP: 'zonal model'}.get(
        cfg.albedo_map_file, cfg.albedo_map_file
    )
    return source + (' + cloud field' if cfg.cloud_variability else '')


def _to_body(q_ib: np.ndarray, v_i: np.ndarray) -> np.ndarray:
    return quat_to_dcm(q_ib).T @ v_i


def main(args: list[str] | None = None) -> None:
    """Console-script entry point (``ros2 run ipss_ros truth_sim``)."""
    sys.exit(run(TruthSim, name=NODE_NAME, args=args))


if __name__ == '__main__':
    main()
