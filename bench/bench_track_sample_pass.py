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
Benchmark: the sun track on the sample pass, the albedo prediction coming and going (issue 15).

The shipped sample bag (``bags/changsha_pass_20210325``, 518 frames at 1 Hz) through the
driver's offline path (:func:`ipss_ros.tools.bag_process.estimate_frames`: screening, the
attitude-aided albedo handling, the cell health with its sun track on the frames' stamps). The
aid's attitude is the recorded ``/truth/attitude`` (the bag carries no estimated attitude),
its position ``/gnss/odom``. In a seeded random share ``--drop`` of the frames the albedo
prediction is removed (as when the live driver's attitude arrives later than
``attitude_timeout_s``). Printed: the published frames and the mean / max error against
``/truth/sun_vector`` of the shipped driver parameters (``config/qsat.yaml``, the track on)
and, the baseline in the same run, of the same parameters with the track off
(``fdi_track_confirm_frames`` 0); the fits the track refused (published without it, not with
it). Target: none refused.

Run: ``.venv/bin/python bench/bench_track_sample_pass.py [--drop 0.1] [--seed 1]``
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from _benchlib import command_line  # noqa: E402, I100
from ipss_ros.bag import BagReader, stamp_ns_of  # noqa: E402
from ipss_ros.params.driver import build_config  # noqa: E402
from ipss_ros.params.files import DEFAULT_PARAMS, node_values  # noqa: E402
from ipss_ros.tools import bag_process  # noqa: E402

BAG = REPO / 'bags' / 'changsha_pass_20210325'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--drop', type=float, default=0.1, help='share of frames without prediction')
    ap.add_argument('--seed', type=int, default=1)
    a = ap.parse_args(argv)
    print('command:', command_line())
    print(f'load average at start: {os.getloadavg()[0]:.2f}')
    with BagReader(BAG) as reader:
        stamps, logs, volts, temps, truth = [], [], [], [], {}
        for m in reader.messages({'/ipss/raw', '/truth/sun_vector'}):
            msg = reader.deserialize(m)
            if m.topic == '/ipss/raw':
                stamps.append(stamp_ns_of(msg))
                logs.append(m.log_time_ns)
                volts.append(msg.cell_voltage)
                temps.append(msg.cell_temperature)
            else:
                truth[stamp_ns_of(msg)] = (msg.vector.x, msg.vector.y, msg.vector.z)
        attitude = list(reader.messages({'/truth/attitude'}))
        fixes = list(reader.messages({'/gnss/odom'}))
        published = {}
        for label, confirm in (('track on (shipped)', None), ('track off (baseline)', 0)):
            values = node_values(DEFAULT_PARAMS, 'ipss_driver')
            if confirm is not None:
                values['fdi_track_confirm_frames'] = confirm
            driver = build_config(values)
            frames = bag_process.gate_frames(
                stamps, logs, volts, temps, n_cells=driver.estimator.cells.n_cells
            )
            aid = bag_process.albedo_aiding(driver, reader, attitude, fixes, frames)
            drop = np.random.default_rng(a.seed).random(aid.aided.size) < a.drop
            aid.aided[drop] = False
            aid.albedo_ratio[drop] = 0.0
            aid.usable[drop] = True
            res, publish = bag_process.estimate_frames(driver, frames, aid)
            true_b = np.array([truth[int(s)] for s in frames.stamp_ns])
            cos = np.clip(np.sum(res.sun_b * true_b, axis=1), -1.0, 1.0)
            err = np.degrees(np.arccos(cos[publish]))
            published[label] = publish
            print(
                f'{label:21s}: published {int(publish.sum())} of {publish.size} '
                f'({int(drop.sum())} frames without albedo prediction), '
                f'mean {err.mean():.2f}°, max {err.max():.2f}°'
            )
    on, off = published.values()
    refused = np.flatnonzero(off & ~on)
    print(f'fits refused by the track: {refused.size} {refused.tolist()} (target: none)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
