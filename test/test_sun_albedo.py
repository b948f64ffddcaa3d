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
The known Earth-albedo term of the sun estimator, and the cells' predicted view of the Earth.

Truth: currents from the core cell model (eq. 6, :mod:`truth`) plus an albedo current
``ratio · I_max(T)`` (how the simulator adds it), with a per-cell ratio from a simple
independent model — the Earth as a diffuse source in a direction ``e_b`` at least 70° from
the Sun (the Earth's disc at 500 km), ``ratio_j = 0.25 · response(n_j · e_b)`` (25 % of the
solar irradiance, the paper's equinox figure, Fig. 10).
"""

from __future__ import annotations

import math

from ipss_ros.core.errors import InputError
from ipss_ros.core.frames import quat_to_dcm
from ipss_ros.core.sun.albedo_aid import (
    AlbedoAid,
    AlbedoPredictor,
    check_attitude,
    check_fix,
    sun_visible_fraction,
)
from ipss_ros.core.sun.cell_model import i_max_a, relative_response
from ipss_ros.core.sun.estimator import (
    ALBEDO_SCALE_SIGMA,
    estimate,
    estimate_batch,
    estimate_values,
    METHODS,
    OK,
)
from ipss_ros.core.world import ephemeris
from ipss_ros.core.world.albedo import EARTH_RADIUS_M, fallback_map
import numpy as np
import pytest
import truth

P = truth.driver_parameters()
CELLS = truth.cell_params(P)
N = 2000
ALBEDO = 0.25


def _earth_dirs(rng: np.random.Generator, sun_b: np.ndarray) -> np.ndarray:
    """One Earth direction per sun vector, at least 70° away from it."""
    out = np.empty_like(sun_b)
    for i, s in enumerate(sun_b):
        while True:
            e = truth.random_unit_vectors(rng, 1)[0]
            if e @ s < math.cos(math.radians(70.0)):
                out[i] = e
                break
    return out


def _albedo_truth(seed: int, noise_v: float) -> tuple[truth.Truth, np.ndarray, np.ndarray]:
    """(truth without albedo, albedo ratios (N, n), voltages with the albedo current added)."""
    tr = truth.make_truth(CELLS, n=N, seed=seed, noise_v=noise_v)
    rng = np.random.default_rng(seed + 1)
    earth_b = _earth_dirs(rng, tr.sun_b)
    ratio = ALBEDO * relative_response(CELLS, earth_b @ CELLS.normals_b.T, tr.temp_c)
    v_alb = tr.voltage_v + ratio * i_max_a(CELLS, tr.temp_c) * CELLS.sense_resistance_ohm
    return tr, ratio, v_alb


def _err_deg(sun_b: np.ndarray, true_b: np.ndarray) -> np.ndarray:
    return np.degrees(truth.angular_error_rad(sun_b, true_b))


@pytest.mark.parametrize('method', METHODS)
def test_zero_albedo_is_the_model_without_it_bit_for_bit(method: str) -> None:
    tr = truth.make_truth(CELLS, n=300, seed=5, noise_v=0.005)
    cfg = truth.estimator_config(P, cells=CELLS, method=method)
    plain = estimate_batch(cfg, voltage_v=tr.voltage_v, temp_c=tr.temp_c)
    zero = estimate_batch(
        cfg, voltage_v=tr.voltage_v, temp_c=tr.temp_c, albedo_ratio=np.zeros_like(tr.voltage_v)
    )
    assert np.array_equal(plain.reason, zero.reason)
    assert np.array_equal(plain.sun_b, zero.sun_b, equal_nan=True)
    assert np.array_equal(plain.sigma_post_rad, zero.sigma_post_rad, equal_nan=True)
    one = estimate_values(
        cfg,
        voltage_v=tr.voltage_v[0].tolist(),
        temp_c=tr.temp_c[0].tolist(),
        albedo_ratio=[0.0] * 16,
    )
    assert one.sun_b == tuple(plain.sun_b[0]) or plain.reason[0] != OK


@pytest.mark.parametrize('method', ('eq8', 'eq10'))
def test_linear_methods_invert_the_direct_part(method: str) -> None:
    # Independent expectation: on noise-free data, I − I_albedo is the direct current, so the
    # result equals the same method on the data without albedo, to rounding (1e-9 rad).
    tr, ratio, v_alb = _albedo_truth(seed=11, noise_v=0.0)
    cfg = truth.estimator_config(P, cells=CELLS, method=method, min_current_a=0.0)
    ref = estimate_batch(cfg, voltage_v=tr.voltage_v, temp_c=tr.temp_c)
    got = estimate_batch(cfg, voltage_v=v_alb, temp_c=tr.temp_c, albedo_ratio=ratio)
    both = ref.valid & got.valid
    assert both.mean() > 0.95
    assert np.max(truth.angular_error_rad(got.sun_b[both], ref.sun_b[both])) < 1e-9


def test_ml_with_the_known_albedo_is_as_good_as_without_albedo() -> None:
    # A known additive term does not change the Fisher information: the RMS error with the
    # albedo modelled must match the RMS on the same directions and noise without albedo.
    # Same noise draws in both, so the two RMS are strongly correlated; ±10 % is far outside
    # their sampling spread (≈ 1/(2√N) ≈ 1.1 % each). Without the term, the error grows > 3×
    # (a 25 % albedo biases the fit by degrees, Fig. 13).
    tr, ratio, v_alb = _albedo_truth(seed=12, noise_v=0.005)
    cfg = truth.estimator_config(P, cells=CELLS, iterations=6, max_excluded_cells=6)
    ref = estimate_batch(cfg, voltage_v=tr.voltage_v, temp_c=tr.temp_c)
    got = estimate_batch(cfg, voltage_v=v_alb, temp_c=tr.temp_c, albedo_ratio=ratio)
    blind = estimate_batch(cfg, voltage_v=v_alb, temp_c=tr.temp_c)
    assert got.valid.mean() >= 0.99 * ref.valid.mean()
    both = ref.valid & got.valid
    rms_ref = float(np.sqrt(np.mean(_err_deg(ref.sun_b[both], tr.sun_b[both]) ** 2)))
    rms_got = float(np.sqrt(np.mean(_err_deg(got.sun_b[both], tr.sun_b[both]) ** 2)))
    assert 0.9 < rms_got / rms_ref < 1.1, (rms_got, rms_ref)
    ok = blind.valid
    rms_blind = float(np.sqrt(np.mean(_err_deg(blind.sun_b[ok], tr.sun_b[ok]) ** 2)))
    assert rms_blind > 3.0 * rms_ref, (rms_blind, rms_ref)


def test_batch_and_per_frame_agree_with_albedo() -> None:
    tr, ratio, v_alb = _albedo_truth(seed=13, noise_v=0.005)
    cfg = truth.estimator_config(P, cells=CELLS, iterations=6)
    batch = estimate_batch(
        cfg, voltage_v=v_alb[:200], temp_c=tr.temp_c[:200], albedo_ratio=ratio[:200]
    )
    for i in range(200):
        one = estimate(cfg, voltage_v=v_alb[i], temp_c=tr.temp_c[i], albedo_ratio=ratio[i])
        assert one.valid == bool(batch.valid[i])
        if one.valid:
            assert np.array_equal(one.sun_b, batch.sun_b[i])
    with pytest.raises(ValueError):
        estimate(cfg, voltage_v=v_alb[0], temp_c=tr.temp_c[0], albedo_ratio=ratio[0][:5])


# --- the predicted view of the Earth ---------------------------------------------------------

STAMP_NS = 1_616_641_485_000_000_000  # 2021-03-25 03:04:45 UTC


def _state(sunlit: bool) -> tuple[np.ndarray, np.ndarray]:
    """Return a 500 km position under the Sun (or opposite it) and a fixed attitude."""
    sun_i = ephemeris.sun_direction_i(np.array([STAMP_NS]))[0]
    r_i = (EARTH_RADIUS_M + 500e3) * (sun_i if sunlit else -sun_i)
    q_ib = np.array([0.2, -0.1, 0.3, 0.9])
    return r_i, q_ib / np.linalg.norm(q_ib)


def test_view_geometry_in_the_body_frame() -> None:
    predictor = AlbedoPredictor(CELLS, fallback_map())
    r_i, q_ib = _state(sunlit=True)
    view = predictor.view(stamp_ns=STAMP_NS, r_i_m=r_i, q_ib=q_ib)
    dcm_bi = quat_to_dcm(q_ib).T
    # independent expectations: nadir is −r̂ rotated into the body; the disc half-angle asin(R/r)
    assert np.allclose(view.nadir_b, dcm_bi @ (-r_i / np.linalg.norm(r_i)), atol=1e-12)
    assert math.isclose(
        view.disc_half_angle_rad, math.asin(EARTH_RADIUS_M / np.linalg.norm(r_i)), rel_tol=1e-12
    )
    assert view.sun_visible_fraction == 1.0
    # the Sun is at the zenith: opposite nadir to within its parallax (r / 1 au ≈ 5e-5 rad)
    assert float(view.sun_b @ view.nadir_b) < -1.0 + 1e-6
    cos_nadir = CELLS.normals_b @ view.nadir_b
    # a cell sees no Earth when its field of view (the hemisphere about its normal) misses the
    # disc: normal more than 90° + half-angle from nadir
    blind = cos_nadir < -math.sin(view.disc_half_angle_rad)
    assert blind.any() and np.all(view.albedo_ratio[blind] == 0.0)
    # the cell facing nadir sees the most; a sunlit Earth at the subsolar point gives it a
    # ratio of the order of the global albedo (0.1…0.5)
    best = int(np.argmax(cos_nadir))
    assert int(np.argmax(view.albedo_ratio)) == best and 0.1 < view.albedo_ratio[best] < 0.5
    assert np.array_equal(view.sees_sunlit_earth, view.albedo_ratio > predictor.cull_ratio)


def test_view_on_the_night_side_and_bad_inputs() -> None:
    predictor = AlbedoPredictor(CELLS, fallback_map())
    r_i, q_ib = _state(sunlit=False)
    view = predictor.view(stamp_ns=STAMP_NS, r_i_m=r_i, q_ib=q_ib)
    assert (
        view.sun_visible_fraction == 0.0
        and sun_visible_fraction(stamp_ns=STAMP_NS, r_i_m=r_i) == 0.0
    )
    assert np.all(view.albedo_ratio == 0.0) and not view.sees_sunlit_earth.any()
    with pytest.raises(InputError):
        predictor.view(stamp_ns=STAMP_NS, r_i_m=r_i * 0.5, q_ib=q_ib)
    with pytest.raises(InputError):
        predictor.view(stamp_ns=STAMP_NS, r_i_m=r_i, q_ib=2.0 * q_ib)


def test_cell_health_judges_cells_against_the_model_with_albedo() -> None:
    """
    Cell health (``fdi``) with the known albedo term.

    Its residuals are taken against the same model the fit uses (direct + albedo current), so on
    fault-free frames with a strong albedo current (25 % of the normal-incidence irradiance from a
    random Earth direction) no cell is ever declared failed, and every published fit is the
    estimator's own fit with that term (bit for bit: the health runs the same kernel with the same
    mask).
    """
    from ipss_ros.core.sun.health import estimate_sequence

    cfg = truth.estimator_config(P)
    tr, ratio, v_alb = _albedo_truth(seed=77, noise_v=0.005)
    seq = estimate_sequence(cfg, voltage_v=v_alb, temp_c=tr.temp_c, albedo_ratio=ratio)
    assert seq.changes == () and not seq.excluded.any()
    plain = estimate_batch(cfg, voltage_v=v_alb, temp_c=tr.temp_c, albedo_ratio=ratio)
    np.testing.assert_array_equal(seq.estimates.reason, plain.reason)
    ok = plain.valid
    np.testing.assert_array_equal(seq.estimates.sun_b[ok], plain.sun_b[ok])


def _aid(predictor: AlbedoPredictor) -> AlbedoAid:
    return AlbedoAid(
        predictor, attitude_timeout_s=2.0, position_timeout_s=30.0, update_period_s=1.0
    )


def test_aid_predicts_when_inputs_arrive_and_frames_read_the_cache() -> None:
    predictor = AlbedoPredictor(CELLS, fallback_map())
    aid = _aid(predictor)
    r_i, q_ib = _state(sunlit=True)
    v_i = np.array([0.0, 7600.0, 0.0])
    nothing = aid.lookup(STAMP_NS)
    assert nothing.albedo_ratio is None and nothing.usable is None
    assert math.isnan(nothing.sun_visible_fraction)
    aid.set_fix(STAMP_NS, r_i, v_i)
    assert aid.refresh()  # position only: the orbit-geometry eclipse
    only_fix = aid.lookup(STAMP_NS + 10_000_000)
    assert only_fix.albedo_ratio is None and only_fix.sun_visible_fraction == 1.0
    assert aid.predictions == 0
    t_att = STAMP_NS + 500_000_000
    aid.set_attitude(t_att, check_attitude(q_ib))
    assert aid.refresh() and aid.predictions == 1
    # the prediction is made at the attitude's stamp with the fix extrapolated to it
    expected = predictor.view(stamp_ns=t_att, r_i_m=r_i + v_i * 0.5, q_ib=q_ib)
    got = aid.lookup(t_att + 10_000_000)
    assert got.albedo_ratio == expected.albedo_ratio.tolist()
    assert got.usable == (~expected.sees_sunlit_earth).tolist() and got.sun_visible_fraction == 1.0
    calls = aid.predictions
    for k in range(20):  # frames read the cache: no prediction
        assert aid.lookup(t_att + k * 10_000_000) is got
    assert aid.predictions == calls
    # a newer attitude within albedo_update_period_s: no new prediction; after it: a new one
    aid.set_attitude(t_att + 400_000_000, check_attitude(q_ib))
    assert not aid.refresh() and aid.predictions == 1
    aid.set_attitude(t_att + 1_000_000_000, check_attitude(q_ib))
    assert aid.refresh() and aid.predictions == 2
    # the attitude and the cached prediction go stale after attitude_timeout_s (2 s)
    late = t_att + 3_100_000_000
    assert aid.lookup(t_att + 2_900_000_000).albedo_ratio is not None
    assert aid.lookup(late).albedo_ratio is None
    assert math.isnan(aid.lookup(late).sun_visible_fraction)
    # the fix goes stale after position_timeout_s (30 s)
    assert aid.lookup(STAMP_NS + 31_000_000_000).albedo_ratio is None
    assert math.isnan(aid.lookup(STAMP_NS + 31_000_000_000).sun_visible_fraction)


def test_aid_umbra_and_a_fix_below_the_surface() -> None:
    aid = _aid(AlbedoPredictor(CELLS, fallback_map()))
    r_i, q_ib = _state(sunlit=False)
    aid.set_fix(STAMP_NS, r_i, np.zeros(3))
    aid.set_attitude(STAMP_NS, check_attitude(q_ib))
    assert aid.refresh()
    night = aid.lookup(STAMP_NS + 1)
    assert night.sun_visible_fraction == 0.0 and not any(night.albedo_ratio)
    # a fix whose extrapolation to the attitude's stamp is inside the Earth: refused, forgotten
    aid.set_fix(STAMP_NS + 2_000_000_000, r_i, -r_i / np.linalg.norm(r_i) * 1e6)
    aid.set_attitude(STAMP_NS + 3_000_000_000, check_attitude(q_ib))
    with pytest.raises(InputError):
        aid.refresh()
    assert aid.fix is None and aid.lookup(STAMP_NS + 3_000_000_001).albedo_ratio is None


@pytest.mark.parametrize(
    'q',
    [
        (0.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, 1.01),
        (math.nan, 0.0, 0.0, 1.0),
        (math.inf, 0.0, 0.0, 1.0),
    ],
)
def test_bad_attitude_values(q: tuple[float, ...]) -> None:
    with pytest.raises(InputError) as err:
        check_attitude(q)
    assert err.value.reason == 'bad_value'


@pytest.mark.parametrize(
    ('r', 'v'),
    [
        ([EARTH_RADIUS_M, 0.0, 0.0], [0.0, 0.0, 0.0]),
        ([7e6, math.nan, 0.0], [0.0] * 3),
        ([7e6, 0.0, 0.0], [math.inf, 0.0, 0.0]),
    ],
)
def test_bad_fix_values(r: list[float], v: list[float]) -> None:
    with pytest.raises(InputError) as err:
        check_fix(r, v)
    assert err.value.reason == 'bad_value'


def test_aid_a_new_fix_alone_does_not_replace_a_fresh_prediction() -> None:
    aid = _aid(AlbedoPredictor(CELLS, fallback_map()))
    r_i, q_ib = _state(sunlit=True)
    aid.set_fix(STAMP_NS, r_i, np.zeros(3))
    aid.set_attitude(STAMP_NS, check_attitude(q_ib))
    assert aid.refresh(attitude_arrived=True) and aid.predictions == 1
    # a fix 1.5 s later: the prediction is still fresh, the next attitude brings the fix in
    aid.set_fix(STAMP_NS + 1_500_000_000, r_i, np.zeros(3))
    assert not aid.refresh(attitude_arrived=False) and aid.predictions == 1
    aid.set_attitude(STAMP_NS + 1_600_000_000, check_attitude(q_ib))
    assert aid.refresh(attitude_arrived=True) and aid.predictions == 2
    # the attitude stops: a fix past attitude_timeout_s of the prediction gives the geometry alone
    aid.set_fix(STAMP_NS + 4_000_000_000, r_i, np.zeros(3))
    assert aid.refresh(attitude_arrived=False) and aid.predictions == 2
    later = aid.lookup(STAMP_NS + 4_000_000_001)
    assert later.albedo_ratio is None and later.sun_visible_fraction == 1.0


@pytest.mark.parametrize('attitude_first', [True, False])
def test_aid_an_attitude_and_a_fix_of_one_stamp_in_either_order(attitude_first: bool) -> None:
    # the satellite has moved into the umbra: the prediction of that stamp uses the new fix,
    # whichever of the two inputs arrives first
    aid = _aid(AlbedoPredictor(CELLS, fallback_map()))
    day, q_ib = _state(sunlit=True)
    night, _ = _state(sunlit=False)
    aid.set_fix(STAMP_NS, day, np.zeros(3))
    aid.set_attitude(STAMP_NS, check_attitude(q_ib))
    assert aid.refresh(attitude_arrived=True) and aid.lookup(STAMP_NS).sun_visible_fraction == 1.0
    t = STAMP_NS + 1_100_000_000
    if attitude_first:
        aid.set_attitude(t, check_attitude(q_ib))
        aid.refresh(attitude_arrived=True)
        aid.set_fix(t, night, np.zeros(3))
        assert aid.refresh(attitude_arrived=False)
    else:
        aid.set_fix(t, night, np.zeros(3))
        assert not aid.refresh(attitude_arrived=False)
        aid.set_attitude(t, check_attitude(q_ib))
        assert aid.refresh(attitude_arrived=True)
    assert aid.lookup(t + 1).sun_visible_fraction == 0.0
    predictions = aid.predictions
    aid.set_attitude(t, check_attitude(q_ib))  # the same pair again: nothing new
    assert not aid.refresh(attitude_arrived=True) and aid.predictions == predictions


# --- the fitted albedo scale -----------------------------------------------------------------


def _scaled_albedo_truth(
    seed: int, factor: float
) -> tuple[truth.Truth, np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (truth, predicted ratios, voltages with ``factor`` × the predicted albedo, I_albedo).

    The truth's albedo is the prediction times a known factor: what a day brighter or darker
    than the map's climatological mean does to every cell that sees the Earth.
    """
    tr, ratio, _ = _albedo_truth(seed=seed, noise_v=0.005)
    i_alb = ratio * i_max_a(CELLS, tr.temp_c)
    return tr, ratio, tr.voltage_v + factor * i_alb * CELLS.sense_resistance_ohm, i_alb


def _rms_deg(b: object, tr: truth.Truth, m: np.ndarray) -> float:
    return float(np.sqrt(np.mean(_err_deg(b.sun_b[m], tr.sun_b[m]) ** 2)))


@pytest.mark.parametrize('factor', (0.6, 1.5))
def test_fitted_albedo_scale_recovers_the_truths_factor(factor: float) -> None:
    tr, ratio, v, i_alb = _scaled_albedo_truth(seed=21, factor=factor)
    kw = {'iterations': 6, 'max_excluded_cells': 6}
    fit = truth.estimator_config(P, cells=CELLS, albedo_scale_sigma=ALBEDO_SCALE_SIGMA, **kw)
    fixed = truth.estimator_config(P, cells=CELLS, **kw)
    got = estimate_batch(fit, voltage_v=v, temp_c=tr.temp_c, albedo_ratio=ratio)
    # the right albedo known (the truth's ratios), with and without the scale
    right_fit = estimate_batch(fit, voltage_v=v, temp_c=tr.temp_c, albedo_ratio=factor * ratio)
    right = estimate_batch(fixed, voltage_v=v, temp_c=tr.temp_c, albedo_ratio=factor * ratio)
    blind = estimate_batch(fixed, voltage_v=v, temp_c=tr.temp_c, albedo_ratio=ratio)
    assert got.valid.mean() >= 0.99 * right.valid.mean()
    # Independent bound: the CRLB of the scale (test/truth.py, numerical Jacobian of the
    # forward model, the prior's 1/σ_a² in the information). Under the prior the ML estimate
    # is shrunk towards 1 by var_a / σ_a² (the Bayesian posterior mean), so the expected mean
    # of â is the factor plus (1 − factor) times the mean shrink.
    cov = truth.crlb_direction_cov_rad2(
        CELLS,
        sun_b=tr.sun_b,
        temp_c=tr.temp_c,
        noise_v=0.005,
        min_current_a=fit.min_current_a,
        estimate_irradiance=True,
        albedo_current_a=i_alb,
        albedo_scale=factor,
        albedo_scale_sigma=ALBEDO_SCALE_SIGMA,
        full=True,
    )
    ok = got.valid & np.isfinite(cov[:, 3, 3])
    sd_a = np.sqrt(cov[ok, 3, 3])
    a_hat = got.albedo_scale[ok]
    expect = factor + (1.0 - factor) * np.mean(sd_a**2) / ALBEDO_SCALE_SIGMA**2
    # the mean: within a quarter of one frame's 1σ of the expectation. Not the mean's own
    # standard error (RMS(sd_a)/√N ≈ 0.001): a cell is used when its noisy current passes
    # min_current_a, which favours positive noise on the faint Earth-lit cells (seen: +0.006 at
    # 0.6, none on noise-free data, where the mean is the expectation to 0.0003)
    assert abs(np.mean(a_hat) - expect) < 0.25 * np.sqrt(np.mean(sd_a**2))
    # every frame: within 5σ of the factor but for the Gaussian tail and the χ²-trimmed frames
    assert np.mean(np.abs(a_hat - factor) < 5.0 * sd_a) > 0.995
    # the spread: the RMS of the normalised errors near 1 (sampling spread 1/√(2N) ≈ 1.6 %;
    # ±20 % allows the linearisation and the cells the χ² test drops). Unfitted, a 0.4–0.5
    # error against sd_a ≈ 0.04 would give ≈ 10.
    z = (a_hat - factor) / sd_a
    assert 0.8 < np.sqrt(np.mean(z**2)) < 1.2, np.sqrt(np.mean(z**2))
    # the sun error: as with the right albedo known and the same model, and within the CRLB's
    # cost of the extra parameter of the right albedo known without it (same noise draws: the
    # RMS are strongly correlated; 5 % is well outside their paired spread)
    both = got.valid & right.valid & right_fit.valid
    rms_got = _rms_deg(got, tr, both)
    assert rms_got <= 1.05 * _rms_deg(right_fit, tr, both)
    cov_known = truth.crlb_direction_cov_rad2(
        CELLS,
        sun_b=tr.sun_b[both],
        temp_c=tr.temp_c[both],
        noise_v=0.005,
        min_current_a=fit.min_current_a,
        estimate_irradiance=True,
        albedo_current_a=factor * i_alb[both],
    )
    cost = math.sqrt(np.mean(np.trace(cov[both, :2, :2], axis1=1, axis2=2))) / math.sqrt(
        np.mean(np.trace(cov_known, axis1=1, axis2=2))
    )
    assert rms_got <= 1.05 * cost * _rms_deg(right, tr, both), (rms_got, cost)
    # without the scale the factor's error biases the fit by degrees
    assert _rms_deg(blind, tr, blind.valid) > 2.0 * _rms_deg(right, tr, right.valid)


def test_sigma_accounts_for_the_albedo_scale() -> None:
    # Independent expectation: the CRLB with the scale as a parameter (test/truth.py). The
    # kernel's σ is the same bound at the estimate instead of the truth, from the cells the χ²
    # test kept: the median ratio within 3 % of 1 (the per-frame ratio scatters by the
    # estimate's ~1° offset; the median of 2000 frames does not).
    tr, ratio, v, i_alb = _scaled_albedo_truth(seed=22, factor=1.3)
    kw = {'iterations': 6, 'max_excluded_cells': 6}
    fit = truth.estimator_config(P, cells=CELLS, albedo_scale_sigma=ALBEDO_SCALE_SIGMA, **kw)
    fixed = truth.estimator_config(P, cells=CELLS, **kw)
    got = estimate_batch(fit, voltage_v=v, temp_c=tr.temp_c, albedo_ratio=ratio)
    known = estimate_batch(fixed, voltage_v=v, temp_c=tr.temp_c, albedo_ratio=1.3 * ratio)
    args = {
        'sun_b': tr.sun_b,
        'temp_c': tr.temp_c,
        'noise_v': 0.005,
        'min_current_a': fit.min_current_a,
        'estimate_irradiance': True,
        'albedo_current_a': i_alb,
        'albedo_scale': 1.3,
    }
    bound = truth.crlb_rms_rad(
        truth.crlb_direction_cov_rad2(CELLS, albedo_scale_sigma=ALBEDO_SCALE_SIGMA, **args)
    )
    bound_known = truth.crlb_rms_rad(truth.crlb_direction_cov_rad2(CELLS, **args))
    ok = got.valid & known.valid & np.isfinite(bound)
    assert 0.97 < np.median(got.sigma_rad[ok] / bound[ok]) < 1.03
    # and the error itself attains it (sampling spread of an RMS over 2000 frames ≈ 1.6 %)
    err = truth.angular_error_rad(got.sun_b[ok], tr.sun_b[ok])
    assert np.sqrt(np.mean(err**2)) < 1.05 * np.sqrt(np.mean(bound[ok] ** 2))
    # one parameter more: never less uncertain than with the albedo known (the bound says the
    # same), by the bound's ratio
    gain = np.median(got.sigma_rad[ok] / known.sigma_rad[ok])
    assert 1.0 <= gain < 1.03 * np.median(bound[ok] / bound_known[ok]), gain


def test_no_or_faint_albedo_leaves_the_fit_as_without_the_scale() -> None:
    # The scale is fitted only where the predicted albedo carries at least the prior's
    # information on it: with none, or with one far below the noise, the results are those of
    # the model without the scale bit for bit, and the reported scale is 1.
    tr = truth.make_truth(CELLS, n=400, seed=23, noise_v=0.005)
    fit = truth.estimator_config(P, cells=CELLS, albedo_scale_sigma=ALBEDO_SCALE_SIGMA)
    fixed = truth.estimator_config(P, cells=CELLS)
    faint = np.full_like(tr.voltage_v, 1e-4)  # 17 µA per cell against 2.5 mA noise
    for alb in (None, faint):
        a = estimate_batch(fit, voltage_v=tr.voltage_v, temp_c=tr.temp_c, albedo_ratio=alb)
        b = estimate_batch(fixed, voltage_v=tr.voltage_v, temp_c=tr.temp_c, albedo_ratio=alb)
        for name in ('reason', 'sun_b', 'sigma_rad', 'sigma_post_rad', 'irradiance_scale'):
            assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
        assert np.all(a.albedo_scale[a.valid] == 1.0)
    one = estimate(fit, voltage_v=tr.voltage_v[0], temp_c=tr.temp_c[0])
    assert one.albedo_scale == 1.0 or not one.valid


def test_fitted_scale_batch_and_per_frame_agree() -> None:
    tr, ratio, v, _ = _scaled_albedo_truth(seed=24, factor=0.7)
    fit = truth.estimator_config(P, cells=CELLS, albedo_scale_sigma=ALBEDO_SCALE_SIGMA)
    batch = estimate_batch(
        fit, voltage_v=v[:200], temp_c=tr.temp_c[:200], albedo_ratio=ratio[:200]
    )
    for i in range(200):
        one = estimate_values(
            fit,
            voltage_v=v[i].tolist(),
            temp_c=tr.temp_c[i].tolist(),
            albedo_ratio=ratio[i].tolist(),
        )
        assert (one.reason == OK) == bool(batch.valid[i])
        if one.reason == OK:
            assert one.sun_b == tuple(batch.sun_b[i])
            assert one.albedo_scale == batch.albedo_scale[i]
            assert one.sigma_rad == batch.sigma_rad[i]
