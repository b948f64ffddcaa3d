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
Single-frame attitude (TRIAD, Davenport's q-method, QUEST) and the Shuster covariance.

Independent expectations: the truth attitudes and the noise come from
``scipy.spatial.transform.Rotation``; scipy's ``Rotation.align_vectors`` (an SVD
Wahba solver with Markley's covariance) is the second library; Monte Carlo spreads
are compared with χ² bands. Error convention under test (the module's, for the
MEKF): ``q_ib,true = q_ib,est ⊗ δq(δθ_b)``, ``δθ_b`` in the body frame.
"""

from __future__ import annotations

import math

from ipss_ros.core.attitude import quest as att
from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import quat_conjugate, quat_multiply, quat_to_dcm, quat_to_rotvec
import numpy as np
from numpy.typing import NDArray
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

FloatArray = NDArray[np.float64]

# Sensor noise of the paper's simulation: IPSS sun vector about 1° (per tangent axis),
# magnetometer 250 nT per axis (Table 3) on a 30 µT field -> 250e-9 / 30e-6 rad = 0.477°.
SIGMA_SUN_RAD = math.radians(1.0)
MAG_NOISE_T = 250e-9
FIELD_T = 30e-6
SIGMA_MAG_RAD = MAG_NOISE_T / FIELD_T

# Noise-free solutions: double precision gives ~1e-15 rad; QUEST's Newton stops at a
# relative step of 1e-13 in λ, which moves q by ≲ 1e-13 / (eigenvalue gap ≳ 1e-3 for
# vectors at least a few degrees apart). 1e-10 rad is the required bound with margin.
EXACT_RAD = 1e-10
# Same Wahba optimum from two algorithms (eigen/Newton here, SVD in scipy) on noisy data:
# both at rounding error of the optimum; 1e-9 rad as required.
SAME_OPTIMUM_RAD = 1e-9


def error_b_rad(q_est: FloatArray, q_true: FloatArray) -> FloatArray:
    """Body-frame error vector δθ_b with q_true = q_est ⊗ δq(δθ_b) (atan2-accurate near 0)."""
    return quat_to_rotvec(quat_multiply(quat_conjugate(q_est), q_true))


def error_i_rad(q_est: FloatArray, q_true: FloatArray) -> FloatArray:
    """Return the other side: inertial-frame δθ_i with q_true = δq(δθ_i) ⊗ q_est."""
    return quat_to_rotvec(quat_multiply(q_true, quat_conjugate(q_est)))


def random_units(rng: np.random.Generator, n: int) -> FloatArray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def tangent_noise(rng: np.random.Generator, u_b: FloatArray, sigma_rad: float) -> FloatArray:
    """
    Rotate each unit vector by a rotation vector ⊥ to it with σ per tangent axis.

    (QUEST model).
    """
    g = rng.normal(size=u_b.shape) * sigma_rad
    g -= np.sum(g * u_b, axis=-1, keepdims=True) * u_b
    return Rotation.from_rotvec(g).apply(u_b)


def mag_noise(rng: np.random.Generator, u_b: FloatArray) -> FloatArray:
    """Field direction from a 3-axis magnetometer: |B| u + N(0, σ_B² I), normalised."""
    m = FIELD_T * u_b + rng.normal(size=u_b.shape) * MAG_NOISE_T
    return m / np.linalg.norm(m, axis=-1, keepdims=True)


def pair_at_angle(rng: np.random.Generator, angle_rad: float) -> FloatArray:
    """Two inertial unit vectors (sun, field) separated by ``angle_rad`` in a random plane."""
    a, c = random_units(rng, 2)
    n = np.cross(a, c)
    n /= np.linalg.norm(n)
    return np.stack([a, Rotation.from_rotvec(angle_rad * n).apply(a)])


# ----------------------------------------------------------------- noise-free


@pytest.mark.parametrize('n_vec', [2, 5])
def test_noise_free_exact(n_vec: int) -> None:
    rng = np.random.default_rng(10 + n_vec)
    truth = Rotation.random(300, rng=rng)
    q_true = truth.as_quat()
    worst = {'triad': 0.0, 'davenport': 0.0, 'quest': 0.0}
    for k in range(len(truth)):
        r_i = random_units(rng, n_vec)
        b_b = truth[k].inv().apply(r_i)  # b = dcm_bi r = R(q_ib)ᵀ r
        w = rng.uniform(0.5, 2.0, n_vec) / SIGMA_SUN_RAD**2
        q_t = att.triad(b1_b=b_b[0], b2_b=b_b[1], r1_i=r_i[0], r2_i=r_i[1])
        worst['triad'] = max(worst['triad'], float(np.linalg.norm(error_b_rad(q_t, q_true[k]))))
        for name, fn in (('davenport', att.davenport), ('quest', att.quest)):
            sol = fn(obs_b=b_b, ref_i=r_i, weights=w)
            assert sol.ok and sol.reason == 'ok'
            assert sol.q_ib is not None and sol.q_ib[3] >= 0.0
            assert abs(np.linalg.norm(sol.q_ib) - 1.0) < 1e-15 * 4
            worst[name] = max(worst[name], float(np.linalg.norm(error_b_rad(sol.q_ib, q_true[k]))))
            # zero residual: |b − dcm_bi r| ~ 1e-16, so L ~ 1e-32 Σw; 1e-20 Σw is a loose bound
            assert sol.loss is not None and 0.0 <= sol.loss < 1e-20 * np.sum(w)
    assert max(worst.values()) < EXACT_RAD, worst


def test_matches_scipy_align_vectors_noisy() -> None:
    """Check that same Wahba optimum, loss and (noise-free) covariance as scipy's SVD solver."""
    rng = np.random.default_rng(21)
    truth = Rotation.random(100, rng=rng)
    for k in range(len(truth)):
        n_vec = 2 if k % 2 else 5
        r_i = random_units(rng, n_vec)
        sig = rng.uniform(0.3, 2.0, n_vec) * SIGMA_SUN_RAD
        b_b = tangent_noise(rng, truth[k].inv().apply(r_i), float(np.mean(sig)))
        w = att.weights_from_sigma(sigma_rad=sig)
        # scipy: rotation C minimising ½ Σ w |a − C b|²; with a = r_i, b = b_b, C = R(q_ib)
        ref, rssd = Rotation.align_vectors(r_i, b_b, weights=w)
        for fn in (att.davenport, att.quest):
            sol = fn(obs_b=b_b, ref_i=r_i, weights=w)
            assert sol.ok and sol.q_ib is not None and sol.loss is not None
            assert np.linalg.norm(error_b_rad(sol.q_ib, ref.as_quat())) < SAME_OPTIMUM_RAD
            # rssd = sqrt(2 L). scipy forms it as Σw|a|² + Σw|b|² − 2 tr(...), which cancels
            # to an absolute error of a few ulp of Σw; ours sums the residuals directly.
            assert sol.loss == pytest.approx(0.5 * rssd**2, rel=1e-9, abs=1e-14 * np.sum(w))


@pytest.mark.parametrize('n_vec', [2, 5])
def test_covariance_matches_scipy_sensitivity_noise_free(n_vec: int) -> None:
    """
    Check the covariance against scipy's sensitivity matrix.

    (frame A = inertial, weights normalised to mean 1) divided by mean(w) is the covariance;
    rotated to the body frame it equals ours. (With noise the two differ at O(σ): scipy uses the
    loss Hessian, Shuster the information matrix; without noise they coincide, so rounding level is
    expected.).
    """
    rng = np.random.default_rng(30 + n_vec)
    for truth in Rotation.random(20, rng=rng):
        r_i = random_units(rng, n_vec)
        b_b = truth.inv().apply(r_i)
        w = rng.uniform(1.0, 5.0, n_vec) / SIGMA_MAG_RAD**2
        _, _, sens = Rotation.align_vectors(r_i, b_b, weights=w, return_sensitivity=True)
        sol = att.quest(obs_b=b_b, ref_i=r_i, weights=w)
        assert sol.q_ib is not None and sol.cov_rad2 is not None
        dcm_ib = quat_to_dcm(sol.q_ib)
        cov_i = dcm_ib @ sol.cov_rad2 @ dcm_ib.T
        np.testing.assert_allclose(
            cov_i, sens / np.mean(w), rtol=0, atol=1e-10 * np.abs(cov_i).max()
        )
        np.testing.assert_array_equal(sol.cov_rad2, sol.cov_rad2.T)


def test_quest_180_degree_rotations() -> None:
    """|q_w| = 0 makes QUEST's [x, γ] vanish; sequential rotations must recover it."""
    rng = np.random.default_rng(40)
    axes = np.vstack([np.eye(3), random_units(rng, 3)])
    for axis in axes:
        for angle in (math.pi, math.pi - 1e-7, math.radians(150.0), 2.0 * math.pi / 3.0):
            truth = Rotation.from_rotvec(angle * axis)
            for n_vec in (2, 4):
                r_i = random_units(rng, n_vec)
                b_b = truth.inv().apply(r_i)
                sol = att.quest(obs_b=b_b, ref_i=r_i, weights=np.ones(n_vec))
                assert sol.ok and sol.q_ib is not None
                assert np.all(np.isfinite(sol.q_ib))
                assert np.linalg.norm(error_b_rad(sol.q_ib, truth.as_quat())) < EXACT_RAD


# --------------------------------------------------------------- Monte Carlo


def test_covariance_vs_monte_carlo() -> None:
    """
    5000 noisy sun + field pairs at one geometry (60° apart), QUEST and Davenport.

    Expectations: the whitened sample covariance ``P^-½ S P^-½`` has eigenvalues 1
    (each estimated with sd ≈ sqrt(2/5000) = 2 %: ±10 % is a 5σ bound, and the
    first-order model error at σ ≈ 1° is ~σ² ≈ 3e-4); the mean NEES lies in the χ²(3N)/N
    95 % band and 2L in the χ²((2n−3)N)/N band, n = 2. The same spread expressed in
    the inertial frame (the other-side convention) must *not* match: the test
    discriminates the documented body-frame convention.
    """
    rng = np.random.default_rng(50)
    n_trials = 5000
    truth = Rotation.random(rng=rng)
    q_true = truth.as_quat()
    ref_i = pair_at_angle(rng, math.radians(60.0))
    true_b = truth.inv().apply(ref_i)
    sun_b = tangent_noise(rng, np.repeat(true_b[:1], n_trials, axis=0), SIGMA_SUN_RAD)
    mag_b = mag_noise(rng, np.repeat(true_b[1:], n_trials, axis=0))
    obs = np.stack([sun_b, mag_b], axis=1)
    refs = np.broadcast_to(ref_i, obs.shape)
    sigma_mag = att.mag_sigma_rad(noise_t=MAG_NOISE_T, field_norm_t=FIELD_T)
    w = np.broadcast_to(
        att.weights_from_sigma(sigma_rad=np.array([SIGMA_SUN_RAD, sigma_mag])), obs.shape[:2]
    )
    nees_lo, nees_hi = chi2.ppf([0.025, 0.975], 3 * n_trials) / n_trials
    loss_lo, loss_hi = chi2.ppf([0.025, 0.975], 1 * n_trials) / n_trials
    for batch_fn in (att.quest_batch, att.davenport_batch):
        res = batch_fn(obs_b=obs, ref_i=refs, weights=w)
        assert np.all(res.ok)
        d_b = error_b_rad(res.q_ib, q_true)
        p_mean = np.mean(res.cov_rad2, axis=0)
        sample = d_b.T @ d_b / n_trials  # zero-mean truth error: no mean subtracted
        l_chol = np.linalg.cholesky(p_mean)
        whitened = np.linalg.solve(l_chol, np.linalg.solve(l_chol, sample).T)
        eig = np.linalg.eigvalsh(whitened)
        assert np.all(np.abs(eig - 1.0) < 0.10), eig
        eig_ratio = np.linalg.eigvalsh(sample) / np.linalg.eigvalsh(p_mean)
        assert np.all(np.abs(eig_ratio - 1.0) < 0.10), eig_ratio
        nees = np.einsum('ni,ni->n', d_b, np.linalg.solve(res.cov_rad2, d_b[..., None])[..., 0])
        assert nees_lo < np.mean(nees) < nees_hi, np.mean(nees)
        assert loss_lo < np.mean(2.0 * res.loss) < loss_hi, np.mean(2.0 * res.loss)
        d_i = error_i_rad(res.q_ib, q_true)
        nees_i = np.einsum('ni,ni->n', d_i, np.linalg.solve(res.cov_rad2, d_i[..., None])[..., 0])
        # seeded attitude: the inertial-frame errors give a mean NEES of ≈ 7.7, far outside
        assert np.mean(nees_i) > 2.0 * nees_hi


# ----------------------------------------------------------- degenerate cases


def two_vector_max_variance(w1: float, w2: float, angle_rad: float) -> float:
    """
    Close form: for two unit vectors at angle θ, Σ w (I − b bᵀ) has in-plane eigenvalues.

    (W ± sqrt(W² − 4 w1 w2 sin²θ)) / 2, W = w1 + w2; the largest variance is the inverse of the
    smaller one (rotation about the line the vectors nearly share).
    """
    big_w = w1 + w2
    return 2.0 / (big_w - math.sqrt(big_w**2 - 4.0 * w1 * w2 * math.sin(angle_rad) ** 2))


def test_parallel_and_near_parallel_geometry() -> None:
    rng = np.random.default_rng(60)
    truth = Rotation.random(rng=rng)
    w = att.weights_from_sigma(sigma_rad=np.array([SIGMA_SUN_RAD, SIGMA_MAG_RAD]))
    # 0.1° apart (and anti-parallel 179.9°): below the 1° default -> not ok, no NaN
    for angle_deg in (0.1, 179.9, 0.0):
        ref_i = pair_at_angle(rng, math.radians(angle_deg))
        obs_b = truth.inv().apply(ref_i)
        for fn in (att.quest, att.davenport):
            sol = fn(obs_b=obs_b, ref_i=ref_i, weights=w)
            assert (sol.ok, sol.reason) == (False, 'degenerate_geometry')
            assert sol.q_ib is None and sol.cov_rad2 is None and sol.loss is None
        with pytest.raises(InputError) as exc:
            att.triad(b1_b=obs_b[0], b2_b=obs_b[1], r1_i=ref_i[0], r2_i=ref_i[1])
        assert exc.value.reason == 'degenerate_geometry'
    # one frame degenerate is enough (body parallel, references 60° apart)
    ref_i = pair_at_angle(rng, math.radians(60.0))
    obs_b = np.stack([ref_i[0], ref_i[0] * 2.0])
    assert att.quest(obs_b=obs_b, ref_i=ref_i, weights=w).reason == 'degenerate_geometry'
    # a single vector never fixes the attitude
    one = att.quest(obs_b=obs_b[:1], ref_i=ref_i[:1], weights=w[:1])
    assert (one.ok, one.reason) == (False, 'degenerate_geometry')

    # 90° .. 2°: still ok; the covariance grows as the angle shrinks, along the common line
    previous = 0.0
    for angle_deg in (90.0, 45.0, 20.0, 10.0, 5.0, 2.0):
        ref_i = pair_at_angle(rng, math.radians(angle_deg))
        obs_b = truth.inv().apply(ref_i)
        sol = att.quest(obs_b=obs_b, ref_i=ref_i, weights=w)
        assert sol.ok and sol.cov_rad2 is not None and sol.q_ib is not None
        assert np.linalg.norm(error_b_rad(sol.q_ib, truth.as_quat())) < EXACT_RAD
        vals, vecs = np.linalg.eigh(sol.cov_rad2)
        expected = two_vector_max_variance(float(w[0]), float(w[1]), math.radians(angle_deg))
        assert vals[-1] == pytest.approx(expected, rel=1e-9)
        assert vals[-1] > previous
        previous = vals[-1]
        # the weakly observed axis lies in the plane of the two vectors, between them
        axis = vecs[:, -1] * np.sign(vecs[:, -1] @ (obs_b[0] + obs_b[1]))
        normal = np.cross(obs_b[0], obs_b[1])
        assert abs(axis @ normal) / np.linalg.norm(normal) < 1e-9
        spread = math.radians(angle_deg) + 1e-12
        assert np.arccos(np.clip(axis @ obs_b[0], -1, 1)) <= spread
        assert np.arccos(np.clip(axis @ obs_b[1], -1, 1)) <= spread


def test_near_parallel_monte_carlo() -> None:
    """
    At 5° the attitude is ok but poor about the common line (σ ≈ 13°).

    The spread along that axis still follows P within 20 %. Budget: 2000 trials give a variance
    with sd ≈ sqrt(2/2000) ≈ 3 %; the first-order model under-predicts by a further ≈ 6 % at σ ≈
    13° (second-order terms ~σ²/3; measured mean ratio 1.06 over 30 seeds).
    """
    rng = np.random.default_rng(70)
    n_trials = 2000
    truth = Rotation.random(rng=rng)
    ref_i = pair_at_angle(rng, math.radians(5.0))
    true_b = truth.inv().apply(ref_i)
    obs = np.stack(
        [
            tangent_noise(rng, np.repeat(true_b[:1], n_trials, axis=0), SIGMA_SUN_RAD),
            mag_noise(rng, np.repeat(true_b[1:], n_trials, axis=0)),
        ],
        axis=1,
    )
    w = np.broadcast_to(
        att.weights_from_sigma(sigma_rad=np.array([SIGMA_SUN_RAD, SIGMA_MAG_RAD])), (n_trials, 2)
    )
    res = att.quest_batch(obs_b=obs, ref_i=np.broadcast_to(ref_i, obs.shape), weights=w)
    # noise (≈1.1° combined per axis) can push a pair below the 1° limit: a 3.6σ event
    assert np.mean(res.ok) > 0.99
    assert np.all(res.reason[~res.ok] == att.DEGENERATE_GEOMETRY)
    d_b = error_b_rad(res.q_ib[res.ok], truth.as_quat())
    p_mean = np.mean(res.cov_rad2[res.ok], axis=0)
    vals, vecs = np.linalg.eigh(p_mean)
    along = d_b @ vecs[:, -1]
    assert np.mean(along**2) / vals[-1] == pytest.approx(1.0, abs=0.20)
    assert math.degrees(math.sqrt(vals[-1])) > 10.0


# ----------------------------------------------------------- invalid input, batches


def test_invalid_vectors_and_weights_raise() -> None:
    r_i = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    w = np.ones(2)
    for bad in (
        np.array([[np.nan, 0.0, 0.0], [0.0, 1.0, 0.0]]),
        np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
        np.array([[np.inf, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    ):
        for fn in (att.quest, att.davenport):
            with pytest.raises(InputError) as exc:
                fn(obs_b=bad, ref_i=r_i, weights=w)
            assert exc.value.reason == 'invalid_vector'
            with pytest.raises(InputError):
                fn(obs_b=r_i, ref_i=bad, weights=w)
        with pytest.raises(InputError) as exc:
            att.triad(b1_b=bad[0], b2_b=bad[1], r1_i=r_i[0], r2_i=r_i[1])
        assert exc.value.reason == 'invalid_vector'
    for bad_w in (np.array([1.0, 0.0]), np.array([1.0, -1.0]), np.array([1.0, np.nan])):
        with pytest.raises(InputError) as exc:
            att.quest(obs_b=r_i, ref_i=r_i, weights=bad_w)
        assert exc.value.reason == 'invalid_weight'
    with pytest.raises(ConfigError):
        att.quest(obs_b=r_i, ref_i=r_i, weights=w, min_angle_rad=0.0)
    with pytest.raises(ValueError):
        att.quest(obs_b=r_i, ref_i=r_i[:1], weights=w)
    with pytest.raises(InputError):
        att.weights_from_sigma(sigma_rad=0.0)
    with pytest.raises(InputError):
        att.mag_sigma_rad(noise_t=MAG_NOISE_T, field_norm_t=0.0)


def test_weights_from_sensor_noise() -> None:
    # 250 nT on 30 µT: 8.333e-3 rad = 0.4775°, weight 1/σ² = 14400 rad⁻²
    sigma = att.mag_sigma_rad(noise_t=MAG_NOISE_T, field_norm_t=FIELD_T)
    assert float(sigma) == pytest.approx(250.0 / 30000.0, rel=1e-15)
    assert math.degrees(float(sigma)) == pytest.approx(0.4775, abs=1e-4)
    np.testing.assert_allclose(
        att.weights_from_sigma(sigma_rad=[sigma, 0.1]), [14400.0, 100.0], rtol=1e-12
    )


def test_batches_match_single_epoch_and_flag_bad_rows() -> None:
    rng = np.random.default_rng(80)
    n_ep = 50
    truth = Rotation.random(n_ep, rng=rng)
    ref = np.stack([random_units(rng, 2) for _ in range(n_ep)])
    obs = np.stack(
        [tangent_noise(rng, truth[k].inv().apply(ref[k]), SIGMA_SUN_RAD) for k in range(n_ep)]
    )
    w = np.full((n_ep, 2), 1.0 / SIGMA_SUN_RAD**2)
    obs[3, 1] = obs[3, 0]  # parallel -> degenerate_geometry
    obs[7, 0] = np.nan  # -> invalid_vector
    w[9, 1] = 0.0  # -> invalid_weight
    expected = {3: att.DEGENERATE_GEOMETRY, 7: att.INVALID_VECTOR, 9: att.INVALID_WEIGHT}
    tri = att.triad_batch(b1_b=obs[:, 0], b2_b=obs[:, 1], r1_i=ref[:, 0], r2_i=ref[:, 1])
    batches = (
        att.quest_batch(obs_b=obs, ref_i=ref, weights=w),
        att.davenport_batch(obs_b=obs, ref_i=ref, weights=w),
    )
    for batch in batches:
        for k in range(n_ep):
            code = expected.get(k, att.OK)
            assert batch.reason[k] == code and batch.ok[k] == (code == att.OK)
            if code != att.OK:
                assert np.all(np.isnan(batch.q_ib[k])) and np.all(np.isnan(batch.cov_rad2[k]))
                continue
            single = att.quest(obs_b=obs[k], ref_i=ref[k], weights=w[k])
            assert single.q_ib is not None and single.cov_rad2 is not None
            assert np.linalg.norm(error_b_rad(batch.q_ib[k], single.q_ib)) < SAME_OPTIMUM_RAD
            np.testing.assert_allclose(batch.cov_rad2[k], single.cov_rad2, rtol=1e-9)
    for k in range(n_ep):
        if k in (3, 7):
            assert not tri.ok[k] and np.all(np.isnan(tri.q_ib[k]))
            assert tri.reason[k] == expected[k]
            continue
        assert tri.ok[k]
        q = att.triad(b1_b=obs[k, 0], b2_b=obs[k, 1], r1_i=ref[k, 0], r2_i=ref[k, 1])
        np.testing.assert_array_equal(tri.q_ib[k], q)


def test_triad_matches_first_vector_exactly() -> None:
    """
    TRIAD maps the first reference onto the first observation exactly.

    The second only fixes the rotation about it (checked on noisy data against the rotated
    vectors).
    """
    rng = np.random.default_rng(90)
    for truth in Rotation.random(50, rng=rng):
        ref_i = random_units(rng, 2)
        obs_b = tangent_noise(rng, truth.inv().apply(ref_i), SIGMA_SUN_RAD)
        q = att.triad(b1_b=obs_b[0], b2_b=obs_b[1], r1_i=ref_i[0], r2_i=ref_i[1])
        pred_b = quat_to_dcm(q).T @ ref_i.T
        np.testing.assert_allclose(pred_b[:, 0], obs_b[0], atol=1e-14)
        # second vector in the plane spanned by the first and the second observation
        assert abs(np.cross(obs_b[0], obs_b[1]) @ pred_b[:, 1]) < 1e-14
