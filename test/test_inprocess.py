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
The in-process stack runner (ipss_ros.tools.inprocess).

Its statistics, one short case, and its two drive modes agreeing.
"""

from __future__ import annotations

from dataclasses import replace
import math

from ipss_ros.tools.inprocess import (
    CaseSpec,
    consistency,
    effective_samples,
    run_case,
    time_below,
    time_stay_below,
)
import numpy as np
import pytest


def test_effective_samples_of_white_and_ar1_noise() -> None:
    rng = np.random.default_rng(1)
    white = rng.standard_normal(20_000)
    # white noise: every sample independent (the truncated ACF sum scatters by ~1/√N per lag)
    assert effective_samples(white) == pytest.approx(20_000, rel=0.1)
    phi = 0.9
    ar = np.empty(20_000)
    ar[0] = 0.0
    for k in range(1, ar.size):
        ar[k] = phi * ar[k - 1] + rng.standard_normal()
    # AR(1): N (1 − φ) / (1 + φ) = N / 19; truncating the ACF sum at ρ < 0.05 drops ~5 % of it
    assert effective_samples(ar) == pytest.approx(20_000 / 19, rel=0.25)


def test_consistency_band_holds_a_consistent_chi2_mean() -> None:
    rng = np.random.default_rng(2)
    inside = [consistency(list(rng.chisquare(3, 500)), 3).consistent for _ in range(300)]
    # 99 % band: 300 trials, expect ~3 outside; 12 or more would have probability < 1e-4
    assert sum(not x for x in inside) < 12
    c = consistency(list(rng.chisquare(3, 2000)), 3)
    assert c.inside == pytest.approx(0.99, abs=0.01)  # per-sample 99 % interval
    over = consistency(
        list(10.0 * rng.chisquare(3, 2000)), 3
    )  # an overconfident filter (covariance 10× too small)
    assert not over.consistent and over.mean > over.band[1]
    assert math.isnan(consistency([], 2).mean)


def test_convergence_times() -> None:
    t = np.arange(10.0)
    err = np.array([3.0, 2.0, 0.9, 1.2, 0.8, 0.6, 0.4, 0.3, 0.45, 0.2])
    assert time_below(t, err, 1.0) == 2.0
    assert time_stay_below(t, err, 1.0) == 4.0  # after the 1.2 at t = 3
    assert time_stay_below(t, err, 0.5) == 6.0
    assert math.isnan(time_stay_below(t, np.append(err, 0.7), 0.5))
    assert math.isnan(time_below(t, err + 5.0, 1.0))


def test_short_case_runs_the_stack() -> None:
    # 2 minutes of the dawn-dusk orbit (sunlit from the start): the driver answers, the filter
    # initialises from QUEST and tracks within a few degrees (the paper's 0.3-0.6° after a day;
    # a loose bound for a filter that has just started)
    r = run_case(
        CaseSpec(scenario='equinox_ltdn18', hours=120.0 / 3600.0, settle_s=30.0, nis=True)
    )
    assert r.epochs == 121 and r.sun_availability > 0.95
    assert r.sun_mean_deg < 3.0
    assert r.initialisations >= 1 and r.att_mean_deg < 3.0 and r.rate_mean_deg_s < 0.05
    assert r.nees.samples > 60 and r.nis['mag'].samples > 60


def test_batch_mode_gives_the_per_epoch_figures() -> None:
    # the same 3 minutes through both drive modes: the driver's batch estimator + the filter's
    # offline batch against the per-epoch loop (frame by frame + AttitudePipeline)
    spec = CaseSpec(scenario='equinox_ltdn18', hours=180.0 / 3600.0, settle_s=30.0)
    batch = run_case(spec)
    epoch = run_case(replace(spec, nis=True))
    assert batch.nis == {} and set(epoch.nis) == {'sun', 'mag'}
    assert (
        batch.epochs == epoch.epochs == 181 and batch.initialisations == epoch.initialisations >= 1
    )
    assert batch.rejected == epoch.rejected and batch.nees.samples == epoch.nees.samples
    # the driver: one compiled kernel, a block of frames or one frame at a time -> the same numbers
    for name in (
        'sun_mean_deg',
        'sun_p95_deg',
        'sun_max_deg',
        'sun_availability',
        'eclipse_share',
    ):
        assert getattr(batch, name) == getattr(epoch, name), name
    # the filter: the offline batch interpolates IGRF between every 10th epoch, where the pipeline
    # interpolates along its J2 path; core/attitude/batch.py bounds the effect on the attitude at
    # 1e-4 rad (0.0057 deg) and on the rate at 1e-6 rad/s (test_core_attitude_batch)
    att_tol_deg, rate_tol_deg_s = math.degrees(1e-4), math.degrees(1e-6)
    for name in ('att_mean_deg', 'att_p95_deg', 'att_max_deg'):
        assert abs(getattr(batch, name) - getattr(epoch, name)) < att_tol_deg, name
    assert np.max(np.abs(np.subtract(batch.axis_mean_deg, epoch.axis_mean_deg))) < att_tol_deg
    for name in ('rate_mean_deg_s', 'rate_p95_deg_s', 'rate_max_deg_s'):
        assert abs(getattr(batch, name) - getattr(epoch, name)) < rate_tol_deg_s, name
    # NEES ~ (error / sigma)^2: an error of ~0.5 deg (9e-3 rad) moved by <= 1e-4 rad moves it by <=
    # ~2.5 %
    assert batch.nees.mean == pytest.approx(epoch.nees.mean, rel=0.03)
    # crossing times: an error within 0.0057 deg of a threshold could cross one epoch apart
    for name in ('time_below_1deg_s', 'convergence_s', 'time_stay_below_05deg_s'):
        assert getattr(batch, name) == pytest.approx(
            getattr(epoch, name), abs=1.0, nan_ok=True
        ), name


def test_external_control_runs_per_epoch_in_closed_loop() -> None:
    # the controller steering with the stack's output needs the estimate during the run: the
    # per-epoch mode (it alone records NIS) runs although nis was not asked for; the loop closes
    # (the filter initialises from QUEST, and the attitude it steers with stays within a few
    # degrees of the truth: the same loose bound as the open-loop short case)
    spec = CaseSpec(
        scenario='equinox_ltdn18',
        hours=120.0 / 3600.0,
        settle_s=30.0,
        overrides=(('control_attitude_source', 'external'),),
    )
    r = run_case(spec)
    assert set(r.nis) == {'sun', 'mag'} and r.nis['mag'].samples > 60
    assert r.initialisations >= 1 and r.att_mean_deg < 3.0 and r.rate_mean_deg_s < 0.05
