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
Geomagnetic field (IGRF through ``ppigrf``) and the magnetometer model.

The field reference vector of Sect. 2.1 ("the International Geomagnetic Reference Field
(IGRF) [12] with precise orbit data"), shared by the simulator and the estimator.

Evaluation
    ``ppigrf.igrf_gc`` (geocentric: radius, colatitude, longitude → B_r, B_θ, B_φ) with
    the IGRF-14 coefficients ppigrf ships (1900–2030). The geocentric entry point avoids a
    geodetic round trip: the spherical components are rotated into ITRS with the
    geocentric unit vectors r̂, θ̂ (south), φ̂ (east) of the same position, an exact
    rotation. The geodetic entry point ``ppigrf.igrf`` (east, north, up w.r.t. the
    ellipsoid) is used only by the tests, to check this rotation independently.

Time
    ppigrf interpolates the coefficients (pandas) on every call and evaluates every date
    against every point, so stamps are grouped by UTC day and each day's points are
    evaluated with the coefficients of that day's noon. The secular variation is
    ≤ ~150 nT/year, so the error of a 12 h offset is ≤ 0.2 nT, three orders below the
    250 nT magnetometer noise (Table 3). The field steps by that much at midnight UTC.

Cost (2-core x86-64, one process): ~11 ms for one point (ppigrf's coefficient set-up), 15–25 µs
per point in a batch (1.3–2 s for a day at 1 Hz), so the simulator should evaluate a pass at once.

Frames: ``e`` = ITRS, ``i`` = GCRS axes, ``b`` = body (see :mod:`ipss_ros.core.frames`).
"""

from __future__ import annotations

from dataclasses import dataclass
import datetime as dt
from functools import lru_cache
import math

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import quat_to_dcm, rotvec_to_quat
from ipss_ros.core.world import ephemeris
import numpy as np
from numpy.typing import ArrayLike, NDArray
import ppigrf
from ppigrf import ppigrf as _ppigrf_module

FloatArray = NDArray[np.float64]

#: Points per ppigrf call (bounds its temporary (points × 208) matrices to ~17 MB).
_CHUNK = 10_000
#: Positions closer to the Earth's centre than this are rejected [m] (IGRF is an internal-field
#: model above the surface).
MIN_RADIUS_M = 6_300e3
#: Smallest colatitude handed to ppigrf [deg]: its B_φ divides by sin θ; 1e-7° is 1 cm at 500 km.
_POLE_GUARD_DEG = 1e-7
_UNIX_EPOCH = dt.datetime(1970, 1, 1)


@lru_cache(maxsize=1)
def igrf_coverage_ns() -> tuple[int, int]:
    """First and last epoch of the IGRF coefficient file ppigrf uses [ns since the UNIX epoch]."""
    g, _ = _ppigrf_module.read_shc(_ppigrf_module.shc_fn)
    first, last = g.index[0].to_pydatetime(), g.index[-1].to_pydatetime()
    return (
        round((first - _UNIX_EPOCH).total_seconds()) * 1_000_000_000,
        round((last - _UNIX_EPOCH).total_seconds()) * 1_000_000_000,
    )


def _igrf_day_date(day: int) -> dt.datetime:
    return _UNIX_EPOCH + dt.timedelta(days=int(day), hours=12)


def field_ecef_t(r_e_m: ArrayLike, stamp_ns: ArrayLike, *, max_degree: int = 13) -> FloatArray:
    """
    ``(N, 3)`` IGRF main field [T] in the Earth-fixed frame (ITRS) at positions ``r_e_m`` [m].

    ``B_e = B_r r̂ + B_θ θ̂ + B_φ φ̂`` from ``ppigrf.igrf_gc``, coefficients at noon UTC
    of each stamp's day (see the module docstring).

    :param r_e_m: ``(3,)`` or ``(N, 3)`` Earth-fixed position [m].
    :param stamp_ns: int or ``(N,)`` [ns since the UNIX epoch, UTC]; one stamp may serve many
        points.
    :param max_degree: highest spherical-harmonic degree, 1 (tilted dipole) … 13 (full IGRF).
    :raises ConfigError: ``max_degree`` outside 1…13.
    :raises InputError: position inside the Earth or non-finite, stamp outside the IGRF coverage.
    """
    if (
        isinstance(max_degree, bool)
        or not isinstance(max_degree, (int, np.integer))
        or not 1 <= max_degree <= 13
    ):
        raise ConfigError('max_degree', f'must be an integer in 1…13, got {max_degree!r}')
    st, r = ephemeris.broadcast_stamps(stamp_ns, r_e_m, name='r_e_m')
    lo, hi = igrf_coverage_ns()
    day = st // ephemeris.NS_PER_DAY
    # the coefficient date (noon) must lie inside the file's range
    if (day.min() * ephemeris.NS_PER_DAY + ephemeris.NS_PER_DAY // 2) < lo or (
        day.max() * ephemeris.NS_PER_DAY + ephemeris.NS_PER_DAY // 2
    ) > hi:
        raise InputError(
            'stamp_ns',
            f'outside the IGRF coefficient range [{lo}, {hi}] ns (1900-01-01 … 2030-01-01)',
        )
    rad = np.linalg.norm(r, axis=1)
    if np.any(rad < MIN_RADIUS_M):
        raise InputError(
            'r_e_m', f"position {rad.min():.0f} m from the Earth's centre is below the surface"
        )
    colat_deg = np.clip(
        np.degrees(np.arccos(np.clip(r[:, 2] / rad, -1.0, 1.0))),
        _POLE_GUARD_DEG,
        180.0 - _POLE_GUARD_DEG,
    )
    lon_deg = np.degrees(np.arctan2(r[:, 1], r[:, 0]))
    r_km = rad / 1e3
    b_sph = np.empty((st.size, 3))  # (B_r, B_θ, B_φ) [nT]
    for d in np.unique(day):
        idx = np.flatnonzero(day == d)
        date = _igrf_day_date(int(d))
        for k in range(0, idx.size, _CHUNK):
            sel = idx[k: k + _CHUNK]
            br, bt, bp = ppigrf.igrf_gc(
                r_km[sel], colat_deg[sel], lon_deg[sel], date, max_degree=int(max_degree)
            )
            b_sph[sel, 0], b_sph[sel, 1], b_sph[sel, 2] = br[0], bt[0], bp[0]
    th, ph = np.radians(colat_deg), np.radians(lon_deg)
    st_, ct, sp, cp = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
    r_hat = np.stack([st_ * cp, st_ * sp, ct], axis=1)
    th_hat = np.stack([ct * cp, ct * sp, -st_], axis=1)
    ph_hat = np.stack([-sp, cp, np.zeros_like(sp)], axis=1)
    b_e_nt = b_sph[:, 0:1] * r_hat + b_sph[:, 1:2] * th_hat + b_sph[:, 2:3] * ph_hat
    return b_e_nt * 1e-9


def field_i_t(
    r_i_m: ArrayLike, stamp_ns: ArrayLike, *, dcm_ei: ArrayLike | None = None, max_degree: int = 13
) -> FloatArray:
    """
    ``(N, 3)`` IGRF field [T] in the inertial frame at inertial positions ``r_i_m`` [m].

    ``B_i = dcm_eiᵀ B_e(dcm_ei r_i)`` with the Earth orientation of
    :mod:`ipss_ros.core.world.ephemeris`.

    :param dcm_ei: precomputed ``(N, 3, 3)`` rotation for the same stamps (e.g.
        ``OrbitState.dcm_ei``).
    :param max_degree: as for :func:`field_ecef_t`.
    """
    st, r = ephemeris.broadcast_stamps(stamp_ns, r_i_m, name='r_i_m')
    r_e = ephemeris.eci_to_ecef(st, r, dcm_ei=dcm_ei)
    b_e = field_ecef_t(r_e, st, max_degree=max_degree)
    return ephemeris.ecef_to_eci(st, b_e, dcm_ei=dcm_ei)


def _vec3(key: str, value: ArrayLike) -> tuple[float, float, float]:
    a = np.asarray(value, dtype=float)
    if a.shape != (3,):
        raise ConfigError(key, f'expected 3 values, got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ConfigError(key, 'must be finite')
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class MagnetometerModel:
    """
    Three-axis magnetometer: misalignment, scale, bias and white noise (Table 3: 250 nT).

    ``m = (I + diag s) R(δ)ᵀ B_b + b + n``, ``n ~ N(0, σ² I)``: the sensor axes are the body
    axes turned by the small rotation vector δ (``misalignment_rad``, body frame), each axis has
    a scale-factor error ``s`` (``scale_error``, fraction), and the reading is reported on the
    nominal (body) axes.

    :param noise_t: σ per axis [T] (the paper's "magnetometer measurement error", read as 1σ per
        axis).
    :param bias_t: constant bias, sensor axes [T].
    :param misalignment_rad: rotation vector of the sensor axes w.r.t. the body axes [rad].
    :param scale_error: scale-factor error per sensor axis [-] (0.01 = +1 %).
    :raises ConfigError: negative/non-finite noise, malformed bias or misalignment (|δ| ≥ π),
        a scale error outside ±0.5.
    """

    noise_t: float = 250e-9
    bias_t: tuple[float, float, float] = (0.0, 0.0, 0.0)
    misalignment_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale_error: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if (
            not isinstance(self.noise_t, (int, float, np.integer, np.floating))
            or not math.isfinite(self.noise_t)
            or self.noise_t < 0.0
        ):
            raise ConfigError('noise_t', f'must be a finite σ >= 0 T, got {self.noise_t!r}')
        object.__setattr__(self, 'noise_t', float(self.noise_t))
        object.__setattr__(self, 'bias_t', _vec3('bias_t', self.bias_t))
        mis = _vec3('misalignment_rad', self.misalignment_rad)
        if math.hypot(*mis) >= math.pi:
            raise ConfigError(
                'misalignment_rad', f'rotation angle must be < π rad, got {math.hypot(*mis)}'
            )
        object.__setattr__(self, 'misalignment_rad', mis)
        scale = _vec3('scale_error', self.scale_error)
        if max(abs(x) for x in scale) > 0.5:
            raise ConfigError('scale_error', f'each axis must be within ±0.5, got {list(scale)}')
        object.__setattr__(self, 'scale_error', scale)

    @property
    def dcm_sb(self) -> FloatArray:
        """Body → sensor axes rotation ``R(δ)ᵀ``."""
        return quat_to_dcm(rotvec_to_quat(np.asarray(self.misalignment_rad))).T

    @property
    def gain_sb(self) -> FloatArray:
        """Body field → reading (without bias and noise): ``(I + diag s) R(δ)ᵀ``."""
        return np.diag(1.0 + np.asarray(self.scale_error)) @ self.dcm_sb

    def measure(self, mag_b_t: ArrayLike, rng: np.random.Generator) -> FloatArray:
        """
        Return a reading [T] of the true body-frame field ``mag_b_t``.

        (``(3,)`` or ``(N, 3)``; same shape out).

        :param rng: the caller's seeded generator (one normal draw per axis and sample).
        :raises InputError: wrong shape or non-finite field.
        """
        b = np.asarray(mag_b_t, dtype=float)
        if b.shape[-1:] != (3,) or b.ndim > 2:
            raise InputError('mag_b_t', f'expected shape (3,) or (N, 3), got {b.shape}')
        if not np.all(np.isfinite(b)):
            raise InputError('mag_b_t', 'contains NaN or Inf')
        gain = self.dcm_sb if not any(self.scale_error) else self.gain_sb
        out = b @ gain.T + np.asarray(self.bias_t)
        if self.noise_t > 0.0:
            out = out + rng.normal(0.0, self.noise_t, size=out.shape)
        return out


__all__ = ['MIN_RADIUS_M', 'MagnetometerModel', 'field_ecef_t', 'field_i_t', 'igrf_coverage_ns']
