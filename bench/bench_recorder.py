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
Recorder throughput: the highest publish rate that ``bag_recorder`` records with no drops.

For each rate (``--rates``) and compression (``--compression``) a fresh ``bag_recorder``
process records ``ipss/raw`` (``sensor_msgs/BatteryState``, 16 voltages + 16 temperatures, as
the stack publishes it) while this process publishes at that rate for ``--seconds`` (paced by
a monotonic clock, RELIABLE, after the recorder has matched). The recorder is then stopped
with SIGINT and the bag is counted. Baseline in the same run: the stack's own message rate
(``truth_sim`` at 50x real time publishes 11 topics x 50 Hz = 550 msg/s plus the estimates).

Usage: ``python bench/bench_recorder.py [--rates 500,1000,2000,3000] [--seconds 3] [--compression
none,zstd]``
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))

from ipss_ros.bag import BagReader  # noqa: E402
from ipss_ros.tools.stack import Stack  # noqa: E402
import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from sensor_msgs.msg import BatteryState  # noqa: E402

STACK_RATE_MSG_S = 11 * 50  # truth_sim's topics at the demo's 50x real time


def one_run(rate_hz: float, seconds: float, compression: str, work: Path) -> tuple[int, int]:
    """(sent, recorded) for one rate."""
    bag = work / f'rec_{compression}_{int(rate_hz)}'
    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bench_recorder_source', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    pub = node.create_publisher(
        BatteryState,
        'ipss/raw',
        QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE
        ),
    )
    stack = Stack(work / 'logs')
    sent = 0
    try:
        stack.start(
            'bag_recorder', f'output:={bag}', 'topics:=[/ipss/raw]', f'compression:={compression}'
        )
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        msg = BatteryState()
        msg.cell_voltage = [0.2] * 16
        msg.cell_temperature = [10.0] * 16
        period = 1.0 / rate_hz
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            due = int((time.monotonic() - t0) / period) + 1
            while sent < due:
                sent += 1
                msg.header.stamp.sec, msg.header.stamp.nanosec = (
                    1_700_000_000 + sent // 1000,
                    (sent % 1000) * 1_000_000,
                )
                pub.publish(msg)
            ex.spin_once(timeout_sec=0.0)
            time.sleep(max(0.0, period / 2))
        end = time.monotonic() + 2.0  # let the last samples arrive
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
    finally:
        stack.stop()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    with BagReader(bag) as reader:
        recorded = reader.message_count
    return sent, recorded


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument('--rates', default='500,1000,2000,3000')
    p.add_argument('--seconds', type=float, default=3.0)
    p.add_argument('--compression', default='none,zstd')
    a = p.parse_args()
    print('command:', ' '.join(sys.argv))
    print(
        f'load average at start: {os.getloadavg()[0]:.2f}; '
        f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}"
    )
    print(f'baseline: the stack at 50x real time publishes about {STACK_RATE_MSG_S} msg/s\n')
    print(f"{'compression':12s} {'rate msg/s':>10s} {'sent':>7s} {'recorded':>9s} {'lost':>6s}")
    with tempfile.TemporaryDirectory() as tmp:
        for comp in a.compression.split(','):
            best = 0.0
            for rate in (float(r) for r in a.rates.split(',')):
                sent, rec = one_run(rate, a.seconds, comp, Path(tmp))
                print(f'{comp:12s} {rate:10.0f} {sent:7d} {rec:9d} {sent - rec:6d}')
                if rec >= sent:
                    best = rate
            ratio = best / STACK_RATE_MSG_S
            print(
                f"{comp}: highest rate with no drops {best:.0f} msg/s = {ratio:.1f}x the stack's "
                'rate'
                f" -> {'PASS' if best >= STACK_RATE_MSG_S else 'FAIL'}\n"
            )


if __name__ == '__main__':
    main()
