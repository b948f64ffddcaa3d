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
Surface-force torques on the Q-SAT sphere.

Aerodynamic drag and solar radiation pressure (truth only).

The attitude filter models gravity gradient and magnetic torques
(:mod:`ipss_ros.core.world.dynamics`); these two it does not, so the simulator adds them to the
truth only.

Q-SAT is a sphere of 510 mm diameter and 23 kg (Table 1): both forces act through the
geometric centre whatever the attitude (drag along the flow, radiation pressure away from the
Sun for a uniformly reflecting sphere), so they give a torque only through the offset of the
centre of pressure (the sphere's centre) from the centre of mass::

    τ_b = r_cp,b × R(q)ᵀ F_i

Drag (Vallado, *Fundamentals of Astrodynamics and Applications*, 4th ed., §8.6.2; Wertz,
*Spacecraft Attitude Determination and Control*, §17.2)::

    F_i = −½ ρ C_D A |v_rel| v_rel,   v_rel = v_i − ω_E × r_i   (co-rotating atmosphere)

with the density ``ρ`` of NRLMSIS 2.1 (``pymsis``; Emmert et al., Earth Space Sci. 8, 2021)
at the geodetic position, for the given solar flux F10.7 and geomagnetic index Ap (no space-
weather download). ``C_D`` = 2.2 (free-molecular flow, the usual value for a compact body).
At 500 km and moderate activity ρ ≈ 1e-13…1e-12 kg/m³, so with A = 0.204 m² and a 5 mm offset the
torque is ~1e-9…1e-8 N·m.

Solar radiation pressure (Montenbruck & Gill, *Satellite Orbits*, §3.4; a sphere: the
reflected part is symmetric and only the radial ``C_R`` term remains)::

    F_i = −P_sun (1 au / d)² ν C_R A ŝ_i,   P_sun = 4.56e-6 N/m²

with ``ŝ`` the unit satellite → Sun direction and ``ν`` the visible fraction of the solar disc;
``C_R`` = 1 + reflectivity (1.3: a few tenths of specular/diffuse reflection). About 6e-9 N·m
with a 5 mm offset.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from ipss_ros.core.errors import ConfigError
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Solar radiation pressure at 1 au [N/m²] (1361 W/m² / c).
SOLAR_PRESSURE_1AU_N_M2 = 4.56e-6
#: Earth rotation rate [rad/s] (IERS), for the co-rotating atmosphere.
EARTH_RATE_RAD_S = 7.292115e-5
#: Cross-section of the 510 mm Q-SAT sphere [m²] (Table 1).
QSAT_CROSS_SECTION_M2 = math.pi * 0.255**2

_UNIX_EPOCH = np.datetime64('1970-01-01T00:00:00', 'ns')


def _vec3(key: str, value: ArrayLike) -> tuple[float, float, float]:
    a = np.asarray(value, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ConfigError(key, f'expected 3 finite values, got {np.asarray(value).tolist()}')
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class SurfaceForceConfig:
    """
    Which surface-force torques act on the truth, and the sphere's properties.

    :param aerodynamic: add the drag torque.
    :param solar_pressure: add the radiation-pressure torque.
    :param cp_offset_b_m: centre of pressure (the sphere's centre) w.r.t. the centre of mass,
        body frame [m] (a few mm for a balanced small satellite).
    :param area_m2: cross-section [m²].
    :param drag_coefficient: ``C_D`` [-].
    :param radiation_coefficient: ``C_R`` [-] (1 = black, 2 = mirror).
    :param f107_sfu: daily and 81-day solar flux F10.7 for NRLMSIS [sfu].
    :param ap: daily geomagnetic index Ap for NRLMSIS [-].
    """

    aerodynamic: bool = False
    solar_pressure: bool = False
    cp_offset_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    area_m2: float = QSAT_CROSS_SECTION_M2
    drag_coefficient: float = 2.2
    radiation_coefficient: float = 1.3
    f107_sfu: float = 80.0
    ap: float = 10.0

    def __post_init__(self) -> None:
        object.__setattr__(self, 'cp_offset_b_m', _vec3('cp_offset_b_m', self.cp_offset_b_m))
        if math.hypot(*self.cp_offset_b_m) > 0.255:
            raise ConfigError(
                'cp_offset_b_m', 'the centre of pressure must lie inside the 0.255 m sphere'
            )
        for key, lo, hi in (
            ('area_m2', 0.0, 100.0),
            ('drag_coefficient', 0.0, 10.0),
            ('radiation_coefficient', 0.0, 2.0),
            ('f107_sfu', 60.0, 400.0),
            ('ap', 0.0, 400.0),
        ):
            value = float(getattr(self, key))
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ConfigError(key, f'must be in [{lo}, {hi}], got {value}')
            object.__setattr__(self, key, value)

    @property
    def enabled(self) -> bool:
        """Return True when any torque acts (a zero offset gives none)."""
        return (self.aerodynamic or self.solar_pressure) and any(self.cp_offset_b_m)


def atmosphere_density_kg_m3(
    stamps_ns: ArrayLike,
    *,
    lat_rad: ArrayLike,
    lon_rad: ArrayLike,
    alt_m: ArrayLike,
    f107_sfu: float,
    ap: float,
) -> FloatArray:
    """
    ``(N,)`` total mass density [kg/m³] of NRLMSIS 2.1 (``pymsis``) along a track.

    :param lat_rad: geodetic latitude, :param lon_rad: longitude, :param alt_m: height above
        the WGS-84 ellipsoid, each ``(N,)``; F10.7 (daily = 81-day mean) and Ap fixed.
    """
    import pymsis  # only when a drag torque is configured

    st = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
    dates = _UNIX_EPOCH + st.astype('timedelta64[ns]')
    n = st.size
    out = pymsis.calculate(
        dates,
        np.degrees(np.asarray(lon_rad, dtype=float)),
        np.degrees(np.asarray(lat_rad, dtype=float)),
        np.asarray(alt_m, dtype=float) / 1e3,
        np.full(n, f107_sfu),
        np.full(n, f107_sfu),
        np.full((n, 7), ap),
    )
    rho = np.asarray(out, dtype=float).reshape(n, -1)[:, 0]
    if not np.all(np.isfinite(rho) & (rho >= 0.0)):
        raise ConfigError('atmosphere', 'NRLMSIS returned a non-finite density')
    return rho


def drag_force_i_n(
    *,
    density_kg_m3: float,
    r_i_m: ArrayLike,
    v_i_m_s: ArrayLike,
    area_m2: float,
    drag_coefficient: float,
) -> FloatArray:
    """
    Drag force [N], inertial axes, on a sphere in the co-rotating atmosphere.

    (module docstring).
    """
    r = np.asarray(r_i_m, dtype=float)
    v = np.asarray(v_i_m_s, dtype=float)
    v_rel = v - np.cross([0.0, 0.0, EARTH_RATE_RAD_S], r)
    return -0.5 * density_kg_m3 * drag_coefficient * area_m2 * float(np.linalg.norm(v_rel)) * v_rel


def solar_pressure_force_i_n(
    *, sun_i: ArrayLike, irradiance_ratio: float, area_m2: float, radiation_coefficient: float
) -> FloatArray:
    """
    Radiation-pressure force [N], inertial axes, on a sphere.

    :param sun_i: unit satellite → Sun direction.
    :param irradiance_ratio: ``(1 au / d)²`` × visible fraction of the disc (0 in umbra).
    """
    return (
        -SOLAR_PRESSURE_1AU_N_M2
        * irradiance_ratio
        * radiation_coefficient
        * area_m2
        * np.asarray(sun_i, dtype=float)
    )


__all__ = [
    'EARTH_RATE_RAD_S',
    'QSAT_CROSS_SECTION_M2',
    'SOLAR_PRESSURE_1AU_N_M2',
    'SurfaceForceConfig',
    'atmosphere_density_kg_m3',
    'drag_force_i_n',
    'solar_pressure_force_i_n',
]
