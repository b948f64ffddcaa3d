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
Benchmark 1: sun-vector accuracy of eq. 10, eq. 8 and ML against the Cramér–Rao bound.

Monte Carlo over uniformly random sun directions with per-cell temperatures uniform in
−25…60 °C, currents from the core cell model (eq. 6) with the ``ipss_driver`` block of
``config/qsat.yaml``, and Gaussian voltage noise of 1, 2.5, 5 and 10 mV (the paper's
Fig. 6 axis). For every method: fraction of valid estimates, RMS / mean / 95th-percentile
angular error, and the CRLB RMS (√ of the mean trace of the per-sample CRLB covariance
over the same valid samples, from ``test/truth.py``: finite-difference Fisher information
of the direction and the irradiance-scale nuisance, cells with true current ≥
``min_current_a``). Target (issue 2): ML RMS ≤ 1.05 × CRLB at 5 mV.

Run: ``.venv/bin/python bench/bench_sun_accuracy.py [--n N] [--noise-mv 1 2.5 5 10] [--seed S]``
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))
sys.path.insert(0, str(REPO))

from _benchlib import command_line  # noqa: E402, I100
from ipss_ros.core.sun.estimator import estimate_batch, REASONS  # noqa: E402
import truth  # noqa: E402  (test/truth.py: shared truth generator and CRLB)

#: Paper, Fig. 6 / Table 2: eq. 10 mean error at 5 mV voltage noise [deg].
PAPER_EQ10_5MV_DEG = 1.04
#: Issue 2 target: ML RMS / CRLB at 5 mV.
TARGET_RATIO = 1.05

#: (label, estimator overrides) in table order.
METHODS = (
    ('eq10 binary', {'method': 'eq10', 'weighting': 'binary'}),
    ('eq10 sin2', {'method': 'eq10', 'weighting': 'sin2'}),
    ('eq8 binary', {'method': 'eq8', 'weighting': 'binary'}),
    ('ml', {'method': 'ml'}),
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument(
        '--n',
        type=int,
        default=20_000,
        help='random sun directions per noise level (default 20000, issue: >= 5000)',
    )
    ap.add_argument(
        '--noise-mv',
        type=float,
        nargs='+',
        default=[1.0, 2.5, 5.0, 10.0],
        help='1-sigma voltage noise levels [mV]',
    )
    ap.add_argument('--temp-min-c', type=float, default=truth.TEMP_RANGE_C[0])
    ap.add_argument('--temp-max-c', type=float, default=truth.TEMP_RANGE_C[1])
    ap.add_argument('--seed', type=int, default=2022)
    ap.add_argument(
        '--config', type=Path, default=truth.CONFIG_PATH, help='params file (ipss_driver block)'
    )
    args = ap.parse_args(argv)

    params = truth.driver_parameters(args.config)
    cells = truth.cell_params(params)
    base = truth.estimator_config(params, cells=cells)
    print('# bench_sun_accuracy: sun-vector accuracy vs the Cramér–Rao bound')
    print(f'# command: {command_line()}')
    try:
        cfg_name = args.config.resolve().relative_to(REPO)
    except ValueError:
        cfg_name = args.config
    print(f'# config: {cfg_name} (ipss_driver)')
    print(
        f'# samples: {args.n} uniform random directions per noise level, seed {args.seed}; '
        f'per-cell temperatures uniform in [{args.temp_min_c:g}, {args.temp_max_c:g}] degC'
    )
    print(
        f'# model: R_p {cells.sense_resistance_ohm[0]:g} ohm, I_max,T0 '
        f'{1e3 * cells.i_max_t0_a[0]:g} mA, '
        f'K {1e3 * cells.temp_coeff_a_per_c[0]:g} mA/degC, a {cells.kelly_a_a_per_rad[0]:g} '
        'A/rad, '
        f'theta_th {math.degrees(cells.kelly_threshold_rad):g} deg'
    )
    print(
        f'# estimator: theta_d {math.degrees(base.max_incidence_rad):g} deg (eq8/eq10), '
        f'min_current {1e3 * base.min_current_a:g} mA, min_conditioning '
        f'{base.min_conditioning:g}, '
        f'ML estimate_irradiance={base.estimate_irradiance}, iterations {base.iterations}'
    )
    print('# noise model of the estimator (voltage_noise_v) is set to the simulated noise level')
    print(
        '# CRLB: direction block of the inverse Fisher matrix '
        f'({"direction + irradiance scale" if base.estimate_irradiance else "direction only"}), '
        'cells with true current >= min_current; RMS over the valid samples of each row'
    )
    print()
    header = (
        f'{"noise mV":>8}  {"method":<12} {"valid %":>8} {"RMS deg":>8} {"mean deg":>9} '
        f'{"p95 deg":>8} '
        f'{"CRLB deg":>9} {"RMS/CRLB":>9}  {"sigma deg":>9}  note'
    )
    print(header)
    print('-' * len(header))
    verdict: list[str] = []
    t_start = time.perf_counter()
    for noise_mv in args.noise_mv:
        noise_v = noise_mv * 1e-3
        tr = truth.make_truth(
            cells,
            n=args.n,
            seed=args.seed,
            noise_v=noise_v,
            temp_range_c=(args.temp_min_c, args.temp_max_c),
        )
        cov = truth.crlb_direction_cov_rad2(
            cells,
            sun_b=tr.sun_b,
            temp_c=tr.temp_c,
            noise_v=noise_v,
            min_current_a=base.min_current_a,
            estimate_irradiance=base.estimate_irradiance,
            enabled=base.enabled,
        )
        trace = np.trace(cov, axis1=1, axis2=2)
        for label, overrides in METHODS:
            config = truth.estimator_config(
                params, cells=cells, voltage_noise_v=noise_v, **overrides
            )
            res = estimate_batch(config, voltage_v=tr.voltage_v, temp_c=tr.temp_c)
            ok = res.valid
            e = np.degrees(truth.angular_error_rad(res.sun_b[ok], tr.sun_b[ok]))
            rms = math.sqrt(np.mean(e**2))
            crlb = math.degrees(math.sqrt(np.mean(trace[ok])))
            ratio = rms / crlb
            sigma = math.degrees(math.sqrt(np.mean(res.sigma_rad[ok] ** 2)))
            note = ''
            if label == 'eq10 binary' and math.isclose(noise_mv, 5.0):
                note = f'paper Fig. 6: {PAPER_EQ10_5MV_DEG:.2f} deg mean'
            if label == 'ml' and math.isclose(noise_mv, 5.0):
                passed = ratio <= TARGET_RATIO
                note = f'target RMS <= {TARGET_RATIO:.2f} x CRLB: {"PASS" if passed else "FAIL"}'
                verdict.append(
                    f'ML at 5 mV: RMS {rms:.4f} deg, CRLB {crlb:.4f} deg, ratio {ratio:.4f} '
                    f'(target <= {TARGET_RATIO}) -> {"PASS" if passed else "FAIL"}'
                )
            bad = np.bincount(res.reason[~ok], minlength=len(REASONS))
            if bad.any():
                note += (
                    (' ' if note else '')
                    + 'invalid: '
                    + ', '.join(f'{REASONS[i]} {c}' for i, c in enumerate(bad) if c)
                )
            print(
                f'{noise_mv:8.2f}  {label:<12} {100 * ok.mean():8.2f} {rms:8.4f} {e.mean():9.4f} '
                f'{np.percentile(e, 95):8.4f} {crlb:9.4f} {ratio:9.4f}  {sigma:9.4f}  {note}'
            )
        print()
    print(
        '# statistical 1-sigma of an RMS over N samples ~ 1/sqrt(2N) relative = '
        f'{100 / math.sqrt(2 * args.n):.2f} %'
    )
    print(
        '# sigma deg: sqrt(mean(sigma_rad^2)) reported by the estimator (its own information '
        'matrix)'
    )
    print(f'# wall time {time.perf_counter() - t_start:.1f} s')
    if not verdict:
        print('# 5 mV not among the noise levels: no target verdict')
        return 0
    for line in verdict:
        print(line)
    return 0


if __name__ == '__main__':
    sys.exit(main())
