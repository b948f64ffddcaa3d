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
Generate the sample bags of ``bags/`` from the simulator, without DDS (all SYNTHETIC).

Usage::

    python -m ipss_ros.tools.make_sample_bags [--out-dir bags] [--seed 1] [--params-file
    config/qsat.yaml]

Writes ``<out-dir>/changsha_pass_20210325/``: the 25 March 2021 03:04:45–03:13:22 UTC pass
(Figs. 18–19) of scenario ``changsha_pass_20210325`` of ``config/scenarios.yaml``, 518 epochs at
1 Hz, simulated by :class:`ipss_ros.core.sim.simulator.Simulator` with the ``truth_sim``
configuration of the params file (:func:`ipss_ros.nodes.truth_sim.build_sim_config`: Table-2
hardware errors, 5 mV ADC, 250 nT magnetometer, the built-in zonal albedo model, so nothing
outside the package is needed) and the given seed.

Per epoch, at log time = header stamp = the epoch's UTC time, messages built with the rosbags type
store exactly as ``truth_sim`` publishes them (fields, frame ids, covariances): ``/clock``,
``/ipss/raw``, ``/magnetometer``, ``/gnss/odom``, ``/magnetorquer/dipole``, ``/truth/sun_vector``,
``/truth/attitude``, ``/truth/illuminance``. MCAP storage, zstd chunk compression, written through
:class:`ipss_ros.bag.BagWriter`. An existing bag directory is replaced.

The output is deterministic: the same seed gives the same decoded messages.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
import math
from pathlib import Path
import shutil
import sys

from ipss_ros.bag import BagError, BagWriter, MessageFactory, ODOMETRY, split_ns, VECTOR3_STAMPED
from ipss_ros.core.errors import ConfigError
from ipss_ros.core.frames import covariance_6x6, quat_to_dcm
from ipss_ros.params.files import DEFAULT_PARAMS, node_values
import numpy as np
from tqdm import tqdm

SCENARIO = 'changsha_pass_20210325'
DEFAULT_OUT_DIR = Path(__file__).resolve().parents[2] / 'bags'
#: Topics of the sample bags and their types, in the order written per epoch.
TOPICS: dict[str, str] = {
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/ipss/raw': 'sensor_msgs/msg/BatteryState',
    '/magnetometer': 'sensor_msgs/msg/MagneticField',
    '/gnss/odom': ODOMETRY,
    '/magnetorquer/dipole': VECTOR3_STAMPED,
    '/truth/sun_vector': VECTOR3_STAMPED,
    '/truth/attitude': ODOMETRY,
    '/truth/illuminance': 'sensor_msgs/msg/Illuminance',
}
EXIT_ERROR = 2


@dataclass(frozen=True)
class SampleReport:
    """What :func:`make_pass_bag` wrote."""

    bag: Path
    epochs: int
    topic_counts: dict[str, int]
    size_bytes: int


def make_pass_bag(
    out_dir: Path | str,
    *,
    seed: int = 1,
    scenario: str = SCENARIO,
    duration_s: float = 0.0,
    params_file: Path | str = DEFAULT_PARAMS,
    progress: bool = False,
) -> SampleReport:
    """
    Simulate ``scenario`` and write ``<out_dir>/<scenario>/`` (module docstring).

    :param duration_s: simulated duration [s]; 0 = the scenario's.
    :raises ConfigError: bad params file or scenario.
    :raises BagError: the bag cannot be written.
    """
    from ipss_ros.core.sim.simulator import Simulator, SOLAR_ILLUMINANCE_LX, ZONAL_MAP
    from ipss_ros.params.truth_sim import build_sim_config

    values = node_values(params_file, 'truth_sim')
    values.update(
        scenario=scenario,
        seed=int(seed),
        duration_s=float(duration_s),
        albedo_map_file=ZONAL_MAP,
        albedo_std_file='',
        cloud_variability=False,
        attitude_mode='',
        scenarios_file=values.get('scenarios_file') or '',
    )
    cfg = build_sim_config(values)
    sim = Simulator(cfg)
    body, inertial, gnss_frame = (
        str(values['body_frame_id']),
        str(values['inertial_frame_id']),
        str(values['gnss_frame_id']),
    )
    mag_var = cfg.magnetometer.noise_t**2
    gnss_cov = covariance_6x6(cfg.gnss_position_noise_m**2, 1e9)
    gnss_twist_cov = covariance_6x6(cfg.gnss_velocity_noise_m_s**2, 1e9)
    bag = Path(out_dir) / scenario
    if bag.exists():
        shutil.rmtree(bag)
    bag.parent.mkdir(parents=True, exist_ok=True)
    with BagWriter(
        bag,
        compression='zstd',
        custom_data={'synthetic': 'true', 'scenario': scenario, 'seed': str(seed)},
    ) as w:
        reg = w.registry
        make = MessageFactory(reg)
        Clock = reg.message_class('rosgraph_msgs/msg/Clock')
        Time = reg.message_class('builtin_interfaces/msg/Time')
        BatteryState = reg.message_class('sensor_msgs/msg/BatteryState')
        MagneticField = reg.message_class('sensor_msgs/msg/MagneticField')
        Illuminance = reg.message_class('sensor_msgs/msg/Illuminance')
        for topic, msgtype in TOPICS.items():
            w.add_topic(topic, msgtype)
        nan = math.nan
        mag_cov = np.array(
            [mag_var if i in (0, 4, 8) else 0.0 for i in range(9)], dtype=np.float64
        )
        for k in tqdm(range(len(sim)), desc=scenario, unit='epoch', disable=not progress):
            s = sim.step(k)
            t = s.stamp_ns
            sec, nanosec = split_ns(t)
            w.write_message('/clock', t, Clock(clock=Time(sec=sec, nanosec=nanosec)))
            w.write_message(
                '/ipss/raw',
                t,
                BatteryState(
                    header=make.header(t, body),
                    voltage=nan,
                    temperature=nan,
                    current=nan,
                    charge=nan,
                    capacity=nan,
                    design_capacity=nan,
                    percentage=nan,
                    power_supply_status=0,
                    power_supply_health=0,
                    power_supply_technology=0,
                    present=True,
                    cell_voltage=np.asarray(s.voltage_v, dtype=np.float32),
                    cell_temperature=np.asarray(s.temp_meas_c, dtype=np.float32),
                    location='',
                    serial_number='',
                ),
            )
            w.write_message(
                '/magnetometer',
                t,
                MagneticField(
                    header=make.header(t, body),
                    magnetic_field=make.vector3(s.mag_meas_b_t),
                    magnetic_field_covariance=mag_cov.copy(),
                ),
            )
            w.write_message(
                '/gnss/odom',
                t,
                make.odometry(
                    t,
                    inertial,
                    gnss_frame,
                    position=s.gnss_r_i_m,
                    q_xyzw=(0.0, 0.0, 0.0, 1.0),
                    pose_cov=gnss_cov,
                    linear=s.gnss_v_i_m_s,
                    angular=(0.0, 0.0, 0.0),
                    twist_cov=gnss_twist_cov,
                ),
            )
            w.write_message(
                '/magnetorquer/dipole', t, make.vector3_stamped(t, body, s.dipole_b_am2)
            )
            w.write_message('/truth/sun_vector', t, make.vector3_stamped(t, body, s.sun_b))
            w.write_message(
                '/truth/attitude',
                t,
                make.odometry(
                    t,
                    inertial,
                    body,
                    position=s.r_i_m,
                    q_xyzw=s.q_ib,
                    pose_cov=[0.0] * 36,
                    linear=quat_to_dcm(s.q_ib).T @ s.v_i_m_s,
                    angular=s.omega_b_rad_s,
                    twist_cov=[0.0] * 36,
                ),
            )
            w.write_message(
                '/truth/illuminance',
                t,
                Illuminance(
                    header=make.header(t, body),
                    illuminance=float(SOLAR_ILLUMINANCE_LX * s.irradiance_ratio),
                    variance=0.0,
                ),
            )
        counts = w.topic_counts
    size = sum(p.stat().st_size for p in bag.iterdir() if p.is_file())
    return SampleReport(bag=bag, epochs=len(sim), topic_counts=counts, size_bytes=size)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; exit 0, or 2 for a bad params file or an unwritable bag."""
    p = argparse.ArgumentParser(
        prog='python -m ipss_ros.tools.make_sample_bags',
        description=(__doc__ or '').split('\n\n')[0],
    )
    p.add_argument(
        '--out-dir',
        type=Path,
        default=DEFAULT_OUT_DIR,
        help="directory of the sample bags (default: the package's bags/)",
    )
    p.add_argument('--seed', type=int, default=1, help='simulation seed (default 1)')
    p.add_argument(
        '--params-file', default=str(DEFAULT_PARAMS), help='ROS params YAML with a truth_sim block'
    )
    a = p.parse_args(argv)
    try:
        rep = make_pass_bag(a.out_dir, seed=a.seed, params_file=a.params_file, progress=True)
    except (ConfigError, BagError) as err:
        print(f'make_sample_bags: error: {err}', file=sys.stderr)
        return EXIT_ERROR
    counts = ', '.join(f'{t} {n}' for t, n in rep.topic_counts.items())
    print(
        f'wrote {rep.bag} (SYNTHETIC, seed {a.seed}): {rep.epochs} epochs, '
        f'{rep.size_bytes / 1e6:.2f} MB; {counts}'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
