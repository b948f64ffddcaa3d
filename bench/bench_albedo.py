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
Benchmark of the Earth albedo integration (``ipss_ros.core.world.albedo``), a program, not a test.

Prints, for one Q-SAT-like orbit (circular 500 km, i = 97.5°, equinox Sun, 16 cell normals) sampled
every 10 s, the cost of one albedo step (one satellite position) at the full 1.25° × 1° TOMS grid
and coarsened by 2, 4 and 8, the total-ratio difference against the full grid, the batch cost of
N = 1000 positions in one call, and a brute-force full-grid sum (no cap pre-selection) measured in
the same run as the baseline.

Run from the repository root::

    .venv/bin/python bench/bench_albedo.py

OpenBLAS may spread the small matrix products over threads; on a loaded two-core machine that
inflates the tail of the step cost several-fold, so the header prints ``OPENBLAS_NUM_THREADS``
(``OPENBLAS_NUM_THREADS=1`` gives the steady single-thread figures).

The map is the TOMS-EP mean map shipped with the package (``ipss_ros/data/albedo``).
"""

from __future__ import annotations

import math
import os
import platform
import time

from ipss_ros.core.world.albedo import (
    AlbedoModel,
    cell_areas_m2,
    coarsen,
    EARTH_RADIUS_M,
    load_packaged_toms_map,
    ReflectivityMap,
)
import numpy as np

ALTITUDE_M = 500e3
INCLINATION_RAD = math.radians(97.5)
EARTH_RATE_RAD_S = 7.2921150e-5
MU_M3_S2 = 3.986004418e14
STEP_S = 10.0
REPEATS = 3


def orbit_states(ltdn_h: float) -> tuple[np.ndarray, np.ndarray]:
    """
    ECEF positions [m] and Sun directions over one circular orbit; Sun on +X of the inertial frame.

    The ascending node is placed at local time ``ltdn_h + 12`` h (descending node at ``ltdn_h``).
    """
    a = EARTH_RADIUS_M + ALTITUDE_M
    period = 2.0 * math.pi * math.sqrt(a**3 / MU_M3_S2)
    t = np.arange(0.0, period, STEP_S)
    raan = math.radians(15.0 * (ltdn_h + 12.0) - 180.0)  # local time 12 h ↔ node towards the Sun
    u = 2.0 * math.pi * t / period
    ci, si = math.cos(INCLINATION_RAD), math.sin(INCLINATION_RAD)
    r_i = a * np.stack(
        [
            math.cos(raan) * np.cos(u) - math.sin(raan) * np.sin(u) * ci,
            math.sin(raan) * np.cos(u) + math.cos(raan) * np.sin(u) * ci,
            np.sin(u) * si,
        ],
        axis=-1,
    )
    g = EARTH_RATE_RAD_S * t
    cg, sg = np.cos(g), np.sin(g)
    r_e = np.stack(
        [cg * r_i[:, 0] + sg * r_i[:, 1], -sg * r_i[:, 0] + cg * r_i[:, 1], r_i[:, 2]], axis=-1
    )
    sun_e = np.stack([cg, -sg, np.zeros_like(g)], axis=-1)
    return r_e, sun_e


class BruteForce:
    """Baseline: the same Lambertian sum over every grid cell, no visibility-cap pre-selection."""

    def __init__(self, refl_map: ReflectivityMap) -> None:
        lat = refl_map.lat_rad[:, None]
        lon = refl_map.lon_rad[None, :]
        c = np.stack(
            np.broadcast_arrays(np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)),
            -1,
        )
        self.cells_t = np.ascontiguousarray(c.reshape(-1, 3).T)
        self.rho_area = (refl_map.reflectivity * cell_areas_m2(refl_map)[:, None]).reshape(-1)

    def __call__(
        self, r_sat: np.ndarray, sun: np.ndarray, normals: np.ndarray
    ) -> tuple[np.ndarray, float]:
        to_cell = EARTH_RADIUS_M * self.cells_t - r_sat[:, None]
        d = np.sqrt(np.einsum('ik,ik->k', to_cell, to_cell))
        cos_sza = sun @ self.cells_t
        cos_view = -np.einsum('ik,ik->k', self.cells_t, to_cell) / d
        e = np.where(
            (cos_sza > 0) & (cos_view > 0),
            self.rho_area * cos_sza * cos_view / (math.pi * d * d),
            0.0,
        )
        u = to_cell / d
        return np.maximum(normals @ u, 0.0) @ e, float(e.sum())


def per_step_us(
    fn, r_e: np.ndarray, sun_e: np.ndarray, normals: np.ndarray
) -> tuple[float, float]:
    """
    Mean and 99th-percentile wall-clock cost [µs] of one call per position.

    (best of REPEATS passes).
    """
    best_mean, best_max = math.inf, math.inf
    for _ in range(REPEATS):
        times = np.empty(len(r_e))
        for k in range(len(r_e)):
            t0 = time.perf_counter()
            fn(r_e[k], sun_e[k], normals)
            times[k] = time.perf_counter() - t0
        best_mean = min(best_mean, float(times.mean()))
        best_max = min(best_max, float(np.percentile(times, 99.0)))
    return best_mean * 1e6, best_max * 1e6


def main() -> None:
    refl_map = load_packaged_toms_map(with_std=False)
    source = 'TOMS-EP mean map (shipped with the package)'
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(16, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)

    orbits = {ltdn: orbit_states(ltdn) for ltdn in (12.0, 18.0)}
    print(f'map: {source}; {refl_map.n_lat} × {refl_map.n_lon} cells')
    print(
        f'orbit: circular {ALTITUDE_M / 1e3:.0f} km, i = 97.5°, equinox, '
        f'{len(orbits[12.0][0])} steps of {STEP_S:.0f} s'
    )
    print(
        f'python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}; wall '
        'clock, '
        f'best of {REPEATS} passes; '
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')} "
        '(other load on the machine inflates the figures)'
    )
    print()

    full_model = AlbedoModel(refl_map)
    r12, s12 = orbits[12.0]
    full_total = full_model(r_sat_e_m=r12, sun_dir_e=s12, normals_e=normals).total_ratio
    lit = full_total > 0.0

    header = (
        f"{'grid':<22}{'cells':>7}{'LTDN 12 µs/step':>17}{'LTDN 18 µs/step':>17}{'p99 µs':>10}"
        f"{'×faster':>9}{'max |Δtot| %E':>15}{'rms Δtot %E':>13}{'N=1000 µs/pos':>15}"
    )
    print(header)
    print('-' * len(header))

    brute = BruteForce(refl_map)
    b12, bmax12 = per_step_us(brute, *orbits[12.0], normals)
    b18, bmax18 = per_step_us(brute, *orbits[18.0], normals)
    rows = []
    for factor in (1, 2, 4, 8):
        m = coarsen(refl_map, factor)
        model = AlbedoModel(m)

        def step(r: np.ndarray, s: np.ndarray, n: np.ndarray, model: AlbedoModel = model) -> None:
            model(r_sat_e_m=r, sun_dir_e=s, normals_e=n)

        t12, max12 = per_step_us(step, *orbits[12.0], normals)
        t18, max18 = per_step_us(step, *orbits[18.0], normals)
        total = model(r_sat_e_m=r12, sun_dir_e=s12, normals_e=normals).total_ratio
        diff = (total - full_total)[lit] * 100.0
        idx = rng.integers(0, len(r12), 1000)
        t0 = time.perf_counter()
        model(r_sat_e_m=r12[idx], sun_dir_e=s12[idx], normals_e=normals)
        batch = (time.perf_counter() - t0) / 1000 * 1e6
        label = 'full 1.25° × 1°' if factor == 1 else f'coarsened × {factor}'
        rows.append(
            (
                label,
                m.n_lat * m.n_lon,
                t12,
                t18,
                max(max12, max18),
                b12 / t12,
                float(np.abs(diff).max()),
                float(np.sqrt(np.mean(diff**2))),
                batch,
            )
        )
    for label, cells, t12, t18, worst, speedup, dmax, drms, batch in rows:
        print(
            f'{label:<22}{cells:>7}{t12:>17.0f}{t18:>17.0f}{worst:>10.0f}{speedup:>9.1f}'
            f'{dmax:>15.3f}'
            f'{drms:>13.3f}{batch:>15.0f}'
        )
    print(
        f"{'brute force, full grid':<22}{refl_map.n_lat * refl_map.n_lon:>7}"
        f'{b12:>17.0f}{b18:>17.0f}'
        f"{max(bmax12, bmax18):>10.0f}{1.0:>9.1f}{'—':>15}{'—':>13}{'—':>15}"
    )
    print(
        'Δtot: total albedo ratio minus the full-grid value over the sunlit steps of the LTDN 12 '
        'orbit, '
        "in % of E_sun; ×faster: brute-force LTDN 12 cost / this row's"
    )
    print()
    check = np.array([brute(r12[k], s12[k], normals)[1] for k in range(0, len(r12), 25)])
    print(
        f'baseline agreement: max |total(brute) − total(model)| = '
        f'{np.abs(check - full_total[::25]).max():.2e} (ratio of E_sun)'
    )
    print(
        f'peak total ratio on the LTDN 12 orbit: {full_total.max():.3f}; sunlit steps '
        f'{lit.sum()} of {len(lit)}'
    )
    full12 = rows[0][2]
    print(
        f'full-grid albedo at 1 Hz: {full12:.0f} µs per simulated second → albedo alone allows '
        f'{1e6 / full12:.0f}× real time (target for the whole simulator: ≥ 100×, i.e. ≤ 10 ms '
        'per step)'
    )


if __name__ == '__main__':
    main()
