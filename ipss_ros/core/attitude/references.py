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
Reference vectors for attitude determination: the orbit at any stamp, and the Sun and field there.

The attitude estimator receives GNSS fixes (position and velocity in the inertial frame)
at their own rate and stamps; the sun and magnetometer measurements come at other stamps.
:class:`OrbitBuffer` keeps recent fixes and returns the state at a measurement's stamp:

* between two fixes: cubic Hermite interpolation of position with the velocities as
  end slopes (exact for the ~1e-3 rad of orbit arc between 1 Hz fixes to millimetres);
* after the newest fix (or before the oldest), up to ``max_extrapolation_s``: propagation
  with the central field plus J2 (RK4, 1 s steps) from the nearest fix;
* otherwise :class:`InputError` ``missing_orbit``.

A fix must be physically possible (:func:`check_orbit_state`: finite, a radius of an Earth
orbit, a speed below the escape speed there) and stamped after the last one; the stamps go
through a :class:`~ipss_ros.core.stamps.StampGate`, so one fix stamped far ahead cannot hold
every later fix back (a run of increasing older fixes replaces it, see the gate).

:func:`reference_vectors_i` gives the unit Sun direction (skyfield + DE421, the same
:mod:`ephemeris` module ``truth_sim`` uses) and the IGRF field at that position.
:class:`ReferenceCache` does the same for a stream of stamps: ppigrf costs ~15 ms per call
whatever the number of points (it interpolates its coefficient table each time), so the
field is evaluated in one call along the next ``horizon_s`` of J2-predicted orbit
and interpolated from there while the actual position stays close to the prediction. The
geocentric Sun position (skyfield costs ~0.8 ms per call) is tabulated at the same sample
times and interpolated linearly: over a 10 s interval the Sun moves 2e-6 rad as seen from
the Earth, so the chord departs from the arc by ``d θ² / 8`` ≈ 0.1 m of 1.5e11 m (7e-13 rad);
the parallax ``sun_i − r_i`` is then taken with the actual position.
"""

from __future__ import annotations

from bisect import bisect_left
from collections import deque
from dataclasses import dataclass

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.stamps import StampGate
from ipss_ros.core.world import ephemeris, magfield
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
MU_EARTH_M3_S2 = 3.986004418e14
#: EGM96 / WGS-84 J2 and equatorial radius [m] (the oblateness term; the pole is taken as the
#: inertial z axis, ~0.3° from the true pole of date: a 0.5 % error on a 1e-2 m/s² term).
J2_EARTH = 1.08262668e-3
R_EARTH_M = 6378137.0
#: A GNSS position outside this range of radii [m] is not an Earth orbit (``implausible_orbit``).
MIN_ORBIT_RADIUS_M = 6.3e6
MAX_ORBIT_RADIUS_M = 5e7
#: A GNSS speed above this multiple of the escape speed sqrt(2 mu / r) at the fix's radius is
#: not a bound orbit (``implausible_orbit``); the 1 % covers a GNSS velocity error of ~100 m/s.
MAX_SPEED_OVER_ESCAPE = 1.01
#: A magnetometer reading above this norm [T] is not the geomagnetic field (``implausible_field``):
#: IGRF peaks at ~6.6e-5 T on the ground, ~5e-5 T in low orbit.
MAX_FIELD_NORM_T = 1e-4


def check_orbit_state(r_i_m: FloatArray, v_i_m_s: FloatArray) -> None:
    """
    Raise unless ``(r, v)`` [m, m/s] can be a satellite's state in a bound Earth orbit.

    :raises InputError: ``nonfinite_orbit`` (NaN/Inf) or ``implausible_orbit`` (radius outside
        ``MIN_ORBIT_RADIUS_M``..``MAX_ORBIT_RADIUS_M``, or faster than the escape speed there).
    """
    if not (np.all(np.isfinite(r_i_m)) and np.all(np.isfinite(v_i_m_s))):
        raise InputError('nonfinite_orbit', 'GNSS position or velocity is NaN/Inf')
    radius = float(np.linalg.norm(r_i_m))
    if not MIN_ORBIT_RADIUS_M < radius < MAX_ORBIT_RADIUS_M:
        raise InputError('implausible_orbit', f'|r| = {radius / 1e3:.1f} km is not an Earth orbit')
    speed = float(np.linalg.norm(v_i_m_s))
    v_escape = float(np.sqrt(2.0 * MU_EARTH_M3_S2 / radius))
    if speed > MAX_SPEED_OVER_ESCAPE * v_escape:
        raise InputError(
            'implausible_orbit',
            f'|v| = {speed:.6g} m/s exceeds the escape speed {v_escape:.0f} m/s '
            f'at |r| = {radius / 1e3:.1f} km',
        )


def plausible_orbit_states(r_i_m: FloatArray, v_i_m_s: FloatArray) -> NDArray[np.bool_]:
    """:func:`check_orbit_state` over ``(N, 3)`` finite states: True where it would pass."""
    radius = np.linalg.norm(r_i_m, axis=1)
    speed = np.linalg.norm(v_i_m_s, axis=1)
    ok = (radius > MIN_ORBIT_RADIUS_M) & (radius < MAX_ORBIT_RADIUS_M)
    with np.errstate(divide='ignore', invalid='ignore'):
        ok &= speed <= MAX_SPEED_OVER_ESCAPE * np.sqrt(
            2.0 * MU_EARTH_M3_S2 / np.where(ok, radius, 1.0)
        )
    return ok


def check_field_b_t(mag_b_t: FloatArray) -> None:
    """
    Raise if a finite magnetometer reading [T] is stronger than any geomagnetic field.

    :raises InputError: ``implausible_field`` (norm above :data:`MAX_FIELD_NORM_T`).
    """
    norm = float(np.linalg.norm(mag_b_t))
    if np.isfinite(norm) and norm > MAX_FIELD_NORM_T:  # NaN/Inf: the pipeline's invalid_vector
        raise InputError(
            'implausible_field',
            f"|B| = {norm:.3g} T is above {MAX_FIELD_NORM_T:g} T: not the Earth's field",
        )


@dataclass(frozen=True)
class OrbitFix:
    """One GNSS fix: stamp [ns], position [m] and velocity [m/s] in the inertial frame."""

    stamp_ns: int
    r_i_m: FloatArray
    v_i_m_s: FloatArray


def _propagate_j2(r: FloatArray, v: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """
    RK4 propagation (central field + J2) over ``dt_s`` (either sign) in steps of at most 1 s.

    J2 moves a 500 km orbit by ~1 km from the two-body path in 300 s; with it the SGP4 orbit
    (J2–J4, drag) is followed to metres over the reference cache's 300 s segments.
    """
    n = max(1, int(np.ceil(abs(dt_s))))
    h = dt_s / n
    k_j2 = 1.5 * J2_EARTH * MU_EARTH_M3_S2 * R_EARTH_M**2

    def acc(x: FloatArray) -> FloatArray:
        r2 = float(x @ x)
        rn = np.sqrt(r2)
        z2 = x[2] * x[2] / r2
        f = k_j2 / (r2 * r2 * rn)
        return -MU_EARTH_M3_S2 * x / (r2 * rn) - f * x * np.array(
            [1.0 - 5.0 * z2, 1.0 - 5.0 * z2, 3.0 - 5.0 * z2]
        )

    for _ in range(n):
        k1r, k1v = v, acc(r)
        k2r, k2v = v + 0.5 * h * k1v, acc(r + 0.5 * h * k1r)
        k3r, k3v = v + 0.5 * h * k2v, acc(r + 0.5 * h * k2r)
        k4r, k4v = v + h * k3v, acc(r + h * k3r)
        r = r + h / 6.0 * (k1r + 2 * k2r + 2 * k3r + k4r)
        v = v + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return r, v


class OrbitBuffer:
    """
    Recent GNSS fixes and the orbit state at any stamp between or shortly after them.

    :param max_fixes: fixes kept (oldest dropped).
    :param max_gap_s: two fixes further apart than this are not interpolated between.
    :param max_extrapolation_s: how far beyond the fixes the J2 propagation is trusted.
    """

    def __init__(
        self, *, max_fixes: int = 120, max_gap_s: float = 30.0, max_extrapolation_s: float = 30.0
    ) -> None:
        if max_fixes < 2:
            raise ConfigError('orbit_buffer_size', 'must be >= 2')
        if not max_gap_s > 0.0:
            raise ConfigError('orbit_max_gap_s', 'must be > 0')
        if not max_extrapolation_s >= 0.0:
            raise ConfigError('orbit_max_extrapolation_s', 'must be >= 0')
        self.max_gap_ns = int(max_gap_s * 1e9)
        self.max_extrapolation_ns = int(max_extrapolation_s * 1e9)
        self._fixes: deque[OrbitFix] = deque(maxlen=max_fixes)
        self._gate = StampGate(
            out_of_order_reason='out_of_order_orbit',
            duplicate_reason='out_of_order_orbit',
            what='GNSS stamp',
        )

    @property
    def reanchors(self) -> int:
        """
        How often a run of older fixes replaced fixes stamped ahead of them.

        (the stamp gate's count).
        """
        return self._gate.reanchors

    def __len__(self) -> int:
        return len(self._fixes)

    def add(self, *, stamp_ns: int, r_i_m: ArrayLike, v_i_m_s: ArrayLike) -> None:
        """
        Add a fix; raises :class:`InputError` for a non-physical or out-of-order one.

        (:func:`check_orbit_state`, then the stamp gate: ``zero_stamp``, ``negative_stamp``,
        ``out_of_order_orbit``). A fix that re-anchors the gate drops the fixes stamped after it.
        """
        r = np.asarray(r_i_m, dtype=float).reshape(3)
        v = np.asarray(v_i_m_s, dtype=float).reshape(3)
        check_orbit_state(r, v)
        self._gate.check(stamp_ns)
        if self._gate.reanchoring:
            while self._fixes and self._fixes[-1].stamp_ns >= stamp_ns:
                self._fixes.pop()
        self._gate.accept(stamp_ns)
        self._fixes.append(OrbitFix(stamp_ns, r, v))

    @property
    def max_fixes(self) -> int:
        """How many fixes are kept (the oldest is dropped first)."""
        return int(self._fixes.maxlen or 0)

    def replace(self, fixes: list[OrbitFix]) -> None:
        """
        Hold exactly ``fixes``.

        (already checked, in stamp order; the last ``max_fixes`` are kept).
        """
        self._fixes.clear()
        self._fixes.extend(fixes)
        self._gate = StampGate(
            out_of_order_reason='out_of_order_orbit',
            duplicate_reason='out_of_order_orbit',
            what='GNSS stamp',
        )
        if self._fixes:
            self._gate.accept(self._fixes[-1].stamp_ns)

    def state_at(self, stamp_ns: int) -> tuple[FloatArray, FloatArray]:
        """
        ``(r_i_m, v_i_m_s)`` at ``stamp_ns``.

        :class:`InputError` ``missing_orbit`` if unknown.
        """
        fixes = self._fixes
        if not fixes:
            raise InputError('missing_orbit', 'no GNSS fix received yet')
        stamps = [f.stamp_ns for f in fixes]
        k = bisect_left(stamps, stamp_ns)
        if k < len(stamps) and stamps[k] == stamp_ns:
            f = fixes[k]
            return f.r_i_m.copy(), f.v_i_m_s.copy()
        if 0 < k < len(stamps) and stamps[k] - stamps[k - 1] <= self.max_gap_ns:
            a, b = fixes[k - 1], fixes[k]
            return hermite(
                a.stamp_ns, a.r_i_m, a.v_i_m_s, b.stamp_ns, b.r_i_m, b.v_i_m_s, stamp_ns
            )
        nearest = (
            fixes[-1]
            if k >= len(stamps)
            else (
                fixes[0]
                if k == 0
                else min((fixes[k - 1], fixes[k]), key=lambda f: abs(f.stamp_ns - stamp_ns))
            )
        )
        dt_ns = stamp_ns - nearest.stamp_ns
        if abs(dt_ns) > self.max_extrapolation_ns:
            raise InputError(
                'missing_orbit',
                f'no GNSS fix within {self.max_extrapolation_ns / 1e9:g} s of the stamp (nearest '
                f'{dt_ns / 1e9:+.1f} s)',
            )
        return _propagate_j2(nearest.r_i_m, nearest.v_i_m_s, dt_ns / 1e9)


def hermite(
    t_a_ns: ArrayLike,
    r_a: ArrayLike,
    v_a: ArrayLike,
    t_b_ns: ArrayLike,
    r_b: ArrayLike,
    v_b: ArrayLike,
    t_ns: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """
    Interpolate position [m] and velocity [m/s] at ``t_ns`` by a cubic Hermite.

    Between the states at ``t_a_ns`` and ``t_b_ns`` (stamps scalar or ``(N,)``, vectors ``(3,)``
    or ``(N, 3)``).
    """
    t_a = np.asarray(t_a_ns)
    span = np.asarray(t_b_ns) - t_a
    h = (span / 1e9)[..., None]
    u = ((np.asarray(t_ns) - t_a) / span)[..., None]
    h00, h10, h01, h11 = (
        2 * u**3 - 3 * u**2 + 1,
        u**3 - 2 * u**2 + u,
        -2 * u**3 + 3 * u**2,
        u**3 - u**2,
    )
    r = h00 * r_a + h10 * h * v_a + h01 * r_b + h11 * h * v_b
    d00, d10, d01, d11 = (
        6 * u**2 - 6 * u,
        3 * u**2 - 4 * u + 1,
        -6 * u**2 + 6 * u,
        3 * u**2 - 2 * u,
    )
    v = (d00 * r_a + d01 * r_b) / h + d10 * v_a + d11 * v_b
    return r, v


class ReferenceCache:
    """
    Sun direction and IGRF field along the orbit, with the field evaluated in batches.

    :param horizon_s: length of each predicted segment [s].
    :param step_s: spacing of the field samples in a segment [s] (linear interpolation
        between them: the field changes by ~3e-4 of itself per second of orbit, so the
        interpolation error at 10 s spacing is ~1e-6 relative, ~0.05 nT).
    :param max_position_error_m: a stamp whose actual position is further than this from
        the segment's prediction starts a new segment (the field gradient is ~0.02 nT/m).
    """

    def __init__(
        self,
        *,
        horizon_s: float = 300.0,
        step_s: float = 10.0,
        max_position_error_m: float = 100.0,
    ) -> None:
        self.horizon_ns = int(horizon_s * 1e9)
        self.step_s = step_s
        self.max_position_error_m = max_position_error_m
        self._t: NDArray[np.int64] | None = None
        self._r: FloatArray | None = None
        self._v: FloatArray | None = None
        self._b: FloatArray | None = None
        self._sun_m: FloatArray | None = None
        self.evaluations = 0

    def vectors_i(
        self, stamp_ns: int, r_i_m: ArrayLike, v_i_m_s: ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """Return (unit satellite→Sun direction, IGRF field [T]) in the inertial frame."""
        r = np.asarray(r_i_m, dtype=float).reshape(3)
        if not self._covers(stamp_ns, r):
            self._predict(stamp_ns, r, np.asarray(v_i_m_s, dtype=float).reshape(3))
        assert self._t is not None and self._b is not None and self._sun_m is not None
        k = min(int(np.searchsorted(self._t, stamp_ns, side='right')) - 1, len(self._t) - 2)
        u = (stamp_ns - self._t[k]) / (self._t[k + 1] - self._t[k])
        sun = (1.0 - u) * self._sun_m[k] + u * self._sun_m[k + 1] - r
        return sun / np.sqrt(sun @ sun), (1.0 - u) * self._b[k] + u * self._b[k + 1]

    def _covers(self, stamp_ns: int, r: FloatArray) -> bool:
        if self._t is None or self._r is None or not self._t[0] <= stamp_ns <= self._t[-1]:
            return False
        assert self._v is not None
        k = min(int(np.searchsorted(self._t, stamp_ns, side='right')) - 1, len(self._t) - 2)
        predicted, _ = hermite(
            self._t[k],
            self._r[k],
            self._v[k],
            self._t[k + 1],
            self._r[k + 1],
            self._v[k + 1],
            stamp_ns,
        )  # a chord would sag |r| (n Δt)² / 8 ≈ 100 m at 10 s
        return float(np.linalg.norm(predicted - r)) < self.max_position_error_m

    def _predict(self, stamp_ns: int, r: FloatArray, v: FloatArray) -> None:
        n = int(self.horizon_ns / (self.step_s * 1e9)) + 1
        t = stamp_ns + np.round(np.arange(n) * self.step_s * 1e9).astype(np.int64)
        rs = np.empty((n, 3))
        vs = np.empty((n, 3))
        rs[0], vs[0] = r, v
        for j in range(1, n):
            rs[j], vs[j] = _propagate_j2(rs[j - 1], vs[j - 1], self.step_s)
        self._t, self._r, self._v, self._b = t, rs, vs, magfield.field_i_t(rs, t)
        self._sun_m = ephemeris.sun_position_i_m(t)
        self.evaluations += 1


def reference_vectors_i(stamp_ns: int, r_i_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Return (unit satellite→Sun direction, IGRF field [T]) in the inertial frame."""
    r = np.asarray(r_i_m, dtype=float).reshape(1, 3)
    st = np.array([stamp_ns], dtype=np.int64)
    sun = ephemeris.sun_direction_from_sat_i(st, r)[0]
    field = magfield.field_i_t(r, st)[0]
    return sun, field
