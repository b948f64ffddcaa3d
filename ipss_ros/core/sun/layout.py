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
Cell layout on the sphere: the evenly distributed 16-cell design and its coverage (Fig. 14).

The paper only says the 16 cells are "evenly distributed". We take the standard
meaning: the minimum-energy (Thomson) configuration of 16 unit charges on the sphere,
put in a canonical orientation (cell 0 on +Z_b, cell 1 in the X_b–Z_b half-plane with
x > 0). ``tools/make_layout.py`` regenerates the normals in ``config/qsat.yaml``; on
another CPU/BLAS the optimiser's rounding may pick another labelling of the same
configuration (equal up to a rotation and a permutation of the cells), so the shipped
block, not the generator, is the layout of record.
"""

from __future__ import annotations

from dataclasses import dataclass

from ipss_ros.core.errors import ConfigError
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

FloatArray = NDArray[np.float64]

#: Thomson-problem minimum energy for 16 charges (Wales & Ulker, Cambridge Cluster Database).
THOMSON_ENERGY_16 = 92.911655302


def fibonacci_sphere(n: int) -> FloatArray:
    """``n`` nearly uniform unit vectors (Fibonacci lattice), used to sample all directions."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5.0**0.5) * k
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def coulomb_energy(normals: ArrayLike) -> float:
    """Sum of 1/distance over all pairs of points (the Thomson-problem energy)."""
    p = np.asarray(normals, dtype=float)
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    iu = np.triu_indices(len(p), 1)
    return float(np.sum(1.0 / d[iu]))


def thomson_normals(n: int = 16, *, seed: int = 0, restarts: int = 12) -> FloatArray:
    """
    Minimum-energy ``n``-point configuration in canonical orientation.

    BFGS from ``restarts`` seeded random starts; the best is kept and rotated so
    that point 0 is +Z and point 1 lies in the X–Z plane with x > 0.
    """
    rng = np.random.default_rng(seed)

    def energy(x: FloatArray) -> float:
        p = x.reshape(-1, 3)
        return coulomb_energy(p / np.linalg.norm(p, axis=1, keepdims=True))

    best = None
    for _ in range(restarts):
        res = minimize(energy, rng.normal(size=3 * n), method='BFGS', options={'gtol': 1e-10})
        if best is None or res.fun < best.fun:
            best = res
    assert best is not None
    p = best.x.reshape(-1, 3)
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    z = p[0]
    x = p[1] - np.dot(p[1], z) * z
    x /= np.linalg.norm(x)
    rot = np.stack([x, np.cross(z, x), z])  # rows: new axes in old coordinates
    return p @ rot.T


@dataclass(frozen=True)
class Coverage:
    """Number of cells within an incidence angle over all directions (Fig. 14)."""

    threshold_deg: float
    min_cells: int
    max_cells: int
    histogram: dict[int, float]  # cell count -> fraction of directions


def coverage(
    normals_b: ArrayLike, threshold_deg: float, *, n_directions: int = 100_000
) -> Coverage:
    """Min/max/histogram of the number of cells whose incidence is below ``threshold_deg``."""
    dirs = fibonacci_sphere(n_directions)
    counts = np.sum(
        dirs @ np.asarray(normals_b, dtype=float).T > np.cos(np.radians(threshold_deg)), axis=1
    )
    values, freq = np.unique(counts, return_counts=True)
    return Coverage(
        threshold_deg=float(threshold_deg),
        min_cells=int(counts.min()),
        max_cells=int(counts.max()),
        histogram={int(v): float(f) / n_directions for v, f in zip(values, freq)},
    )


def check_layout_covers(
    normals_b: ArrayLike, *, max_incidence_deg: float, min_cells: int = 3
) -> None:
    """Raise ConfigError unless every direction sees ``min_cells`` cells within the incidence."""
    cov = coverage(normals_b, max_incidence_deg, n_directions=20_000)
    if cov.min_cells < min_cells:
        raise ConfigError(
            'cell_normals',
            f'layout leaves directions with only {cov.min_cells} cell(s) within '
            f'max_incidence_deg={max_incidence_deg:g}; '
            f'at least {min_cells} are needed to solve for the sun vector everywhere',
        )
