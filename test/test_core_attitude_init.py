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
The attitude pipeline's initialisation from a sequence of QUEST solutions.

:func:`~ipss_ros.core.attitude.pipeline.fit_quest_sequence` against a truth generator (a constant
body rate, Gaussian single-frame errors) and the least-squares slope variance; the pipeline's
start on a tumbling truth the orbit-frame rate prior does not fit; a simulated run on truth that
disagrees with the filter.
"""

from __future__ import annotations

import math

from ipss_ros.core.attitude.mekf import MekfConfig
from ipss_ros.core.attitude.pipeline import (
    AttitudePipeline,
    combine_rate_prior,
    fit_quest_sequence,
    PipelineConfig,
    RATE_PRIOR_GATE,
)
from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import (
    quat_angle_rad,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_dcm,
    quat_to_rotvec,
    rotvec_to_quat,
)
from ipss_ros.core.sim.simulator import utc_to_ns
from ipss_ros.core.world.dynamics import qsat_inertia
from ipss_ros.core.world.orbit import Orbit, sun_synchronous_elements
from ipss_ros.tools.inprocess import CaseSpec, run_case
import numpy as np
import pytest
from scipy.stats import chi2

RNG_SEED = 20261218


def _random_quat(rng: np.random.Generator) -> np.ndarray:
    return quat_normalize(rng.normal(size=4))


def _truth_q(q0: np.ndarray, omega_b: np.ndarray, tau_s: np.ndarray) -> np.ndarray:
    """Attitude of a constant body rate: ``q(τ) = q0 ⊗ exp(ω τ)`` (``q0`` at ``τ = 0``)."""
    return quat_multiply(q0, rotvec_to_quat(omega_b[None, :] * tau_s[:, None]))


def _noisy(rng: np.random.Generator, q: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Each ``q_k ⊗ δq(v_k)`` with ``v_k ~ N(0, cov)`` (the body-frame error of QUEST)."""
    v = rng.multivariate_normal(np.zeros(3), cov, size=q.shape[0])
    return quat_multiply(q, rotvec_to_quat(v))


def test_fit_rate_matches_the_least_squares_slope_variance() -> None:
    # isotropic errors and a small turn over the window (the orbit rate, 1.7° in 30 s): the
    # fit's rate covariance is the slope variance of a straight line, σ² / Σ (τ − τ̄)², per
    # axis, plus the two-point term (σ² + σ²) / T² for the errors the solutions share; the
    # attitude error columns turn by ≤ 1.7° over the window, which changes the normal matrix by
    # ≤ 1 − cos 1.7° ≈ 4e-4 -- 1 % allowed. Noise-free data: the fit is exact.
    n, sigma = 30, math.radians(1.0)
    tau = np.arange(n, dtype=float) - (n - 1)
    omega = np.array([0.0, -1.1e-3, 0.0])
    q0 = quat_normalize([0.1, -0.2, 0.3, 0.9])
    q = _truth_q(q0, omega, tau)
    fit = fit_quest_sequence(tau, q, np.tile(sigma**2 * np.eye(3), (n, 1, 1)))
    expected = sigma**2 / float(np.sum((tau - tau.mean()) ** 2)) + 2.0 * sigma**2 / (n - 1) ** 2
    np.testing.assert_allclose(np.diag(fit.p_omega_rad2_s2), expected, rtol=1e-2)
    assert fit.scale == 1.0  # no residual at all
    assert float(np.linalg.norm(fit.omega_b_rad_s - omega)) < 1e-12
    assert float(quat_angle_rad(fit.q_ib, q0)) < 1e-12


def test_fit_of_a_tumble_is_unbiased_and_its_covariance_honest() -> None:
    # Monte Carlo on truth the orbit-rate prior would not fit: 1°/s about a random axis (30° in
    # the 30 s window), anisotropic QUEST-like errors (0.5°, 1°, 2° along a random frame, as a
    # sun/field pair's covariance is). Over 300 trials the mean rate NEES (3 DOF) must lie in the
    # 99 % band of a mean of 300 χ²(3) samples, [χ²(0.005, 900), χ²(0.995, 900)] / 300 ≈ [2.68,
    # 3.34]; the NEES uses the white-noise part of the fit's covariance (the output without its
    # χ² scale and without the two-point term (P_1 + P_n) / T² the fit adds for shared errors,
    # which these white errors do not have; a consistent fit has E[max(1, χ²/ν)] ≈ 1.06 for
    # ν = 84, tested separately to stay below 1.5). The fitted end
    # attitude averages the white errors: its mean squared error is 1/n + 3 (n−1)/(n (n+1)) ≈
    # 4/n of a single solution's for a straight line (the intercept at the end of the window);
    # 0.09–0.20 allowed around 4/30 = 0.13 for 300 samples (the ratio's ±3σ ≈ ±0.04).
    rng = np.random.default_rng(RNG_SEED)
    n, trials = 30, 300
    tau = np.arange(n, dtype=float) - (n - 1)
    nees, scales, end_sq, single_sq = [], [], [], []
    for _ in range(trials):
        axis = rng.normal(size=3)
        omega = math.radians(1.0) * axis / np.linalg.norm(axis)
        frame = quat_to_dcm(_random_quat(rng))
        cov = frame @ np.diag(np.radians([0.5, 1.0, 2.0]) ** 2) @ frame.T
        q_end = _random_quat(rng)
        q_true = _truth_q(q_end, omega, tau)
        q_meas = _noisy(rng, q_true, cov)
        fit = fit_quest_sequence(tau, q_meas, np.tile(cov, (n, 1, 1)))
        d_omega = fit.omega_b_rad_s - omega
        white = fit.p_omega_rad2_s2 - 2.0 * cov / (n - 1) ** 2
        nees.append(float(d_omega @ np.linalg.solve(white / fit.scale, d_omega)))
        scales.append(fit.scale)
        end_sq.append(float(quat_angle_rad(fit.q_ib, q_end)) ** 2)
        single_sq.append(float(quat_angle_rad(q_meas[-1], q_end)) ** 2)
    lo, hi = chi2.ppf([0.005, 0.995], 3 * trials) / trials
    assert lo <= float(np.mean(nees)) <= hi
    assert 1.0 <= float(np.mean(scales)) < 1.5
    ratio = float(np.mean(end_sq) / np.mean(single_sq))
    assert 0.09 < ratio < 0.20


def test_fit_rejects_a_degenerate_sequence() -> None:
    q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    with pytest.raises(InputError, match='degenerate_sequence'):
        fit_quest_sequence(np.array([0.0, 0.0]), q, np.tile(np.eye(3), (2, 1, 1)))


def test_rate_prior_joins_only_where_it_agrees() -> None:
    # per axis with diagonal covariances the combination is the scalar information-weighted
    # mean (w/σ² + w0/σ0²) / (1/σ² + 1/σ0²) of variance 1 / (1/σ² + 1/σ0²); the gate is the
    # χ²(3) 99.9 % quantile of the difference's NIS (scipy's, independently of gammaincinv)
    assert math.isclose(RATE_PRIOR_GATE, chi2.ppf(0.999, 3), rel_tol=1e-9)
    s2, s02 = np.array([1e-8, 4e-8, 1e-6]), np.full(3, 4e-6)
    w, w0 = np.array([1e-4, -1.1e-3, 2e-3]), np.array([0.0, -1.1e-3, 0.0])
    out, cov, joined = combine_rate_prior(w, np.diag(s2), w0, np.diag(s02))
    assert joined
    np.testing.assert_allclose(out, (w / s2 + w0 / s02) / (1 / s2 + 1 / s02), rtol=1e-12)
    np.testing.assert_allclose(np.diag(cov), 1.0 / (1 / s2 + 1 / s02), rtol=1e-12)
    # the same fit 5σ (NIS 25 > 16.3) from the prior: kept as it is
    far = w0 + np.array([5.0 * math.sqrt(s2[0] + s02[0]), 0.0, 0.0])
    out, cov, joined = combine_rate_prior(far, np.diag(s2), w0, np.diag(s02))
    assert not joined and np.array_equal(out, far) and np.array_equal(cov, np.diag(s2))


@pytest.mark.parametrize(
    ('kwargs', 'key'),
    [
        ({'init_epochs': 0}, 'init_epochs'),
        ({'init_epochs': 3.0}, 'init_epochs'),
        ({'init_epochs': True}, 'init_epochs'),
        ({'init_window_s': 0.0}, 'init_window_s'),
        ({'init_window_s': math.nan}, 'init_window_s'),
    ],
)
def test_config_rejects_bad_initialisation_settings(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        PipelineConfig(mekf=MekfConfig(inertia=qsat_inertia()), **kwargs)
    assert err.value.key == key


EPOCH_NS = utc_to_ns('2021-03-20T09:37:00Z')
ORBIT = Orbit(sun_synchronous_elements(epoch_ns=EPOCH_NS, ltdn_hours=18.0))


def _tumbling_start(init_epochs: int) -> tuple[object, np.ndarray, np.ndarray, int]:
    """
    Feed the pipeline a truth turning at 1°/s (not the orbit-frame rate) until it starts.

    Sun and field observations of the references the pipeline itself uses (DE421, IGRF at the
    orbit position), 0.3° white noise on the sun vector and 250 nT per axis on the field.
    :returns: the first output, the true attitude and rate at its stamp, the epochs fed.
    """
    rng = np.random.default_rng(RNG_SEED + init_epochs)
    cfg = PipelineConfig(
        mekf=MekfConfig(inertia=qsat_inertia()),
        init_epochs=init_epochs,
        init_window_s=60.0,
        sun_model_error_rad=0.0,  # the simulated sun error is the white 0.3° only
    )
    pipe = AttitudePipeline(cfg)
    omega = math.radians(1.0) * np.array([0.6, -0.64, 0.48])
    q0 = quat_normalize([0.3, -0.1, 0.2, 0.93])
    stamps = EPOCH_NS + np.arange(0, 120) * 1_000_000_000
    states = ORBIT.propagate(stamps)
    for k, stamp in enumerate(stamps.tolist()):
        r, v = states.r_i_m[k], states.v_i_m_s[k]
        pipe.add_orbit_fix(stamp_ns=stamp, r_i_m=r, v_i_m_s=v)
        q_true = _truth_q(q0, omega, np.array([float(k)]))[0]
        dcm_bi = quat_to_dcm(q_true).T
        sun_i, mag_i = pipe.references.vectors_i(stamp, r, v)
        sun_b = dcm_bi @ sun_i + rng.normal(scale=math.radians(0.3), size=3)
        pipe.submit(
            'sun',
            stamp_ns=stamp,
            vector_b=sun_b / np.linalg.norm(sun_b),
            sigma_rad=math.radians(0.3),
        )
        mag_b = dcm_bi @ mag_i + rng.normal(scale=250e-9, size=3)
        pipe.submit('mag', stamp_ns=stamp, vector_b=mag_b)
        out = pipe.flush(stamp)
        if out:
            return out[0], q_true, omega, k + 1
    raise AssertionError('the pipeline never started')


def test_pipeline_starts_from_the_sequence_on_a_tumbling_truth() -> None:
    # 30 solutions: the filter starts at the 30th stamp with the rate of their fit. Its rate error
    # is a 3-DOF Gaussian of the fit's covariance: its NEES below the χ²(3) 99.9 % quantile; in
    # absolute terms below 0.05°/s, 20× below the orbit-rate prior's error on this truth (the
    # white slope σ is σ_QUEST sqrt(12 / (n (n² − 1))) = 0.021 σ_QUEST for n = 30, σ_QUEST ≤ 0.6°
    # about the axis the field alone fixes: ≤ 0.013°/s per axis, ≤ 0.05°/s at 4σ). The fitted
    # rate is 1°/s from the orbit-frame rate, far outside the gate of that prior (NIS ≈ 70), so
    # the prior does not pull it. The attitude error: its NEES below the same quantile, and
    # below 1°.
    out, q_true, omega, fed = _tumbling_start(30)
    assert fed == 30 and out.updated == ('init',)
    d_omega = out.omega_b_rad_s - omega
    assert float(d_omega @ np.linalg.solve(out.cov_rate_rad2_s2, d_omega)) < chi2.ppf(0.999, 3)
    assert math.degrees(float(np.linalg.norm(d_omega))) < 0.05
    e_i = quat_to_rotvec(quat_multiply(q_true, quat_conjugate(out.q_ib)))
    assert float(e_i @ np.linalg.solve(out.cov_att_i_rad2, e_i)) < chi2.ppf(0.999, 3)
    assert math.degrees(float(quat_angle_rad(out.q_ib, q_true))) < 1.0


def test_single_quest_start_assumes_the_orbit_frame_rate() -> None:
    # the previous rule (init_epochs 1): the rate prior is the orbit-frame rate, 1°/s away from
    # this truth's -- what the sequence fit removes (the rate error is the difference itself,
    # |ω| − |ω_orbit| ≥ 1 − 0.06 °/s)
    out, _, omega, fed = _tumbling_start(1)
    assert fed == 1
    assert math.degrees(float(np.linalg.norm(out.omega_b_rad_s - omega))) > 0.9


def test_simulated_run_on_mismatched_truth_converges_after_its_start() -> None:
    # the stack on the realistic dawn-dusk scenario (every truth-only perturbation of issue 10,
    # the filter's inertia 10 % off, the controller steering with the stack's output): the filter
    # starts 29 s after the first epoch (30 QUEST solutions at 1 Hz) and is below 1° within
    # 600 s of that start
    r = run_case(
        CaseSpec(
            scenario='equinox_ltdn18_realistic',
            hours=1200.0 / 3600.0,
            label='init',
            settle_s=0.0,
        )
    )
    assert r.initialisations == 1
    assert r.time_below_1deg_s < 29.0 + 600.0
