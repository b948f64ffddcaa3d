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
Benchmark 2: throughput of the sun-vector estimator (eq. 10, eq. 8 and ML), batch and per frame.

For N = 1e4, 1e5, 1e6 samples (16 voltages + 16 temperatures each, 5 mV noise, the
shipped ``config/qsat.yaml``) it times one ``estimate_batch`` call per method, best of
``--repeats`` runs, and compares it with a baseline measured in the same run on the
same batch: the plain matrix product ``V @ A`` of the N×16 voltages with a 16×3 matrix
(the cheapest thing any linear sun estimator must do; no solve, no validity logic).
It also times the per-frame paths, ``estimate`` (arrays in, a ``SunEstimate`` out) and
``estimate_values`` (Python floats in and out, what ``ipss_driver`` calls), in µs per
call. Targets (issue 9, on this 2-core machine): batch eq. 10 ≥ 4 M samples/s, ML ≥ 1 M
samples/s, judged at the largest N; per frame ≤ 10 µs for every method.

``ml+alb`` and ``ml+alb1`` are ML with the known albedo term (issue 11): the frames see an Earth
100° from the Sun (predicted albedo ratio 0.1 × the cosine of each cell's normal to it, the
truth's 1.2 × that), so the lit cells see both; ``ml+alb`` fits the albedo scale (the driver's
default), ``ml+alb1`` takes the prediction as it is (``albedo_fit_scale`` false). Target: batch
≥ 250 k samples/s.

Other processes may run on the machine at the same time: every figure is the best of
the repeats, and the load average before and after is printed.

Run: ``.venv/bin/python bench/bench_sun_throughput.py [--sizes 1e4 1e5 1e6] [--repeats 3]``
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
import os
from pathlib import Path
import sys
import time

import numba
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))
sys.path.insert(0, str(REPO))

from _benchlib import command_line  # noqa: E402, I100
from ipss_ros.core.sun.cell_model import i_max_a  # noqa: E402
from ipss_ros.core.sun.estimator import (  # noqa: E402
    estimate,
    estimate_batch,
    estimate_values,
    EstimatorConfig,
    warm_up,
)  # noqa: E402
import truth  # noqa: E402  (test/truth.py: shared truth generator)

#: Issue 9 targets: batch [samples/s] (eq. 8 has none), per frame [µs].
TARGETS = {'eq10': 4_000_000.0, 'ml': 1_000_000.0, 'ml+alb': 250_000.0, 'ml+alb1': 250_000.0}
PER_FRAME_TARGET_US = 10.0


def best_time_s(fn: Callable[[], object], repeats: int) -> float:
    """Best wall time [s] of ``repeats`` calls of ``fn`` (perf_counter)."""
    return best_times_s(fn, repeats)[0]


def best_times_s(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """
    Best wall time [s] of ``repeats`` calls of ``fn``.

    (perf_counter) and the CPU time of this process during that call [s] (process_time: all
    threads, whatever share of the cores the other processes left).
    """
    best = (float('inf'), float('inf'))
    for _ in range(repeats):
        c0 = time.process_time()
        t0 = time.perf_counter()
        fn()
        wall = time.perf_counter() - t0
        best = min(best, (wall, time.process_time() - c0))
    return best


def albedo_frames(
    cells: truth.CellParams, tr: truth.Truth, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (voltages with albedo, predicted albedo ratios) for the truth's sun directions.

    The Earth is the Sun turned by 100° about a random perpendicular axis; the prediction is
    0.1 × the cosine of each cell's normal to it, the truth's albedo 1.2 × the prediction.
    """
    rng = np.random.default_rng(seed)
    axis = np.cross(tr.sun_b, truth.random_unit_vectors(rng, tr.sun_b.shape[0]))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.radians(100.0)
    earth_b = tr.sun_b * np.cos(angle) + np.cross(axis, tr.sun_b) * np.sin(angle)
    ratio = 0.1 * np.clip(earth_b @ cells.normals_b.T, 0.0, None)
    i_alb = ratio * i_max_a(cells, tr.temp_c)
    return tr.voltage_v + 1.2 * i_alb * cells.sense_resistance_ohm, ratio


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument(
        '--sizes', type=float, nargs='+', default=[1e4, 1e5, 1e6], help='batch sizes N'
    )
    ap.add_argument('--repeats', type=int, default=3, help='runs per figure; the best is reported')
    ap.add_argument(
        '--per-sample', type=int, default=2000, help='samples for the per-frame path timing'
    )
    ap.add_argument(
        '--chunk',
        type=int,
        default=100,
        help='per-frame timing: frames per timed chunk; the best chunk of all repeats is reported',
    )
    ap.add_argument('--seed', type=int, default=7)
    ap.add_argument(
        '--config', type=Path, default=truth.CONFIG_PATH, help='params file (ipss_driver block)'
    )
    args = ap.parse_args(argv)

    params = truth.driver_parameters(args.config)
    cells = truth.cell_params(params)
    configs = {
        'eq10': truth.estimator_config(params, cells=cells, method='eq10', weighting='binary'),
        'eq8': truth.estimator_config(params, cells=cells, method='eq8', weighting='binary'),
        'ml': truth.estimator_config(params, cells=cells, method='ml'),
        'ml+alb': truth.estimator_config(
            params,
            cells=cells,
            method='ml',
            albedo_scale_sigma=float(params['albedo_scale_sigma']),
        ),
        'ml+alb1': truth.estimator_config(params, cells=cells, method='ml'),
    }
    with_albedo = ('ml+alb', 'ml+alb1')
    sizes = [int(s) for s in args.sizes]
    for config in configs.values():  # load (or compile) the kernels outside the timings
        warm_up(config, batch=True)
    print(
        '# bench_sun_throughput: estimate_batch throughput vs a plain N x 16 @ 16 x 3 matrix '
        'product'
    )
    print(f'# command: {command_line()}')
    print(
        f'# numpy {np.__version__}, numba {numba.__version__} ({numba.get_num_threads()} '
        'threads), '
        f'{os.cpu_count()} CPUs; load average before: '
        + ' '.join(f'{x:.2f}' for x in os.getloadavg())
    )
    print(
        '# other processes run on this machine meanwhile: every figure is the best of '
        f'{args.repeats} runs (wall clock, time.perf_counter); cpu ns/frame: CPU time of this '
        'process in that run '
        '(all threads) per frame, which the other processes do not inflate as much'
    )
    print(
        f'# data: 5 mV noise, random directions, temperatures -25..60 degC, seed {args.seed}; '
        f'ML: {configs["ml"].iterations} Gauss-Newton iterations, '
        f'estimate_irradiance={configs["ml"].estimate_irradiance}'
    )
    print()
    header = (
        f'{"N":>9}  {"method":<8} {"best s":>9} {"samples/s":>12} {"cpu ns/frame":>13} '
        f'{"baseline s":>11} '
        f'{"baseline/s":>12} {"time ratio":>11}  target'
    )
    print(header)
    print('-' * len(header))
    rng = np.random.default_rng(args.seed)
    a_mat = rng.normal(size=(cells.n_cells, 3))
    verdict: dict[str, tuple[float, bool]] = {}
    batch_rate: dict[str, float] = {}
    for n in sizes:
        tr = truth.make_truth(cells, n=n, seed=args.seed, noise_v=0.005)
        v, t = tr.voltage_v, tr.temp_c
        v_alb, ratio = albedo_frames(cells, tr, args.seed + 3)
        base_s = best_time_s(lambda v=v: v @ a_mat, args.repeats)
        for name, config in configs.items():
            vv, alb = (v_alb, ratio) if name in with_albedo else (v, None)
            run_s, cpu_s = best_times_s(
                lambda config=config, v=vv, t=t, a=alb: estimate_batch(
                    config, voltage_v=v, temp_c=t, albedo_ratio=a
                ),
                args.repeats,
            )
            rate = n / run_s
            if n == max(sizes):
                batch_rate[name] = rate
            target = TARGETS.get(name)
            if target is not None and n == max(sizes):
                verdict[name] = (rate, rate >= target)
            judged = (
                '-'
                if target is None
                else f'>= {target:.0f}/s: {"PASS" if rate >= target else "FAIL"}'
            )
            print(
                f'{n:9d}  {name:<8} {run_s:9.4f} {rate:12.0f} {1e9 * cpu_s / n:13.0f} '
                f'{base_s:11.5f} {n / base_s:12.0f} '
                f'{run_s / base_s:11.1f}  {judged}'
            )
        del tr, v, t
    print()
    print(
        '# per-frame paths, one (16,) frame at a time: estimate() on arrays, estimate_values() '
        'on Python floats (the driver);'
    )
    print(
        f'# best chunk of {args.chunk} frames over {args.repeats} passes through '
        f'{args.per_sample} frames'
    )
    tr = truth.make_truth(cells, n=args.per_sample, seed=args.seed + 1, noise_v=0.005)
    v_rows = [tr.voltage_v[i] for i in range(args.per_sample)]
    t_rows = [tr.temp_c[i] for i in range(args.per_sample)]
    v_lists = [r.tolist() for r in v_rows]
    t_lists = [r.tolist() for r in t_rows]
    va, ra = albedo_frames(cells, tr, args.seed + 4)
    va_rows = [va[i] for i in range(args.per_sample)]
    ra_rows = [ra[i] for i in range(args.per_sample)]
    va_lists = [r.tolist() for r in va_rows]
    ra_lists = [r.tolist() for r in ra_rows]
    print(
        f'{"method":<8} {"estimate us":>12} {"values us":>10} '
        f'{"batch us (N=" + str(max(sizes)) + ")":>20}  target'
    )
    per_frame_ok: dict[str, bool] = {}
    for name, config in configs.items():

        def best_chunk_us(
            fn: Callable[..., object],
            vs: Sequence[object],
            ts: Sequence[object],
            rs: Sequence[object] | None,
            config: EstimatorConfig = config,
        ) -> float:
            best = float('inf')
            rs = [None] * len(vs) if rs is None else rs
            for _ in range(args.repeats):
                for lo in range(0, args.per_sample, args.chunk):
                    hi = lo + args.chunk
                    t0 = time.perf_counter()
                    for vi, ti, ri in zip(vs[lo:hi], ts[lo:hi], rs[lo:hi]):
                        fn(config, voltage_v=vi, temp_c=ti, albedo_ratio=ri)
                    best = min(best, (time.perf_counter() - t0) / len(vs[lo:hi]))
            return 1e6 * best

        if name in with_albedo:
            arrays_us = best_chunk_us(estimate, va_rows, t_rows, ra_rows)
            values_us = best_chunk_us(estimate_values, va_lists, t_lists, ra_lists)
        else:
            arrays_us = best_chunk_us(estimate, v_rows, t_rows, None)
            values_us = best_chunk_us(estimate_values, v_lists, t_lists, None)
        per_frame_ok[name] = max(arrays_us, values_us) <= PER_FRAME_TARGET_US
        print(
            f'{name:<8} {arrays_us:12.2f} {values_us:10.2f} {1e6 / batch_rate[name]:20.3f}  '
            f'<= {PER_FRAME_TARGET_US:.0f} us: {"PASS" if per_frame_ok[name] else "FAIL"}'
        )
    print()
    print('# time ratio = estimate_batch time / baseline (V @ A) time on the same batch')
    print('# load average after: ' + ' '.join(f'{x:.2f}' for x in os.getloadavg()))
    for name, (rate, passed) in verdict.items():
        print(
            f'{name} at N={max(sizes)}: {rate:.0f} samples/s (target >= {TARGETS[name]:.0f}) -> '
            f'{"PASS" if passed else "FAIL"}'
        )
    for name, passed in per_frame_ok.items():
        print(
            f'{name} per frame: target <= {PER_FRAME_TARGET_US:.0f} us -> '
            f'{"PASS" if passed else "FAIL"}'
        )
    return 0


if __name__ == '__main__':
    sys.exit(main())
