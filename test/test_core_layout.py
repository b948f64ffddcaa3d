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
The shipped 16-cell layout (config/qsat.yaml) and its Fig.-14 coverage.

The paper says only "evenly distributed"; the project uses the Thomson (minimum
Coulomb energy) configuration. These tests check that the shipped normals really are
that configuration, and pin the coverage figures the README states.
"""

from __future__ import annotations

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sun.layout import (
    check_layout_covers,
    coulomb_energy,
    coverage,
    fibonacci_sphere,
    THOMSON_ENERGY_16,
    thomson_normals,
)
import numpy as np
import pytest
from scipy.optimize import minimize
import truth

P = truth.driver_parameters()
NORMALS = np.asarray(P['cell_normals'], dtype=float).reshape(-1, 3)

#: The README's Fig.-14 table: (threshold [deg], min cells, max cells) over all directions.
README_COVERAGE = ((65.0, 3, 7), (75.0, 4, 7), (85.0, 6, 9))


def test_shipped_normals_are_48_unit_doubles() -> None:
    assert len(P['cell_normals']) == 48
    # printed with 9 decimals: each component is within 5e-10 of the value, so the
    # norm is within ≈ 1e-9 of 1.
    assert np.all(np.abs(np.linalg.norm(NORMALS, axis=1) - 1.0) < 2e-9)


def test_shipped_normals_are_a_thomson_minimum() -> None:
    # Known minimum 92.911655302 (Cambridge Cluster Database). The 9-decimal rounding
    # moves the energy by ≲ 1e-7 (first order only through the radial component).
    assert abs(coulomb_energy(NORMALS) - THOMSON_ENERGY_16) < 1e-6

    # independent local check: an optimiser started at the shipped points cannot lower it
    def energy(x: np.ndarray) -> float:
        p = x.reshape(-1, 3)
        return coulomb_energy(p / np.linalg.norm(p, axis=1, keepdims=True))

    res = minimize(energy, NORMALS.ravel(), method='L-BFGS-B')
    assert res.fun > coulomb_energy(NORMALS) - 1e-6


def test_shipped_normals_match_generator() -> None:
    # tools/make_layout.py regenerates the block. BFGS from random starts follows a
    # different floating-point path on another CPU/BLAS, so the winning restart may label
    # the (symmetric) configuration differently: compare it up to rotation and
    # permutation, through the sorted 120 pairwise cosines, which both fix the shape.
    gen = thomson_normals(16)

    def pair_cosines(p: np.ndarray) -> np.ndarray:
        return np.sort((p @ p.T)[np.triu_indices(len(p), 1)])

    np.testing.assert_allclose(pair_cosines(NORMALS), pair_cosines(gen), rtol=0, atol=1e-6)
    # the generator's canonical orientation, and the shipped block's
    for p in (gen, NORMALS):
        np.testing.assert_allclose(p[0], [0.0, 0.0, 1.0], atol=1e-9)
        assert abs(p[1, 1]) < 1e-9 and p[1, 0] > 0.0


def test_layout_is_balanced() -> None:
    # evenly distributed: the normals sum to ≈ 0 (no preferred side) and every cell's
    # nearest neighbour is at a similar angle (Thomson 16: ≈ 50–54°).
    assert np.linalg.norm(NORMALS.sum(axis=0)) < 1e-6
    cos = NORMALS @ NORMALS.T
    np.fill_diagonal(cos, -1.0)
    nearest_deg = np.degrees(np.arccos(cos.max(axis=1)))
    assert 48.0 < nearest_deg.min() and nearest_deg.max() < 56.0


@pytest.mark.parametrize(('threshold_deg', 'min_cells', 'max_cells'), README_COVERAGE)
def test_coverage_matches_readme(threshold_deg: float, min_cells: int, max_cells: int) -> None:
    cov = coverage(NORMALS, threshold_deg)
    assert (cov.min_cells, cov.max_cells) == (min_cells, max_cells)
    assert sum(cov.histogram.values()) == pytest.approx(1.0, abs=1e-12)
    assert min(cov.histogram) == min_cells and max(cov.histogram) == max_cells
    # independent sampling (seeded uniform random directions, not the Fibonacci lattice)
    rng = np.random.default_rng(14)
    dirs = truth.random_unit_vectors(rng, 200_000)
    counts = np.sum(dirs @ NORMALS.T > np.cos(np.radians(threshold_deg)), axis=1)
    assert (counts.min(), counts.max()) == (min_cells, max_cells)


def test_check_layout_covers_accepts_shipped_layout() -> None:
    check_layout_covers(NORMALS, max_incidence_deg=P['max_incidence_deg'])
    check_layout_covers(NORMALS, max_incidence_deg=75.0, min_cells=4)
    with pytest.raises(ConfigError) as e:
        check_layout_covers(NORMALS, max_incidence_deg=65.0, min_cells=4)
    assert e.value.key == 'cell_normals'


def test_check_layout_covers_rejects_a_hole() -> None:
    # All 16 normals folded into the upper hemisphere: nadir-ish directions see no cell.
    upper = NORMALS.copy()
    upper[:, 2] = np.abs(upper[:, 2]) + 0.05
    upper /= np.linalg.norm(upper, axis=1, keepdims=True)
    with pytest.raises(ConfigError) as e:
        check_layout_covers(upper, max_incidence_deg=75.0)
    assert e.value.key == 'cell_normals'
    assert 'max_incidence_deg=75' in e.value.why


def test_fibonacci_sphere_is_uniform() -> None:
    d = fibonacci_sphere(10_000)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=0, atol=1e-12)
    # first and second moments of a uniform sphere: mean 0, E[x xᵀ] = I/3
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=1e-3)
    np.testing.assert_allclose(d.T @ d / len(d), np.eye(3) / 3.0, atol=1e-3)
