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
``relay``: pass-through baseline for the driver latency benchmark (bench/bench_driver_latency.py).

Same topics, message types and QoS as ``ipss_driver``, and no processing: each
``ipss/raw`` (``sensor_msgs/msg/BatteryState``) frame is answered on ``ipss/sun_vector``
(``geometry_msgs/msg/Vector3Stamped``) with the stamp copied, ``frame_id`` from the
parameter and the fixed vector +Z. The difference in round-trip latency between the
two nodes is the cost of the driver's processing.
"""

from __future__ import annotations

from collections.abc import Sequence
import sys

from geometry_msgs.msg import Vector3Stamped
from ipss_ros.nodes.common import (
    declare_parameter_table,
    OUTPUT_QOS_DEPTH,
    ParamSpec,
    run,
    sensor_input_qos,
)
from rclpy.node import Node
from sensor_msgs.msg import BatteryState

NODE_NAME = 'relay'

PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec('frame_id', 'qsat_body', 'header.frame_id of ipss/sun_vector [-]', read_only=True),
)


class Relay(Node):
    """``ipss/raw`` → ``ipss/sun_vector`` with the stamp copied and a fixed unit vector."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._frame_id = str(declare_parameter_table(self, PARAMETERS)['frame_id'])
        self._pub = self.create_publisher(Vector3Stamped, 'ipss/sun_vector', OUTPUT_QOS_DEPTH)
        self.create_subscription(BatteryState, 'ipss/raw', self._on_raw, sensor_input_qos())

    def _on_raw(self, msg: BatteryState) -> None:
        out = Vector3Stamped()
        out.header.stamp = msg.header.stamp
        out.header.frame_id = self._frame_id
        out.vector.z = 1.0
        self._pub.publish(out)


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``relay``: run until SIGINT/SIGTERM (exit 0)."""
    return run(Relay, name=NODE_NAME, args=args)


if __name__ == '__main__':
    sys.exit(main())
