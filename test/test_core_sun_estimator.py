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
Sun-vector estimator (paper §2.3, eqs. 7–10, and the ML estimator) from seeded truth data.

Every sample comes from :mod:`truth`: uniform random sun directions, per-cell temperatures
uniform in −25…60 °C, currents from the core cell model (eq. 6) with the shipped
``config/qsat.yaml`` parameters, Gaussian voltage noise. Accuracy is checked against
closed-form expectations (exactness on ideal data, an independent least-squares solve,
a perturbation bound) and against the Cramér–Rao bound computed in :mod:`truth` from a
finite-difference Jacobian, not from the estimator's code.

Statistical tolerances. The RMS error over N Monte Carlo samples is itself a random
variable: for one Gaussian component its relative standard deviation is ≈ 1/√(2N)
(var(x²) = 2σ⁴); for the 2-D angular error it is smaller (≈ 1/(2√N)) and the spread of
σ over directions adds a little. With N = 4000 that is ≈ 1.1 %, so a 10 % band is ~9
standard errors wide: a real bias of a few per cent would show, chance never will. Each
such test also checks the sample's own standard error so that the rationale holds.
"""

from __future__ import annotations

from itertools import combinations
import math

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sun.estimator import (
    BLOCK_ROWS,
    estimate,
    estimate_batch,
    EstimatorConfig,
    METHODS,
    REASONS,
    SunEstimateBatch,
)
import numpy as np
import pytest
import truth

P = truth.driver_parameters()
CELLS = truth.cell_params(P)
NORMALS = CELLS.normals_b
N_CELLS = CELLS.n_cells
SIGMA_V = 0.005  # Table 2: 5 mV voltage sampling error
MC_N = 4000  # Monte Carlo directions for the statistical tests (≥ 2000)
DEG = math.pi / 180.0
CODE = {name: i for i, name in enumerate(REASONS)}


def cfg(*, cells: object = None, **overrides: object) -> EstimatorConfig:
    """
    Return the shipped estimator configuration with ``overrides``.

    (``cells`` defaults to the shipped ones).
    """
    return truth.estimator_config(P, cells=CELLS if cells is None else cells, **overrides)


def run(config: EstimatorConfig, tr: truth.Truth, **kw: object) -> SunEstimateBatch:
    return estimate_batch(config, voltage_v=tr.voltage_v, temp_c=tr.temp_c, **kw)


def err_deg(res: SunEstimateBatch, tr: truth.Truth) -> np.ndarray:
    return truth.angular_error_rad(res.sun_b, tr.sun_b) / DEG


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def rms_rel_stderr(x: np.ndarray) -> float:
    """Relative standard error of an RMS estimate: std(x²) / (2 mean(x²) √N) (delta method)."""
    x2 = np.square(x)
    return float(np.std(x2) / (2.0 * np.mean(x2) * math.sqrt(x2.size)))


def assert_clean(res: SunEstimateBatch) -> None:
    """Invariants of every batch result: unit vectors where valid, NaN and a reason elsewhere."""
    v = res.valid
    assert v.dtype == np.bool_
    norms = np.linalg.norm(res.sun_b[v], axis=1)
    assert np.all(np.abs(norms - 1.0) < 1e-12)
    assert np.all(np.isfinite(res.sun_b[v])) and np.all(np.isfinite(res.sigma_rad[v]))
    assert np.all(res.reason[v] == CODE['ok'])
    assert np.all(np.isnan(res.sun_b[~v]))
    assert np.all(np.isnan(res.sigma_rad[~v])) and np.all(np.isnan(res.residual_a[~v]))
    assert np.all(res.reason[~v] != CODE['ok'])
    assert not np.any(res.used[~v]) and np.all(res.cells_used[~v] == 0)


@pytest.fixture(scope='module')
def ideal() -> truth.Truth:
    return truth.make_truth(CELLS, n=5000, seed=101, noise_v=0.0)


@pytest.fixture(scope='module')
def noisy() -> truth.Truth:
    return truth.make_truth(CELLS, n=MC_N, seed=202, noise_v=SIGMA_V)


# --- ideal data ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ('method', 'weighting', 'scale'),
    [
        ('ml', 'binary', True),
        ('ml', 'binary', False),
        ('eq8', 'binary', False),
        ('eq8', 'sin2', False),
    ],
)
def test_ideal_data_is_exact(ideal: truth.Truth, method: str, weighting: str, scale: bool) -> None:
    # ML fits the exact eq.-6 model, eq. 8 inverts it exactly (Kelly branch included):
    # on noise-free data both must return the true vector to rounding (observed ~1e-13°).
    res = run(cfg(method=method, weighting=weighting, estimate_irradiance=scale), ideal)
    assert res.valid.all()
    assert_clean(res)
    assert err_deg(res, ideal).max() < 1e-6


def test_eq10_noise_free_bias_is_the_kelly_term(ideal: truth.Truth) -> None:
    # eq. 10 takes x_i = I_i / I_max(T_i) as cos θ_i; above θ_th the Kelly term makes
    # x_i = cos θ_i − δ_i, δ_i = a (θ_i − θ_th) / I_max(T_i) (≤ 3.2 % of full scale at
    # θ_d = 75°, T = 60 °C), so eq. 10 is biased by design even on ideal data.
    config = cfg(method='eq10')
    res = run(config, ideal)
    assert res.valid.all()
    assert_clean(res)
    e = err_deg(res, ideal)
    # (1) The bias is entirely the Kelly term: with a = 0 eq. 10 is exact.
    no_kelly = truth.cell_params(P, kelly_a_a_per_rad=0.0)
    tr0 = truth.make_truth(no_kelly, n=2000, seed=103, noise_v=0.0)
    res0 = estimate_batch(
        cfg(method='eq10', cells=no_kelly), voltage_v=tr0.voltage_v, temp_c=tr0.temp_c
    )
    assert res0.valid.all() and (truth.angular_error_rad(res0.sun_b, tr0.sun_b) / DEG).max() < 1e-6
    # (2) Perturbation bound per sample: s_raw = s + A_u⁺ δ_u, so the angle is at most
    #     arcsin(‖δ_u‖ / σ_min(A_u)) (σ_min: smallest singular value of the used normals).
    cos_true = ideal.sun_b @ NORMALS.T
    delta = cos_true - ideal.current_a / (
        CELLS.i_max_t0_a - CELLS.temp_coeff_a_per_c * (ideal.temp_c - CELLS.t0_c)
    )
    bound = np.empty(len(e))
    for i in range(len(e)):
        u = res.used[i]
        smin = np.linalg.svd(NORMALS[u], compute_uv=False)[-1]
        bound[i] = math.asin(min(1.0, np.linalg.norm(delta[i, u]) / smin)) / DEG
    assert np.all(e <= bound + 1e-9)
    # (3) Figures: the bias is bounded well below the Fig.-6 noise error (observed max
    #     ≈ 1.5°, mean ≈ 0.63° with this layout; 2° / 0.8° leave margin, not a tuning).
    assert e.max() < 2.0 and e.mean() < 0.8


def test_eq10_equals_an_independent_weighted_least_squares(ideal: truth.Truth) -> None:
    # eq. 10 as (AᵀWA)⁻¹AᵀW x with W binary (eq. 9) == numpy lstsq on the used rows;
    # sin² weights == lstsq on rows scaled by √w. 1e-12: two solvers, well-conditioned 3x3.
    tr = truth.make_truth(CELLS, n=300, seed=104, noise_v=SIGMA_V)
    imax = CELLS.i_max_t0_a - CELLS.temp_coeff_a_per_c * (tr.temp_c - CELLS.t0_c)
    x = np.maximum(
        tr.voltage_v / CELLS.sense_resistance_ohm / imax, 0.0
    )  # eq. 10 uses I / I_max as is
    for weighting in ('binary', 'sin2'):
        res = run(cfg(method='eq10', weighting=weighting), tr)
        assert res.valid.all()
        for i in range(len(tr.sun_b)):
            u = res.used[i]
            # the used set itself: lit (≥ min_current_a) and x ≥ cos θ_d
            lit = (tr.voltage_v[i] / CELLS.sense_resistance_ohm >= P['min_current_a']) & (
                x[i] >= math.cos(math.radians(75.0))
            )
            assert np.array_equal(u, lit)
            w = np.ones(u.sum()) if weighting == 'binary' else np.maximum(1.0 - x[i, u] ** 2, 0.0)
            sw = np.sqrt(w)
            s = np.linalg.lstsq(NORMALS[u] * sw[:, None], x[i, u] * sw, rcond=None)[0]
            np.testing.assert_allclose(res.sun_b[i], s / np.linalg.norm(s), rtol=0, atol=1e-12)


# --- noise: Cramér–Rao bound, Fig. 6, reported uncertainty -------------------------------


def test_crlb_of_truth_module_against_closed_form() -> None:
    # Self-check of the finite-difference CRLB in truth.py. With a = 0 and T = T0 the
    # model is I_i = I_max n_i·s on lit cells, so for known scale the Fisher matrix of the
    # tangent angles is (I_max / σ_I)² Σ_i (n_i·u)(n_i·v) — its trace-inverse is basis
    # independent. With the scale: the 3x3 matrix adds ∂I/∂log k = I_i. 1e-8 relative:
    # central differences of a (locally) quadratic model, h = 1e-6.
    cells = truth.cell_params(P, kelly_a_a_per_rad=0.0)
    rng = np.random.default_rng(81)
    s = truth.random_unit_vectors(rng, 200)
    t = np.full((200, N_CELLS), CELLS.t0_c)
    sigma_i = SIGMA_V / CELLS.sense_resistance_ohm[0]
    imax = CELLS.i_max_t0_a[0]
    for scale in (False, True):
        cov = truth.crlb_direction_cov_rad2(
            cells,
            sun_b=s,
            temp_c=t,
            noise_v=SIGMA_V,
            min_current_a=0.0125,
            estimate_irradiance=scale,
        )
        for i in range(len(s)):
            c = NORMALS @ s[i]
            lit = imax * c >= 0.0125
            # any orthonormal tangent basis (SVD null space of s)
            basis = np.linalg.svd(s[i][None, :])[2][1:]
            cols = [imax * (NORMALS[lit] @ basis[0]), imax * (NORMALS[lit] @ basis[1])]
            if scale:
                cols.append(imax * c[lit])
            j = np.stack(cols, axis=1) / sigma_i
            want = np.trace(np.linalg.inv(j.T @ j)[:2, :2])
            assert np.trace(cov[i]) == pytest.approx(want, rel=1e-8)


@pytest.mark.parametrize('scale', [True, False])
def test_ml_rms_within_10pct_of_crlb(scale: bool) -> None:
    tr = truth.make_truth(CELLS, n=MC_N, seed=205 + scale, noise_v=SIGMA_V)
    config = cfg(method='ml', estimate_irradiance=scale)
    res = run(config, tr)
    assert res.valid.all()
    assert_clean(res)
    e = truth.angular_error_rad(res.sun_b, tr.sun_b)
    cov = truth.crlb_direction_cov_rad2(
        CELLS,
        sun_b=tr.sun_b,
        temp_c=tr.temp_c,
        noise_v=SIGMA_V,
        min_current_a=config.min_current_a,
        estimate_irradiance=scale,
    )
    crlb = math.sqrt(np.mean(np.trace(cov, axis1=1, axis2=2)))
    ratio = rms(e) / crlb
    # Module docstring: 10 % ≈ 9 standard errors of an RMS over 4000 samples.
    assert 3.0 * rms_rel_stderr(e) < 0.10
    assert (
        abs(ratio - 1.0) <= 0.10
    ), f'ML RMS {rms(e) / DEG:.4f}° vs CRLB {crlb / DEG:.4f}° (ratio {ratio:.4f})'
    # the irradiance nuisance parameter costs information: its bound is not below the 2-parameter
    # one
    if scale:
        cov2 = truth.crlb_direction_cov_rad2(
            CELLS,
            sun_b=tr.sun_b,
            temp_c=tr.temp_c,
            noise_v=SIGMA_V,
            min_current_a=config.min_current_a,
            estimate_irradiance=False,
        )
        assert np.all(
            np.trace(cov, axis1=1, axis2=2) >= np.trace(cov2, axis1=1, axis2=2) * (1 - 1e-9)
        )


def test_eq10_binary_mean_error_matches_fig6(noisy: truth.Truth) -> None:
    # Paper, Fig. 6 / Table 2: eq. 10 at 5 mV gives an average error of about 1.04°. Ours
    # uses our layout (Thomson, the paper's is not published) and our Kelly slope a, so the
    # figure is reproduced to the model's precision, not exactly: [0.85°, 1.25°] is ±20 %
    # around 1.04° (measured ≈ 1.05°). The statistical error of a mean over 4000 samples
    # (std ≈ 0.6° / √4000 ≈ 0.01°) is negligible next to that band.
    res = run(cfg(method='eq10', weighting='binary'), noisy)
    assert res.valid.all()
    e = err_deg(res, noisy)
    assert 3.0 * np.std(e) / math.sqrt(e.size) < 0.05
    assert 0.85 <= e.mean() <= 1.25, f'eq10 mean error {e.mean():.4f}°'


@pytest.mark.parametrize('method', ['ml', 'eq8'])
def test_reported_sigma_matches_actual_error(noisy: truth.Truth, method: str) -> None:
    # sigma_rad is the √trace of the estimator's own covariance; for unbiased estimators
    # (ML, eq. 8 — exact on ideal data) √mean(σ²) must equal the observed RMS error.
    # Tolerance 10 %: same statistical rationale as the CRLB test (~1 % standard error).
    res = run(cfg(method=method), noisy)
    assert res.valid.all()
    e = truth.angular_error_rad(res.sun_b, noisy.sun_b)
    predicted = rms(res.sigma_rad)
    assert 3.0 * rms_rel_stderr(e) < 0.10
    assert (
        abs(rms(e) / predicted - 1.0) <= 0.10
    ), f'{method}: RMS {rms(e) / DEG:.4f}° vs sigma {predicted / DEG:.4f}°'


@pytest.mark.parametrize('method', METHODS)
def test_no_clean_frame_is_5_sigma_off(noisy: truth.Truth, method: str) -> None:
    # The reported σ is honest sample by sample, not only on average: with a 2-D Gaussian
    # error P(e > 5σ) = e^-25, so none of 4000 clean frames may miss by more (eq. 10:
    # plus its 2° Kelly-bias bound, which σ does not contain).
    res = run(cfg(method=method), noisy)
    e = truth.angular_error_rad(res.sun_b, noisy.sun_b)
    assert not np.any(e > 5.0 * res.sigma_rad + (2.0 * DEG if method == 'eq10' else 0.0))


@pytest.mark.parametrize('method', ['eq10', 'eq8'])
def test_linear_sigma_equals_a_finite_difference_propagation(method: str) -> None:
    # σ of eqs. 8/10 is the first-order propagation of the current noise σ_I through
    # s = normalise((AᵀWA)⁻¹AᵀW c(I)). Independent of the estimator's algebra: the
    # Jacobian ∂s/∂V_i by central differences of the returned unit vector itself (the
    # same used cells on both sides), σ² = Σ_i σ_V² |∂s/∂V_i|² (s is unit, so ∂s/∂V is
    # tangent). Binary weights only: sin² weights depend on c, which the propagation (as
    # the paper's weighted least squares) treats as fixed. Eq. 8: frames with a cell at
    # I ≥ I_max(T) are skipped, where the inversion clips θ to 0 and is locally flat (the
    # propagation keeps 1/I_max there). h = 1e-7 V: truncation ~h² ≈ 1e-14, rounding
    # ~ε/h ≈ 1e-9 relative; 1e-5 leaves margin.
    config = cfg(method=method, weighting='binary')
    tr = truth.make_truth(CELLS, n=150, seed=107, noise_v=SIGMA_V)
    imax = CELLS.i_max_t0_a - CELLS.temp_coeff_a_per_c * (tr.temp_c - CELLS.t0_c)
    saturated = tr.voltage_v / CELLS.sense_resistance_ohm >= imax
    h = 1e-7
    checked = 0
    for i in range(len(tr.sun_b)):
        v, t = tr.voltage_v[i], tr.temp_c[i]
        base = estimate_batch(config, voltage_v=v[None], temp_c=t[None])
        if not base.valid[0] or (method == 'eq8' and np.any(saturated[i] & base.used[0])):
            continue
        rows_p, rows_m = np.tile(v, (N_CELLS, 1)), np.tile(v, (N_CELLS, 1))
        rows_p[np.arange(N_CELLS), np.arange(N_CELLS)] += h
        rows_m[np.arange(N_CELLS), np.arange(N_CELLS)] -= h
        tt = np.tile(t, (N_CELLS, 1))
        plus = estimate_batch(config, voltage_v=rows_p, temp_c=tt)
        minus = estimate_batch(config, voltage_v=rows_m, temp_c=tt)
        if not (
            plus.valid.all()
            and minus.valid.all()
            and np.all(plus.used == base.used)
            and np.all(minus.used == base.used)
        ):
            continue  # a cell at a threshold: the used set changes under the perturbation
        jac = (plus.sun_b - minus.sun_b) / (2.0 * h)  # (cell, xyz)
        sigma = SIGMA_V * math.sqrt(float(np.sum(jac * jac)))
        assert base.sigma_rad[0] == pytest.approx(sigma, rel=1e-5), i
        checked += 1
    assert checked >= 100


def test_ml_residual_matches_noise_level(noisy: truth.Truth) -> None:
    # The post-fit RMS residual over n used cells with p = 3 fitted parameters has
    # E[n · r²] = (n − p) σ_I² (σ_I = 5 mV / 2 Ω = 2.5 mA). Mean over 4000 samples: the
    # ratio's standard error is ≈ √(2 / (4000 · 5)) ≈ 1 %; 5 % tolerance.
    res = run(cfg(method='ml'), noisy)
    n = res.cells_used
    sigma_i = SIGMA_V / CELLS.sense_resistance_ohm[0]
    assert np.mean(res.residual_a**2 * n / (n - 3)) / sigma_i**2 == pytest.approx(1.0, abs=0.05)


def test_quality_fields_on_ideal_data(ideal: truth.Truth) -> None:
    res = run(cfg(method='ml'), ideal)
    lit = ideal.current_a >= P['min_current_a']
    assert np.array_equal(res.used, lit)  # ML uses every lit cell
    assert np.array_equal(res.cells_used, lit.sum(axis=1))
    assert np.nanmax(res.residual_a) < 1e-12  # amperes: rounding only
    np.testing.assert_allclose(res.irradiance_scale, 1.0, rtol=0, atol=1e-9)


# --- 0/1/2/3 lit cells, geometry, eclipse ---------------------------------------------------


def _triangle_directions() -> list[tuple[tuple[int, int, int], np.ndarray]]:
    """
    Directions at the centroid of well-spread cell triples whose normals are all within 55° of it.

    Well spread: λ_min/λ_max of the triple's scatter matrix ≥ 0.1, five times the
    estimator's ``min_conditioning`` (thin triangles such as cells 0, 3, 13 are
    rightly rejected as degenerate).
    """
    out = []
    for tri in combinations(range(N_CELLS), 3):
        n = NORMALS[list(tri)]
        s = n.sum(axis=0)
        s /= np.linalg.norm(s)
        eig = np.linalg.eigvalsh(n.T @ n)
        if np.all(n @ s > math.cos(math.radians(55.0))) and eig[0] / eig[-1] >= 0.1:
            out.append((tri, s))
    return out


@pytest.mark.parametrize('method', METHODS)
def test_lit_cell_counts(method: str) -> None:
    # Exactly k cells lit (the others read 0 V, as if shadowed). 0 → eclipse,
    # 1–2 → too_few_cells; 3 well-spread cells below θ_th → valid and exact for every
    # method (below θ_th eq. 6 is the plain cosine law, so eq. 10 is exact too).
    config = cfg(method=method)
    tris = _triangle_directions()
    assert len(tris) >= 10
    for tri, s in tris:
        tr = truth.make_truth(CELLS, n=1, seed=1, noise_v=0.0, sun_b=s[None], temp_c=10.0)
        for k, expected in ((0, 'eclipse'), (1, 'too_few_cells'), (2, 'too_few_cells'), (3, 'ok')):
            v = np.zeros(N_CELLS)
            v[list(tri[:k])] = tr.voltage_v[0, list(tri[:k])]
            r = estimate(config, voltage_v=v, temp_c=tr.temp_c[0])
            assert r.reason == expected, (tri, k)
            assert r.valid == (expected == 'ok')
            if r.valid:
                assert r.sun_b is not None and r.cells_used == 3
                assert truth.angular_error_rad(r.sun_b, s) / DEG < 1e-6
                assert abs(np.linalg.norm(r.sun_b) - 1.0) < 1e-12
            else:
                assert r.sun_b is None and math.isnan(r.sigma_rad)


def _ring_layout(tilt_deg: float) -> np.ndarray:
    """10 normals on the equator (alternately tilted ±tilt out of it) + 3 up + 3 down."""
    az = np.radians(np.arange(10) * 36.0)
    el = np.radians(tilt_deg) * np.where(np.arange(10) % 2 == 0, 1.0, -1.0)
    ring = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    az2 = np.radians(np.arange(3) * 120.0 + 60.0)
    up = np.stack([0.5 * np.cos(az2), 0.5 * np.sin(az2), np.full(3, math.sqrt(0.75))], axis=1)
    return np.vstack([ring, up, up * np.array([1.0, 1.0, -1.0])])


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize(
    ('tilt_deg', 'expected'),
    [
        (0.0, 'degenerate_geometry'),  # exactly coplanar
        (1.0, 'degenerate_geometry'),  # near-coplanar: λ_min/λ_max ≈ 6e-4
        (3.0, 'degenerate_geometry'),  # λ_min/λ_max ≈ 5e-3
        (20.0, 'ok'),  # same five cells, well spread: λ_min/λ_max ≈ 0.26
    ],
)
def test_coplanar_cells_rejected_by_conditioning(
    method: str, tilt_deg: float, expected: str
) -> None:
    # Five lit cells — more than the 3 the count test asks for — whose normals lie on
    # (or within a few degrees of) one great circle: the conditioning test must reject them.
    cells = truth.cell_params(P, normals_b=_ring_layout(tilt_deg))
    config = cfg(method=method, cells=cells)
    s = np.array([math.cos(10 * DEG), 0.0, math.sin(10 * DEG)])
    tr = truth.make_truth(cells, n=1, seed=2, noise_v=0.0, sun_b=s[None], temp_c=25.0)
    v = tr.voltage_v[0].copy()
    v[10:] = 0.0  # only ring cells lit
    lit = np.flatnonzero(v / 2.0 >= P['min_current_a'])
    assert lit.tolist() == [0, 1, 2, 8, 9]
    # independent conditioning of the lit normals' scatter matrix
    eig = np.linalg.eigvalsh(cells.normals_b[lit].T @ cells.normals_b[lit])
    assert (eig[0] / eig[-1] < config.min_conditioning) == (expected != 'ok')
    r = estimate(config, voltage_v=v, temp_c=tr.temp_c[0])
    assert r.reason == expected
    if r.valid:
        assert r.sun_b is not None
        tol = 1e-6 if method != 'eq10' else 3.0  # eq. 10: Kelly bias (cells at up to ~80°)
        assert truth.angular_error_rad(r.sun_b, s) / DEG < tol
    else:
        assert r.sun_b is None


@pytest.mark.parametrize('method', METHODS)
def test_eclipse(method: str) -> None:
    config = cfg(method=method)
    rng = np.random.default_rng(9)
    n = 200
    cases = {
        'zeros': np.zeros((n, N_CELLS)),
        # 1 mV noise: |I| ≤ 5σ = 2.5 mA, below min_current_a = 12.5 mA
        'noise': 0.001 * rng.normal(size=(n, N_CELLS)),
        # uniform diffuse light just below the threshold (24 mV = 12 mA per cell)
        'dim': np.full((n, N_CELLS), 0.024),
    }
    for name, v in cases.items():
        res = estimate_batch(config, voltage_v=v, temp_c=np.full_like(v, 20.0))
        assert not res.valid.any(), name
        assert np.all(res.reason == CODE['eclipse']), name
        assert_clean(res)
    r = estimate(config, voltage_v=np.zeros(N_CELLS), temp_c=np.full(N_CELLS, 20.0))
    assert (r.valid, r.reason, r.sun_b) == (False, 'eclipse', None)


# --- failed, masked and non-finite cells ------------------------------------------------------


def _near_cell_directions(c: int, n: int, seed: int) -> np.ndarray:
    """``n`` random directions within 30° of cell ``c``'s normal."""
    rng = np.random.default_rng(seed)
    out = np.empty((0, 3))
    while len(out) < n:
        v = truth.random_unit_vectors(rng, 20 * n)
        out = np.vstack([out, v[v @ NORMALS[c] > math.cos(30 * DEG)]])
    return out[:n]


@pytest.mark.parametrize('n_failed', [1, 2, 3])
def test_failed_cells_near_the_sun(n_failed: int) -> None:
    # For each cell c, disable c and its nearest neighbours (the cells that see the sun
    # best) and look at directions within 30° of c. The 16-cell layout keeps ≥ 3
    # well-spread lit cells there, so ML must stay valid and exact on ideal data, and at
    # 5 mV stay within 10 % of the CRLB of the remaining cells (2400 samples: ≈ 1.4 %
    # standard error). No method may ever return a NaN or non-unit vector.
    #   "Geometry allows" is decided independently of the estimator: ≥ 3 enabled cells with
    # true current ≥ min_current_a whose scatter matrix has λ_min/λ_max ≥ min_conditioning.
    #   The threshold here is the no-albedo one, 12.5 mA (5σ of the current noise): with the
    # shipped albedo threshold (45 mA ≈ the paper's 75° cut) fewer cells remain near the
    # sun and 2–3 failed neighbours leave a solution in only ~90 % / ~70 % of these
    # directions — a property of the layout (≥ 4 cells within 75°), not of the estimator.
    low = 0.0125
    errs, bounds, n_valid, n_total, n_allowed = [], [], 0, 0, 0
    for c in range(N_CELLS):
        enabled = np.ones(N_CELLS, dtype=bool)
        enabled[np.argsort(-(NORMALS @ NORMALS[c]))[:n_failed]] = False
        dirs = _near_cell_directions(c, 150, seed=300 + c)
        ideal = truth.make_truth(CELLS, n=0, seed=c, noise_v=0.0, sun_b=dirs)
        usable = (ideal.current_a >= low) & enabled
        scatter = np.einsum('ni,ij,ik->njk', usable.astype(float), NORMALS, NORMALS)
        eig = np.linalg.eigvalsh(scatter)
        allows = (usable.sum(axis=1) >= 3) & (eig[:, 0] >= P['min_conditioning'] * eig[:, -1])
        n_allowed += int(allows.sum())
        noisy = truth.make_truth(CELLS, n=0, seed=c, noise_v=SIGMA_V, sun_b=dirs)
        for method in METHODS:
            for tr in (ideal, noisy):
                res = run(cfg(method=method, enabled=enabled, min_current_a=low), tr)
                assert_clean(res)
                assert not np.any(res.used[:, ~enabled])
                bad = res.reason[~res.valid]
                assert np.all(np.isin(bad, [CODE['too_few_cells'], CODE['degenerate_geometry']]))
        config = cfg(method='ml', enabled=enabled, min_current_a=low)
        res = run(config, ideal)
        assert np.array_equal(res.valid, allows), (c, n_failed)
        assert err_deg(res, ideal)[res.valid].max() < 1e-6
        eq8 = run(cfg(method='eq8', enabled=enabled, min_current_a=low), ideal)
        assert err_deg(eq8, ideal)[eq8.valid].max(initial=0.0) < 1e-6
        res = run(config, noisy)
        n_valid += int(res.valid.sum())
        n_total += len(dirs)
        errs.append(truth.angular_error_rad(res.sun_b, noisy.sun_b)[res.valid])
        cov = truth.crlb_direction_cov_rad2(
            CELLS,
            sun_b=noisy.sun_b,
            temp_c=noisy.temp_c,
            noise_v=SIGMA_V,
            min_current_a=config.min_current_a,
            estimate_irradiance=True,
            enabled=enabled,
        )
        bounds.append(np.trace(cov, axis1=1, axis2=2)[res.valid])
    # the layout allows almost every case; noise can in addition drop a marginal (≈ 83°)
    # cell below min_current_a, giving a rare too_few/degenerate
    assert n_allowed >= 0.99 * n_total
    assert n_valid >= 0.99 * n_total
    e = np.concatenate(errs)
    ratio = rms(e) / math.sqrt(np.mean(np.concatenate(bounds)))
    assert abs(ratio - 1.0) <= 0.10, ratio


@pytest.mark.parametrize('method', METHODS)
def test_unusable_mask_behaves_like_disabled(noisy: truth.Truth, method: str) -> None:
    # Same arithmetic path (both clear the cell from `ok`): results must be identical.
    off = [0, 6, 7, 13]
    enabled = np.ones(N_CELLS, dtype=bool)
    enabled[off] = False
    usable = np.broadcast_to(enabled, noisy.voltage_v.shape)
    a = run(cfg(method=method, enabled=enabled), noisy)
    b = run(cfg(method=method), noisy, usable=usable)
    for field in ('valid', 'reason', 'used', 'cells_used'):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    for field in ('sun_b', 'residual_a', 'sigma_rad', 'irradiance_scale'):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.any(a.used[:, off])


@pytest.mark.parametrize('method', METHODS)
def test_nonfinite_inputs_never_give_nan_output(method: str) -> None:
    config = cfg(method=method)
    tr = truth.make_truth(CELLS, n=400, seed=41, noise_v=0.0)
    v, t = tr.voltage_v.copy(), tr.temp_c.copy()
    rng = np.random.default_rng(42)
    kind = np.arange(400) % 8
    rows = np.arange(400)
    one = rng.integers(0, N_CELLS, size=400)
    v[kind == 1, one[kind == 1]] = np.nan
    t[kind == 2, one[kind == 2]] = np.nan
    v[kind == 3, one[kind == 3]] = np.inf
    v[kind == 4, one[kind == 4]] = -np.inf
    t[kind == 5, one[kind == 5]] = np.inf
    v[kind == 6] = np.nan
    t[kind == 7] = np.nan
    res = estimate_batch(config, voltage_v=v, temp_c=t)
    assert_clean(res)
    # all readings (or all temperatures) non-finite: nothing usable at all — reported as
    # no_usable_cells (distinct from a real eclipse, where readings are fine but dark)
    assert np.all(res.reason[kind >= 6] == CODE['no_usable_cells'])
    # one bad channel: the cell is left out, the others still give a valid vector
    single = (kind >= 1) & (kind <= 5)
    assert not np.any(res.used[rows[single], one[single]])
    assert res.valid[kind <= 5].all()
    if method != 'eq10':  # eq. 10 is Kelly-biased by design (see above)
        assert err_deg(res, tr)[kind <= 5].max() < 1e-6
    # the per-sample path too
    for i in np.flatnonzero(kind >= 1)[:60]:
        r = estimate(config, voltage_v=v[i], temp_c=t[i])
        assert (r.valid, r.reason) == (bool(res.valid[i]), REASONS[res.reason[i]])
        assert r.sun_b is None or np.all(np.isfinite(r.sun_b))


@pytest.mark.parametrize('method', METHODS)
def test_nothing_usable(method: str) -> None:
    # Every cell disabled, or every reading masked by the screening: no_usable_cells.
    tr = truth.make_truth(CELLS, n=20, seed=43, noise_v=SIGMA_V)
    off = run(cfg(method=method, enabled=np.zeros(N_CELLS, dtype=bool)), tr)
    masked = run(cfg(method=method), tr, usable=np.zeros(tr.voltage_v.shape, dtype=bool))
    for res in (off, masked):
        assert_clean(res)
        assert np.all(res.reason == CODE['no_usable_cells'])
    r = estimate(
        cfg(method=method),
        voltage_v=tr.voltage_v[0],
        temp_c=tr.temp_c[0],
        usable=np.zeros(N_CELLS, dtype=bool),
    )
    assert (r.valid, r.reason, r.sun_b) == (False, 'no_usable_cells', None)


def test_impossible_single_reading_never_gives_a_wrong_valid_vector() -> None:
    # One channel per frame replaced by 0.45 V (225 mA): above R_p · I_max(T) · 1.1 for
    # every temperature in −25…60 °C (≤ 0.43 V), i.e. more than any cell can produce even at
    # perihelion with margin, yet below the 0.5 V constant-current limit of the screening.
    # Pipeline as in the driver: screen_cells → usable mask → estimate. Every frame must
    # be either rejected or within 5σ of the truth (for an honest σ a 5σ miss has
    # probability e^-25 per sample; eq. 10 gets its 2° Kelly-bias bound on top). On clean
    # 5 mV data no frame of any method misses that (test_no_clean_frame_is_5_sigma_off).
    # The ML estimator's residual test with cell exclusion is what catches the corrupt
    # channel; eq. 8 / eq. 10 are the paper's reference inversions and have no fault detection.
    from ipss_ros.core.sun.adc_frame import FrameLimits, screen_cells

    limits = FrameLimits(
        n_cells=N_CELLS,
        min_voltage_v=P['min_voltage_v'],
        max_voltage_v=P['max_voltage_v'],
        min_temp_c=P['min_temp_c'],
        max_temp_c=P['max_temp_c'],
    )
    tr = truth.make_truth(CELLS, n=500, seed=71, noise_v=SIGMA_V)
    v = tr.voltage_v.copy()
    bad = np.random.default_rng(72).integers(0, N_CELLS, size=len(v))
    v[np.arange(len(v)), bad] = 0.45
    imax = CELLS.i_max_t0_a - CELLS.temp_coeff_a_per_c * (tr.temp_c - CELLS.t0_c)
    assert np.all(0.45 > 1.1 * imax * CELLS.sense_resistance_ohm)
    usable = screen_cells(limits, v, tr.temp_c) == 0
    # With the no-albedo threshold (12.5 mA) enough redundant cells remain for the test to
    # find the corrupt one every time. With the shipped albedo threshold (45 mA) only 4–6
    # cells are used and the residual test has 1–3 degrees of freedom: a corrupt channel is
    # then sometimes absorbed by a tilted fit; the observed rate (≈ 2 %) is bounded at 5 %.
    for threshold, allowed in ((0.0125, 0), (P['min_current_a'], int(0.05 * len(v)))):
        config = cfg(method='ml', min_current_a=threshold)
        res = estimate_batch(config, voltage_v=v, temp_c=tr.temp_c, usable=usable)
        assert_clean(res)
        e = truth.angular_error_rad(res.sun_b, tr.sun_b)
        wrong = res.valid & (e > 5.0 * res.sigma_rad)
        assert (
            wrong.sum() <= allowed
        ), f'{threshold}: {wrong.sum()} of {len(v)} frames valid but > 5 sigma off'
        assert res.valid.mean() > 0.9  # the corrupt cell is excluded and the frame still solved
        for i in range(0, len(v), 25):  # the per-sample path takes the same decisions
            one = estimate(config, voltage_v=v[i], temp_c=tr.temp_c[i], usable=usable[i])
            assert (one.valid, one.reason) == (bool(res.valid[i]), REASONS[res.reason[i]])


# --- irradiance scale, eq. 8 vs eq. 10 ---------------------------------------------------------


def test_irradiance_scale_perihelion() -> None:
    # At perihelion the irradiance is 3.4 % above the mean (paper §3.1.4). ML with the
    # scale estimated recovers k = 1.034 and the exact direction (3 parameters fitted to
    # an exact model); without it the model mismatch biases the direction.
    tr = truth.make_truth(CELLS, n=2000, seed=51, noise_v=0.0, irradiance_ratio=1.034)
    with_k = run(cfg(method='ml', estimate_irradiance=True), tr)
    assert with_k.valid.all()
    np.testing.assert_allclose(with_k.irradiance_scale, 1.034, rtol=0, atol=1e-9)
    assert err_deg(with_k, tr).max() < 1e-6
    without = run(cfg(method='ml', estimate_irradiance=False), tr)
    assert without.valid.all()
    assert np.all(without.irradiance_scale == 1.0)
    e = err_deg(without, tr)
    # observed: mean ≈ 0.16°, max ≈ 0.56° — a systematic error, 1e5× the exact fit's
    assert e.mean() > 0.05 and e.max() > 0.2
    # eq. 10 normalises the scale away (binary weights): the same direction as at k = 1
    # wherever the used set is the same (x_i = I_i / I_max is used as it is, even above 1).
    # 1e-12: rounding of a scaled linear solve.
    tr1 = truth.make_truth(CELLS, n=2000, seed=51, noise_v=0.0, irradiance_ratio=1.0)
    a = run(cfg(method='eq10'), tr)
    b = run(cfg(method='eq10'), tr1)
    same = np.all(a.used == b.used, axis=1)
    assert same.mean() > 0.9
    np.testing.assert_allclose(a.sun_b[same], b.sun_b[same], rtol=0, atol=1e-12)


def test_eq8_vs_eq10_in_the_kelly_region(ideal: truth.Truth) -> None:
    # Below θ_th eq. 8's inversion is the plain arccos, so with θ_d = θ_th = 55° both
    # methods use the same cells and agree to rounding. With θ_d = 75° used cells reach
    # into the Kelly region: eq. 8 stays exact, eq. 10 does not — and the two differ
    # exactly on the samples that use a cell beyond θ_th.
    at55 = {m: run(cfg(method=m, max_incidence_rad=55 * DEG), ideal) for m in ('eq8', 'eq10')}
    assert np.array_equal(at55['eq8'].valid, at55['eq10'].valid)
    ok = at55['eq8'].valid
    assert ok.mean() > 0.9
    np.testing.assert_allclose(at55['eq8'].sun_b[ok], at55['eq10'].sun_b[ok], rtol=0, atol=1e-12)
    at75 = {m: run(cfg(method=m, max_incidence_rad=75 * DEG), ideal) for m in ('eq8', 'eq10')}
    e8, e10 = err_deg(at75['eq8'], ideal), err_deg(at75['eq10'], ideal)
    assert e8.max() < 1e-6
    theta_true = np.arccos(np.clip(ideal.sun_b @ NORMALS.T, -1, 1))
    kelly = np.any(at75['eq10'].used & (theta_true > CELLS.kelly_threshold_rad), axis=1)
    assert kelly.mean() > 0.9
    assert np.all(e10[kelly] > 1e-6)
    assert np.all(e10[~kelly] < 1e-6)


# --- batch vs per-sample, output invariants, configuration -------------------------------------


def _mixed_batch() -> tuple[np.ndarray, np.ndarray]:
    """Noisy samples with eclipse, too-few-cell, non-finite and corrupt-channel rows mixed in."""
    tr = truth.make_truth(CELLS, n=300, seed=61, noise_v=SIGMA_V)
    v, t = tr.voltage_v.copy(), tr.temp_c.copy()
    v[::17] = 0.0005 * np.random.default_rng(62).normal(size=v[::17].shape)  # eclipse
    v[5::23, :] = np.where(np.arange(N_CELLS) < 2, 0.2, 0.0)  # two cells lit
    v[7::29, 3] = np.nan
    t[11::31] = np.nan
    v[13::19, 9] = 0.45  # a channel above anything a cell produces: ML's residual test excludes it
    return v, t


@pytest.mark.parametrize(
    ('method', 'weighting'),
    [('ml', 'binary'), ('eq8', 'binary'), ('eq8', 'sin2'), ('eq10', 'binary'), ('eq10', 'sin2')],
)
def test_batch_equals_per_sample(method: str, weighting: str) -> None:
    # Validity, reason and cell counts are identical. Both paths run the same compiled
    # per-frame code (core/sun/kernel.py), so the floating-point fields are bit-identical
    # too (asserted last); the 1e-12 bounds are those of the time when the batch was a
    # separate numpy implementation, kept as the physically meaningful statement.
    config = cfg(method=method, weighting=weighting)
    v, t = _mixed_batch()
    res = estimate_batch(config, voltage_v=v, temp_c=t)
    assert set(res.reason.tolist()) >= {CODE['ok'], CODE['eclipse'], CODE['too_few_cells']}
    for i in range(len(v)):
        r = estimate(config, voltage_v=v[i], temp_c=t[i])
        b = res[i]
        assert (r.valid, r.reason, r.cells_used) == (b.valid, b.reason, b.cells_used)
        if r.valid:
            assert r.sun_b is not None and b.sun_b is not None
            np.testing.assert_allclose(r.sun_b, b.sun_b, rtol=0, atol=1e-12)
            assert r.sigma_rad == pytest.approx(b.sigma_rad, rel=1e-12)
            assert r.residual_a == pytest.approx(b.residual_a, rel=1e-9, abs=1e-15)
            assert r.irradiance_scale == pytest.approx(b.irradiance_scale, rel=1e-12)
            assert (
                r.sun_b.tolist(),
                r.sigma_rad,
                r.sigma_post_rad,
                r.residual_a,
                r.irradiance_scale,
            ) == (
                b.sun_b.tolist(),
                b.sigma_rad,
                b.sigma_post_rad,
                b.residual_a,
                b.irradiance_scale,
            )
        else:
            assert r.sun_b is None and b.sun_b is None


@pytest.mark.parametrize('method', METHODS)
def test_large_batch_blocks_and_threads_change_nothing(method: str) -> None:
    # A batch longer than BLOCK_ROWS is cut into blocks processed on worker threads. Row
    # results must not depend on the block a row falls in or on the thread count: rows
    # around the block boundaries equal the per-sample path (same 1e-12 as above), and
    # one worker gives bit-identical results to the default pool.
    config = cfg(method=method)
    n = 2 * BLOCK_ROWS + 100
    tr = truth.make_truth(CELLS, n=n, seed=63, noise_v=SIGMA_V)
    res = run(config, tr)
    one = estimate_batch(config, voltage_v=tr.voltage_v, temp_c=tr.temp_c, workers=1)
    for field in (
        'valid',
        'reason',
        'used',
        'cells_used',
        'sun_b',
        'residual_a',
        'sigma_rad',
        'irradiance_scale',
    ):
        np.testing.assert_array_equal(getattr(res, field), getattr(one, field))
    assert len(res) == n and res.valid.all()
    assert_clean(res)
    rows = [
        0,
        1,
        BLOCK_ROWS - 1,
        BLOCK_ROWS,
        BLOCK_ROWS + 1,
        2 * BLOCK_ROWS - 1,
        2 * BLOCK_ROWS,
        n - 1,
    ]
    for i in rows:
        r = estimate(config, voltage_v=tr.voltage_v[i], temp_c=tr.temp_c[i])
        assert r.valid and r.sun_b is not None
        np.testing.assert_allclose(r.sun_b, res.sun_b[i], rtol=0, atol=1e-12)
        assert r.sigma_rad == pytest.approx(res.sigma_rad[i], rel=1e-12)


@pytest.mark.parametrize('method', METHODS)
def test_output_invariants_on_a_mixed_batch(method: str) -> None:
    v, t = _mixed_batch()
    res = estimate_batch(cfg(method=method), voltage_v=v, temp_c=t)
    assert len(res) == len(v)
    assert 0 < res.valid.sum() < len(v)
    assert_clean(res)


def test_config_errors_name_the_key() -> None:
    for kw, key in (
        ({'method': 'eq9'}, 'method'),
        ({'weighting': 'cos'}, 'weighting'),
        ({'max_incidence_rad': 0.0}, 'max_incidence_deg'),
        ({'min_current_a': -1.0}, 'min_current_a'),
        ({'enabled': np.ones(15, dtype=bool)}, 'disabled_cells'),
        ({'voltage_noise_v': 0.0}, 'voltage_noise_v'),
    ):
        with pytest.raises(ConfigError) as e:
            cfg(**kw)
        assert e.value.key == key
    with pytest.raises(ValueError):
        estimate_batch(cfg(), voltage_v=np.zeros((2, 15)), temp_c=np.zeros((2, 15)))
