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
Q-SAT orbit (``ipss_ros.core.world.orbit``).

Table 1 geometry, sun-synchronism and local time of the node.

Periods, altitudes, node drift and local times are measured on propagated states (node
crossings, radii), not read back from the elements, and compared with closed-form
expectations written here (Kepler's third law, the J2 sun-synchronous condition with
WGS-84 constants, the mean Sun's motion).
"""

from __future__ import annotations

import datetime as dt
import math

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.world import ephemeris as eph
from ipss_ros.core.world import orbit as orb
import numpy as np
from numpy.typing import NDArray
import pytest

S = 1_000_000_000
EQUINOX = int(dt.datetime(2021, 3, 20, 9, 37, tzinfo=dt.timezone.utc).timestamp()) * S
SOLSTICE = int(dt.datetime(2021, 6, 21, 3, 32, tzinfo=dt.timezone.utc).timestamp()) * S
MEAN_EARTH_RADIUS_M = 6371.0e3
SUN_RATE_DEG_DAY = 360.0 / 365.2422


def qsat(epoch_ns: int = EQUINOX, ltdn_hours: float = 18.0, **kw: float) -> orb.Orbit:
    elements = orb.sun_synchronous_elements(epoch_ns=epoch_ns, ltdn_hours=ltdn_hours, **kw)
    return orb.Orbit(elements)  # type: ignore[arg-type]


def crossings(
    stamps: NDArray[np.int64], z: NDArray[np.float64], *, ascending: bool
) -> NDArray[np.int64]:
    """
    Stamps where ``z`` crosses zero.

    (linear interpolation; near a node z(t) is a sine at its zero, so the error is third order).
    """
    if ascending:
        k = np.flatnonzero((z[:-1] < 0) & (z[1:] >= 0))
    else:
        k = np.flatnonzero((z[:-1] > 0) & (z[1:] <= 0))
    frac = -z[k] / (z[k + 1] - z[k])
    return (stamps[k] + np.round(frac * (stamps[k + 1] - stamps[k]))).astype(np.int64)


def test_table1_numbers_and_the_period_misprint() -> None:
    # Table 1's altitudes are above a 6371 km mean sphere: 6371 + (488.0 + 513.9)/2 = 6871.95 km
    # reproduces its a = 6871 km (within the 1 km of rounding).
    assert (
        abs(
            MEAN_EARTH_RADIUS_M
            + 0.5 * (orb.QSAT_PERIGEE_ALT_M + orb.QSAT_APOGEE_ALT_M)
            - orb.QSAT_SEMI_MAJOR_AXIS_M
        )
        < 1.0e3
    )
    # Kepler's third law for a = 6871 km gives 94.47 min, not Table 1's 84.5 min.
    kepler_min = 2 * math.pi * math.sqrt(orb.QSAT_SEMI_MAJOR_AXIS_M**3 / 3.986004418e14) / 60.0
    assert abs(kepler_min - 94.47) < 0.01
    assert abs(kepler_min - 84.5) > 9.0


def test_period_from_ascending_node_crossings() -> None:
    # Measured nodal period: the printed 84.5 min is a misprint of 94.5 min (see the test above),
    # so the ±0.5 min band is placed on 94.5. It must also match the orbit's own secular
    # period (short-period terms average out over the 15 crossings of a day: 0.5 s), and
    # Kepler's period to O(J2 (R/a)²) ≈ 0.1 %.
    o = qsat()
    st = EQUINOX + np.arange(0, 86_400, 10, dtype=np.int64) * S
    s = o.propagate(st)
    tc = crossings(st, s.r_e_m[:, 2], ascending=True)
    assert tc.size >= 14
    period_s = float(np.mean(np.diff(tc))) / 1e9
    assert abs(period_s / 60.0 - 94.5) < 0.5
    assert abs(period_s - o.period_s) < 0.5
    kepler_s = 2 * math.pi * math.sqrt(orb.QSAT_SEMI_MAJOR_AXIS_M**3 / 3.986004418e14)
    assert abs(period_s / kepler_s - 1.0) < 2e-3
    assert o.orbit_rate_rad_s == pytest.approx(2 * math.pi / o.period_s)


def test_perigee_and_apogee_altitudes() -> None:
    # Radii over a day minus the 6371 km sphere of Table 1. Tolerance 5 km: SGP4 states are
    # osculating, and J2's short-period radial terms (amplitude ~ J2 R²/a ≈ 6 km peak to peak
    # on a near-polar orbit) ride on the mean a(1 ± e); plus Table 1's 1 km rounding of a.
    s = qsat().propagate(EQUINOX + np.arange(0, 86_400, 10, dtype=np.int64) * S)
    h = np.linalg.norm(s.r_i_m, axis=1) - MEAN_EARTH_RADIUS_M
    assert abs(h.min() - orb.QSAT_PERIGEE_ALT_M) < 5e3
    assert abs(h.max() - orb.QSAT_APOGEE_ALT_M) < 5e3
    # geodetic view: the ground track reaches latitude 180° − i (+ ≤ 0.2° geodetic − geocentric)
    i_deg = math.degrees(qsat().elements.inclination_rad)
    assert abs(np.degrees(np.abs(s.lat_rad).max()) - (180.0 - i_deg)) < 0.25
    assert 470e3 < s.alt_m.min() < s.alt_m.max() < 530e3


def test_sun_synchronous_inclination() -> None:
    # Independent closed form with WGS-84 constants (the module uses SGP4's WGS-72 ones):
    # agreement within 0.002° (the constants differ by ~1e-6 relative in μ and 2 m in R).
    a, e = orb.QSAT_SEMI_MAJOR_AXIS_M, orb.QSAT_ECCENTRICITY
    mu, j2, r_e = 3.986004418e14, 1.08262668e-3, 6378137.0
    n = math.sqrt(mu / a**3)
    rate = 2 * math.pi / (365.2421897 * 86_400.0)
    cos_i = -rate / (1.5 * n * j2 * (r_e / (a * (1 - e * e))) ** 2)
    incl = orb.sun_synchronous_inclination_rad(semi_major_axis_m=a, eccentricity=e)
    assert math.degrees(abs(incl - math.acos(cos_i))) < 0.002
    assert abs(math.degrees(incl) - 97.37) < 0.01  # 0.13° below Table 1's 97.5°
    assert qsat().elements.inclination_rad == incl


def _raan_rate_deg_day(o: orb.Orbit, days: int) -> float:
    st = EQUINOX + np.arange(0, days * 86_400, 30, dtype=np.int64) * S
    s = o.propagate(st)
    tc = crossings(st, s.r_e_m[:, 2], ascending=True)
    node = o.propagate(
        tc
    )  # states exactly at the node: same orbital phase, short-period terms cancel
    h = np.cross(node.r_i_m, node.v_i_m_s)
    raan = np.unwrap(np.arctan2(h[:, 0], -h[:, 1]))
    slope = np.polyfit((tc - tc[0]) / 86_400e9, np.degrees(raan), 1)[0]
    return float(slope)


def test_sun_synchronous_node_drift() -> None:
    # The mean Sun moves 0.9856°/day. Tolerance 0.5 %: the J2-only condition leaves out the
    # J2² and J4 secular terms SGP4 includes (~J2 ≈ 0.1–0.2 % of the rate), and the inertial
    # (GCRS) node differs from the equinox-of-date node by precession (1.4e-4 °/day).
    o = qsat()
    rate = _raan_rate_deg_day(o, 3)
    assert abs(rate - SUN_RATE_DEG_DAY) < 0.005
    assert abs(rate - math.degrees(o.raan_rate_rad_s) * 86_400.0) < 1e-3
    # Table 1's 97.5° drifts measurably faster (cos 97.5° / cos 97.37° = 1.017)
    fast = _raan_rate_deg_day(qsat(inclination_rad=orb.QSAT_INCLINATION_RAD), 3)
    assert fast - SUN_RATE_DEG_DAY > 0.01


@pytest.mark.parametrize('epoch_ns', [EQUINOX, SOLSTICE])
@pytest.mark.parametrize('ltdn_hours', [18.0, 12.0, 10.5])
def test_local_time_of_descending_node(epoch_ns: int, ltdn_hours: float) -> None:
    # Local (true solar) time at the first descending node after the epoch, from the
    # longitudes of the satellite and the sub-solar point in the Earth-fixed frame.
    # Tolerance 1 min of local time (0.25°): osculating − mean node (~1e-4 rad ≈ 1.5 s) and
    # the 47 min to the node (the node drifts with the Sun). At the equinox the equation of
    # time is −7.5 min, so a mean-Sun design would fail this.
    o = qsat(epoch_ns, ltdn_hours)
    st = epoch_ns + np.arange(0, 6_000, 1, dtype=np.int64) * S
    s = o.propagate(st)
    t_node = crossings(st, s.r_e_m[:, 2], ascending=False)[0]
    at = o.propagate(t_node)
    sun_e = eph.eci_to_ecef(t_node, eph.sun_direction_i(t_node))[0]
    lt = (12.0 + math.degrees(at.lon_rad[0] - math.atan2(sun_e[1], sun_e[0])) / 15.0) % 24.0
    diff_h = (lt - ltdn_hours + 12.0) % 24.0 - 12.0
    assert abs(diff_h) < 1.0 / 60.0
    # epoch at perigee on the ascending node (M = ω = 0): latitude ≈ 0 and northbound. The
    # osculating argument of latitude differs from the mean one by J2 short-period terms,
    # ~(3/2) J2 (R/p)² × O(1) ≈ 2e-3 rad: tolerance 5e-3 rad.
    first = o.propagate(epoch_ns)
    assert abs(first.lat_rad[0]) < 5e-3 and first.v_e_m_s[0, 2] > 0


def test_state_consistency() -> None:
    o = qsat()
    st = EQUINOX + np.array([0, 1_000, 2_000], dtype=np.int64) * S
    s = o.propagate(st)
    assert s.r_i_m.shape == s.v_i_m_s.shape == s.r_e_m.shape == (3, 3) and s.dcm_ei.shape == (
        3,
        3,
        3,
    )
    # v_e is the time derivative of r_e. SGP4's own velocity is not exactly the derivative of
    # its position (its short-period velocity terms are truncated: up to ~3 cm/s here), so the
    # Earth-fixed mismatch must equal the TEME one carried through the same rotations. Tolerance
    # 1e-4 m/s: the central difference over ±0.5 s (ω²|v|Δt²/24 ≈ 4e-4 m/s cancels between the
    # two) and the neglected pole rates (~6e-5 m/s).
    fd_e = o.propagate(st + S // 2).r_e_m - o.propagate(st - S // 2).r_e_m
    _, _, v_teme = o.propagate_teme(st)
    fd_teme = o.propagate_teme(st + S // 2)[1] - o.propagate_teme(st - S // 2)[1]
    _, dcm_i_teme = eph.frame_dcms(st)
    sgp4_mismatch_e = np.einsum('nij,njk,nk->ni', s.dcm_ei, dcm_i_teme, v_teme - fd_teme)
    np.testing.assert_allclose(s.v_e_m_s - fd_e, sgp4_mismatch_e, rtol=0, atol=1e-4)
    assert np.abs(s.v_e_m_s - fd_e).max() < 0.05
    np.testing.assert_allclose(
        np.linalg.norm(s.r_e_m, axis=1), np.linalg.norm(s.r_i_m, axis=1), rtol=1e-14
    )
    assert 7.5e3 < np.linalg.norm(s.v_i_m_s[0]) < 7.7e3  # circular speed √(μ/a) = 7.62 km/s
    single = o.propagate(int(st[1]))
    np.testing.assert_allclose(single.r_i_m[0], s.r_i_m[1], rtol=0, atol=1e-6)


# ------------------------------------------------------------------ TLE


def _checksum(line: str) -> str:
    return line + str(sum(int(c) if c.isdigit() else (1 if c == '-' else 0) for c in line) % 10)


def make_tle(el: orb.OrbitElements, satnum: int = 46025) -> tuple[str, str]:
    """NORAD two-line element set of mean elements (written from the format definition)."""
    epoch = dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc) + dt.timedelta(
        microseconds=el.epoch_ns // 1000
    )
    year_start = dt.datetime(epoch.year, 1, 1, tzinfo=dt.timezone.utc)
    doy = (epoch - year_start).total_seconds() / 86_400.0 + 1.0
    revs_per_day = el.mean_motion_rad_s * 86_400.0 / (2 * math.pi)
    l1 = (
        f'1 {satnum:05d}U 20054B   {epoch.year % 100:02d}{doy:012.8f}  .00000000  00000-0  '
        '00000-0 0  999'
    )
    l2 = (
        f'2 {satnum:05d} {math.degrees(el.inclination_rad):8.4f} {math.degrees(el.raan_rad):8.4f} '
        f'{round(el.eccentricity * 1e7):07d} {math.degrees(el.arg_perigee_rad):8.4f} '
        f'{math.degrees(el.mean_anomaly_rad):8.4f} {revs_per_day:11.8f}    1'
    )
    assert len(l1) == len(l2) == 68
    return _checksum(l1), _checksum(l2)


def test_tle_round_trip_matches_elements() -> None:
    # TLE rounding: angles 1e-4° (12 m at 6871 km), epoch 1e-8 day (6.6 m along track),
    # mean motion 1e-8 rev/day (0.4 m after a day), e 1e-7 (0.7 m). Tolerance 50 m.
    el = orb.sun_synchronous_elements(epoch_ns=EQUINOX, ltdn_hours=18.0)
    line1, line2 = make_tle(el)
    from_tle = orb.Orbit.from_tle(line1, line2)
    assert abs(from_tle.elements.epoch_ns - el.epoch_ns) < 1e6  # 1 ms: the 8 decimals of the day
    assert from_tle.elements.semi_major_axis_m == pytest.approx(el.semi_major_axis_m, abs=1.0)
    st = EQUINOX + np.arange(0, 86_400, 3_600, dtype=np.int64) * S
    a, b = orb.Orbit(el).propagate(st), from_tle.propagate(st)
    assert np.linalg.norm(a.r_i_m - b.r_i_m, axis=1).max() < 50.0


def test_tle_gcrs_matches_skyfield_earth_satellite() -> None:
    # Skyfield's own TLE → GCRS path (IAU 2000A nutation; ours uses 2000B: ≤ 1.3e-9 rad ≈ 1 cm).
    from skyfield.api import EarthSatellite

    line1, line2 = make_tle(orb.sun_synchronous_elements(epoch_ns=SOLSTICE, ltdn_hours=10.5))
    o = orb.Orbit.from_tle(line1, line2)
    st = SOLSTICE + np.arange(0, 6_000, 600, dtype=np.int64) * S
    ours = o.propagate(st)
    sat = EarthSatellite(line1, line2, ts=eph._skyfield().ts)
    theirs = sat.at(eph.skyfield_time(st))
    np.testing.assert_allclose(ours.r_i_m, theirs.position.m.T, rtol=0, atol=0.05)
    np.testing.assert_allclose(ours.v_i_m_s, theirs.velocity.m_per_s.T, rtol=0, atol=1e-4)


def test_tle_errors() -> None:
    line1, line2 = make_tle(orb.sun_synchronous_elements(epoch_ns=EQUINOX, ltdn_hours=18.0))
    bad = line2[:-1] + str((int(line2[-1]) + 1) % 10)
    with pytest.raises(ConfigError, match='checksum') as exc:
        orb.Orbit.from_tle(line1, bad)
    assert exc.value.key == 'tle'
    with pytest.raises(ConfigError, match='69 characters'):
        orb.Orbit.from_tle(line1, '2 garbage')


# ------------------------------------------------------------------ validation


@pytest.mark.parametrize(
    ('changes', 'key', 'match'),
    [
        ({'semi_major_axis_m': 6378137.0 + 140e3}, 'semi_major_axis_m', 'below the atmosphere'),
        (
            {'semi_major_axis_m': 6878e3, 'eccentricity': 0.06},
            'semi_major_axis_m',
            'below the atmosphere',
        ),
        ({'eccentricity': 1.0}, 'eccentricity', r'\[0, 1\)'),
        ({'eccentricity': -0.1}, 'eccentricity', r'\[0, 1\)'),
        ({'semi_major_axis_m': float('nan')}, 'semi_major_axis_m', 'finite'),
        ({'inclination_rad': 3.5}, 'inclination_rad', 'π'),
        ({'raan_rad': float('inf')}, 'raan_rad', 'finite'),
        ({'epoch_ns': 1.6e18}, 'epoch_ns', 'integer'),
    ],
)
def test_bad_elements_name_the_key(changes: dict[str, float], key: str, match: str) -> None:
    values: dict[str, float] = {
        'epoch_ns': EQUINOX,
        'semi_major_axis_m': 6871e3,
        'eccentricity': 0.0019,
        'inclination_rad': 1.7,
        'raan_rad': 0.0,
        'arg_perigee_rad': 0.0,
        'mean_anomaly_rad': 0.0,
    }
    values.update(changes)
    with pytest.raises(ConfigError, match=match) as exc:
        orb.OrbitElements(**values)  # type: ignore[arg-type]
    assert exc.value.key == key


def test_bad_sun_synchronous_requests() -> None:
    with pytest.raises(ConfigError) as exc:
        orb.sun_synchronous_elements(epoch_ns=EQUINOX, ltdn_hours=24.0)
    assert exc.value.key == 'ltdn_hours'
    with pytest.raises(ConfigError) as exc:
        orb.sun_synchronous_elements(epoch_ns=EQUINOX, ltdn_hours=18.0, semi_major_axis_m=20_000e3)
    assert exc.value.key == 'semi_major_axis_m'
    with pytest.raises(ConfigError) as exc:
        orb.sun_synchronous_elements(epoch_ns=EQUINOX, ltdn_hours=18.0, semi_major_axis_m=6_450e3)
    assert exc.value.key == 'semi_major_axis_m' and 'below the atmosphere' in exc.value.why
    with pytest.raises(ConfigError) as exc:
        orb.Orbit(
            orb.sun_synchronous_elements(epoch_ns=EQUINOX, ltdn_hours=18.0),
            bstar_per_earth_radii=float('nan'),
        )
    assert exc.value.key == 'bstar_per_earth_radii'


def test_decayed_orbit_is_an_input_error() -> None:
    low = orb.OrbitElements(
        epoch_ns=EQUINOX,
        semi_major_axis_m=6378137.0 + 200e3,
        eccentricity=0.0,
        inclination_rad=1.7,
        raan_rad=0.0,
        arg_perigee_rad=0.0,
        mean_anomaly_rad=0.0,
    )
    o = orb.Orbit(low, bstar_per_earth_radii=0.01)  # heavy drag
    with pytest.raises(InputError, match='decayed') as exc:
        o.propagate(EQUINOX + np.arange(0, 3 * 86_400, 600, dtype=np.int64) * S)
    assert exc.value.reason == 'sgp4'
    with pytest.raises(InputError, match='integer nanoseconds'):
        o.propagate(np.array([1.6e18]))
