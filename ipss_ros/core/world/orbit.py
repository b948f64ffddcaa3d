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
Q-SAT orbit: sun-synchronous mean elements and SGP4 propagation into the inertial frame.

Table 1 of the paper gives perigee 488.0 km, apogee 513.9 km, inclination 97.5°,
semi-major axis 6871 km and an orbit period of 84.5 min. Two remarks on those numbers:

* The altitudes are above a 6371 km mean-radius sphere: ``6371 + (488.0 + 513.9)/2 =
  6871.95 km`` reproduces the printed semi-major axis. The eccentricity does not depend
  on that radius: ``e = (h_a − h_p) / (2a) = 0.001885``.
* 84.5 min contradicts the semi-major axis: Kepler's third law gives
  ``2π √(a³/μ) = 94.47 min`` for a = 6871 km (84.5 min would need a = 6 469 km, 91 km
  above the surface). 94.5 min is also the period of every 500 km orbit, so 84.5 is a
  misprint of 94.5; this module propagates the printed a, e and i and its tests check
  the period against 94.5 min.

Mean elements are SGP4's (Kozai mean motion, WGS-72 constants, TEME frame of the epoch),
so the same :class:`Orbit` serves elements built here and a real TLE. The semi-major axis
of :class:`OrbitElements` is the Keplerian one of the mean motion, ``a = (μ / n²)^(1/3)``,
exactly how a TLE's "mean motion" maps onto a semi-major axis.

Sun-synchronous design (:func:`sun_synchronous_elements`)
    Inclination from the J2 condition ``Ω̇ = −(3/2) n J2 (R/p)² cos i = 2π / tropical
    year``; for a = 6871 km, e = 0.001885 that is 97.375°, 0.125° below Table 1's 97.5°.
    Under SGP4 (which adds J2² and J4 secular terms) the node then drifts 0.984°/day
    against the Sun's 0.986°/day (0.5 s of local time per day); with 97.5° it drifts
    1.000°/day (3.5 s of local time per day) — irrelevant for a one-day scenario, but the
    computed value is the default; pass ``inclination_rad=QSAT_INCLINATION_RAD`` for
    Table 1's. RAAN from the local time of the descending node with the *true* Sun of the
    ephemeris (not the mean Sun): the requested local time then fixes the actual
    Sun–orbit-plane geometry at the epoch (for 18:00 the orbit plane contains the
    terminator), which is what a scenario of Table 4 is about. With the mean Sun the
    plane would be off by the equation of time (up to 16 min ≈ 4°).

Outputs are in the inertial frame ``i`` (GCRS axes): SGP4's TEME → GCRS with skyfield's
TEME frame (AIAA 2006-6753 App. C), and Earth-fixed states and WGS-84 geodetic
coordinates through :mod:`ipss_ros.core.world.ephemeris`.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.world import ephemeris
import numpy as np
from numpy.typing import ArrayLike, NDArray
from sgp4.api import Satrec, SGP4_ERRORS, WGS72
from sgp4.earth_gravity import wgs72

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Table 1 of the paper.
QSAT_PERIGEE_ALT_M = 488.0e3
QSAT_APOGEE_ALT_M = 513.9e3
QSAT_SEMI_MAJOR_AXIS_M = 6871e3
QSAT_INCLINATION_RAD = math.radians(97.5)
#: ``e = (h_a − h_p) / (2a)`` from Table 1 (independent of the reference radius).
QSAT_ECCENTRICITY = (QSAT_APOGEE_ALT_M - QSAT_PERIGEE_ALT_M) / (2.0 * QSAT_SEMI_MAJOR_AXIS_M)

#: Gravitational parameter [m³/s²], J2 and equatorial radius [m] SGP4 runs with (WGS-72).
MU_M3_S2 = wgs72.mu * 1e9
J2 = wgs72.j2
EARTH_RADIUS_SGP4_M = wgs72.radiusearthkm * 1e3
#: Perigee altitude (above the equatorial radius) below which an orbit is rejected [m].
MIN_PERIGEE_ALT_M = 150e3
#: Mean motion of the mean Sun in right ascension [rad/s]: one tropical year (365.2421897 d).
SUN_MEAN_MOTION_RAD_S = 2.0 * math.pi / (365.2421897 * 86_400.0)

_EPOCH_1949_JD = 2433281.5  # 1949-12-31 00:00 UTC, the origin of SGP4's "epoch" argument
_MINUTES_PER_DAY = 1440.0


@dataclass(frozen=True)
class OrbitElements:
    """
    SGP4 mean orbital elements at an epoch (TEME of the epoch).

    :param epoch_ns: epoch [ns since the UNIX epoch, UTC].
    :param semi_major_axis_m: Keplerian semi-major axis of the Kozai mean motion [m].
    :param eccentricity: mean eccentricity, 0 ≤ e < 1.
    :param inclination_rad: mean inclination [rad], 0…π.
    :param raan_rad: mean right ascension of the ascending node [rad].
    :param arg_perigee_rad: mean argument of perigee [rad].
    :param mean_anomaly_rad: mean anomaly at the epoch [rad].
    :raises ConfigError: non-finite values, ``e`` outside [0, 1), perigee below 150 km
        ("orbit below the atmosphere"), inclination outside [0, π].
    """

    epoch_ns: int
    semi_major_axis_m: float
    eccentricity: float
    inclination_rad: float
    raan_rad: float
    arg_perigee_rad: float
    mean_anomaly_rad: float

    def __post_init__(self) -> None:
        if isinstance(self.epoch_ns, bool) or not isinstance(self.epoch_ns, (int, np.integer)):
            raise ConfigError(
                'epoch_ns',
                f'expected integer nanoseconds since the UNIX epoch, got {self.epoch_ns!r}',
            )
        try:
            ephemeris.as_stamps_ns(self.epoch_ns)
        except InputError as exc:
            raise ConfigError('epoch_ns', exc.detail) from None
        object.__setattr__(self, 'epoch_ns', int(self.epoch_ns))
        for key in (
            'semi_major_axis_m',
            'eccentricity',
            'inclination_rad',
            'raan_rad',
            'arg_perigee_rad',
            'mean_anomaly_rad',
        ):
            value = getattr(self, key)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float, np.integer, np.floating))
                or not math.isfinite(value)
            ):
                raise ConfigError(key, f'must be a finite number, got {value!r}')
            object.__setattr__(self, key, float(value))
        if self.semi_major_axis_m <= 0.0:
            raise ConfigError('semi_major_axis_m', f'must be > 0, got {self.semi_major_axis_m} m')
        if not 0.0 <= self.eccentricity < 1.0:
            raise ConfigError(
                'eccentricity', f'must be in [0, 1) for a closed orbit, got {self.eccentricity}'
            )
        if not 0.0 <= self.inclination_rad <= math.pi:
            raise ConfigError('inclination_rad', f'must be in [0, π], got {self.inclination_rad}')
        hp = self.perigee_altitude_m
        if hp < MIN_PERIGEE_ALT_M:
            raise ConfigError(
                'semi_major_axis_m',
                f'perigee altitude a(1−e) − R_E = {hp / 1e3:.1f} km is below '
                f'{MIN_PERIGEE_ALT_M / 1e3:.0f} km: orbit below the atmosphere '
                f'(a = {self.semi_major_axis_m / 1e3:.1f} km, e = {self.eccentricity})',
            )

    @property
    def perigee_altitude_m(self) -> float:
        """
        ``a(1 − e) − R_E`` [m] above the equatorial radius.

        (a lower bound of the geodetic perigee height).
        """
        return self.semi_major_axis_m * (1.0 - self.eccentricity) - ephemeris.WGS84_A_M

    @property
    def apogee_altitude_m(self) -> float:
        """``a(1 + e) − R_E`` [m] above the equatorial radius."""
        return self.semi_major_axis_m * (1.0 + self.eccentricity) - ephemeris.WGS84_A_M

    @property
    def mean_motion_rad_s(self) -> float:
        """Kozai mean motion ``n = √(μ / a³)`` [rad/s] (what a TLE carries)."""
        return math.sqrt(MU_M3_S2 / self.semi_major_axis_m**3)


def sun_synchronous_inclination_rad(*, semi_major_axis_m: float, eccentricity: float) -> float:
    """
    Inclination [rad] of a sun-synchronous orbit from the J2 nodal-rate condition.

    ``cos i = −Ω̇☉ · 2 a^{7/2} (1 − e²)² / (3 J2 R² √μ)``, with Ω̇☉ the mean Sun's motion
    (one tropical year) and SGP4's WGS-72 μ, J2, R.

    :raises ConfigError: no sun-synchronous inclination exists (a ≳ 12 350 km).
    """
    p = semi_major_axis_m * (1.0 - eccentricity**2)
    n = math.sqrt(MU_M3_S2 / semi_major_axis_m**3)
    cos_i = -SUN_MEAN_MOTION_RAD_S / (1.5 * n * J2 * (EARTH_RADIUS_SGP4_M / p) ** 2)
    if not -1.0 <= cos_i <= 1.0:
        raise ConfigError(
            'semi_major_axis_m',
            f'no sun-synchronous inclination exists for a = {semi_major_axis_m / 1e3:.0f} km',
        )
    return math.acos(cos_i)


def sun_synchronous_elements(
    *,
    epoch_ns: int,
    ltdn_hours: float,
    semi_major_axis_m: float = QSAT_SEMI_MAJOR_AXIS_M,
    eccentricity: float = QSAT_ECCENTRICITY,
    inclination_rad: float | None = None,
    arg_perigee_rad: float = 0.0,
    mean_anomaly_rad: float = 0.0,
) -> OrbitElements:
    """
    Return the mean elements of a sun-synchronous orbit.

    Its descending node is at local time ``ltdn_hours`` at the epoch.

    Defaults are Table 1's a and e. Local (true solar) time at a point of right ascension
    α is ``12 h + (α − α☉)/15°``; the descending node lies at Ω + 180°, so
    ``Ω = α☉ + 15° · LTDN`` (mod 360°), with α☉ the ephemeris Sun's right ascension in
    the TEME frame of the epoch (the frame of SGP4's Ω; its true equator makes RA
    differences equal to longitude differences). With the default ``arg_perigee_rad =
    mean_anomaly_rad = 0`` the satellite is at perigee on the ascending node at the epoch.

    :param ltdn_hours: local time of the descending node [h], 0 ≤ LTDN < 24 (18 = dawn–dusk, 12 =
        noon).
    :param inclination_rad: None → the J2 sun-synchronous value
        (:func:`sun_synchronous_inclination_rad`, 97.375° for Table 1's a, e); Table 1's
        97.5° is :data:`QSAT_INCLINATION_RAD`.
    :raises ConfigError: a bad value (named by its key).
    """
    if (
        isinstance(ltdn_hours, bool)
        or not isinstance(ltdn_hours, (int, float, np.integer, np.floating))
        or not math.isfinite(ltdn_hours)
    ):
        raise ConfigError('ltdn_hours', f'must be a finite number of hours, got {ltdn_hours!r}')
    if not 0.0 <= ltdn_hours < 24.0:
        raise ConfigError('ltdn_hours', f'must be in [0, 24) h, got {ltdn_hours}')
    for key, value in (('semi_major_axis_m', semi_major_axis_m), ('eccentricity', eccentricity)):
        if not math.isfinite(value):
            raise ConfigError(key, f'must be finite, got {value!r}')
    if not 0.0 <= eccentricity < 1.0:
        raise ConfigError(
            'eccentricity', f'must be in [0, 1) for a closed orbit, got {eccentricity}'
        )
    if semi_major_axis_m <= 0.0:
        raise ConfigError('semi_major_axis_m', f'must be > 0, got {semi_major_axis_m} m')
    incl = (
        sun_synchronous_inclination_rad(
            semi_major_axis_m=semi_major_axis_m, eccentricity=eccentricity
        )
        if inclination_rad is None
        else inclination_rad
    )
    try:
        _, dcm_i_teme = ephemeris.frame_dcms(epoch_ns)
        sun_teme = dcm_i_teme[0].T @ ephemeris.sun_position_i_m(epoch_ns)[0]
    except InputError as exc:
        raise ConfigError('epoch_ns', exc.detail) from None
    ra_sun = math.atan2(sun_teme[1], sun_teme[0])
    raan = (ra_sun + ltdn_hours * math.pi / 12.0) % (2.0 * math.pi)
    return OrbitElements(
        epoch_ns=epoch_ns,
        semi_major_axis_m=semi_major_axis_m,
        eccentricity=eccentricity,
        inclination_rad=incl,
        raan_rad=raan,
        arg_perigee_rad=arg_perigee_rad % (2.0 * math.pi),
        mean_anomaly_rad=mean_anomaly_rad % (2.0 * math.pi),
    )


@dataclass(frozen=True)
class OrbitState:
    """
    Propagated states for a batch of stamps.

    :param stamp_ns: ``(N,)`` [ns, UTC].
    :param r_i_m: ``(N, 3)`` position, inertial (GCRS) [m].
    :param v_i_m_s: ``(N, 3)`` velocity, inertial [m/s].
    :param r_e_m: ``(N, 3)`` position, Earth-fixed (ITRS) [m].
    :param v_e_m_s: ``(N, 3)`` velocity relative to the rotating Earth, ITRS axes [m/s].
    :param lat_rad: ``(N,)`` WGS-84 geodetic latitude [rad].
    :param lon_rad: ``(N,)`` longitude [rad], −π…π.
    :param alt_m: ``(N,)`` height above the WGS-84 ellipsoid [m].
    :param dcm_ei: ``(N, 3, 3)`` GCRS → ITRS rotation for the same stamps (reuse it for the field).
    """

    stamp_ns: IntArray
    r_i_m: FloatArray
    v_i_m_s: FloatArray
    r_e_m: FloatArray
    v_e_m_s: FloatArray
    lat_rad: FloatArray
    lon_rad: FloatArray
    alt_m: FloatArray
    dcm_ei: FloatArray


def _tle_checksum_ok(line: str) -> bool:
    total = sum(int(c) if c.isdigit() else (1 if c == '-' else 0) for c in line[:68])
    return line[68].isdigit() and total % 10 == int(line[68])


class Orbit:
    """
    An SGP4 orbit built from :class:`OrbitElements` or from a two-line element set.

    :param elements: mean elements (see :func:`sun_synchronous_elements`).
    :param bstar_per_earth_radii: SGP4 drag term B* [1/earth radii]; 0 = no drag.
    :raises ConfigError: elements SGP4 rejects (its error message is quoted).
    """

    def __init__(self, elements: OrbitElements, *, bstar_per_earth_radii: float = 0.0) -> None:
        if not math.isfinite(bstar_per_earth_radii) or abs(bstar_per_earth_radii) >= 1.0:
            raise ConfigError(
                'bstar_per_earth_radii',
                f'must be finite with |B*| < 1, got {bstar_per_earth_radii!r}',
            )
        days_since_1949 = (elements.epoch_ns // ephemeris.NS_PER_DAY) + (
            ephemeris.UNIX_EPOCH_JD - _EPOCH_1949_JD
        )
        frac_day = (elements.epoch_ns % ephemeris.NS_PER_DAY) / ephemeris.NS_PER_DAY
        sat = Satrec()
        sat.sgp4init(
            WGS72,
            'i',
            0,
            float(days_since_1949) + frac_day,
            float(bstar_per_earth_radii),
            0.0,
            0.0,
            elements.eccentricity,
            elements.arg_perigee_rad,
            elements.inclination_rad,
            elements.mean_anomaly_rad,
            elements.mean_motion_rad_s * 60.0,
            elements.raan_rad,
        )
        if sat.error:
            raise ConfigError(
                'orbit_elements',
                f'SGP4 rejects the elements: {SGP4_ERRORS.get(sat.error, sat.error)}',
            )
        self._sat: Any = sat
        self._elements = elements
        self._bstar = float(bstar_per_earth_radii)

    @classmethod
    def from_elements(
        cls, elements: OrbitElements, *, bstar_per_earth_radii: float = 0.0
    ) -> Orbit:
        """Return the same as the constructor."""
        return cls(elements, bstar_per_earth_radii=bstar_per_earth_radii)

    @classmethod
    def from_tle(cls, line1: str, line2: str) -> Orbit:
        """
        Return an orbit from a NORAD two-line element set.

        (checksums verified, WGS-72, SGP4 "improved" mode).

        :raises ConfigError: malformed line, bad checksum, SGP4 parse error, or an orbit
            below the atmosphere (key ``tle``).
        """
        l1, l2 = line1.rstrip(), line2.rstrip()
        for k, line in ((1, l1), (2, l2)):
            if len(line) != 69 or not line.startswith(f'{k} '):
                raise ConfigError(
                    'tle', f"line {k} must be 69 characters starting with '{k} ', got {line!r}"
                )
            if not _tle_checksum_ok(line):
                raise ConfigError('tle', f'line {k} checksum mismatch: {line!r}')
        sat = Satrec.twoline2rv(l1, l2, WGS72)
        if sat.error:
            raise ConfigError(
                'tle', f'SGP4 rejects the element set: {SGP4_ERRORS.get(sat.error, sat.error)}'
            )
        whole_days = math.floor(sat.jdsatepoch - ephemeris.UNIX_EPOCH_JD)
        frac_days = (sat.jdsatepoch - ephemeris.UNIX_EPOCH_JD - whole_days) + sat.jdsatepochF
        epoch_ns = whole_days * ephemeris.NS_PER_DAY + round(frac_days * ephemeris.NS_PER_DAY)
        n_rad_s = sat.no_kozai / 60.0
        try:
            elements = OrbitElements(
                epoch_ns=epoch_ns,
                semi_major_axis_m=(MU_M3_S2 / n_rad_s**2) ** (1.0 / 3.0),
                eccentricity=sat.ecco,
                inclination_rad=sat.inclo,
                raan_rad=sat.nodeo,
                arg_perigee_rad=sat.argpo,
                mean_anomaly_rad=sat.mo,
            )
        except ConfigError as exc:
            raise ConfigError('tle', f'{exc.key}: {exc.why}') from None
        orbit = cls.__new__(cls)
        orbit._sat = sat
        orbit._elements = elements
        orbit._bstar = float(sat.bstar)
        return orbit

    @property
    def elements(self) -> OrbitElements:
        """Return the mean elements at the epoch."""
        return self._elements

    @property
    def bstar_per_earth_radii(self) -> float:
        """SGP4 drag term B* [1/earth radii]."""
        return self._bstar

    @property
    def orbit_rate_rad_s(self) -> float:
        """
        Mean rate of the argument of latitude, ``Ṁ + ω̇`` from SGP4's secular theory [rad/s].

        The mean angular rate of the satellite about its node line, i.e. of the orbit
        (LVLH) frame about the orbit normal.
        """
        return float(self._sat.mdot + self._sat.argpdot) / 60.0

    @property
    def period_s(self) -> float:
        """
        Nodal (draconic) period ``2π / (Ṁ + ω̇)`` [s].

        The time between ascending-node crossings.
        """
        return 2.0 * math.pi / self.orbit_rate_rad_s

    @property
    def raan_rate_rad_s(self) -> float:
        """
        Secular drift of the node Ω̇ from SGP4 [rad/s].

        (≈ 1.991e-7 for a sun-synchronous orbit).
        """
        return float(self._sat.nodedot) / 60.0

    def propagate_teme(self, stamp_ns: ArrayLike) -> tuple[IntArray, FloatArray, FloatArray]:
        """
        Raw SGP4 output: stamps ``(N,)``, position [m] and velocity [m/s] ``(N, 3)`` in TEME.

        :raises InputError: SGP4 fails at a stamp (e.g. "the satellite has decayed").
        """
        st = ephemeris.as_stamps_ns(stamp_ns)
        days = st // ephemeris.NS_PER_DAY
        jd = ephemeris.UNIX_EPOCH_JD + days.astype(np.float64)
        fr = (st - days * ephemeris.NS_PER_DAY).astype(np.float64) / ephemeris.NS_PER_DAY
        err, r_km, v_km_s = self._sat.sgp4_array(jd, fr)
        bad = np.flatnonzero(err)
        if bad.size:
            k = int(bad[0])
            raise InputError(
                'sgp4',
                f'propagation fails at stamp {int(st[k])} ns '
                f'({(int(st[k]) - self._elements.epoch_ns) / 86_400e9:+.3f} days from the epoch; '
                ''
                f'{bad.size} of {st.size} stamps fail): '
                f'{SGP4_ERRORS.get(int(err[k]), int(err[k]))}',
            )
        return st, np.asarray(r_km) * 1e3, np.asarray(v_km_s) * 1e3

    def propagate(self, stamp_ns: ArrayLike) -> OrbitState:
        """
        Inertial and Earth-fixed states for a batch of stamps (one SGP4 and one skyfield call).

        ``r_i = dcm_i_teme r_teme`` (same for v), then ``r_e = dcm_ei r_i``,
        ``v_e = dcm_ei v_i − ω⊕ × r_e`` and WGS-84 geodetic coordinates.

        :param stamp_ns: int or ``(N,)`` int64 [ns since the UNIX epoch, UTC].
        :raises InputError: SGP4 fails at a stamp, or a stamp outside the ephemeris span.
        """
        st, r_teme, v_teme = self.propagate_teme(stamp_ns)
        dcm_ei, dcm_i_teme = ephemeris.frame_dcms(st)
        r_i = np.einsum('nij,nj->ni', dcm_i_teme, r_teme)
        v_i = np.einsum('nij,nj->ni', dcm_i_teme, v_teme)
        r_e, v_e = ephemeris.eci_to_ecef(st, r_i, v_i, dcm_ei=dcm_ei)
        lat, lon, alt = ephemeris.geodetic_from_ecef(r_e)
        return OrbitState(
            stamp_ns=st,
            r_i_m=r_i,
            v_i_m_s=v_i,
            r_e_m=r_e,
            v_e_m_s=v_e,
            lat_rad=lat,
            lon_rad=lon,
            alt_m=alt,
            dcm_ei=dcm_ei,
        )


__all__ = [
    'EARTH_RADIUS_SGP4_M',
    'J2',
    'MIN_PERIGEE_ALT_M',
    'MU_M3_S2',
    'Orbit',
    'OrbitElements',
    'OrbitState',
    'QSAT_APOGEE_ALT_M',
    'QSAT_ECCENTRICITY',
    'QSAT_INCLINATION_RAD',
    'QSAT_PERIGEE_ALT_M',
    'QSAT_SEMI_MAJOR_AXIS_M',
    'SUN_MEAN_MOTION_RAD_S',
    'sun_synchronous_elements',
    'sun_synchronous_inclination_rad',
]
