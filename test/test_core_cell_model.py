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
Cell model (paper eqs. 3–6) at hand-computed points, with the shipped parameters.

The expected values are written out from the printed equations with the ``math``
module (scalar, one cell at a time), independent of the vectorised core code.
Parameters come from ``config/qsat.yaml``: I_max,T0 = 169 mA, K = 0.53 mA/°C,
T0 = 25 °C, a = 0.014 A/rad, θ_th = 55°, R_p = 2 Ω.
"""

from __future__ import annotations

import math

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sun.cell_model import (
    current_from_voltage_a,
    i_max_a,
    incidence_from_current_rad,
    kelly_deficit_a,
    photocurrent_a,
    relative_response,
    voltage_from_current_v,
)
import numpy as np
import pytest
from scipy.optimize import brentq
import truth

P = truth.driver_parameters()
CELLS = truth.cell_params(P)
N = CELLS.n_cells
IMAX0 = P['i_max_t0_a']
K = P['temp_coeff_a_per_c']
T0 = P['t0_c']
A = P['kelly_a_a_per_rad']
TH = math.radians(P['kelly_threshold_deg'])
RP = P['sense_resistance_ohm']

# Floating-point tolerance for closed-form values of order 0.1 A computed in two
# different operation orders: a few ulp of 0.17 A is ~1e-16 A; 1e-15 A leaves margin.
ATOL_A = 1e-15


def hand_current_a(theta_rad: float, temp_c: float) -> float:
    """
    Eq. 6 written out for one cell.

    Max((I_max,T0 − K(T − T0)) cos θ − a u(θ − θ_th)(θ − θ_th), 0).
    """
    imax = IMAX0 - K * (temp_c - T0)
    kelly = A * (theta_rad - TH) if theta_rad > TH else 0.0
    return max(imax * math.cos(theta_rad) - kelly, 0.0)


def current_at(theta_rad: float, temp_c: float) -> float:
    """Core photocurrent of cell 0 for one incidence angle and temperature."""
    c = np.full(N, math.cos(theta_rad))
    return float(photocurrent_a(CELLS, cos_incidence=c, temp_c=np.full(N, temp_c))[0])


def zero_current_angle_rad(temp_c: float) -> float:
    """Angle where eq. 6 reaches zero (Brent's method on the written-out formula)."""
    imax = IMAX0 - K * (temp_c - T0)
    return brentq(lambda t: imax * math.cos(t) - A * (t - TH), TH, math.pi / 2, xtol=1e-15)


def test_shipped_parameters_are_the_papers() -> None:
    # Paper values (Fig. 4/5, eq. 5, Section 3.1); a guard that the tests below use them.
    assert (IMAX0, K, T0, P['kelly_threshold_deg'], RP) == (0.169, 0.00053, 25.0, 55.0, 2.0)


@pytest.mark.parametrize(
    ('temp_c', 'expected_a'),
    [
        (25.0, 0.169),  # T = T0: I_max,T0
        (-25.0, 0.169 + 0.00053 * 50),  # 0.1955 A: current rises as T falls (eq. 5 sign)
        (60.0, 0.169 - 0.00053 * 35),  # 0.15045 A
        (0.0, 0.169 + 0.00053 * 25),  # 0.18225 A
    ],
)
def test_eq5_temperature_correction(temp_c: float, expected_a: float) -> None:
    got = i_max_a(CELLS, np.full(N, temp_c))
    assert got.shape == (N,)
    np.testing.assert_allclose(got, expected_a, rtol=0, atol=ATOL_A)


@pytest.mark.parametrize('temp_c', [25.0, -25.0, 60.0])
@pytest.mark.parametrize('theta_deg', [0.0, 30.0, 55.0, 60.0, 70.0, 80.0, 85.0, 87.0])
def test_eq6_at_hand_points(theta_deg: float, temp_c: float) -> None:
    theta = math.radians(theta_deg)
    assert current_at(theta, temp_c) == pytest.approx(hand_current_a(theta, temp_c), abs=ATOL_A)


def test_eq4_literal_values_at_t0() -> None:
    # Numbers worked out by hand (T = T0, I_max = 169 mA):
    #   θ = 0:    169 mA
    #   θ = 55°:  0.169 · cos 55° = 0.169 · 0.573576436 = 96.934418 mA (no Kelly term at θ_th)
    #   θ = 80°:  0.169 · 0.173648178 − 0.014 · (25° = 0.436332313 rad)
    #           = 29.346542 mA − 6.108652 mA = 23.237890 mA
    # 1e-9 A: the literals carry 8–9 significant digits.
    assert current_at(0.0, T0) == pytest.approx(0.169, abs=1e-15)
    assert current_at(math.radians(55.0), T0) == pytest.approx(0.096934418, abs=1e-9)
    assert current_at(math.radians(80.0), T0) == pytest.approx(0.023237890, abs=1e-9)
    assert float(kelly_deficit_a(CELLS, math.radians(80.0))[0]) == pytest.approx(
        0.006108652, abs=1e-9
    )


@pytest.mark.parametrize('theta_deg', [90.0, 95.0, 120.0, 180.0])
def test_zero_current_at_and_beyond_90_deg(theta_deg: float) -> None:
    # At 90° the cosine term is 0 and the Kelly term is negative: the max(·, 0) clips
    # to exactly zero; beyond 90° the cell is back-lit: zero as well.
    for temp_c in (-25.0, 25.0, 60.0):
        assert current_at(math.radians(theta_deg), temp_c) == 0.0


def test_zero_clipping_just_beyond_zero_current_angle() -> None:
    for temp_c in (-25.0, 25.0, 60.0):
        tz = zero_current_angle_rad(temp_c)
        # between the zero-current angle (≈ 87.0–87.7°) and 90° the formula is negative
        assert 87.0 < math.degrees(tz) < 87.7
        assert current_at(tz + 1e-6, temp_c) == 0.0
        assert current_at(tz - 1e-3, temp_c) > 0.0
    cos = np.linspace(-1.0, 1.0, 2001)[:, None] * np.ones(N)
    assert np.all(photocurrent_a(CELLS, cos_incidence=cos, temp_c=T0) >= 0.0)


def test_continuity_at_kelly_threshold() -> None:
    # The Kelly term starts at 0 with a finite slope a: |I(θ_th + ε) − I(θ_th − ε)| is
    # bounded by (I_max sin θ_th + a) · 2ε (mean-value theorem); no jump.
    for temp_c in (-25.0, 25.0, 60.0):
        imax = IMAX0 - K * (temp_c - T0)
        for eps in (1e-4, 1e-7, 1e-10):
            jump = abs(current_at(TH + eps, temp_c) - current_at(TH - eps, temp_c))
            assert jump <= (imax * math.sin(TH) + A) * 2 * eps + 1e-16
        # one-sided slopes differ by exactly a (the kink of eq. 4)
        h = 1e-6
        left = (current_at(TH, temp_c) - current_at(TH - h, temp_c)) / h
        right = (current_at(TH + h, temp_c) - current_at(TH, temp_c)) / h
        assert left - right == pytest.approx(A, rel=1e-3)  # O(h) difference-quotient error


def test_irradiance_ratio_scales_current() -> None:
    c = np.full((2, N), math.cos(math.radians(70.0)))
    base = photocurrent_a(CELLS, cos_incidence=c, temp_c=T0)
    scaled = photocurrent_a(
        CELLS, cos_incidence=c, temp_c=T0, irradiance_ratio=np.array([[1.034], [0.5]])
    )
    np.testing.assert_allclose(scaled, base * np.array([[1.034], [0.5]]), rtol=1e-15)


def test_broadcasting_over_a_batch() -> None:
    rng = np.random.default_rng(7)
    c = rng.uniform(-1, 1, size=(50, N))
    t = rng.uniform(-25, 60, size=(50, N))
    got = photocurrent_a(CELLS, cos_incidence=c, temp_c=t)
    want = np.array(
        [[hand_current_a(math.acos(c[i, j]), t[i, j]) for j in range(N)] for i in range(50)]
    )
    np.testing.assert_allclose(got, want, rtol=0, atol=ATOL_A)


def test_sense_resistor_conversion() -> None:
    # eq. 3 + Ohm's law: V = I · R_p, R_p = 2 Ω.
    i = np.linspace(0.0, 0.2, 16)
    v = voltage_from_current_v(CELLS, i)
    np.testing.assert_array_equal(v, i * 2.0)
    np.testing.assert_allclose(current_from_voltage_a(CELLS, v), i, rtol=1e-15, atol=0)
    assert float(voltage_from_current_v(CELLS, np.full(N, 0.169))[0]) == pytest.approx(
        0.338, abs=1e-15
    )


@pytest.mark.parametrize('temp_c', [-25.0, 25.0, 60.0])
def test_incidence_inversion_over_full_range(temp_c: float) -> None:
    # Invert the forward model on a dense grid from 0 to the zero-current angle, both
    # branches (cosine below θ_th, Kelly above). Target 1e-9 rad; near θ = 0 the arccos
    # is ill-conditioned (dθ ≈ ε / θ), which is why the grid's first non-zero point is
    # at ≈ 4e-3° (ε/θ ≈ 3e-12 rad there).
    tz = zero_current_angle_rad(temp_c)
    theta = np.linspace(0.0, tz, 20001)
    cur = photocurrent_a(CELLS, cos_incidence=np.cos(theta)[:, None] * np.ones(N), temp_c=temp_c)
    inv = incidence_from_current_rad(CELLS, current_a=cur, temp_c=np.full_like(cur, temp_c))
    assert np.max(np.abs(inv - theta[:, None])) < 1e-9
    assert np.count_nonzero(theta > TH) > 5000  # the Kelly branch is really exercised


def test_incidence_inversion_edges() -> None:
    t = np.full(N, T0)
    # currents above I_max → θ = 0; zero or negative currents → the zero-current angle
    assert np.all(incidence_from_current_rad(CELLS, current_a=np.full(N, 0.2), temp_c=t) == 0.0)
    tz = zero_current_angle_rad(T0)
    for i in (0.0, -0.001):
        got = incidence_from_current_rad(CELLS, current_a=np.full(N, i), temp_c=t)
        np.testing.assert_allclose(got, tz, rtol=0, atol=1e-9)


def test_relative_response() -> None:
    for temp_c in (None, -25.0, 25.0, 60.0):
        np.testing.assert_allclose(
            relative_response(CELLS, np.ones(N), temp_c), 1.0, rtol=0, atol=1e-15
        )
    # Kelly table the shipped `a` was fitted to (config comment): response / cosine at
    # 60/70/80/85° ≈ 0.98/0.94/0.80/0.50 at T0; 0.01 absolute covers the two-digit table.
    for deg, ratio in ((60.0, 0.98), (70.0, 0.94), (80.0, 0.80), (85.0, 0.50)):
        c = math.cos(math.radians(deg))
        got = float(relative_response(CELLS, np.full(N, c))[0]) / c
        assert got == pytest.approx(ratio, abs=0.01)
    assert np.all(relative_response(CELLS, np.full(N, -0.5)) == 0.0)


def test_bad_parameters_raise_config_error() -> None:
    with pytest.raises(ConfigError) as e:
        truth.cell_params(P, normals_b=np.ones((16, 3)))
    assert e.value.key == 'cell_normals'
    with pytest.raises(ConfigError) as e:
        truth.cell_params(P, sense_resistance_ohm=0.0)
    assert e.value.key == 'sense_resistance_ohm'
    with pytest.raises(ConfigError) as e:
        truth.cell_params(P, kelly_threshold_rad=math.radians(95.0))
    assert e.value.key == 'kelly_threshold_deg'
