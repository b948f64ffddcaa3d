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
Regression: the shipped sample bag replayed through the LIVE driver and attitude node.

``bag_player`` replays ``bags/changsha_pass_20210325`` (the synthetic 25 March 2021 pass: raw
telemetry, magnetometer, GNSS, truth) with ``/clock``; ``ipss_driver`` and ``sun_mag_attitude``
run with ``use_sim_time``; ``bag_recorder`` records everything; ``tools.evaluate`` compares the
recorded estimates with the replayed truth. Bounds as for the offline regression in
``test_bag_tools.py``: the pass has Earth albedo and the sun and the field within ~15° of
anti-parallel for minutes, so the attitude about their common line is weakly observed.
"""

from __future__ import annotations

from pathlib import Path
import time

from conftest import REPO_ROOT
from ipss_ros.tools.evaluate import evaluate, read_topics
from ipss_ros.tools.stack import Stack

BAG = REPO_ROOT / 'bags' / 'changsha_pass_20210325'
RATE = 20.0  # 517 s of bag in about 26 s


def test_sample_bag_replays_through_the_live_stack(tmp_path: Path) -> None:
    rec = tmp_path / 'rec'
    stack = Stack(tmp_path / 'logs')
    try:
        stack.start(
            'bag_recorder',
            f'output:={rec}',
            'topics:=[/ipss/sun_vector, /ipss/sun_quality, /attitude, /truth/sun_vector, '
            '/truth/attitude, /truth/illuminance]',
            use_sim_time=True,
        )
        stack.start('ipss_driver', use_sim_time=True)
        stack.start('sun_mag_attitude', use_sim_time=True)
        player = stack.start(
            'bag_player',
            f'bag:={BAG}',
            f'rate:={RATE}',
            'wait_for_subscribers_s:=20.0',
            'delay_s:=2.0',
        )
        assert player.proc.wait(timeout=120) == 0, player.log_text()
        time.sleep(2.0)  # the last estimates
    finally:
        codes = stack.stop()
    assert all(c == 0 for c in codes.values()), (
        codes,
        [n.log_text()[-2000:] for n in stack.nodes],
    )
    ev = evaluate(read_topics(rec), settle_s=60.0)
    s = ev.summary
    # all 518 frames are sunlit; the live driver answers (nearly) every one (offline: 518/518)
    assert s['sun_availability'] >= 0.95, s
    # live stack and offline processing give ~1.3 deg mean on this pass (albedo culling on)
    assert s['sun_error_mean_deg'] < 2.5, s
    assert s['attitude_availability'] >= 0.90, s
    # weak geometry (sun and field near anti-parallel), observed through the dynamics with the
    # replayed magnetorquer commands: 0.6 deg offline; the live replay may hold a command a
    # step late when it arrives after the next epoch's measurements, so 2 deg bounds it
    assert s['attitude_error_mean_deg'] < 2.0, s
