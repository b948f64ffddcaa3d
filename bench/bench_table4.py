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
Table 4 of the paper, reproduced: sun-vector, attitude and rate errors in four orbits.

For each scenario (spring equinox / summer solstice × LTDN 18:00 / 12:00) the simulator
(``ipss_ros.core.sim.simulator`` with the ``truth_sim`` parameters of ``config/qsat.yaml``: the
shipped TOMS albedo, Table-2 hardware errors, 5 mV ADC, 250 nT magnetometer, controlled
Earth-pointing attitude, no truth-only perturbation) feeds the same core code the nodes run — the
driver's batch estimator (``bag_process.estimate_frames``, the ``ipss_driver`` configuration of
``config/qsat.yaml``) and the offline batch of the attitude pipeline (``core.attitude.batch``, the
``sun_mag_attitude`` MEKF, with the filter's inertia 10 % off as in Section 4.2; told the
magnetorquer dipole the simulated controller commands, as ``truth_sim`` publishes it on
``magnetorquer/dipole``, but not the satellite's residual dipole, which it estimates) — without
DDS, through :func:`ipss_ros.tools.inprocess.run_case` (shared with ``bench/bench_mismatch.py``).
``--no-commands`` runs the filter without the commands (the control torque is then followed as a
disturbance). Printed per scenario, beside the paper:

* mean sun-vector error over sunlit epochs with a published vector [deg];
* mean attitude error (angle of the rotation between estimate and truth) [deg], after the
  first ``--settle-s`` seconds; also the mean of the per-axis roll/pitch/yaw errors w.r.t. the
  orbit frame, since the paper does not say which measure its "angle" is;
* mean body-rate error (norm) [deg/s];
* availability of the sun vector and the share of epochs in eclipse;
* the mean attitude NEES (3 DOF: 3 for a consistent covariance, below for a conservative one).

Usage: ``python bench/bench_table4.py [--hours 24] [--jobs 2] [--albedo-map PATH|zonal]``
(default: the TOMS map shipped with the package). One full day per scenario takes about half
an hour of CPU each on a 2-core machine.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
import os
from pathlib import Path
import sys

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from ipss_ros.tools.inprocess import CaseSpec, run_case, RunResult  # noqa: E402

PAPER = {  # Table 4: sun [deg], attitude [deg], rate [deg/s]
    'equinox_ltdn18': (1.62, 0.32, 0.0014),
    'equinox_ltdn12': (3.12, 0.43, 0.0007),
    'solstice_ltdn18': (2.30, 0.38, 0.0013),
    'solstice_ltdn12': (3.24, 0.61, 0.0013),
}


def run_scenario(
    name: str, hours: float, settle_s: float, albedo_map: str, seed: int, commands: bool = True
) -> RunResult:
    """Simulate one scenario and return its figures."""
    return run_case(
        CaseSpec(
            scenario=name,
            hours=hours,
            settle_s=settle_s,
            seed=seed,
            commands=commands,
            overrides=(('albedo_map_file', albedo_map),),
        )
    )


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        '--hours', type=float, default=24.0, help='simulated hours per scenario (Table 4: one day)'
    )
    p.add_argument(
        '--settle-s', type=float, default=600.0, help='attitude statistics start after this [s]'
    )
    p.add_argument('--jobs', type=int, default=2, help='scenarios simulated in parallel')
    p.add_argument('--seed', type=int, default=1)
    p.add_argument(
        '--albedo-map',
        default='',
        help="TOMS mean map file; empty = the map shipped with the package, 'zonal' = zonal model",
    )
    p.add_argument('--scenarios', nargs='*', default=list(PAPER))
    p.add_argument(
        '--no-commands',
        action='store_true',
        help='do not give the filter the magnetorquer commands',
    )
    a = p.parse_args()
    print('command:', ' '.join(sys.argv))
    print(
        f'load average at start: {os.getloadavg()[0]:.2f}; albedo map: '
        f"{a.albedo_map or 'TOMS (shipped)'}"
    )
    print(
        f'{a.hours:g} h per scenario, 1 Hz, attitude statistics after {a.settle_s:g} s, filter '
        f'inertia +10 %, seed {a.seed}, '
        f"magnetorquer commands {'NOT given' if a.no_commands else 'given'} to the filter\n"
    )
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        results = list(
            pool.map(
                run_scenario,
                a.scenarios,
                [a.hours] * len(a.scenarios),
                [a.settle_s] * len(a.scenarios),
                [a.albedo_map] * len(a.scenarios),
                [a.seed] * len(a.scenarios),
                [not a.no_commands] * len(a.scenarios),
            )
        )
    head = (
        f"{'scenario':17s} {'sun deg':>8s} {'paper':>6s} {'avail':>6s} {'eclipse':>7s} "
        f"{'att deg':>8s} {'paper':>6s} {'att p95':>7s} "
        f"{'roll/pitch/yaw mean deg':>24s} {'rate deg/s':>10s} {'paper':>7s} {'better':>7s}"
    )
    print(head)
    for r in results:
        ps, pa, pr = PAPER[r.scenario]
        better = (
            ('yes' if r.att_mean_deg < pa else 'NO')
            + '/'
            + ('yes' if r.rate_mean_deg_s < pr else 'NO')
        )
        axes = '/'.join(f'{x:.2f}' for x in r.axis_mean_deg)
        print(
            f'{r.scenario:17s} {r.sun_mean_deg:8.2f} {ps:6.2f} {100 * r.sun_availability:5.1f}% '
            f'{100 * r.eclipse_share:6.1f}% {r.att_mean_deg:8.3f} {pa:6.2f} '
            f'{r.att_p95_deg:7.2f} {axes:>24s} {r.rate_mean_deg_s:10.4f} {pr:7.4f} {better:>7s}'
        )
    print(
        "\n'better' compares our mean attitude error (total rotation angle) / mean rate error "
        "with the paper's; the"
    )
    print(
        'per-axis means are the gentler attitude measure. Wall time per scenario: '
        + ', '.join(f'{r.scenario} {r.compute_s:.0f} s' for r in results)
    )
    print(
        'QUEST initialisations: ' + ', '.join(f'{r.scenario} {r.initialisations}' for r in results)
    )
    print(
        'mean attitude NEES (3 DOF): '
        + ', '.join(f'{r.scenario} {r.nees.mean:.2f}' for r in results)
    )


if __name__ == '__main__':
    main()
