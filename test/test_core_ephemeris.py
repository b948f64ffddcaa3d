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
Sun ephemeris, Earth orientation, geodesy and eclipse geometry (``ipss_ros.core.world.ephemeris``).

Expectations come from outside skyfield: published equinox/solstice instants and
perihelion/aphelion distances, the Astronomical Almanac's low-precision solar formula,
the IAU 1976 precession and IAU 1982 GMST polynomials, the IAU 2000 Earth-rotation-angle
rate, and closed-form shadow geometry — all written out here.
"""

from __future__ import annotations

import datetime as dt
import math

from ipss_ros.core.errors import InputError
from ipss_ros.core.frames import angle_between_rad, dcm_to_quat, quat_to_rotvec
from ipss_ros.core.world import ephemeris as eph
import numpy as np
from numpy.typing import NDArray
import pytest

ARCSEC = math.radians(1.0 / 3600.0)


def stamp(*args: int) -> int:
    """UTC calendar date/time → ns since the UNIX epoch."""
    return int(dt.datetime(*args, tzinfo=dt.timezone.utc).timestamp()) * 1_000_000_000


def julian_centuries(stamp_ns: int) -> float:
    return (stamp_ns / 86_400e9 + 2440587.5 - 2451545.0) / 36525.0


def _r3(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _r2(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def precession_j2000_to_mean_of_date(stamp_ns: int) -> NDArray[np.float64]:
    """
    Return the IAU 1976 (Lieske) precession matrix ``P = R3(−z) R2(θ) R3(−ζ)``.

    J2000 → mean equator/equinox of date.

    Differs from skyfield's IAU 2006 model by < 0.1″ in this century; the 23 mas GCRS frame
    bias is ignored.
    """
    t = julian_centuries(stamp_ns)
    zeta = (2306.2181 * t + 0.30188 * t**2 + 0.017998 * t**3) * ARCSEC
    z = (2306.2181 * t + 1.09468 * t**2 + 0.018203 * t**3) * ARCSEC
    theta = (2004.3109 * t - 0.42665 * t**2 - 0.041833 * t**3) * ARCSEC
    return _r3(-z) @ _r2(theta) @ _r3(-zeta)


def declination_of_date_deg(stamp_ns: int) -> float:
    u_mod = precession_j2000_to_mean_of_date(stamp_ns) @ eph.sun_direction_i(stamp_ns)[0]
    return math.degrees(math.asin(u_mod[2]))


# ------------------------------------------------------------------ sun direction


def test_march_2021_equinox_declination_is_zero() -> None:
    # Published instant of the March 2021 equinox: 2021-03-20 09:37 UTC (rounded to the minute).
    # Tolerance 0.02°: the Sun's declination changes by 0.0163°/h at the equinox, so the
    # minute rounding is ≤ 1.4e-4°; the mean-of-date frame leaves out nutation (≤ 7″ in δ)
    # and the astrometric position leaves out annual aberration (≤ 8″ in δ): ≤ 0.005° in all.
    assert abs(declination_of_date_deg(stamp(2021, 3, 20, 9, 37))) < 0.02


def test_june_2021_solstice_declination_is_the_obliquity() -> None:
    # Published instant: 2021-06-21 03:32 UTC. At a solstice δ equals the obliquity
    # (dδ/dt = 0, so the minute rounding does not matter); the Sun's ecliptic latitude is < 1.2″.
    st = stamp(2021, 6, 21, 3, 32)
    delta = declination_of_date_deg(st)
    assert abs(delta - 23.44) < 0.01
    t = julian_centuries(st)
    mean_obliquity_deg = 23.439291 - 0.0130042 * t  # IAU 1980 series, first two terms
    assert (
        abs(delta - mean_obliquity_deg) < 0.001
    )  # 3.6″: the ecliptic latitude plus δ's 1″ of nutation-free frame slack


def test_sun_matches_the_almanac_low_precision_formula() -> None:
    # Astronomical Almanac, "Low-precision formulas for the Sun" (1950–2050): 0.01° in
    # position, ~1e-4 au in distance. Tolerance 0.02° / 3e-4 au: the formula's own error plus
    # nutation (≤ 17″ along the ecliptic) that it leaves out.
    rng = np.random.default_rng(20210320)
    stamps = rng.integers(stamp(2000, 1, 1), stamp(2040, 1, 1), size=24)
    u_i = eph.sun_direction_i(stamps)
    dist_au = eph.sun_distance_au(stamps)
    for k, st in enumerate(stamps):
        n = st / 86_400e9 + 2440587.5 - 2451545.0
        mean_lon = math.radians(280.460 + 0.9856474 * n)
        g = math.radians(357.528 + 0.9856003 * n)
        lam = mean_lon + math.radians(1.915 * math.sin(g) + 0.020 * math.sin(2 * g))
        eps = math.radians(23.439 - 4e-7 * n)
        w = np.array([math.cos(lam), math.cos(eps) * math.sin(lam), math.sin(eps) * math.sin(lam)])
        r_au = 1.00014 - 0.01671 * math.cos(g) - 0.00014 * math.cos(2 * g)
        u_mod = precession_j2000_to_mean_of_date(int(st)) @ u_i[k]
        assert math.degrees(float(angle_between_rad(u_mod, w))) < 0.02
        assert abs(dist_au[k] - r_au) < 3e-4


def test_perihelion_and_aphelion_2021() -> None:
    # 2021: perihelion Jan 2 ~14 h UTC at 0.98326 au, aphelion Jul 5 ~22 h UTC at 1.01673 au
    # (USNO, Earth's centre). Tolerance 1e-4 au on the distance (the brief's 4 decimals; the
    # Moon moves Earth's centre by 3e-5 au about the barycentre) and ±1 day on the instant
    # (the Moon makes the minimum shallow and shifts it by up to a day from year to year).
    hours = np.arange(0, 24 * 8, dtype=np.int64) * 3_600_000_000_000
    t0 = stamp(2020, 12, 30)
    d = eph.sun_distance_au(t0 + hours)
    k = int(np.argmin(d))
    assert abs(d[k] - 0.9833) < 1e-4
    assert abs((t0 + hours[k]) - stamp(2021, 1, 2, 14)) <= 86_400_000_000_000
    t1 = stamp(2021, 7, 2)
    d = eph.sun_distance_au(t1 + hours)
    k = int(np.argmax(d))
    assert abs(d[k] - 1.0167) < 1e-4
    assert abs((t1 + hours[k]) - stamp(2021, 7, 5, 22)) <= 86_400_000_000_000


def test_irradiance_ratio_seasonal_variation() -> None:
    # Sect. 2.2: "seasonal variation is about 3.4 %". (1/(1−e))² − (1/(1+e))² = 4e/(1−e²)²
    # = 0.0669 for e = 0.0167 (±3.35 %). Tolerance 5e-4: the Moon-induced wobble of Earth's
    # centre (3e-5 au → 1.2e-4 in the ratio) and daily sampling of the extrema.
    days = stamp(2021, 1, 1) + np.arange(366, dtype=np.int64) * 86_400_000_000_000
    ratio = eph.solar_irradiance_ratio(days)
    e = 0.0167
    assert abs(np.ptp(ratio) - 4 * e / (1 - e * e) ** 2) < 5e-4
    assert abs(ratio.max() - 1.034) < 1e-3 and abs(ratio.min() - 0.967) < 1e-3
    # consistent with the distance
    np.testing.assert_allclose(ratio, 1.0 / eph.sun_distance_au(days) ** 2, rtol=1e-12)


def test_parallax_and_aberration_from_the_satellite() -> None:
    st = stamp(2021, 3, 20, 9, 37)
    u = eph.sun_direction_i(st)[0]
    d_m = eph.sun_distance_au(st)[0] * eph.AU_M
    perp = np.cross(u, [0.0, 0.0, 1.0])
    perp /= np.linalg.norm(perp)
    r = 7_000e3 * perp
    s = eph.sun_direction_from_sat_i(st, r)[0]
    # parallax: a 7000 km offset perpendicular to the Sun line turns it by atan(7000 km / d)
    assert float(angle_between_rad(u, s)) == pytest.approx(math.atan(7_000e3 / d_m), rel=1e-6)
    # aberration: first order |v⊥| / c for the satellite's barycentric velocity (Earth's ~30 km/s
    # plus its own)
    v_sat = 7_600.0 * np.cross(perp, u)
    table = eph.ephemeris_table(st)
    v_total = table.earth_v_bcrs_m_s[0] + v_sat
    assert (
        29.0e3 < np.linalg.norm(table.earth_v_bcrs_m_s[0]) < 30.8e3
    )  # Earth's orbital speed range
    apparent = eph.sun_direction_from_sat_i(st, r, v_i_m_s=v_sat)[0]
    expected = np.linalg.norm(np.cross(s, v_total)) / eph.SPEED_OF_LIGHT_M_S
    assert float(angle_between_rad(s, apparent)) == pytest.approx(
        expected, rel=1e-3
    )  # second-order terms ~β


def test_table_agrees_with_single_calls_and_batches() -> None:
    st = stamp(2021, 6, 21) + np.arange(5, dtype=np.int64) * 1_000_000_000
    table = eph.ephemeris_table(st)
    np.testing.assert_allclose(table.sun_i_m, eph.sun_position_i_m(st), rtol=0, atol=1e-3)
    np.testing.assert_allclose(table.dcm_ei, eph.eci_to_ecef_dcm(st), rtol=0, atol=1e-15)
    one = eph.sun_position_i_m(int(st[3]))
    assert one.shape == (1, 3)
    np.testing.assert_allclose(one[0], table.sun_i_m[3], rtol=0, atol=1e-3)
    assert not table.sun_i_m.flags.writeable


# ------------------------------------------------------------------ Earth orientation


def test_earth_rotation_rate() -> None:
    # The ITRS turns w.r.t. the GCRS at the IAU 2000 Earth-rotation-angle rate
    # 2π·1.00273781191135448 / 86400 s = 7.2921151467e-5 rad/s; the often quoted 7.2921159e-5
    # is the rate w.r.t. the precessing equinox (7e-12 higher). Tolerance 3e-12: length-of-day
    # excess ≤ 2 ms (≤ 1.7e-12) and the pole's precession–nutation motion (≤ 1e-13).
    st = stamp(2021, 3, 20, 9, 37)
    d = eph.eci_to_ecef_dcm(np.array([st, st + 1_000_000_000]))
    rotvec = quat_to_rotvec(dcm_to_quat(d[1] @ d[0].T))
    rate = float(np.linalg.norm(rotvec))
    assert abs(rate - 2 * math.pi * 1.00273781191135448 / 86_400.0) < 3e-12
    assert abs(rate - 7.2921159e-5) < 1e-11
    assert (
        rotvec[2] < 0
    )  # coordinates of a fixed inertial vector turn clockwise seen from the north


def test_greenwich_meridian_against_gmst() -> None:
    # The ITRS x axis (Greenwich) has right ascension GMST in the mean equator/equinox of date
    # (GAST − equation of equinoxes). GMST from the IAU 1982 polynomial of UT1, the J2000 →
    # date rotation from the IAU 1976 precession; UT1 − UTC is IERS data taken from the time
    # scale. Tolerance 0.05″: model differences (1976 vs 2006 precession, frame bias,
    # second-order nutation, polar motion) stay at the mas level in 2000–2030.
    rng = np.random.default_rng(1982)
    for st in rng.integers(stamp(2000, 1, 1), stamp(2026, 1, 1), size=6):
        st = int(st)
        g_i = eph.eci_to_ecef_dcm(st)[0][0]  # row 0 = ITRS x axis in inertial coordinates
        g_mod = precession_j2000_to_mean_of_date(st) @ g_i
        ra = math.atan2(g_mod[1], g_mod[0])
        dut1_s = float(eph.skyfield_time(st).dut1[0])
        t = julian_centuries(st) + dut1_s / 86_400.0 / 36525.0
        gmst_s = (
            67310.54841
            + (876600.0 * 3600.0 + 8640184.812866) * t
            + 0.093104 * t**2
            - 6.2e-6 * t**3
        )
        gmst = math.radians((gmst_s % 86_400.0) / 240.0)
        diff = (ra - gmst + math.pi) % (2 * math.pi) - math.pi
        assert abs(diff) < 0.05 * ARCSEC


def test_ecef_eci_positions_and_velocities() -> None:
    st = stamp(2021, 3, 25, 3, 4, 45)
    # a point fixed on the ground: v_e = 0 → v_i equals the finite difference of r_i
    r_e = eph.ecef_from_geodetic(
        lat_rad=math.radians(30.0), lon_rad=math.radians(120.0), alt_m=0.0
    )[0]
    r_i, v_i = eph.ecef_to_eci(st, r_e, np.zeros(3))
    half = 500_000_000
    r_plus = eph.ecef_to_eci(st + half, r_e)[0]
    r_minus = eph.ecef_to_eci(st - half, r_e)[0]
    fd = (r_plus - r_minus) / 1.0
    # tolerance 1e-4 m/s: the central-difference error ω²|r|Δt²/24 ≈ 1.4e-6 m/s for Δt = 1 s and
    # the neglected precession–nutation rate of the pole (~1e-11 rad/s × 6.4e6 m ≈ 6e-5 m/s);
    # leaving out polar motion (the rotation axis is 0.3″ off ITRS z) would fail it (7e-4 m/s)
    np.testing.assert_allclose(v_i[0], fd, rtol=0, atol=1e-4)
    assert 400.0 < np.linalg.norm(v_i) < 410.0  # 465 m/s × cos 30°
    # round trip, position and velocity
    r_back, v_back = eph.eci_to_ecef(st, r_i, v_i)
    np.testing.assert_allclose(r_back[0], r_e, rtol=0, atol=1e-6)
    np.testing.assert_allclose(v_back[0], 0.0, rtol=0, atol=1e-9)
    # a precomputed dcm gives the same answer, broadcast over a batch of vectors
    d = eph.eci_to_ecef_dcm(st)
    many = np.tile(r_i, (4, 1))
    np.testing.assert_allclose(
        eph.eci_to_ecef(st, many, dcm_ei=d), np.tile(r_e, (4, 1)), rtol=0, atol=1e-6
    )


# ------------------------------------------------------------------ geodesy


def test_geodetic_inverse_of_skyfield_wgs84() -> None:
    from skyfield.api import wgs84

    rng = np.random.default_rng(84)
    lat = rng.uniform(-math.pi / 2, math.pi / 2, 500)
    lat[:2] = (math.pi / 2, -math.pi / 2)
    lon = rng.uniform(-math.pi, math.pi, 500)
    alt = rng.uniform(-1e3, 2_000e3, 500)
    xyz = np.asarray(wgs84.latlon(np.degrees(lat), np.degrees(lon), elevation_m=alt).itrs_xyz.m).T
    lat2, lon2, alt2 = eph.geodetic_from_ecef(xyz)
    # tolerances: float64 round-off of a 7000 km vector (1e-9 m relative → ~1e-9 rad, 1e-6 m)
    np.testing.assert_allclose(lat2, lat, rtol=0, atol=1e-11)
    np.testing.assert_allclose(
        np.cos(lat) * ((lon2 - lon + math.pi) % (2 * math.pi) - math.pi), 0.0, rtol=0, atol=1e-11
    )
    np.testing.assert_allclose(alt2, alt, rtol=0, atol=1e-5)
    # closed-form points: equator and pole at 500 km
    b = eph.WGS84_A_M * (1 - eph.WGS84_F)
    lat3, _, alt3 = eph.geodetic_from_ecef([[eph.WGS84_A_M + 500e3, 0, 0], [0, 0, b + 500e3]])
    np.testing.assert_allclose(lat3, [0.0, math.pi / 2], atol=1e-15)
    np.testing.assert_allclose(alt3, [500e3, 500e3], atol=1e-6)


# ------------------------------------------------------------------ eclipse


def _equatorial_basis(
    st: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """
    Return the unit sun direction projected on the equator.

    (x̂), ŷ = p̂ × x̂, and the pole p̂ (inertial).
    """
    u = eph.sun_direction_i(st)[0]
    p = eph.eci_to_ecef_dcm(st)[0][2]
    x = u - (u @ p) * p
    x /= np.linalg.norm(x)
    return x, np.cross(p, x), p


def test_eclipse_full_sun_and_umbra() -> None:
    st = stamp(2021, 3, 20, 9, 37)
    u = eph.sun_direction_i(st)[0]
    r = 6_878.137e3
    np.testing.assert_array_equal(
        eph.eclipse_fraction(st, -r * u), [0.0]
    )  # anti-sun line at 500 km
    np.testing.assert_array_equal(eph.eclipse_fraction(st, r * u), [1.0])  # sun side
    both = eph.in_eclipse(st, np.stack([-r * u, r * u]))
    assert both.dtype == np.bool_ and both.tolist() == [True, False]


def test_eclipse_uses_the_oblate_earth() -> None:
    # Sun (nearly) in the equator at the equinox; satellite 1000 km behind the Earth on a
    # line parallel to the Sun direction that passes 10.7 km above the pole: the ellipsoid
    # (b = 6356.75 km) leaves it in full sun, a sphere of radius a would put it in umbra.
    # The penumbra half-width there is θ☉ · 1000 km ≈ 4.7 km < 10.7 km.
    st = stamp(2021, 3, 20, 9, 37)
    x, _, p = _equatorial_basis(st)
    a, b = eph.WGS84_A_M, eph.WGS84_A_M * (1 - eph.WGS84_F)
    h = 0.5 * (a + b)
    assert eph.eclipse_fraction(st, -1_000e3 * x + h * p)[0] == 1.0
    assert eph.eclipse_fraction(st, -1_000e3 * x + (b - 10.7e3) * p)[0] == 0.0


def test_penumbra_transit_duration_and_shape() -> None:
    # Circular 500 km orbit in the plane of the Sun line at the equinox (β ≈ 0, equatorial
    # plane: a circular Earth section of radius a). The angle between the Earth's centre and
    # the Sun seen from the satellite changes at the orbital rate ω, so the penumbra (that
    # angle from θ⊕ + θ☉ down to θ⊕ − θ☉) lasts 2θ☉/ω ≈ 8.4 s. Tolerance 1 %: the parallax
    # drift of the Sun direction during the transit (< 1e-6 rad of 9.3e-3) and the 10 ms step.
    st = stamp(2021, 3, 20, 9, 37)
    x, y, _ = _equatorial_basis(st)
    radius = eph.WGS84_A_M + 500e3
    omega = math.sqrt(3.986004418e14 / radius**3)
    theta_e = math.asin(eph.WGS84_A_M / radius)
    d_sun = eph.sun_distance_au(st)[0] * eph.AU_M
    theta_s = math.asin(eph.SUN_RADIUS_M / d_sun)
    # shadow entry when the Earth–Sun separation equals θ⊕ (phase φ from the sub-solar point)
    phi_mid = math.pi - theta_e
    dt_s = 0.01
    t_rel = np.arange(-12.0, 12.0, dt_s)
    phi = phi_mid + omega * t_rel
    r_i = radius * (np.cos(phi)[:, None] * x + np.sin(phi)[:, None] * y)
    frac = eph.eclipse_fraction(st, r_i)  # one stamp: the Sun moves 0.3″ in 24 s
    assert frac[0] == 1.0 and frac[-1] == 0.0
    assert np.all(np.diff(frac) <= 1e-12)  # monotonic 1 → 0
    duration = np.count_nonzero((frac > 0.0) & (frac < 1.0)) * dt_s
    assert duration == pytest.approx(2 * theta_s / omega, rel=0.01)
    assert 8.0 < duration < 10.0
    # half the disc hidden when the Earth's limb crosses the Sun's centre (limb curvature:
    # the hidden segment differs from a half disc by O(θ☉/θ⊕) ≈ 0.2 %)
    assert frac[np.argmin(np.abs(t_rel))] == pytest.approx(0.5, abs=0.01)


# ------------------------------------------------------------------ inputs


def test_bad_inputs_raise_input_error() -> None:
    st = stamp(2021, 3, 20)
    with pytest.raises(InputError, match='integer nanoseconds'):
        eph.sun_position_i_m(np.array([1.6e18]))
    with pytest.raises(InputError, match='DE421'):
        eph.sun_position_i_m(stamp(2060, 1, 1))
    with pytest.raises(InputError, match='empty'):
        eph.sun_position_i_m(np.array([], dtype=np.int64))
    with pytest.raises(InputError, match='NaN'):
        eph.eclipse_fraction(st, [np.nan, 0.0, 7e6])
    with pytest.raises(InputError, match='do not match'):
        eph.eci_to_ecef(np.array([st, st + 1]), np.ones((3, 3)) * 7e6)
    with pytest.raises(InputError, match='inside the Earth'):
        eph.eclipse_fraction(st, [6_000e3, 0.0, 0.0])
