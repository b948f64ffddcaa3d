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
Geomagnetic field and magnetometer model (``ipss_ros.core.world.magfield``).

Frame rotations are checked against ppigrf's *other* entry point (geodetic east/north/up,
rotated here independently) and against a tilted dipole built here from the degree-1
Gauss coefficients; the magnetometer against χ² bounds and scipy's rotations.
"""

from __future__ import annotations

import datetime as dt
import math

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.world import ephemeris as eph
from ipss_ros.core.world import magfield as mag
import numpy as np
from numpy.typing import NDArray
import ppigrf
from ppigrf import ppigrf as ppigrf_module
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

S = 1_000_000_000
EQUINOX = int(dt.datetime(2021, 3, 20, 9, 37, tzinfo=dt.timezone.utc).timestamp()) * S
#: IGRF reference radius [m].
IGRF_RADIUS_M = 6371.2e3


def grid_500km(
    step_deg: float = 5.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    lat = np.radians(np.arange(-85.0, 85.1, step_deg))
    lon = np.radians(np.arange(-180.0, 180.0, 2 * step_deg))
    la, lo = (a.ravel() for a in np.meshgrid(lat, lon))
    return eph.ecef_from_geodetic(lat_rad=la, lon_rad=lo, alt_m=500e3), la, lo


def dipole_coefficients_nt(when: dt.datetime) -> tuple[float, float, float]:
    """
    g10, g11, h11 [nT] of ppigrf's IGRF file, linearly interpolated in time.

    (as IGRF prescribes).
    """
    g, h = ppigrf_module.read_shc()
    k = int(np.searchsorted(g.index, when)) - 1
    w = (when - g.index[k]).total_seconds() / (g.index[k + 1] - g.index[k]).total_seconds()
    lerp = lambda df, key: (1 - w) * df[key].iloc[k] + w * df[key].iloc[k + 1]  # noqa: E731
    return lerp(g, (1, 0)), lerp(g, (1, 1)), lerp(h, (1, 1))


def tilted_dipole_t(r_e_m: NDArray[np.float64], when: dt.datetime) -> NDArray[np.float64]:
    """
    Centred tilted dipole.

    V = a (a/r)² (ĝ·r̂) with g = (g11, h11, g10) → B = (a/r)³ [3 (g·r̂) r̂ − g].
    """
    g10, g11, h11 = dipole_coefficients_nt(when)
    gvec = np.array([g11, h11, g10]) * 1e-9
    r = np.linalg.norm(r_e_m, axis=1, keepdims=True)
    r_hat = r_e_m / r
    return (IGRF_RADIUS_M / r) ** 3 * (3.0 * (r_hat @ gvec)[:, None] * r_hat - gvec)


NOON = dt.datetime(2021, 3, 20, 12)  # the coefficient date field_ecef_t uses for EQUINOX's day


def test_magnitude_at_500km_in_physical_range() -> None:
    # At 500 km the field runs from ~18.4 µT (South Atlantic Anomaly) to ~52 µT (near the
    # southern dip pole): 0.80 × (22…66 µT at the surface), (a/r)³ with r = 6871 km.
    r_e, _, _ = grid_500km()
    b = np.linalg.norm(mag.field_ecef_t(r_e, EQUINOX), axis=1)
    assert 18e-6 < b.min() and b.max() < 55e-6
    assert b.max() / b.min() > 2.5  # a dipole's pole/equator ratio is 2; the anomaly adds to it


def test_geomagnetic_poles_field_points_down_in_the_north() -> None:
    # Geomagnetic north pole from the degree-1 coefficients: colatitude acos(−g10/B0), longitude
    # atan2(−h11, −g11) (80.6° N, 72.7° W in 2021). There the field is nearly vertical and
    # downward: inclination > 80° (non-dipole terms tilt it by a few degrees; 86.7° at 500 km).
    g10, g11, h11 = dipole_coefficients_nt(NOON)
    b0 = math.sqrt(g10**2 + g11**2 + h11**2)
    colat, lon = math.acos(-g10 / b0), math.atan2(-h11, -g11)
    assert abs(90.0 - math.degrees(colat) - 80.6) < 0.5 and abs(math.degrees(lon) + 72.7) < 0.5
    radius = IGRF_RADIUS_M + 500e3
    for sign in (+1.0, -1.0):  # north pole, then its antipode (the geomagnetic south pole)
        r_hat = sign * np.array(
            [math.sin(colat) * math.cos(lon), math.sin(colat) * math.sin(lon), math.cos(colat)]
        )
        b = mag.field_ecef_t(radius * r_hat, EQUINOX)[0]
        up = float(b @ r_hat)
        assert sign * up < 0.0  # down in the north, up in the south
        assert math.degrees(math.asin(abs(up) / np.linalg.norm(b))) > 75.0


def test_rotation_matches_ppigrf_geodetic_entry_point() -> None:
    # Same points through ppigrf.igrf (geodetic lat/lon/height in, east/north/up w.r.t. the
    # ellipsoid out), rotated to ITRS with the geodetic ENU basis written here. Tolerance
    # 1e-7 relative: ppigrf's geodetic↔geocentric conversions (observed 5e-9).
    r_e, _, _ = grid_500km(10.0)
    b_ours = mag.field_ecef_t(r_e, EQUINOX)
    lat, lon, h = eph.geodetic_from_ecef(r_e)
    be, bn, bu = (
        c[0] * 1e-9 for c in ppigrf.igrf(np.degrees(lon), np.degrees(lat), h / 1e3, NOON)
    )
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    east = np.stack([-so, co, np.zeros_like(so)], 1)
    north = np.stack([-sl * co, -sl * so, cl], 1)
    up = np.stack([cl * co, cl * so, sl], 1)
    b_geod = be[:, None] * east + bn[:, None] * north + bu[:, None] * up
    rel = np.linalg.norm(b_ours - b_geod, axis=1) / np.linalg.norm(b_geod, axis=1)
    assert rel.max() < 1e-7


def test_against_a_tilted_dipole() -> None:
    # Degree 1 only must equal the dipole written here (same coefficients, independent geometry):
    # 1e-9 relative. The full model differs from it by its non-dipole part: the Lowes spectrum puts
    # ~8 % of the power (~25 % of the rms amplitude) in degrees ≥ 2 at the surface and slightly
    # less at 500 km, so the rms vector difference lies in 15–30 %. (The "~15 %" one might expect
    # holds for the magnitude in mid-latitudes, not for the vector everywhere.)
    r_e, _, _ = grid_500km()
    dip = tilted_dipole_t(r_e, NOON)
    deg1 = mag.field_ecef_t(r_e, EQUINOX, max_degree=1)
    assert (np.linalg.norm(deg1 - dip, axis=1) / np.linalg.norm(dip, axis=1)).max() < 1e-9
    full = mag.field_ecef_t(r_e, EQUINOX)
    rms_rel = np.sqrt(
        np.mean(np.sum((full - dip) ** 2, axis=1)) / np.mean(np.sum(full**2, axis=1))
    )
    assert 0.15 < rms_rel < 0.30
    mag_rel = np.abs(np.linalg.norm(full, axis=1) / np.linalg.norm(dip, axis=1) - 1.0)
    assert np.median(mag_rel) < 0.15


def test_inertial_field_is_the_rotated_earth_fixed_field() -> None:
    st = EQUINOX + np.arange(0, 600, 60, dtype=np.int64) * S
    r_i = np.tile([0.0, 6_871e3 * math.cos(0.3), 6_871e3 * math.sin(0.3)], (st.size, 1))
    d = eph.eci_to_ecef_dcm(st)
    b_i = mag.field_i_t(r_i, st)
    np.testing.assert_allclose(b_i, mag.field_i_t(r_i, st, dcm_ei=d), rtol=0, atol=1e-15)
    r_e = np.einsum('nij,nj->ni', d, r_i)
    np.testing.assert_allclose(
        np.einsum('nij,nj->ni', d, b_i), mag.field_ecef_t(r_e, st), rtol=0, atol=1e-15
    )
    # the Earth turns under a fixed inertial point: the inertial field changes
    assert np.linalg.norm(b_i[-1] - b_i[0]) > 1e-7


def test_daily_coefficients_error_is_negligible() -> None:
    # Coefficients at noon of each UTC day: vs ppigrf at the exact instant, and across midnight,
    # the secular variation (≤ ~150 nT/yr) allows ≤ 0.2 nT; bound 1 nT (250 nT noise floor).
    r_e, la, lo = grid_500km(30.0)
    midnight = int(dt.datetime(2021, 3, 21, tzinfo=dt.timezone.utc).timestamp()) * S
    before = mag.field_ecef_t(r_e, midnight - 1)
    after = mag.field_ecef_t(r_e, midnight)
    assert np.abs(after - before).max() < 1e-9
    exact = dt.datetime(2021, 3, 20, 23, 59, 59)
    lat, lon, h = eph.geodetic_from_ecef(r_e)
    be, bn, bu = (
        c[0] * 1e-9 for c in ppigrf.igrf(np.degrees(lon), np.degrees(lat), h / 1e3, exact)
    )
    b_up_ours = np.sum(
        before * np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], 1),
        axis=1,
    )
    assert np.abs(b_up_ours - bu).max() < 1e-9
    # mixed days in one batch: each point gets its own day's coefficients
    both = mag.field_ecef_t(
        np.vstack([r_e, r_e]),
        np.concatenate([np.full(len(r_e), midnight - 1), np.full(len(r_e), midnight)]),
    )
    np.testing.assert_array_equal(both, np.vstack([before, after]))


def test_bad_inputs() -> None:
    with pytest.raises(InputError, match='below the surface'):
        mag.field_ecef_t([6_000e3, 0.0, 0.0], EQUINOX)
    with pytest.raises(InputError, match='IGRF'):
        mag.field_ecef_t(
            [7_000e3, 0.0, 0.0],
            int(dt.datetime(2031, 1, 1, tzinfo=dt.timezone.utc).timestamp()) * S,
        )
    with pytest.raises(InputError, match='NaN'):
        mag.field_ecef_t([np.nan, 0.0, 7e6], EQUINOX)
    with pytest.raises(ConfigError) as exc:
        mag.field_ecef_t([7_000e3, 0.0, 0.0], EQUINOX, max_degree=14)
    assert exc.value.key == 'max_degree'


def test_pole_is_finite() -> None:
    b = mag.field_ecef_t([[0.0, 0.0, 6_857e3], [0.0, 0.0, -6_857e3]], EQUINOX)
    assert np.all(np.isfinite(b))
    near = mag.field_ecef_t([[1.0, 0.0, 6_857e3]], EQUINOX)  # 1 m off the axis
    # continuous across the guard: 1 m times the field gradient ~3|B|/r ≈ 2e-11 T/m
    np.testing.assert_allclose(b[0], near[0], rtol=0, atol=5e-11)


# ------------------------------------------------------------------ magnetometer


def test_magnetometer_noise_is_250nT_per_axis() -> None:
    # Sample variance of n draws: (n−1) s²/σ² ~ χ²(n−1); two-sided 99.9 % band per axis.
    model = mag.MagnetometerModel()
    assert model.noise_t == 250e-9
    n = 20_000
    truth = np.tile([2.0e-5, -1.0e-5, 4.0e-5], (n, 1))
    err = model.measure(truth, np.random.default_rng(7)) - truth
    lo, hi = chi2.ppf([0.0005, 0.9995], n - 1) / (n - 1)
    var_ratio = err.var(axis=0, ddof=1) / model.noise_t**2
    assert np.all((lo < var_ratio) & (var_ratio < hi))
    assert np.all(
        np.abs(err.mean(axis=0)) < 4.0 * model.noise_t / math.sqrt(n)
    )  # zero mean, 4σ of the mean
    assert abs(np.corrcoef(err.T)[0, 1]) < 4.0 / math.sqrt(n)  # independent axes


def test_magnetometer_bias_and_misalignment() -> None:
    bias = (1e-6, -2e-6, 0.5e-6)
    mis = (0.01, -0.02, 0.005)
    model = mag.MagnetometerModel(noise_t=0.0, bias_t=bias, misalignment_rad=mis)
    b = np.array([[2.0e-5, -1.0e-5, 4.0e-5], [0.0, 3.0e-5, 0.0]])
    # sensor axes = body axes turned by δ: the reading is R(δ)ᵀ b (scipy) plus the bias
    expected = Rotation.from_rotvec(mis).inv().apply(b) + np.array(bias)
    np.testing.assert_allclose(
        model.measure(b, np.random.default_rng(0)), expected, rtol=0, atol=1e-18
    )
    assert model.measure(b[0], np.random.default_rng(0)).shape == (3,)
    # seeded and reproducible
    noisy = mag.MagnetometerModel(bias_t=bias)
    np.testing.assert_array_equal(
        noisy.measure(b, np.random.default_rng(3)), noisy.measure(b, np.random.default_rng(3))
    )
    np.testing.assert_allclose(
        np.mean(noisy.measure(np.zeros((40_000, 3)), np.random.default_rng(4)), axis=0),
        bias,
        rtol=0,
        atol=4 * 250e-9 / 200,
    )


@pytest.mark.parametrize(
    ('kwargs', 'key'),
    [
        ({'noise_t': -1e-9}, 'noise_t'),
        ({'noise_t': float('nan')}, 'noise_t'),
        ({'bias_t': (0.0, 0.0)}, 'bias_t'),
        ({'misalignment_rad': (4.0, 0.0, 0.0)}, 'misalignment_rad'),
        ({'bias_t': (np.inf, 0.0, 0.0)}, 'bias_t'),
    ],
)
def test_magnetometer_bad_config(kwargs: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as exc:
        mag.MagnetometerModel(**kwargs)  # type: ignore[arg-type]
    assert exc.value.key == key


def test_magnetometer_bad_input() -> None:
    with pytest.raises(InputError):
        mag.MagnetometerModel().measure([1.0, 2.0], np.random.default_rng(0))
    with pytest.raises(InputError):
        mag.MagnetometerModel().measure([np.nan, 0.0, 0.0], np.random.default_rng(0))
