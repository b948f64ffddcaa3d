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
``ipss_driver_managed`` and ``sun_mag_attitude_managed``.

The managed (lifecycle) forms of the nodes, driven by a test-side node through the
``lifecycle_msgs`` services, as an ADCS mode manager would.

The driver (one process through the whole state machine): *unconfigured* (no publisher, no
subscription on its topics) → configure → *inactive* (the topics exist; a valid frame gives no sun
vector and no diagnostics) → activate → *active* (a frame gives a sun vector, diagnostics flow) →
deactivate → *inactive* (frames give nothing again) → activate → *active* → cleanup is refused from
*active* (the state machine's rule) → deactivate → cleanup → *unconfigured* (its publishers are
gone from the graph) → configure → activate → *active* again → shutdown → *finalized*. A driver
with a bad parameter fails ``configure`` with an error line naming the key and stays
*unconfigured*; the plain ``ipss_driver`` would exit 2. ``sun_mag_attitude_managed`` goes
configure → activate → deactivate → cleanup → shutdown, its ``attitude`` publisher appearing at
configure. "Gives nothing" is checked over a bounded window (1.5 s: the active driver answers a
frame in milliseconds, and publishes diagnostics every second).
"""

from __future__ import annotations

import array
from collections.abc import Iterator
import sys
from typing import Any

from conftest import NodeProcess, REPO_ROOT, RosHandle, StartNode
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState
from truth import cell_params, make_truth

CONFIG = REPO_ROOT / 'config' / 'qsat.yaml'
UP_TIMEOUT_S = 60.0
CALL_TIMEOUT_S = 30.0
QUIET_S = 1.5
MSG_TIMEOUT_S = 10.0
NS = '/lc'


def managed(start_node: StartNode, entry: str, *args: str) -> NodeProcess:
    module, func = entry.split(':')
    code = f'import sys; from {module} import {func}; sys.exit({func}())'
    return start_node(
        [sys.executable, '-c', code],
        params_file=CONFIG,
        extra_args=['--ros-args', '-r', f'__ns:={NS}', *args],
    )


class Manager:
    """The test-side mode manager of one managed node."""

    def __init__(self, ros: RosHandle, fqn: str) -> None:
        self.ros = ros
        self.change = ros.node.create_client(ChangeState, f'{fqn}/change_state')
        self.get = ros.node.create_client(GetState, f'{fqn}/get_state')

    def ready(self) -> bool:
        return self.change.service_is_ready() and self.get.service_is_ready()

    def _call(self, client: Any, request: Any) -> Any:
        future = client.call_async(request)
        assert self.ros.spin_until(
            future.done, CALL_TIMEOUT_S
        ), f'{client.srv_name} did not answer'
        return future.result()

    def state(self) -> int:
        return self._call(self.get, GetState.Request()).current_state.id

    def transition(self, transition_id: int) -> bool:
        return self._call(
            self.change, ChangeState.Request(transition=Transition(id=transition_id))
        ).success


@pytest.fixture
def frames() -> Iterator[Any]:
    truth = make_truth(cell_params(), n=400, seed=3, noise_v=0.005)
    yield truth


class DriverProbe:

    def __init__(self, ros: RosHandle) -> None:
        self.ros = ros
        self.raw = ros.node.create_publisher(
            BatteryState,
            f'{NS}/ipss/raw',
            QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE),
        )
        self.sun: list[Vector3Stamped] = []
        self.diags: list[str] = []
        ros.node.create_subscription(Vector3Stamped, f'{NS}/ipss/sun_vector', self.sun.append, 50)
        ros.node.create_subscription(
            DiagnosticArray,
            '/diagnostics',
            lambda m: self.diags.extend(s.name for s in m.status if s.name.startswith('lc/')),
            50,
        )
        self.k = 0

    def send(self, truth: Any) -> None:
        msg = BatteryState()
        self.k += 1
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000 + self.k, 0
        msg.cell_voltage = array.array('f', [float(v) for v in truth.voltage_v[self.k]])
        msg.cell_temperature = array.array('f', [float(t) for t in truth.temp_c[self.k]])
        self.raw.publish(msg)

    def answers(self, truth: Any, timeout: float = MSG_TIMEOUT_S) -> bool:
        """Send frames (0.1 s apart) until a sun vector comes back."""
        before = len(self.sun)
        for _ in range(int(timeout / 0.1)):
            self.send(truth)
            if self.ros.spin_until(lambda: len(self.sun) > before, 0.1):
                return True
        return False

    def silent(self, truth: Any) -> bool:
        """Frames for QUIET_S give no sun vector and no diagnostics."""
        n_sun, n_diag = len(self.sun), len(self.diags)
        for _ in range(int(QUIET_S / 0.1)):
            self.send(truth)
            self.ros.spin_until(lambda: False, 0.1)
        return len(self.sun) == n_sun and len(self.diags) == n_diag


def test_managed_driver_through_the_lifecycle(
    ros: RosHandle, start_node: StartNode, frames: Any
) -> None:
    proc = managed(
        start_node, 'ipss_ros.nodes.ipss_driver:main_managed', '-p', 'albedo_cull_angle_deg:=0.0'
    )
    mgr = Manager(ros, f'{NS}/ipss_driver')
    probe = DriverProbe(ros)
    node = ros.node
    assert ros.spin_until(mgr.ready, UP_TIMEOUT_S), proc.log_text()
    assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert (
        node.count_subscribers(f'{NS}/ipss/raw') == 0
        and node.count_publishers(f'{NS}/ipss/sun_vector') == 0
    )

    assert mgr.transition(Transition.TRANSITION_CONFIGURE), proc.log_text()
    assert mgr.state() == State.PRIMARY_STATE_INACTIVE
    assert ros.spin_until(
        lambda: probe.raw.get_subscription_count() > 0
        and node.count_publishers(f'{NS}/ipss/sun_vector') > 0,
        UP_TIMEOUT_S,
    )
    assert probe.silent(frames), 'an inactive driver published'

    assert mgr.transition(Transition.TRANSITION_ACTIVATE)
    assert mgr.state() == State.PRIMARY_STATE_ACTIVE
    assert probe.answers(frames), proc.log_text()
    assert ros.spin_until(lambda: 'lc/ipss_driver: sun vector' in probe.diags, MSG_TIMEOUT_S)

    assert mgr.transition(Transition.TRANSITION_DEACTIVATE)
    assert mgr.state() == State.PRIMARY_STATE_INACTIVE
    assert probe.silent(frames), 'a deactivated driver published'
    assert mgr.transition(Transition.TRANSITION_ACTIVATE)
    assert probe.answers(frames)

    assert not mgr.transition(
        Transition.TRANSITION_CLEANUP
    )  # not a transition of the active state
    assert mgr.state() == State.PRIMARY_STATE_ACTIVE
    assert mgr.transition(Transition.TRANSITION_DEACTIVATE)
    assert mgr.transition(Transition.TRANSITION_CLEANUP)
    assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert ros.spin_until(
        lambda: node.count_publishers(f'{NS}/ipss/sun_vector') == 0
        and probe.raw.get_subscription_count() == 0,
        MSG_TIMEOUT_S,
    ), 'cleanup left the publishers or the subscription'

    assert mgr.transition(Transition.TRANSITION_CONFIGURE)
    assert mgr.transition(Transition.TRANSITION_ACTIVATE)
    assert probe.answers(frames)
    assert mgr.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert mgr.state() == State.PRIMARY_STATE_FINALIZED
    assert proc.proc.poll() is None
    assert proc.stop() == 0, proc.log_text()


def test_managed_driver_with_a_bad_parameter_fails_configure(
    ros: RosHandle, start_node: StartNode
) -> None:
    proc = managed(
        start_node, 'ipss_ros.nodes.ipss_driver:main_managed', '-p', 'disabled_cells:=[3, 3]'
    )
    mgr = Manager(ros, f'{NS}/ipss_driver')
    assert ros.spin_until(mgr.ready, UP_TIMEOUT_S), proc.log_text()
    assert not mgr.transition(Transition.TRANSITION_CONFIGURE)
    assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert ros.spin_until(lambda: 'configure failed' in proc.log_text(), MSG_TIMEOUT_S)
    assert "'disabled_cells'" in proc.log_text() and 'Traceback' not in proc.log_text()
    assert proc.proc.poll() is None
    assert proc.stop() == 0


def test_managed_attitude_node_through_the_lifecycle(
    ros: RosHandle, start_node: StartNode
) -> None:
    proc = managed(start_node, 'ipss_ros.nodes.sun_mag_attitude:main_managed')
    mgr = Manager(ros, f'{NS}/sun_mag_attitude')
    node = ros.node
    assert ros.spin_until(mgr.ready, UP_TIMEOUT_S), proc.log_text()
    assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert node.count_publishers(f'{NS}/attitude') == 0
    assert mgr.transition(Transition.TRANSITION_CONFIGURE), proc.log_text()
    assert ros.spin_until(
        lambda: node.count_publishers(f'{NS}/attitude') > 0
        and node.count_subscribers(f'{NS}/magnetometer') > 0,
        MSG_TIMEOUT_S,
    )
    assert mgr.transition(Transition.TRANSITION_ACTIVATE)
    assert mgr.state() == State.PRIMARY_STATE_ACTIVE
    seen: list[str] = []
    node.create_subscription(
        DiagnosticArray, '/diagnostics', lambda m: seen.extend(s.name for s in m.status), 50
    )
    assert ros.spin_until(lambda: 'lc/sun_mag_attitude: attitude' in seen, MSG_TIMEOUT_S)
    assert mgr.transition(Transition.TRANSITION_DEACTIVATE)
    assert mgr.transition(Transition.TRANSITION_CLEANUP)
    assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert ros.spin_until(lambda: node.count_publishers(f'{NS}/attitude') == 0, MSG_TIMEOUT_S)
    assert mgr.transition(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
    assert mgr.state() == State.PRIMARY_STATE_FINALIZED
    assert proc.stop() == 0, proc.log_text()
