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
Sun ephemeris, Earth orientation and eclipse geometry (skyfield + JPL DE421, offline).

The one module the simulator (``truth_sim``) and the attitude estimator
(``sun_mag_attitude``) take their sun reference vector and their inertial ↔ Earth-fixed
rotation from, so both sides agree to the last bit. The paper's reference vectors come
"from the sun ephemeris [11] ... with precise orbit data" (Sect. 2.1); here that is JPL
DE421 read by skyfield from the ``skyfield_data`` package (no download, no network).

Frames (see :mod:`ipss_ros.core.frames`): ``i`` = GCRS axes (``eci``), ``e`` = ITRS
(``ecef``). ``dcm_ei`` maps inertial coordinates into Earth-fixed ones,
``v_e = dcm_ei @ v_i``.

Time
    Stamps are integer nanoseconds since the UNIX epoch, UTC (a ROS header stamp). UNIX
    time counts every UTC day as 86 400 s, so ``days = stamp // 86 400 s`` is the UTC
    calendar day and the remainder the UTC time of day; skyfield turns that into TT/TDB
    with its built-in leap-second table and into UT1 with its built-in ΔT (IERS) table.
    A stamp inside a positive leap second is ambiguous in UNIX time and maps onto the
    following second.

Models and their accuracy (all far below the IPSS's ~1.5° and the 250 nT magnetometer)
    * Sun: astrometric geocentric position, i.e. light-time corrected (the retarded
      position that both the shadow geometry and the sensor see); annual aberration
      (≤ 20.5″) only when asked for, through the observer's velocity in
      :func:`sun_direction_from_sat_i`.
    * Earth orientation: skyfield's ITRS rotation, i.e. IAU 2006 precession, nutation,
      Greenwich apparent sidereal time from UT1, and polar motion from the IERS
      ``finals2000A.all`` shipped with ``skyfield_data`` (held at its last value beyond the
      file's end; polar motion is ≤ 0.5″). The nutation series is IAU 2000B (the truncated
      77-term series skyfield's own almanac uses for speed) instead of IAU 2000A: the two
      differ by ~1 mas, and 2000A costs ~5 s per 86 400 stamps against ~0.25 s.
    * Eclipse: conical umbra/penumbra of an oblate (WGS-84) Earth without atmosphere.

Speed
    Every public function takes a batch of stamps and makes one skyfield evaluation for
    it. :func:`ephemeris_table` computes the sun position, Earth's barycentric velocity
    and ``dcm_ei`` together; the other functions accept those as keyword arguments so a
    caller that precomputes a pass pays skyfield once. Loading DE421 and the IERS file
    (~0.1 s) happens once per process, on first use.
"""

from __future__ import annotations

from dataclasses import dataclass
import threading
from typing import Any, overload
import warnings

from ipss_ros.core.errors import InputError
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Nanoseconds in a UTC day of UNIX time.
NS_PER_DAY = 86_400_000_000_000
#: Julian date (UTC) of the UNIX epoch 1970-01-01T00:00:00Z.
UNIX_EPOCH_JD = 2440587.5
#: Astronomical unit [m] (IAU 2012, exact).
AU_M = 149_597_870_700.0
#: Nominal solar radius [m] (IAU 2015 Resolution B3).
SUN_RADIUS_M = 695_700e3
#: Speed of light [m/s].
SPEED_OF_LIGHT_M_S = 299_792_458.0
#: Rotation rate of the Earth w.r.t. inertial space [rad/s]: the IAU 2000 Earth-rotation-angle rate
#: 2π · 1.00273781191135448 / 86 400 s (per UT1 second; the length-of-day excess changes it by ≤
#: 3e-8).
EARTH_ROTATION_RATE_RAD_S = 2.0 * np.pi * 1.00273781191135448 / 86_400.0
#: WGS-84 equatorial radius [m] and flattening.
WGS84_A_M = 6_378_137.0
WGS84_F = 1.0 / 298.257223563

_DAY_S = 86_400.0


@dataclass(frozen=True)
class _Skyfield:
    """What is loaded once per process."""

    ts: Any
    earth: Any
    sun: Any
    itrs: Any
    teme: Any
    wgs84: Any
    iau2000b_radians: Any
    add_aberration: Any
    stamp_min_ns: int
    stamp_max_ns: int


_LOCK = threading.Lock()
_CACHE: list[_Skyfield] = []


def _skyfield() -> _Skyfield:
    """Load skyfield, DE421 and the IERS polar-motion table once (thread-safe, lazy)."""
    if _CACHE:
        return _CACHE[0]
    with _LOCK:
        if _CACHE:
            return _CACHE[0]
        from skyfield.api import Loader, wgs84
        from skyfield.data import iers
        from skyfield.framelib import itrs
        from skyfield.nutationlib import iau2000b_radians
        from skyfield.relativity import add_aberration
        from skyfield.sgp4lib import TEME
        from skyfield_data import get_skyfield_data_path

        with warnings.catch_warnings():
            # skyfield_data warns that its finals2000A.all is past its "expiry" date. The file
            # is used only for polar motion (≤ 0.5″), held at its last value beyond its end;
            # time scales come from skyfield's built-in tables, not from this file.
            warnings.filterwarnings(
                'ignore', message=r'The file .* has expired', category=RuntimeWarning
            )
            path = get_skyfield_data_path()
        load = Loader(path, expire=False, verbose=False)
        ts = load.timescale(builtin=True)
        with load.open('finals2000A.all') as f:
            iers.install_polar_motion_table(ts, iers.parse_x_y_dut1_from_finals_all(f))
        planets = load('de421.bsp')
        start_jd = max(seg.spk_segment.start_jd for seg in planets.segments)
        end_jd = min(seg.spk_segment.end_jd for seg in planets.segments)
        # one day of margin on each side for TDB − UTC and the light time
        stamp_min_ns = int(np.ceil((start_jd + 1.0 - UNIX_EPOCH_JD) * _DAY_S)) * 1_000_000_000
        stamp_max_ns = int(np.floor((end_jd - 1.0 - UNIX_EPOCH_JD) * _DAY_S)) * 1_000_000_000
        data = _Skyfield(
            ts=ts,
            earth=planets['earth'],
            sun=planets['sun'],
            itrs=itrs,
            teme=TEME,
            wgs84=wgs84,
            iau2000b_radians=iau2000b_radians,
            add_aberration=add_aberration,
            stamp_min_ns=stamp_min_ns,
            stamp_max_ns=stamp_max_ns,
        )
        _CACHE.append(data)
        return data


# --------------------------------------------------------------------------- stamps and time


def as_stamps_ns(stamp_ns: ArrayLike) -> IntArray:
    """
    Validate ``(N,)`` int64 stamps [ns since the UNIX epoch, UTC] from an int or 1-D integer array.

    :raises InputError: non-integer dtype, more than one dimension, empty, or outside the
        DE421 span (1899-07-30 … 2053-10-08).
    """
    a = np.asarray(stamp_ns)
    if a.dtype.kind not in 'iu':
        raise InputError(
            'stamp_ns', f'expected integer nanoseconds since the UNIX epoch, got dtype {a.dtype}'
        )
    if a.ndim > 1:
        raise InputError('stamp_ns', f'expected a scalar or a 1-D array, got shape {a.shape}')
    a = np.atleast_1d(a).astype(np.int64, copy=False)
    if a.size == 0:
        raise InputError('stamp_ns', 'empty stamp array')
    sky = _skyfield()
    lo, hi = int(a.min()), int(a.max())
    if lo < sky.stamp_min_ns or hi > sky.stamp_max_ns:
        bad = lo if lo < sky.stamp_min_ns else hi
        raise InputError(
            'stamp_ns',
            f'{bad} ns is outside the DE421 ephemeris span [{sky.stamp_min_ns}, '
            f'{sky.stamp_max_ns}] ns',
        )
    return a


def broadcast_stamps(
    stamp_ns: ArrayLike, v: ArrayLike, *, name: str = 'vector'
) -> tuple[IntArray, FloatArray]:
    """
    Stamps ``(N,)`` and vectors ``(N, 3)`` broadcast against each other.

    (one stamp or one vector may be shared).

    :raises InputError: wrong vector shape, non-finite vector, or N mismatch.
    """
    st = as_stamps_ns(stamp_ns)
    arr = np.asarray(v, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(name, f'expected shape (3,) or (N, 3), got {np.shape(v)}')
    if not np.all(np.isfinite(arr)):
        raise InputError(name, 'contains NaN or Inf')
    n = max(st.size, arr.shape[0])
    if st.size not in (1, n) or arr.shape[0] not in (1, n):
        raise InputError(name, f'{arr.shape[0]} vectors do not match {st.size} stamps')
    return np.broadcast_to(st, (n,)), np.broadcast_to(arr, (n, 3))


def skyfield_time(stamp_ns: ArrayLike) -> Any:
    """
    Skyfield ``Time`` array for UTC stamps [ns since the UNIX epoch].

    The UTC day number and the time of day are passed separately so no precision is lost
    (skyfield keeps a two-part Julian date internally).
    """
    st = as_stamps_ns(stamp_ns)
    days = st // NS_PER_DAY
    second = (st - days * NS_PER_DAY).astype(np.float64) / 1e9
    return _skyfield().ts.utc(1970, 1, 1 + days, 0, 0, second)


def _fast_nutation(t: Any) -> Any:
    """Install the IAU 2000B nutation on ``t`` before any rotation matrix is built."""
    if '_nutation_angles_radians' not in t.__dict__:
        t._nutation_angles_radians = _skyfield().iau2000b_radians(t)
    return t


def _readonly(a: NDArray[Any]) -> NDArray[Any]:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------- sun


@dataclass(frozen=True)
class EphemerisTable:
    """
    Everything time-dependent for a batch of stamps, from one skyfield evaluation.

    :param stamp_ns: ``(N,)`` stamps [ns, UTC].
    :param sun_i_m: ``(N, 3)`` astrometric (light-time corrected) Sun position relative to
        the Earth's centre, inertial (GCRS) axes [m].
    :param earth_v_bcrs_m_s: ``(N, 3)`` Earth's velocity w.r.t. the solar-system barycentre
        [m/s] (for aberration).
    :param dcm_ei: ``(N, 3, 3)`` GCRS → ITRS rotation, ``v_e = dcm_ei @ v_i``.
    """

    stamp_ns: IntArray
    sun_i_m: FloatArray
    earth_v_bcrs_m_s: FloatArray
    dcm_ei: FloatArray


def ephemeris_table(stamp_ns: ArrayLike) -> EphemerisTable:
    """
    Sun position, Earth velocity and Earth orientation for a batch of stamps (one skyfield call).

    Precompute a whole pass with this and pass ``sun_i_m=`` / ``dcm_ei=`` to the other
    functions. Source of the reference vectors of Sect. 2.1 ("sun ephemeris [11]").
    """
    st = as_stamps_ns(stamp_ns)
    sky = _skyfield()
    t = _fast_nutation(skyfield_time(st))
    earth_at = sky.earth.at(t)
    sun_i_m = earth_at.observe(sky.sun).position.m.T
    v_e = earth_at.velocity.m_per_s.T
    dcm = np.moveaxis(sky.itrs.rotation_at(t), -1, 0)
    return EphemerisTable(
        stamp_ns=_readonly(st.copy()),
        sun_i_m=_readonly(sun_i_m),
        earth_v_bcrs_m_s=_readonly(v_e),
        dcm_ei=_readonly(dcm),
    )


def sun_position_i_m(stamp_ns: ArrayLike) -> FloatArray:
    """
    ``(N, 3)`` Sun position relative to the Earth's centre, inertial (GCRS) axes [m].

    Astrometric (light-time corrected) DE421 position; the reference sun vector of
    Sect. 2.1 before the parallax correction of :func:`sun_direction_from_sat_i`.
    """
    sky = _skyfield()
    t = skyfield_time(stamp_ns)
    return np.ascontiguousarray(sky.earth.at(t).observe(sky.sun).position.m.T)


def sun_direction_i(stamp_ns: ArrayLike) -> FloatArray:
    """``(N, 3)`` unit vector Earth centre → Sun, inertial axes."""
    p = sun_position_i_m(stamp_ns)
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def sun_distance_au(stamp_ns: ArrayLike) -> FloatArray:
    """``(N,)`` Earth-centre–Sun distance [au] (0.983 at perihelion … 1.017 at aphelion)."""
    return np.linalg.norm(sun_position_i_m(stamp_ns), axis=1) / AU_M


def solar_irradiance_ratio(
    stamp_ns: ArrayLike, *, r_i_m: ArrayLike | None = None, sun_i_m: ArrayLike | None = None
) -> FloatArray:
    """
    ``(N,)`` solar irradiance relative to its value at 1 au, ``(1 au / d)²``.

    The "seasonal variation of about 3.4 % due to the Earth's elliptic orbit" of Sect. 2.2
    (±3.4 %, 6.7 % peak to peak). ``d`` is the Earth-centre distance, or the satellite's
    when ``r_i_m`` [m, inertial] is given (a ≤ 1e-4 relative difference).

    :param sun_i_m: precomputed :attr:`EphemerisTable.sun_i_m` for the same stamps.
    """
    if sun_i_m is None:
        sun = sun_position_i_m(stamp_ns)
    else:
        _, sun = broadcast_stamps(stamp_ns, sun_i_m, name='sun_i_m')
    if r_i_m is not None:
        _, r = broadcast_stamps(stamp_ns, r_i_m, name='r_i_m')
        sun = np.broadcast_to(sun, r.shape) - r
    d = np.linalg.norm(sun, axis=1)
    return (AU_M / d) ** 2


def sun_direction_from_sat_i(
    stamp_ns: ArrayLike,
    r_i_m: ArrayLike,
    *,
    v_i_m_s: ArrayLike | None = None,
    sun_i_m: ArrayLike | None = None,
    earth_v_bcrs_m_s: ArrayLike | None = None,
) -> FloatArray:
    """
    ``(N, 3)`` unit vector satellite → Sun in inertial axes (parallax-corrected).

    ``sun_i − r_i`` with the astrometric geocentric Sun position: the satellite's offset
    from the Earth's centre turns the direction by up to |r|/d ≈ 4.6e-5 rad at 500 km.
    The light-time difference between the satellite and the Earth's centre (≤ 23 ms) moves
    the Sun by < 1 km, ~5e-12 rad, and is neglected.

    With ``v_i_m_s`` (the satellite's inertial velocity [m/s]) the apparent direction is
    returned instead: relativistic aberration (skyfield's ``add_aberration``) with the
    satellite's barycentric velocity, Earth's DE421 velocity plus ``v_i_m_s`` (≤ 20.5″
    annual + ≤ 5″ orbital).

    :param r_i_m: ``(3,)`` or ``(N, 3)`` satellite position, inertial [m].
    :param sun_i_m: precomputed :attr:`EphemerisTable.sun_i_m` for the same stamps.
    :param earth_v_bcrs_m_s: precomputed :attr:`EphemerisTable.earth_v_bcrs_m_s` (used with
        ``v_i_m_s``).
    """
    st, r = broadcast_stamps(stamp_ns, r_i_m, name='r_i_m')
    want_velocity = v_i_m_s is not None and earth_v_bcrs_m_s is None
    if sun_i_m is None or want_velocity:
        sun_table, v_earth_table = _sun_only_table(st)
    else:
        sun_table = v_earth_table = np.empty((0, 3))
    sun = sun_table if sun_i_m is None else broadcast_stamps(st, sun_i_m, name='sun_i_m')[1]
    rel = sun - r
    if v_i_m_s is not None:
        _, v = broadcast_stamps(st, v_i_m_s, name='v_i_m_s')
        v_earth = (
            v_earth_table
            if earth_v_bcrs_m_s is None
            else broadcast_stamps(st, earth_v_bcrs_m_s, name='earth_v_bcrs_m_s')[1]
        )
        pos_au = np.ascontiguousarray((rel / AU_M).T)
        vel_au_d = np.ascontiguousarray(((v_earth + v) * _DAY_S / AU_M).T)
        light_time_d = np.linalg.norm(rel, axis=1) / SPEED_OF_LIGHT_M_S / _DAY_S
        _skyfield().add_aberration(pos_au, vel_au_d, light_time_d)  # in place
        rel = pos_au.T
    return rel / np.linalg.norm(rel, axis=1, keepdims=True)


def _sun_only_table(st: IntArray) -> tuple[FloatArray, FloatArray]:
    sky = _skyfield()
    t = skyfield_time(st)
    earth_at = sky.earth.at(t)
    return earth_at.observe(sky.sun).position.m.T, earth_at.velocity.m_per_s.T


# --------------------------------------------------------------------------- Earth orientation


def eci_to_ecef_dcm(stamp_ns: ArrayLike) -> FloatArray:
    """
    ``(N, 3, 3)`` ``dcm_ei``: GCRS → ITRS rotation (``v_e = dcm_ei @ v_i``).

    Skyfield's ITRS frame: precession–nutation (IAU 2006/2000B), Earth rotation from UT1
    and polar motion (IERS finals2000A.all).
    """
    sky = _skyfield()
    t = _fast_nutation(skyfield_time(stamp_ns))
    return np.ascontiguousarray(np.moveaxis(sky.itrs.rotation_at(t), -1, 0))


def frame_dcms(stamp_ns: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """
    ``(dcm_ei, dcm_i_teme)``, both ``(N, 3, 3)``, from one skyfield ``Time``.

    ``dcm_i_teme`` maps SGP4's True-Equator-Mean-Equinox coordinates into the inertial
    frame (``v_i = dcm_i_teme @ v_teme``; skyfield's ``TEME`` frame, AIAA 2006-6753
    Appendix C). TEME's own rotation rate (precession, ~1e-11 rad/s) is neglected for
    velocities, as skyfield does.
    """
    sky = _skyfield()
    t = _fast_nutation(skyfield_time(stamp_ns))
    dcm_ei = np.moveaxis(sky.itrs.rotation_at(t), -1, 0)
    dcm_teme_i = np.moveaxis(sky.teme.rotation_at(t), -1, 0)
    return np.ascontiguousarray(dcm_ei), np.ascontiguousarray(np.swapaxes(dcm_teme_i, 1, 2))


def _dcm_for(st: IntArray, dcm_ei: ArrayLike | None) -> FloatArray:
    if dcm_ei is None:
        return eci_to_ecef_dcm(st)
    d = np.asarray(dcm_ei, dtype=float)
    if d.ndim == 2:
        d = d[None]
    if d.shape[1:] != (3, 3) or d.shape[0] not in (1, st.size):
        raise InputError('dcm_ei', f'expected (3, 3) or ({st.size}, 3, 3), got {d.shape}')
    return np.broadcast_to(d, (st.size, 3, 3))


def earth_angular_velocity_e(stamp_ns: ArrayLike) -> FloatArray:
    """
    ``(N, 3)`` angular velocity of the ITRS w.r.t. the inertial frame, ITRS axes [rad/s].

    :data:`EARTH_ROTATION_RATE_RAD_S` about the Celestial Intermediate Pole, which polar
    motion tilts from the ITRS z axis by ``(x_p, −y_p)`` (≤ 0.5″, i.e. ≤ 1e-3 m/s in ω × r).
    The pole's precession–nutation rate (~1e-11 rad/s) is neglected.
    """
    t = skyfield_time(stamp_ns)
    w = t.polar_motion_matrix()  # ITRS ← TIRS; its third column is the CIP in ITRS axes
    axis = np.moveaxis(np.asarray(w), -1, 0)[:, :, 2]
    return EARTH_ROTATION_RATE_RAD_S * axis


@overload
def eci_to_ecef(
    stamp_ns: ArrayLike, r_i_m: ArrayLike, v_i_m_s: None = None, *, dcm_ei: ArrayLike | None = None
) -> FloatArray: ...


@overload
def eci_to_ecef(
    stamp_ns: ArrayLike, r_i_m: ArrayLike, v_i_m_s: ArrayLike, *, dcm_ei: ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]: ...


def eci_to_ecef(
    stamp_ns: ArrayLike,
    r_i_m: ArrayLike,
    v_i_m_s: ArrayLike | None = None,
    *,
    dcm_ei: ArrayLike | None = None,
) -> FloatArray | tuple[FloatArray, FloatArray]:
    """
    Rotate inertial → Earth-fixed: position ``r_e = dcm_ei r_i``, and velocity if given.

    With ``v_i_m_s``, ``v_e = dcm_ei v_i − ω⊕ × r_e`` (ω⊕ from :func:`earth_angular_velocity_e`).

    :param dcm_ei: precomputed ``(N, 3, 3)`` rotation for the same stamps.
    :return: ``r_e_m`` ``(N, 3)``, or ``(r_e_m, v_e_m_s)`` when a velocity is given.
    """
    st, r = broadcast_stamps(stamp_ns, r_i_m, name='r_i_m')
    d = _dcm_for(st, dcm_ei)
    r_e = np.einsum('nij,nj->ni', d, r)
    if v_i_m_s is None:
        return r_e
    _, v = broadcast_stamps(st, v_i_m_s, name='v_i_m_s')
    v_e = np.einsum('nij,nj->ni', d, v) - np.cross(earth_angular_velocity_e(st), r_e)
    return r_e, v_e


@overload
def ecef_to_eci(
    stamp_ns: ArrayLike, r_e_m: ArrayLike, v_e_m_s: None = None, *, dcm_ei: ArrayLike | None = None
) -> FloatArray: ...


@overload
def ecef_to_eci(
    stamp_ns: ArrayLike, r_e_m: ArrayLike, v_e_m_s: ArrayLike, *, dcm_ei: ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]: ...


def ecef_to_eci(
    stamp_ns: ArrayLike,
    r_e_m: ArrayLike,
    v_e_m_s: ArrayLike | None = None,
    *,
    dcm_ei: ArrayLike | None = None,
) -> FloatArray | tuple[FloatArray, FloatArray]:
    """
    Rotate Earth-fixed → inertial: position ``r_i = dcm_eiᵀ r_e``, and velocity if given.

    With ``v_e_m_s``, ``v_i = dcm_eiᵀ (v_e + ω⊕ × r_e)``.

    :return: ``r_i_m`` ``(N, 3)``, or ``(r_i_m, v_i_m_s)`` when a velocity is given.
    """
    st, r = broadcast_stamps(stamp_ns, r_e_m, name='r_e_m')
    d = _dcm_for(st, dcm_ei)
    r_i = np.einsum('nji,nj->ni', d, r)
    if v_e_m_s is None:
        return r_i
    _, v = broadcast_stamps(st, v_e_m_s, name='v_e_m_s')
    v_i = np.einsum('nji,nj->ni', d, v + np.cross(earth_angular_velocity_e(st), r))
    return r_i, v_i


# --------------------------------------------------------------------------- geodesy


def geodetic_from_ecef(r_e_m: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """
    WGS-84 geodetic ``(lat_rad, lon_rad, alt_m)``, each ``(N,)``, of Earth-fixed positions [m].

    The fixed-point latitude iteration skyfield's ``Geoid`` uses (Heiskanen–Moritz), run
    to convergence (each step shrinks the error by ~e² ≈ 0.0067, so 6 steps reach
    < 1e-12 rad from the geocentric start), with the height from the form that stays
    exact at the poles, ``h = p cos φ + z sin φ − a √(1 − e² sin² φ)``. Skyfield's public
    API needs a time-tagged celestial position; this works on bare ITRS vectors.
    """
    r = np.asarray(r_e_m, dtype=float)
    if r.ndim == 1:
        r = r[None, :]
    if r.ndim != 2 or r.shape[1] != 3:
        raise InputError('r_e_m', f'expected shape (3,) or (N, 3), got {np.shape(r_e_m)}')
    if not np.all(np.isfinite(r)):
        raise InputError('r_e_m', 'contains NaN or Inf')
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    a = WGS84_A_M
    e2 = WGS84_F * (2.0 - WGS84_F)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p)
    for _ in range(6):
        s = np.sin(lat)
        n = a / np.sqrt(1.0 - e2 * s * s)
        lat = np.arctan2(z + n * e2 * s, p)
    s, c = np.sin(lat), np.cos(lat)
    alt = p * c + z * s - a * np.sqrt(1.0 - e2 * s * s)
    lon = np.arctan2(y, x)
    return lat, lon, alt


def ecef_from_geodetic(*, lat_rad: ArrayLike, lon_rad: ArrayLike, alt_m: ArrayLike) -> FloatArray:
    """
    ``(N, 3)`` Earth-fixed position [m] of WGS-84 geodetic coordinates.

    (skyfield's ``wgs84.latlon``).
    """
    lat, lon, alt = np.broadcast_arrays(
        *(np.atleast_1d(np.asarray(v, dtype=float)) for v in (lat_rad, lon_rad, alt_m))
    )
    pos = _skyfield().wgs84.latlon(np.degrees(lat), np.degrees(lon), elevation_m=alt)
    return np.ascontiguousarray(np.asarray(pos.itrs_xyz.m).reshape(3, -1).T)


# --------------------------------------------------------------------------- eclipse


def _hidden_disc_fraction(theta_s: FloatArray, theta_e: FloatArray, sep: FloatArray) -> FloatArray:
    """
    Return the fraction of a disc of angular radius ``theta_s`` that a second disc hides.

    The second disc has radius ``theta_e`` and its centre is ``sep`` away (the overlapping-circles
    area; flat-sky approximation, fine for the 0.27° solar disc).
    """
    out = np.zeros_like(sep)
    full = sep <= theta_e - theta_s  # sun disc entirely behind the Earth: umbra
    annular = sep <= theta_s - theta_e  # Earth disc entirely inside the sun disc
    part = (sep < theta_s + theta_e) & ~full & ~annular
    out[full] = 1.0
    out[annular] = (theta_e[annular] / theta_s[annular]) ** 2
    a, b, c = theta_s[part], theta_e[part], sep[part]
    ca = np.clip((c * c + a * a - b * b) / (2.0 * c * a), -1.0, 1.0)
    cb = np.clip((c * c + b * b - a * a) / (2.0 * c * b), -1.0, 1.0)
    k = np.sqrt(np.clip((-c + a + b) * (c + a - b) * (c - a + b) * (c + a + b), 0.0, None))
    area = a * a * np.arccos(ca) + b * b * np.arccos(cb) - 0.5 * k
    out[part] = np.clip(area / (np.pi * a * a), 0.0, 1.0)
    return out


def eclipse_fraction(
    stamp_ns: ArrayLike,
    r_i_m: ArrayLike,
    *,
    sun_i_m: ArrayLike | None = None,
    dcm_ei: ArrayLike | None = None,
) -> FloatArray:
    """
    ``(N,)`` fraction of the solar disc visible from the satellite.

    1 full sun, 0 umbra, in between penumbra.

    Conical shadow (Montenbruck & Gill, *Satellite Orbits*, Sect. 3.4.2): the angular
    radii of the Sun, ``asin(R_sun / |s|)``, and of the Earth, ``asin(R_E / |r|)``, their
    angular separation as seen from the satellite, and the overlapping-discs area. The
    Earth is the WGS-84 ellipsoid: stretching space by ``a/b`` along the Earth's axis
    (the ITRS z axis, row 3 of ``dcm_ei``) turns it into a sphere of radius ``a`` and
    maps straight rays onto straight rays, so the umbra and penumbra boundaries stay
    exact. No atmosphere (refraction and absorption shift the boundary by a few km).

    :param r_i_m: ``(3,)`` or ``(N, 3)`` satellite position, inertial [m].
    :param sun_i_m: precomputed :attr:`EphemerisTable.sun_i_m` for the same stamps.
    :param dcm_ei: precomputed :attr:`EphemerisTable.dcm_ei` for the same stamps.
    :raises InputError: a position inside the Earth.
    """
    st, r = broadcast_stamps(stamp_ns, r_i_m, name='r_i_m')
    if sun_i_m is None and dcm_ei is None:
        table = ephemeris_table(st)
        sun, d = table.sun_i_m, table.dcm_ei
    else:
        sun = (
            sun_position_i_m(st)
            if sun_i_m is None
            else broadcast_stamps(st, sun_i_m, name='sun_i_m')[1]
        )
        d = _dcm_for(st, dcm_ei)
    pole_i = d[:, 2, :]
    stretch = 1.0 / (1.0 - WGS84_F) - 1.0
    r_s = r + stretch * np.sum(r * pole_i, axis=1, keepdims=True) * pole_i
    sun_s = sun + stretch * np.sum(sun * pole_i, axis=1, keepdims=True) * pole_i
    r_norm = np.linalg.norm(r_s, axis=1)
    if np.any(r_norm < WGS84_A_M):
        raise InputError(
            'r_i_m', f'position inside the Earth (|r| = {np.linalg.norm(r, axis=1).min():.0f} m)'
        )
    to_sun = sun_s - r_s
    d_sun = np.linalg.norm(to_sun, axis=1)
    theta_e = np.arcsin(np.clip(WGS84_A_M / r_norm, 0.0, 1.0))
    theta_s = np.arcsin(SUN_RADIUS_M / d_sun)
    to_earth = -r_s
    sep = np.arctan2(
        np.linalg.norm(np.cross(to_earth, to_sun), axis=1), np.sum(to_earth * to_sun, axis=1)
    )
    return 1.0 - _hidden_disc_fraction(theta_s, theta_e, sep)


def in_eclipse(
    stamp_ns: ArrayLike,
    r_i_m: ArrayLike,
    *,
    threshold: float = 1.0,
    sun_i_m: ArrayLike | None = None,
    dcm_ei: ArrayLike | None = None,
) -> NDArray[np.bool_]:
    """
    ``(N,)`` True where the visible solar fraction is below ``threshold``.

    The default 1.0 flags penumbra and umbra (any part of the disc hidden); 1e-9 flags
    the umbra only.
    """
    return eclipse_fraction(stamp_ns, r_i_m, sun_i_m=sun_i_m, dcm_ei=dcm_ei) < threshold


__all__ = [
    'AU_M',
    'EARTH_ROTATION_RATE_RAD_S',
    'EphemerisTable',
    'NS_PER_DAY',
    'SUN_RADIUS_M',
    'UNIX_EPOCH_JD',
    'WGS84_A_M',
    'WGS84_F',
    'as_stamps_ns',
    'broadcast_stamps',
    'earth_angular_velocity_e',
    'eci_to_ecef',
    'eci_to_ecef_dcm',
    'ecef_from_geodetic',
    'ecef_to_eci',
    'eclipse_fraction',
    'ephemeris_table',
    'frame_dcms',
    'geodetic_from_ecef',
    'in_eclipse',
    'skyfield_time',
    'solar_irradiance_ratio',
    'sun_direction_from_sat_i',
    'sun_direction_i',
    'sun_distance_au',
    'sun_position_i_m',
]
