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
Fig. 13 of the paper as a benchmark: the sun-vector error under Earth albedo, by albedo handling.

For the four Table-4 orbits (spring equinox / summer solstice × LTDN 18:00 / 12:00) and two
attitude cases — Earth-pointing (the controlled attitude of Table 4) and random attitudes (the
``tumble`` mode, 2 °/s about a random axis) — the simulator (``core.sim.simulator``, Table-2
hardware errors, 5 mV ADC) makes the cell readings, and the ``ipss_driver`` estimator
(``config/qsat.yaml``) answers with each albedo handling:

``none``
    every cell with a positive current, no albedo term (``min_current_a`` = 0);
``threshold``
    the paper's current-threshold culling (``min_current_a`` = 12.5 mA) with the robust ML fit;
    the driver's mode without attitude;
``nadir``
    the former default: threshold plus the six cells within 70° of a fixed ``nadir_b`` = +Z_b
    (right only while Earth-pointing);
``culled``
    attitude-aided culling: threshold plus the cells the predicted albedo says see the sunlit
    Earth (:class:`ipss_ros.core.sun.albedo_aid.AlbedoPredictor`, ``albedo_cull_ratio``); where
    that leaves too few or degenerate cells, the threshold mode answers (as the driver does);
``modelled_a1``
    the predicted albedo current of every cell a known term of the ML model, as predicted
    (threshold kept; ``albedo_fit_scale`` false: the albedo scale fixed at 1);
``modelled``
    the same with the albedo scale fitted (``k·I_direct + a·I_albedo``, prior ``a ~ N(1,
    albedo_scale_sigma²)``; the driver's default), measured in the same run as ``modelled_a1``.

Truth and estimator do not share the albedo: the truth reflectivity is the day-specific field
of :func:`ipss_ros.core.world.albedo.with_cloud_variability` (TOMS mean + ``s`` × the TOMS
standard deviation times a 500 km-correlated Gaussian field, one draw per scenario; ``s`` =
``--truth-std``, by default 1 and 2: the TOMS day-to-day spread, and a truth twice as far from
the map, brighter on the whole where the clipping at 0 censors the dark oceans), the estimator
predicts with the TOMS mean map. The attitude given to the prediction is the true one turned
by 0.1° about a random axis per epoch (twice the MEKF's Table-4 error) and the position is the
simulated GNSS fix (5 m). Printed per case: mean and RMS sun error over the sunlit epochs
(visible solar fraction ≥ 0.999) with a valid estimate, the availability (valid / sunlit) and
the eclipse flag's agreement with the geometry (umbra ↔ ``eclipse``; penumbra excepted), and the
paper's Fig. 13 figures beside them (4.84° → 1.84° spring, 7.41° → 2.16° summer, Earth-pointing,
without and with culling).

Usage (from the repository root)::

    .venv/bin/python bench/bench_albedo_fig13.py [--orbits 1] [--step-s 20] [--seed 3]
    [--truth-std 1 2] [--skip-orbits]

Before the orbit table: random sun directions without albedo (the threshold mode the driver
falls back to without attitude: availability and RMS / Cramér–Rao bound), and the per-frame
and batch cost of the estimator with and without the albedo term, measured in the same run.

The TOMS maps are read from ``../shared/data/albedo`` (``--albedo-dir``); the program stops if
they are absent (the comparison needs the standard-deviation map).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import math
import os
from pathlib import Path
import sys
import time

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from ipss_ros.core.frames import (  # noqa: E402, I100
    angle_between_rad, quat_multiply, rotvec_to_quat,
)
from ipss_ros.core.sim import simulator as sim  # noqa: E402
from ipss_ros.core.sun.albedo_aid import AlbedoPredictor  # noqa: E402
from ipss_ros.core.sun.estimator import (  # noqa: E402
    DEGENERATE_GEOMETRY,
    ECLIPSE,
    estimate_batch,
    OK,
    TOO_FEW_CELLS,
)  # noqa: E402
from ipss_ros.core.world.albedo import load_toms_map  # noqa: E402
from ipss_ros.params.driver import build_config  # noqa: E402

SCENARIOS = ('equinox_ltdn18', 'equinox_ltdn12', 'solstice_ltdn18', 'solstice_ltdn12')
MODES = ('none', 'threshold', 'nadir', 'culled', 'modelled_a1', 'modelled')
PAPER = {
    'equinox': (4.84, 1.84),
    'solstice': (7.41, 2.16),
}  # Fig. 13: mean error without / with culling [deg]
ATTITUDE_ERROR_RAD = math.radians(0.1)


def _driver_values() -> dict:
    doc = yaml.safe_load((REPO / 'config' / 'qsat.yaml').read_text(encoding='utf-8'))
    values = {**doc['/**']['ros__parameters'], **doc['/**/ipss_driver']['ros__parameters']}
    values['disabled_cells'] = values.get('disabled_cells') or None
    return values


def run_case(
    name: str,
    attitude_mode: str,
    *,
    orbits: float,
    step_s: float,
    seed: int,
    albedo_dir: Path,
    truth_std: float = 1.0,
) -> dict:
    """Simulate one orbit case and estimate with every albedo handling."""
    values = _driver_values()
    driver = build_config({**values, 'albedo_cull_angle_deg': 0.0})
    base = driver.estimator  # the driver's configuration: threshold min_current_a, robust ML fit
    cells = base.cells
    configs = {
        'none': replace(base, min_current_a=0.0),
        'threshold': base,
        'nadir': build_config(
            {**values, 'albedo_cull_angle_deg': 70.0, 'nadir_b': [0.0, 0.0, 1.0]}
        ).estimator,
        'culled': base,
        'modelled_a1': build_config(
            {**values, 'albedo_cull_angle_deg': 0.0, 'albedo_fit_scale': False}
        ).estimator,
        'modelled': base,
    }
    mean_file = albedo_dir / 'toms_reflectivity_mean_1p25x1.dat'
    std_file = albedo_dir / 'toms_reflectivity_std_1p25x1.dat'
    sc = sim.load_scenarios(sim.default_scenarios_path())[name]
    period_s = 2.0 * math.pi * math.sqrt(sc.semi_major_axis_m**3 / 3.986004418e14)
    sc = replace(sc, duration_s=orbits * period_s, step_s=step_s, attitude_mode=attitude_mode)
    simulator = sim.Simulator(
        sim.SimConfig(
            scenario=sc,
            cells=cells,
            seed=seed,
            albedo_map_file=str(mean_file),
            albedo_std_file=str(std_file),
            cloud_variability=True,
            cloud_std_scale=truth_std,
        )
    )
    rng = np.random.default_rng(seed + 1000)
    steps = [simulator.step(k) for k in range(len(simulator))]
    v = np.array([s.voltage_v for s in steps])
    t = np.array([s.temp_meas_c for s in steps])
    sun_true = np.array([s.sun_b for s in steps])
    visible = np.array([s.sun_visible_fraction for s in steps])
    q_est = np.array(
        [
            quat_multiply(s.q_ib, rotvec_to_quat(_random_unit(rng) * ATTITUDE_ERROR_RAD))
            for s in steps
        ]
    )
    predictor = AlbedoPredictor(
        cells, load_toms_map(mean_file), cull_ratio=driver.albedo_cull_ratio
    )
    t0 = time.perf_counter()
    views = predictor.views(
        stamp_ns=[s.stamp_ns for s in steps],
        r_i_m=np.array([s.gnss_r_i_m for s in steps]),
        q_ib=q_est,
    )
    predict_us = (time.perf_counter() - t0) / len(steps) * 1e6
    ratio = np.array([w.albedo_ratio for w in views])
    culled = np.array([w.sees_sunlit_earth for w in views])
    lit = visible >= 0.999
    umbra = visible <= 0.0
    out = {'name': name, 'attitude': attitude_mode, 'epochs': len(steps), 'predict_us': predict_us}
    for mode in MODES:
        kwargs: dict = {}
        if mode == 'culled':
            kwargs['usable'] = ~culled
        if mode in ('modelled', 'modelled_a1'):
            kwargs['albedo_ratio'] = ratio
        b = estimate_batch(configs[mode], voltage_v=v, temp_c=t, **kwargs)
        if (
            mode == 'culled'
        ):  # as the driver: where culling leaves too few cells, the threshold mode answers
            fallback = np.isin(b.reason, (TOO_FEW_CELLS, DEGENERATE_GEOMETRY))
            thr = estimate_batch(base, voltage_v=v[fallback], temp_c=t[fallback])
            reason, sun_b = b.reason.copy(), b.sun_b.copy()
            reason[fallback], sun_b[fallback] = thr.reason, thr.sun_b
            b = replace(b, reason=reason, sun_b=sun_b, valid=reason == OK)
        ok = b.valid & lit
        err = (
            np.degrees(angle_between_rad(b.sun_b[ok], sun_true[ok]))
            if ok.any()
            else np.array([math.nan])
        )
        flag_ecl = b.reason == ECLIPSE
        judged = lit | umbra
        out[mode] = {
            'mean': float(np.mean(err)),
            'rms': float(np.sqrt(np.mean(err**2))),
            'avail': float(ok.sum() / max(lit.sum(), 1)),
            'eclipse_right': float(np.mean(flag_ecl[judged] == umbra[judged])),
        }
        if mode in ('modelled', 'modelled_a1'):
            # frames whose fit the residual test had to shrink (cells used < lit candidates;
            # the driver then runs the batch estimator once more to name them)
            cfg = configs[mode]
            candidates = np.sum(
                (v / cfg.cells.sense_resistance_ohm >= cfg.min_current_a) & cfg.enabled, axis=1
            )
            out[mode]['excluded'] = float(np.mean(b.cells_used[ok] < candidates[ok]))
        if mode == 'modelled':
            a = b.albedo_scale[ok]
            fitted = a[a != 1.0]
            out['albedo_scale'] = (
                (float(np.median(fitted)), *np.percentile(fitted, [10, 90]).tolist(), a.size)
                if fitted.size
                else (math.nan, math.nan, math.nan, a.size)
            )
            out['fitted'] = fitted.size
    return out


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    x = rng.normal(size=3)
    return x / np.linalg.norm(x)


def no_albedo_random(n: int, seed: int) -> None:
    """
    Random sun directions, no albedo: availability and RMS / CRLB of the driver's configuration.

    The threshold mode (no attitude input) must answer in any attitude; the CRLB is that of
    ``test/truth.py`` (cells with true current ≥ ``min_current_a``, irradiance scale a nuisance).
    """
    sys.path.insert(0, str(REPO / 'test'))
    import truth

    est = build_config(_driver_values()).estimator
    tr = truth.make_truth(est.cells, n=n, seed=seed, noise_v=est.voltage_noise_v)
    b = estimate_batch(est, voltage_v=tr.voltage_v, temp_c=tr.temp_c)
    lit = (tr.current_a >= est.min_current_a).any(axis=1)
    ok = b.valid & lit
    err = truth.angular_error_rad(b.sun_b[ok], tr.sun_b[ok])
    cov = truth.crlb_direction_cov_rad2(
        est.cells,
        sun_b=tr.sun_b[ok],
        temp_c=tr.temp_c[ok],
        noise_v=est.voltage_noise_v,
        min_current_a=est.min_current_a,
        estimate_irradiance=est.estimate_irradiance,
    )
    crlb = math.sqrt(float(np.mean(np.trace(cov, axis1=1, axis2=2))))
    rms = math.sqrt(float(np.mean(err**2)))
    print(
        f"no albedo, {n} random directions (threshold mode, the driver's configuration): answered "
        f'{100 * ok.sum() / lit.sum():.2f} % of the lit frames, eclipse flagged on '
        f'{int((b.reason[lit] == ECLIPSE).sum())}; '
        f'RMS {math.degrees(rms):.3f}° = {rms / crlb:.3f} × CRLB ({math.degrees(crlb):.3f}°)'
    )


def speed(seed: int) -> None:
    """
    Per-frame and batch cost with and without the albedo term, measured in this run.

    With the albedo term twice: the scale fitted (the driver's default) and fixed at 1
    (``albedo_fit_scale`` false), alternated with the runs without, so that a load change on a
    shared machine shows as a difference between the two runs of one kind. The frames with the
    term see an Earth 100° from the Sun (albedo ratio 0.1 × the cosine, the truth's 1.2 × that),
    so the lit cells see both and the scale is fitted; the frames without are the same
    directions without albedo.
    """
    sys.path.insert(0, str(REPO / 'test'))
    from ipss_ros.core.sun.cell_model import i_max_a
    from ipss_ros.core.sun.estimator import estimate_values
    import truth

    est = build_config(_driver_values()).estimator
    est_a1 = replace(est, albedo_scale_sigma=0.0)
    tr = truth.make_truth(est.cells, n=200_000, seed=seed, noise_v=est.voltage_noise_v)
    rng = np.random.default_rng(seed + 7)
    axis = np.cross(tr.sun_b, truth.random_unit_vectors(rng, tr.sun_b.shape[0]))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = math.radians(100.0)  # the Earth: the Sun turned by 100° about a perpendicular axis
    earth_b = tr.sun_b * math.cos(angle) + np.cross(axis, tr.sun_b) * math.sin(angle)
    ratio = 0.1 * np.clip(earth_b @ est.cells.normals_b.T, 0.0, None)
    v_alb = tr.voltage_v + 1.2 * ratio * i_max_a(est.cells, tr.temp_c) * (
        est.cells.sense_resistance_ohm
    )
    v_list, t_list, r_list, va_list = (
        tr.voltage_v[:2000].tolist(),
        tr.temp_c[:2000].tolist(),
        ratio[:2000].tolist(),
        v_alb[:2000].tolist(),
    )
    cases = (
        ('without', est, False),
        ('with, a fitted', est, True),
        ('with, a = 1', est_a1, True),
        ('without (again)', est, False),
        ('with, a fitted (again)', est, True),
        ('with, a = 1 (again)', est_a1, True),
    )
    for cfg in (est, est_a1):
        estimate_values(cfg, voltage_v=va_list[0], temp_c=t_list[0], albedo_ratio=r_list[0])
    per_frame = {}
    for label, cfg, use in cases:
        vs, rs = (va_list, r_list) if use else (v_list, [None] * 2000)
        t0 = time.perf_counter()
        for i in range(2000):
            estimate_values(cfg, voltage_v=vs[i], temp_c=t_list[i], albedo_ratio=rs[i])
        per_frame[label] = (time.perf_counter() - t0) / 2000 * 1e6
    estimate_batch(
        est, voltage_v=v_alb[:5000], temp_c=tr.temp_c[:5000], albedo_ratio=ratio[:5000]
    )
    rate = {}
    for label, cfg, use in cases:
        t0 = time.perf_counter()
        b = estimate_batch(
            cfg,
            voltage_v=v_alb if use else tr.voltage_v,
            temp_c=tr.temp_c,
            albedo_ratio=ratio if use else None,
        )
        rate[label] = tr.voltage_v.shape[0] / (time.perf_counter() - t0)
        if label == 'with, a fitted':
            fitted = float(np.mean(b.albedo_scale[b.valid] != 1.0))

    def pair(d: dict, key: str) -> str:
        return f'{d[key]:.1f} / {d[key + " (again)"]:.1f}'

    print(
        'per frame (estimate_values, ML) [µs], two runs each: without the albedo term '
        f"{pair(per_frame, 'without')}, with (a fitted) {pair(per_frame, 'with, a fitted')}, "
        f"with (a = 1) {pair(per_frame, 'with, a = 1')}"
    )
    print(
        f'batch of {tr.voltage_v.shape[0]} [k frames/s], two runs each: without '
        f"{rate['without'] / 1e3:.0f} / {rate['without (again)'] / 1e3:.0f}, with (a fitted) "
        f"{rate['with, a fitted'] / 1e3:.0f} / {rate['with, a fitted (again)'] / 1e3:.0f}, "
        f"with (a = 1) {rate['with, a = 1'] / 1e3:.0f} / "
        f"{rate['with, a = 1 (again)'] / 1e3:.0f}; the scale fitted in {100 * fitted:.0f} % of "
        'the valid frames'
    )


def _default_albedo_dir() -> Path:
    """``shared/data/albedo`` beside the repository or one level further up (a worktree)."""
    for up in (REPO.parent, REPO.parent.parent):
        if (up / 'shared' / 'data' / 'albedo').is_dir():
            return up / 'shared' / 'data' / 'albedo'
    return REPO.parent / 'shared' / 'data' / 'albedo'


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--orbits', type=float, default=1.0, help='orbits simulated per case')
    ap.add_argument('--step-s', type=float, default=20.0, help='epoch spacing [s]')
    ap.add_argument('--seed', type=int, default=3)
    ap.add_argument(
        '--random-n', type=int, default=20_000, help='random directions of the no-albedo check'
    )
    ap.add_argument(
        '--skip-orbits', action='store_true', help='only the no-albedo check and the speed figures'
    )
    ap.add_argument(
        '--scenarios', nargs='+', default=list(SCENARIOS), choices=SCENARIOS, help='orbits to run'
    )
    ap.add_argument(
        '--attitudes',
        nargs='+',
        default=['controlled', 'tumble'],
        choices=['controlled', 'tumble'],
        help='attitude cases: controlled (Earth-pointing) and/or tumble (random)',
    )
    ap.add_argument(
        '--truth-std',
        nargs='+',
        type=float,
        default=[1.0, 2.0],
        help="multiples of the TOMS std map in the truth's cloud field (one table each)",
    )
    ap.add_argument('--albedo-dir', type=Path, default=_default_albedo_dir())
    args = ap.parse_args()
    if not (args.albedo_dir / 'toms_reflectivity_std_1p25x1.dat').is_file():
        sys.exit(f'TOMS maps not found in {args.albedo_dir} (needs the mean and the std map)')
    print(
        f'load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; {args.orbits:g} '
        'orbit(s) per case, '
        f'step {args.step_s:g} s, seed {args.seed}; truth = TOMS mean + day-specific cloud field '
        f'(× {args.truth_std} of the std map), '
        f'estimator map = TOMS mean; attitude error {math.degrees(ATTITUDE_ERROR_RAD):g} deg'
    )
    header = '| orbit | attitude | ' + ' | '.join(MODES) + ' | paper (none → culled) |'
    no_albedo_random(args.random_n, args.seed)
    speed(args.seed)
    if args.skip_orbits:
        return
    for truth_std in args.truth_std:
        print(f'truth = TOMS mean + {truth_std:g} × std-map cloud field')
        _table(args, header, truth_std)
    print(
        'cells: mean / RMS sun error over sunlit epochs with a valid estimate (availability = '
        'valid / sunlit, '
        'ecl = eclipse flag agreeing with the umbra geometry, penumbra excepted); a: the fitted '
        'albedo scale, median (10-90 %) over the frames where it was fitted'
    )


def _table(args: argparse.Namespace, header: str, truth_std: float) -> None:
    print(header)
    print('|' + '---|' * (header.count('|') - 1))
    for attitude in args.attitudes:
        for name in args.scenarios:
            r = run_case(
                name,
                attitude,
                orbits=args.orbits,
                step_s=args.step_s,
                seed=args.seed,
                albedo_dir=args.albedo_dir,
                truth_std=truth_std,
            )
            cells = [
                f"{r[m]['mean']:.2f}° / {r[m]['rms']:.2f}° ({100 * r[m]['avail']:.1f} %, ecl "
                f"{100 * r[m]['eclipse_right']:.1f} %)"
                for m in MODES
            ]
            paper = PAPER[name.split('_')[0]]
            ref = f'{paper[0]}° → {paper[1]}°' if attitude == 'controlled' else '—'
            print(
                f"| {name} | {'Earth-pointing' if attitude == 'controlled' else 'random'} | "
                + ' | '.join(cells)
                + f' | {ref} |',
                flush=True,
            )
            a_med, a_lo, a_hi, n_ok = r['albedo_scale']
            print(
                f"    ({r['epochs']} epochs; albedo prediction {r['predict_us']:.0f} µs per "
                f"epoch; a = {a_med:.2f} ({a_lo:.2f}-{a_hi:.2f}) in {r['fitted']} of {n_ok} "
                'valid sunlit frames; a cell excluded by the residual test in '
                f"{100 * r['modelled']['excluded']:.1f} % of them, "
                f"{100 * r['modelled_a1']['excluded']:.1f} % with a = 1)",
                flush=True,
            )


if __name__ == '__main__':
    main()
