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
Benchmark: failed cells — detection, isolation and life without up to 4 of the 16 (issue 15).

Three parts, each printing its figures with the baseline measured in the same run:

1. **Random directions** (the issue's set-up): the shipped cells and driver parameters of
   ``config/qsat.yaml`` with albedo culling off, 5 mV noise, uniformly random sun directions,
   cell temperatures uniform in −25…60 °C, ``--n`` frames per row; k = 0…4 cells (drawn at
   random per row) failed from the first frame in each mode (the simulator's own fault model,
   ``core/sim/ipss_sensor.CellFaults``). Columns: the driver with cell health
   (``core/sun/health.estimate_sequence``, the node's per-frame code) — answered share of the
   frames where ≥ 3 healthy cells are lit, mean / p95 error, the published vectors more than
   3 × their own a-posteriori σ off —, the same frames with the failed cells disabled by hand
   (``enabled``; the reference of the "≤ 1.2 ×" target), and the estimator alone without cell
   health (today's driver: the issue's table). Detection: the frame by which every failed cell
   was excluded (the faults start at frame 0); false: healthy cells ever excluded.
2. **Earth-pointing orbit**: one simulation (``core/sim/simulator``: equinox dawn-dusk orbit,
   controlled attitude, 1 Hz, Earth albedo, Table-2 hardware errors, the driver's albedo
   culling); the faults are injected through the simulator's sensing stage
   (``ipss_sensor.sense``, the same noise and ADC model) on the recorded true currents, from
   ``--onset-s`` on, k cells drawn among the cells the driver uses. Same columns; detection
   latency counted from the onset in frames (1 Hz).
3. **Fault-free day**: the same simulation, ``--hours`` long, without faults: cells ever
   excluded (target: none in 24 h), answered share and mean error with and without cell health.

Run: ``.venv/bin/python bench/bench_fdi.py [--n 4000] [--orbit-s 4000] [--hours 24] [--albedo-map
FILE]`` (``--hours 0`` skips part 3, ``--orbit-s 0`` part 2, ``--n 0`` part 1; ``--cull-deg 70``:
parts 2 and 3 with the driver's opt-in fixed albedo culling, where only 5 of the 10 cells used are
ever lit); ``--scenario NAME``: parts 2 and 3 in another orbit of ``config/scenarios.yaml``. Frames
carry their stamps (1 Hz), so the cell health runs its Sun track.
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

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))
sys.path.insert(0, str(REPO))

from _benchlib import command_line  # noqa: E402, I100
from ipss_ros.core.sim import simulator as sim  # noqa: E402
from ipss_ros.core.sim.ipss_sensor import CellFaults, sense  # noqa: E402
from ipss_ros.core.sun.cell_model import i_max_a  # noqa: E402
from ipss_ros.core.sun.estimator import (  # noqa: E402
    estimate_batch,
    EstimatorConfig,
    SunEstimateBatch,
)  # noqa: E402
from ipss_ros.core.sun.health import estimate_sequence, HealthConfig, HealthSequence  # noqa: E402
import truth  # noqa: E402  (test/truth.py: the shared truth generator)

TOMS = REPO / '..' / 'shared' / 'data' / 'albedo' / 'toms_reflectivity_mean_1p25x1.dat'
MODES = ('dead', 'stuck_max', 'stuck_random', 'random')
#: Issue 15 targets.
TARGET_ANSWERED = 0.99
TARGET_ERROR_RATIO = 1.2
TARGET_SIGMA_MULTIPLE = 3.0
TARGET_DETECTION_FRAMES = 60


def _errors_deg(batch: SunEstimateBatch, sun_b: np.ndarray) -> np.ndarray:
    return np.degrees(truth.angular_error_rad(batch.sun_b, sun_b))


def _row_figures(
    seq: HealthSequence,
    hand: SunEstimateBatch,
    plain: SunEstimateBatch,
    sun_b: np.ndarray,
    seeable: np.ndarray,
    bad: np.ndarray,
    onset: int,
    observable: np.ndarray | None = None,
) -> dict:
    """
    Figures of one row over the frames from ``onset`` on where ≥ 3 healthy cells are lit.

    (``seeable``).
    """
    e = seq.estimates
    sel = seeable.copy()
    sel[:onset] = False
    out: dict = {'frames': int(sel.sum())}
    for key, b in (('fdi', e), ('hand', hand), ('plain', plain)):
        err = _errors_deg(b, sun_b)
        ok = b.valid & sel
        out[f'{key}_answered'] = float(ok.sum() / max(sel.sum(), 1))
        out[f'{key}_mean'] = float(np.mean(err[ok])) if ok.any() else math.nan
        out[f'{key}_p95'] = float(np.percentile(err[ok], 95)) if ok.any() else math.nan
        with np.errstate(invalid='ignore', divide='ignore'):
            multiple = err / np.degrees(b.sigma_post_rad)
        pub = b.valid.copy()
        pub[:onset] = False
        out[f'{key}_over3'] = int(np.sum(multiple[pub] > TARGET_SIGMA_MULTIPLE))
        out[f'{key}_published'] = int(pub.sum())
        out[f'{key}_max_multiple'] = float(np.max(multiple[pub])) if pub.any() else math.nan
    # detection: first frame (from the onset) after which every failed cell is excluded
    failed_cells = {int(j) for j in bad}
    latency = []
    watched = failed_cells if observable is None else failed_cells & {int(j) for j in observable}
    out['unobservable'] = len(failed_cells - watched)
    for j in watched:
        first = next((i for i, c in seq.changes if c.cell == j and c.failed and i >= onset), None)
        latency.append(math.inf if first is None else first - onset + 1)
    out['detect_frames'] = max(latency) if latency else -1
    out['false_cells'] = sorted(
        {c.cell for i, c in seq.changes if c.failed and c.cell not in failed_cells}
    )
    return out


def _print_header() -> None:
    print(
        f"{'mode':13s} {'k':>1s} | {'FDI answered':>12s} {'mean':>5s} {'p95':>5s} {'>3σ':>9s} | "
        f"{'by hand':>7s} {'mean':>5s} {'>3σ':>4s} | "
        f"{'ratio':>5s} | {'detect':>6s} {'false':>6s} | {'no FDI (issue table)':>22s}"
    )


def _print_row(mode: str, k: int, f: dict) -> None:
    ratio = f['fdi_mean'] / f['hand_mean'] if f['hand_mean'] else math.nan
    detect = (
        '-'
        if f['detect_frames'] < 0
        else ('never' if math.isinf(f['detect_frames']) else f"{f['detect_frames']:d}")
    )
    if f.get('unobservable'):
        detect += f"({f['unobservable']}u)"
    false = ','.join(map(str, f['false_cells'])) or '-'
    print(
        f"{mode:13s} {k:1d} | {100 * f['fdi_answered']:11.1f}% {f['fdi_mean']:5.2f} "
        f"{f['fdi_p95']:5.2f} "
        f"{f['fdi_over3']:4d}/{f['fdi_published']:<4d} | {100 * f['hand_answered']:6.1f}% "
        f"{f['hand_mean']:5.2f} {f['hand_over3']:4d} | {ratio:5.2f} | "
        f"{detect:>6s} {false:>6s} | {100 * f['plain_answered']:5.1f}% {f['plain_mean']:5.2f}° "
        f"p95 {f['plain_p95']:5.1f}°"
    )


def _inject(
    true_cells,
    adc,
    modes: list[str],
    onset_s: float,
    current_a: np.ndarray,
    temp_c: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the ADC voltages and thermistor readings of recorded true currents.

    They go through the simulator's sensing stage.
    """
    faults = CellFaults(list(modes), onset_s=onset_s)
    v = np.empty_like(current_a)
    tm = np.empty_like(temp_c)
    faulty = np.empty_like(current_a)
    for i in range(current_a.shape[0]):
        v[i], tm[i], faulty[i] = sense(
            true_cells,
            adc,
            faults,
            current_a=current_a[i],
            temp_c=temp_c[i],
            rng=rng,
            time_s=float(i),
        )
    return v, tm, faulty


def random_directions(
    est: EstimatorConfig, health: HealthConfig, n: int, seed: int
) -> list[tuple[str, int, dict]]:
    cells = est.cells
    rng = np.random.default_rng(seed)
    rows = []
    for mode, k in [('none', 0)] + [(m, k) for m in MODES for k in range(1, 5)]:
        bad = np.sort(rng.choice(cells.n_cells, k, replace=False)) if k else np.zeros(0, dtype=int)
        modes = ['nominal'] * cells.n_cells
        for j in bad:
            modes[j] = mode
        tr = truth.make_truth(cells, n=n, seed=int(rng.integers(2**31)), noise_v=0.0)
        faults = CellFaults(modes)
        cur = np.array(
            [faults.apply(tr.current_a[i], i_max_a(cells, tr.temp_c[i]), rng) for i in range(n)]
        )
        v = cur * cells.sense_resistance_ohm + 0.005 * rng.normal(size=cur.shape)
        seq = estimate_sequence(
            est, voltage_v=v, temp_c=tr.temp_c, stamp_s=np.arange(n, dtype=float), cfg=health
        )
        enabled = est.enabled.copy()
        enabled[bad] = False
        hand = estimate_batch(replace(est, enabled=enabled), voltage_v=v, temp_c=tr.temp_c)
        plain = estimate_batch(est, voltage_v=v, temp_c=tr.temp_c)
        healthy_lit = (tr.current_a >= est.min_current_a) & enabled[None, :]
        seeable = healthy_lit.sum(axis=1) >= 3
        rows.append((mode, k, _row_figures(seq, hand, plain, tr.sun_b, seeable, bad, 0)))
        _print_row(mode, k, rows[-1][2])
    return rows


def simulate(
    hours: float,
    albedo_map: str,
    seed: int,
    recording: str = '',
    cull_deg: float = 0.0,
    scenario: str = 'equinox_ltdn18',
):
    """
    (driver config, simulator, recorded arrays) of ``hours`` of ``scenario``.

    With ``recording``, the arrays are read from that ``.npz`` when it holds this run (same
    hours, map, seed, scenario), else saved there. ``cull_deg`` > 0: the driver's opt-in fixed
    albedo culling (``albedo_cull_angle_deg``; the recorded currents do not depend on it).
    """
    from ipss_ros.params.driver import build_config

    drv = truth.driver_parameters()
    if cull_deg > 0.0:
        drv['albedo_cull_angle_deg'] = cull_deg
    # the node's own parameter → configuration mapping (albedo culling included)
    cfg = build_config(drv)
    sc = sim.load_scenarios(sim.default_scenarios_path())[scenario]
    sc = replace(sc, duration_s=hours * 3600.0)
    simulator = sim.Simulator(
        sim.SimConfig(
            scenario=sc, cells=cfg.estimator.cells, seed=seed, albedo_map_file=albedo_map
        )
    )
    key = f'{hours!r}|{albedo_map}|{seed}'
    key += '' if scenario == 'equinox_ltdn18' else f'|{scenario}'  # the recordings made before
    if recording and Path(recording).is_file():
        with np.load(recording) as z:
            if str(z['key']) == key:
                return (
                    cfg,
                    simulator,
                    {
                        name: z[name]
                        for name in ('current', 'temp', 'voltage', 'temp_meas', 'sun_b', 'visible')
                    },
                )
    n = len(simulator)
    cur = np.empty((n, 16))
    temp = np.empty((n, 16))
    volt = np.empty((n, 16))
    temp_meas = np.empty((n, 16))
    sun_b = np.empty((n, 3))
    visible = np.empty(n)
    for k in range(n):
        s = simulator.step(k)
        cur[k], temp[k], volt[k], temp_meas[k], sun_b[k], visible[k] = (
            s.current_true_a,
            s.temp_true_c,
            s.voltage_v,
            s.temp_meas_c,
            s.sun_b,
            s.sun_visible_fraction,
        )
    rec = {
        'current': cur,
        'temp': temp,
        'voltage': volt,
        'temp_meas': temp_meas,
        'sun_b': sun_b,
        'visible': visible,
    }
    if recording:
        np.savez(recording, key=np.array(key), **rec)
    return cfg, simulator, rec


def orbit_rows(
    cfg, simulator, rec: dict, health: HealthConfig, orbit_s: float, onset_s: float, seed: int
) -> None:
    est = cfg.estimator
    n = min(int(orbit_s), rec['current'].shape[0])
    rng = np.random.default_rng(seed + 1)
    candidates = np.flatnonzero(est.enabled)
    onset = int(onset_s)
    for mode, k in [('none', 0)] + [(m, k) for m in MODES for k in range(1, 5)]:
        bad = np.sort(rng.choice(candidates, k, replace=False)) if k else np.zeros(0, dtype=int)
        modes = ['nominal'] * 16
        for j in bad:
            modes[j] = mode
        v, tm, faulty = _inject(
            simulator.true_cells,
            simulator.cfg.adc,
            modes,
            onset_s,
            rec['current'][:n],
            rec['temp'][:n],
            rng,
        )
        # a fault is observable where it moves the current by more than the gate (the cell or its
        # truth lit)
        sigma_a = np.sqrt(est.current_noise_a**2 + est.model_error_a**2)
        true = rec['current'][:n]
        off = (np.abs(faulty - true) > health.gate_sigma * sigma_a) & (
            (true >= est.min_current_a) | (faulty >= est.min_current_a)
        )
        observable = np.flatnonzero(off[onset:].any(axis=0))
        seq = estimate_sequence(
            est, voltage_v=v, temp_c=tm, stamp_s=np.arange(n, dtype=float), cfg=health
        )
        enabled = est.enabled.copy()
        enabled[bad] = False
        hand = estimate_batch(replace(est, enabled=enabled), voltage_v=v, temp_c=tm)
        plain = estimate_batch(est, voltage_v=v, temp_c=tm)
        # healthy used cells lit by the Sun (direct part of the true current)
        direct = rec['current'][:n] * (rec['visible'][:n, None] > 0.999)
        seeable = ((direct >= est.min_current_a) & enabled[None, :]).sum(axis=1) >= 3
        _print_row(
            mode,
            k,
            _row_figures(seq, hand, plain, rec['sun_b'][:n], seeable, bad, onset, observable),
        )


def fault_free_day(cfg, rec: dict, health: HealthConfig) -> None:
    est = cfg.estimator
    t0 = time.perf_counter()
    seq = estimate_sequence(
        est,
        voltage_v=rec['voltage'],
        temp_c=rec['temp_meas'],
        stamp_s=np.arange(rec['voltage'].shape[0], dtype=float),
        cfg=health,
    )
    wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    plain = estimate_batch(est, voltage_v=rec['voltage'], temp_c=rec['temp_meas'], workers=1)
    wall_plain = time.perf_counter() - t0
    lit = rec['visible'] >= 0.999
    n = lit.size
    failed = [(i, c.cell) for i, c in seq.changes if c.failed]
    ever = sorted({j for _, j in failed})
    for key, b in (('with cell health', seq.estimates), ('estimator alone', plain)):
        err = _errors_deg(b, rec['sun_b'])
        ok = b.valid & lit
        with np.errstate(invalid='ignore', divide='ignore'):
            multiple = err / np.degrees(b.sigma_post_rad)
        print(
            f'  {key:17s}: answered {100 * ok.sum() / max(lit.sum(), 1):5.1f}% of {lit.sum()} '
            f'sunlit frames, mean {np.mean(err[ok]):.3f}°, '
            f'p95 {np.percentile(err[ok], 95):.2f}°, > 3σ: {int(np.sum(multiple[b.valid] > 3))} '
            f'of {int(b.valid.sum())}'
        )
    print(
        f"  frames: {n} ({n / 3600:.2f} h at 1 Hz); cells ever declared failed: {ever or 'none'} "
        f'({len(failed)} declarations); '
        f'frames with a cell excluded: {int(seq.excluded.any(axis=1).sum())}; max evidence of '
        f'any cell: {seq.evidence.max():.1f} '
        f'(failed at {health.fail_evidence:g})'
    )
    print(
        f'  sequential pass with cell health {wall:.2f} s ({wall / n * 1e6:.1f} µs/frame); '
        'estimator alone, one thread, '
        f'{wall_plain:.2f} s: ratio {wall / max(wall_plain, 1e-9):.2f}'
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument(
        '--n', type=int, default=4000, help='frames per row, random directions (issue: 4000)'
    )
    ap.add_argument(
        '--orbit-s',
        type=float,
        default=4000.0,
        help='orbit rows: simulated seconds at 1 Hz (0 = skip)',
    )
    ap.add_argument('--onset-s', type=float, default=300.0, help='orbit rows: fault onset [s]')
    ap.add_argument(
        '--hours', type=float, default=24.0, help='fault-free day: simulated hours (0 = skip)'
    )
    ap.add_argument(
        '--albedo-map',
        default=str(TOMS) if TOMS.is_file() else '',
        help='TOMS mean map; empty = built-in zonal model',
    )
    ap.add_argument('--seed', type=int, default=15)
    ap.add_argument(
        '--recording',
        default='',
        help='keep the simulated day in this .npz and reuse it (same hours, map, seed)',
    )
    ap.add_argument(
        '--scenario',
        default='equinox_ltdn18',
        help='orbit and day: the scenario of config/scenarios.yaml (default: the '
        'Earth-pointing dawn-dusk orbit)',
    )
    ap.add_argument(
        '--cull-deg',
        type=float,
        default=0.0,
        help='orbit and day: the driver with fixed albedo culling of this angle '
        'around nadir (albedo_cull_angle_deg; 0 = the shipped configuration)',
    )
    a = ap.parse_args(argv)
    print('command:', command_line())
    print(
        f'load average at start: {os.getloadavg()[0]:.2f} (2 cores shared with other work: '
        'timings are noisy)'
    )
    health = HealthConfig()
    print(f'cell health: {health}\n')
    est = truth.estimator_config()  # the driver parameters, albedo culling off, 5 mV
    if a.n > 0:
        print(
            f'1. random directions, {a.n} frames per row, faults from frame 0, 5 mV, culling '
            f'off; answered = share of the frames with >= 3 lit healthy cells; '
            f"'>3σ' = published vectors more than 3 x their a-posteriori σ off / published"
        )
        _print_header()
        t0 = time.perf_counter()
        random_directions(est, health, a.n, a.seed)
        print(f'(part 1: {time.perf_counter() - t0:.0f} s)\n')
    sim_s = max(a.orbit_s, a.hours * 3600.0)
    if sim_s > 0:
        t0 = time.perf_counter()
        cfg, simulator, rec = simulate(
            sim_s / 3600.0, a.albedo_map, a.seed, a.recording, a.cull_deg, a.scenario
        )
        print(
            f"simulated {rec['current'].shape[0]} s of {a.scenario} at 1 Hz "
            f"(albedo: {a.albedo_map or 'built-in zonal model'}, "
            f'Table-2 errors, culled cells {list(cfg.culled_cells)}) in '
            f'{time.perf_counter() - t0:.0f} s\n'
        )
        if a.orbit_s > 0:
            print(
                f'2. Earth-pointing orbit, {int(a.orbit_s)} frames at 1 Hz, faults from '
                f'{a.onset_s:g} s, k cells among the used ones; '
                "detect = frames from the onset to the last observable failed cell's exclusion "
                '((n u): n failed cells '
                f'whose fault never moved their current by more than the gate)'
            )
            _print_header()
            orbit_rows(cfg, simulator, rec, health, a.orbit_s, a.onset_s, a.seed)
            print()
        if a.hours > 0:
            print(f'3. fault-free, {a.hours:g} h at 1 Hz, albedo and Table-2 hardware errors')
            fault_free_day(cfg, rec, health)
    print(
        f'\ntargets: answered >= {100 * TARGET_ANSWERED:.0f} %, mean <= {TARGET_ERROR_RATIO} x '
        'by hand, none > '
        f'{TARGET_SIGMA_MULTIPLE:g} σ, detection <= {TARGET_DETECTION_FRAMES} frames (stuck '
        'modes), no false exclusion in 24 h'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
