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
``ipss_ros.tools.error_budget``.

Its error draws, its truth, each row against an independent expectation, and the whole budget
serial vs on a Dask LocalCluster (identical).
"""

from __future__ import annotations

import math
from pathlib import Path

from ipss_ros.core.errors import ConfigError
from ipss_ros.tools import error_budget as eb
import numpy as np
import pytest
import truth  # test/truth.py: the independent Cramér–Rao bound

N = 50_000


def test_signed_error_draws() -> None:
    rng = np.random.default_rng(1)
    u = eb.draw_error(rng, 'uniform', 2.0, (N,))
    g = eb.draw_error(rng, 'gauss', 2.0, (N,))
    assert np.all(np.abs(u) <= 2.0)
    # the std of N draws is within 5 standard errors (≈ σ/√(2N) for a Gaussian, smaller for a
    # uniform)
    assert abs(u.std() - 2.0 / math.sqrt(3.0)) < 5 * 2.0 / math.sqrt(2 * N)
    assert abs(g.std() - 2.0) < 5 * 2.0 / math.sqrt(2 * N)
    with pytest.raises(ConfigError):
        eb.draw_error(rng, 'fixed', 1.0, (3,))


def test_tilts_turn_each_normal_by_its_angle() -> None:
    rng = np.random.default_rng(2)
    est = eb._estimator('', 'kelly')
    normals = est.cells.normals_b
    bound = math.radians(0.5)
    for assumption in ('fixed', 'uniform', 'gauss'):
        ang = eb.tilt_angles_rad(rng, assumption, bound, (normals.shape[0],))
        tilted = eb.tilted_normals(normals, ang, rng)
        np.testing.assert_allclose(np.linalg.norm(tilted, axis=1), 1.0, atol=1e-14)
        # the angle between old and new normal (arctan2 form, exact for small angles) is the drawn
        # tilt
        got = np.arctan2(
            np.linalg.norm(np.cross(normals, tilted), axis=1), np.sum(normals * tilted, axis=1)
        )
        np.testing.assert_allclose(got, ang, rtol=0, atol=1e-12)
    assert np.all(eb.tilt_angles_rad(rng, 'fixed', bound, (5,)) == bound)
    # 2-D Gaussian tilt: the mean magnitude of a Rayleigh(σ) is σ√(π/2)
    r = eb.tilt_angles_rad(rng, 'gauss', bound, (N,))
    assert abs(r.mean() / (bound * math.sqrt(math.pi / 2)) - 1.0) < 5 * 0.52 / math.sqrt(N)


def _task(
    errors: tuple = (), model: str = 'kelly', units: int = 20, directions: int = 100
) -> eb.Task:
    return eb.Task(
        'test/' + '/'.join(e[0] for e in errors),
        errors,
        units=units,
        directions=directions,
        seed=5,
        model=model,
    )


def test_floors_without_errors() -> None:
    kelly = eb.run_task(_task())
    cosine = eb.run_task(_task(model='cosine'))
    # exact data through the estimators' own model: eq8 inverts eq. 4 exactly and the ML converges
    # to the truth (its Gauss-Newton stops within 0.1 sigma of a 5 mV noise model, far below 1e-3
    # deg)
    assert kelly['eq8']['mean_deg'] < 1e-6 and kelly['ml']['mean_deg'] < 1e-3
    # eq10 takes I/I_max as the cosine: beyond the 55 deg Kelly threshold that is a model error of
    # degrees
    assert kelly['eq10']['mean_deg'] > 0.3
    # under a plain cosine law eq10 is exact too
    assert cosine['eq10']['mean_deg'] < 1e-6
    for r in (kelly, cosine):
        assert all(v['valid'] == 1.0 for v in r.values())


def test_common_irradiance_scale_is_invisible_to_eq10_and_ml() -> None:
    # a seasonal irradiance change scales every cell of a sample alike: eq10 normalises it away
    # (exactly, under the cosine law) and the ML estimates it (irradiance scale state)
    r = eb.run_task(_task((('seasonal', 'uniform', 0.034),), model='cosine'))
    assert r['eq10']['mean_deg'] < 1e-6 and r['ml']['mean_deg'] < 1e-3
    # eq8 inverts absolute currents: a 3.4 % brighter Sun reads as smaller incidence angles
    assert r['eq8']['mean_deg'] > 1e-3


def test_voltage_row_ml_meets_the_cramer_rao_bound() -> None:
    task = _task((('voltage', 'gauss', 0.005),), units=10, directions=300)
    sun, voltage, temp_meas, noise = eb.simulate(task)
    assert noise == 0.005
    est = eb._estimator('', 'kelly')
    cov = truth.crlb_direction_cov_rad2(
        est.cells,
        sun_b=sun,
        temp_c=temp_meas,
        noise_v=0.005,
        min_current_a=est.min_current_a,
        estimate_irradiance=est.estimate_irradiance,
        enabled=est.enabled,
    )
    crlb_rms_deg = math.degrees(math.sqrt(np.mean(np.trace(cov, axis1=1, axis2=2))))
    ml = eb.run_task(task)['ml']
    # bench_sun_accuracy finds ML RMS / CRLB = 0.99 at 5 mV; 3000 samples give the RMS to ~1.3 %
    # (1σ); ±10 % holds the estimator to the bound and the budget's truth to the test's independent
    # one
    assert abs(ml['rms_deg'] / crlb_rms_deg - 1.0) < 0.10


def test_hardware_error_grows_with_its_magnitude() -> None:
    # the same seed and task name draw the same unit-normalised errors, so the mean error of a gain
    # error (a small perturbation) is proportional to its size: doubling the I_max bound doubles it
    small = eb.run_task(
        eb.Task('sweep', (('i_max', 'uniform', 0.001),), units=20, directions=100, seed=5)
    )
    large = eb.run_task(
        eb.Task('sweep', (('i_max', 'uniform', 0.002),), units=20, directions=100, seed=5)
    )
    for m in ('eq8', 'ml'):
        assert large[m]['mean_deg'] / small[m]['mean_deg'] == pytest.approx(2.0, rel=0.05)


def test_budget_serial_and_local_cluster_identical(tmp_path: Path) -> None:
    serial, md = eb.run_budget(
        units=2,
        directions=10,
        seed=3,
        out=tmp_path / 'serial',
        scheduler=None,
        workers=0,
        progress=False,
    )
    dist, _ = eb.run_budget(
        units=2,
        directions=10,
        seed=3,
        out=tmp_path / 'dask',
        scheduler=None,
        workers=2,
        progress=False,
    )
    assert dist == serial
    assert len(serial) == len(eb.budget_tasks(units=2, directions=10, seed=3))
    text = md.read_text(encoding='utf-8')
    for s in eb.SOURCES:
        row = next(line for line in text.splitlines() if line.startswith(f'| {s.label} |'))
        if s.paper_deg is not None:  # each quantified row is reproduced or explained
            assert '| reproduced' in row or 'NOT reproduced: ours' in row
    for fig in eb.SWEEPS:
        assert (tmp_path / 'serial' / f'{fig}.png').stat().st_size > 1000
        assert (tmp_path / 'serial' / f'{fig}.csv').read_text(encoding='utf-8').count('\n') > 10
    assert (tmp_path / 'serial' / 'budget.csv').is_file()
