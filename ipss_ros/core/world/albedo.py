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
Earth albedo irradiance on each sun-sensor cell (numpy only).

The paper (Section 3.1, part 4, Figs. 9–13) treats Earth albedo as the dominant disturbance of
the IPSS cells: up to ≈ 25 % of the solar constant at 500 km near the spring equinox and ≈ 40 %
near the summer solstice (Figs. 10 and 11), with a direction and a strength that depend on the
reflectivity under the satellite (Fig. 9, TOMS-EP). This module implements the standard cell-wise
model of Bhanderi & Bak ("Modeling Earth Albedo for Satellites in Earth Orbit", AIAA GNC 2005;
the Earth Albedo Toolbox) that the Basilisk ``albedo`` environment module also uses:

* The Earth is a sphere of radius :data:`EARTH_RADIUS_M` = 6371.01 km (the Earth Albedo Toolbox's
  mean radius). Map latitudes are taken as latitudes on that sphere, as in the toolbox.
* Each reflectivity grid cell ``k`` (centre unit vector ``c_k``, area
  ``dA_k = R² Δλ (sin φ_k+ − sin φ_k−)``, reflectivity ``ρ_k``) that is sunlit
  (``cos sza_k = c_k · s > 0``, Sun at infinity) and visible from the satellite
  (``cos view_k = c_k · (r − R c_k) / d_k > 0``) reflects as a Lambertian diffuser::

      E_k / E_sun = ρ_k cos(sza_k) cos(view_k) dA_k / (π d_k²)

  arriving from ``u_k = (R c_k − r) / d_k`` (satellite → cell).
* Cell ``j`` of the sensor with outward normal ``n_j`` receives
  ``E_j / E_sun = Σ_k (E_k / E_sun) · response(u_k · n_j)``; ``response`` maps the cosine of
  incidence to the relative response (the plain cosine by default, the IPSS Kelly response in
  the simulator).

The sum runs only over the grid cells inside the visibility cap (angular radius
``arccos(R / |r|)`` around the sub-satellite point): a latitude band of rows, and in each row the
longitude window of the cap's half-width in that row (wrapping at ±180°; the whole row when the row
lies inside the cap, as around a pole under the satellite). When the whole cap is in night the
call returns at once. Cell-centre quadrature, as in the toolbox: next to a pole, where cells are
slivers, this costs ≈ 1 % against the exact integral at 300 km (≈ 3e-5 elsewhere). Everything is in
the Earth-fixed frame ``e`` (see :mod:`ipss_ros.core.frames`), lengths in metres.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import math
from pathlib import Path
import weakref

from ipss_ros.core.errors import ConfigError, InputError
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Spherical Earth radius [m]: the mean radius of the Earth Albedo Toolbox (Bhanderi & Bak 2005).
EARTH_RADIUS_M = 6371.01e3

#: TOMS-EP map files: rows run over longitude, columns over latitude (see :func:`load_toms_map`).
TOMS_N_LON = 288
TOMS_N_LAT = 180

#: A cell response: cosine of incidence (any shape) → relative response (same shape, 1 at normal
#: incidence).
Response = Callable[[FloatArray], FloatArray]

# Zonal (latitude-band) model of the Earth's reflectivity used when no map file is given.
# Values: area-weighted means over 5° latitude bands of the TOMS-EP mean reflectivity map
# distributed with the Earth Albedo Toolbox (Fig. 9 of the paper), rounded to 0.01; band centres
# from −87.5° to +87.5°. Tropics/subtropics 0.18–0.26, mid-latitudes 0.3–0.5, polar caps 0.85–0.91.
_ZONAL_LAT_DEG = np.arange(-87.5, 90.0, 5.0)
_ZONAL_REFLECTIVITY = np.array(
    [
        0.91,
        0.90,
        0.88,
        0.84,
        0.69,
        0.50,
        0.42,
        0.39,
        0.37,
        0.34,
        0.30,
        0.25,
        0.22,
        0.20,
        0.20,
        0.21,
        0.22,
        0.22,
        0.24,
        0.26,
        0.19,
        0.18,
        0.19,
        0.21,
        0.25,
        0.28,
        0.32,
        0.37,
        0.40,
        0.42,
        0.46,
        0.53,
        0.61,
        0.70,
        0.79,
        0.85,
    ]
)


def cosine_response(cos_inc: FloatArray) -> FloatArray:
    """
    Ideal flat-plate response: the cosine of incidence clipped at 0 (no light from behind).

    :param cos_inc: cosine of the angle between the incoming direction and the cell normal.
    :return: relative response, 1 at normal incidence (the plain cosine law: Eq. (4) with a = 0).
    """
    return np.clip(cos_inc, 0.0, None)


def _readonly(a: ArrayLike) -> FloatArray:
    out = np.array(a, dtype=float, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class ReflectivityMap:
    """
    Earth reflectivity on a regular latitude/longitude grid of cell centres.

    ``lat_rad`` must be the cell centres ``−π/2 + (i + ½) π / n_lat`` (ascending, cells
    covering the whole sphere); ``lon_rad`` any ``n_lon`` centres spaced ``2π / n_lon`` apart
    (ascending). ``reflectivity[i, j]`` (fraction, 0…1) belongs to ``(lat_rad[i], lon_rad[j])``;
    ``std`` (optional, same shape, fraction) is its day-to-day standard deviation. The arrays are
    copied and made read-only. Instances compare and hash by identity.
    """

    lat_rad: FloatArray
    lon_rad: FloatArray
    reflectivity: FloatArray
    std: FloatArray | None = None

    def __post_init__(self) -> None:
        lat = _readonly(self.lat_rad)
        lon = _readonly(self.lon_rad)
        refl = _readonly(self.reflectivity)
        if lat.ndim != 1 or lat.size < 1:
            raise ConfigError('lat_rad', f'expected a non-empty 1-D array, got shape {lat.shape}')
        if lon.ndim != 1 or lon.size < 1:
            raise ConfigError('lon_rad', f'expected a non-empty 1-D array, got shape {lon.shape}')
        n_lat, n_lon = lat.size, lon.size
        expected_lat = -0.5 * np.pi + (np.arange(n_lat) + 0.5) * (np.pi / n_lat)
        if not np.allclose(lat, expected_lat, rtol=0.0, atol=1e-9):
            raise ConfigError(
                'lat_rad',
                f'expected the {n_lat} ascending cell centres −π/2 + (i + ½)·π/{n_lat} of a '
                'global grid',
            )
        if not np.all(np.isfinite(lon)) or (
            n_lon > 1 and not np.allclose(np.diff(lon), 2.0 * np.pi / n_lon, rtol=0.0, atol=1e-9)
        ):
            raise ConfigError(
                'lon_rad', f'expected {n_lon} ascending centres spaced 2π/{n_lon} apart'
            )
        if refl.shape != (n_lat, n_lon):
            raise ConfigError(
                'reflectivity', f'expected shape ({n_lat}, {n_lon}), got {refl.shape}'
            )
        if not np.all(np.isfinite(refl)) or refl.min() < 0.0 or refl.max() > 1.0:
            raise ConfigError('reflectivity', 'values must be finite fractions in [0, 1]')
        object.__setattr__(self, 'lat_rad', lat)
        object.__setattr__(self, 'lon_rad', lon)
        object.__setattr__(self, 'reflectivity', refl)
        if self.std is not None:
            std = _readonly(self.std)
            if std.shape != (n_lat, n_lon):
                raise ConfigError('std', f'expected shape ({n_lat}, {n_lon}), got {std.shape}')
            if not np.all(np.isfinite(std)) or std.min() < 0.0 or std.max() > 1.0:
                raise ConfigError('std', 'values must be finite fractions in [0, 1]')
            object.__setattr__(self, 'std', std)

    @property
    def n_lat(self) -> int:
        """Return the number of latitude rows."""
        return int(self.lat_rad.size)

    @property
    def n_lon(self) -> int:
        """Return the number of longitude columns."""
        return int(self.lon_rad.size)

    @property
    def dlat_rad(self) -> float:
        """Latitude extent of a cell [rad]."""
        return math.pi / self.n_lat

    @property
    def dlon_rad(self) -> float:
        """Longitude extent of a cell [rad]."""
        return 2.0 * math.pi / self.n_lon


def cell_areas_m2(refl_map: ReflectivityMap, *, radius_m: float = EARTH_RADIUS_M) -> FloatArray:
    """
    Area [m²] of one grid cell in each latitude row, ``R² Δλ (sin φ+ − sin φ−)`` (sums to 4πR²).

    :param refl_map: the grid.
    :param radius_m: sphere radius [m].
    :return: shape ``(n_lat,)``.
    """
    half = 0.5 * refl_map.dlat_rad
    lat = refl_map.lat_rad
    return radius_m**2 * refl_map.dlon_rad * (np.sin(lat + half) - np.sin(lat - half))


def _cell_unit_vectors_e(refl_map: ReflectivityMap) -> FloatArray:
    lat = refl_map.lat_rad[:, None]
    lon = refl_map.lon_rad[None, :]
    return np.stack(
        np.broadcast_arrays(np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)),
        axis=-1,
    )


def _read_toms_table(path: Path, *, mean_map: bool) -> FloatArray:
    if not path.is_file():
        raise ConfigError(str(path), 'reflectivity map file not found')
    try:
        table = np.loadtxt(path, dtype=float, ndmin=2)
    except ValueError as exc:
        raise ConfigError(str(path), f'not a whitespace-separated numeric table ({exc})') from exc
    except OSError as exc:
        raise ConfigError(str(path), f'cannot be read ({exc})') from exc
    if table.shape != (TOMS_N_LON, TOMS_N_LAT):
        hint = ' (transposed?)' if table.shape == (TOMS_N_LAT, TOMS_N_LON) else ''
        raise ConfigError(
            str(path),
            f'expected {TOMS_N_LON} rows (longitude) × {TOMS_N_LAT} columns (latitude), '
            f'got {table.shape[0]} × {table.shape[1]}{hint}',
        )
    if not np.all(np.isfinite(table)):
        raise ConfigError(str(path), 'contains non-finite values')
    if table.min() < 0.0 or table.max() > 100.0:
        raise ConfigError(
            str(path),
            f'values must be percent in [0, 100], found {table.min():.4g} … {table.max():.4g}',
        )
    if mean_map and table.max() <= 1.0:
        raise ConfigError(
            str(path), f'values look like fractions (max {table.max():.4g}); expected percent'
        )
    # rows: longitude −179.375° … +179.375° (east positive); columns: latitude +89.5° … −89.5°
    # (north to south) — established from the data, see test_core_albedo.py::test_toms_orientation.
    return table.T[::-1, :] / 100.0


def load_toms_map(mean_path: str | Path, std_path: str | Path | None = None) -> ReflectivityMap:
    """
    Read the TOMS-EP mean (and optionally standard-deviation) reflectivity maps (Fig. 9).

    The files (Earth Albedo Toolbox / Basilisk ``earthReflectivity{Mean,Std}_1p25x1.dat``) are
    288 rows × 180 whitespace-separated columns in percent. Orientation found in the data: a row
    is a longitude, −179.375° + 1.25°·row (east positive); a column is a latitude,
    +89.5° − 1°·column (north first): Greenland, Antarctica bright, Sahara, Arabia, Kalahari and
    Australia dark, the ITCZ cloud band near 5° N.

    :param mean_path: mean reflectivity file.
    :param std_path: standard-deviation file (same layout), or ``None``.
    :return: the map with ascending latitude, fractions 0…1.
    :raises ConfigError: a file is missing, unreadable, not 288 × 180, or out of [0, 100] %.
    """
    mean = _read_toms_table(Path(mean_path), mean_map=True)
    std = None if std_path is None else _read_toms_table(Path(std_path), mean_map=False)
    lat = -0.5 * np.pi + (np.arange(TOMS_N_LAT) + 0.5) * (np.pi / TOMS_N_LAT)
    lon = -np.pi + (np.arange(TOMS_N_LON) + 0.5) * (2.0 * np.pi / TOMS_N_LON)
    return ReflectivityMap(lat_rad=lat, lon_rad=lon, reflectivity=mean, std=std)


#: The TOMS-EP maps shipped as package data (``ipss_ros/data/albedo/``; its README gives source,
#: grid, orientation).
PACKAGED_TOMS_FILE = (
    Path(__file__).resolve().parents[2] / 'data' / 'albedo' / 'toms_reflectivity_1p25x1.npz'
)
#: Quantisation of the shipped maps: reflectivity fraction = code / 65535 (uint16), so the
#: rounding error is at most 0.5 / 65535 = 7.6e-6 (0.00076 percentage points of reflectivity).
TOMS_QUANTUM = 1.0 / 65535.0


def pack_toms_map(refl_map: ReflectivityMap, path: str | Path) -> None:
    """
    Write a map (with its ``std`` layer) in the shipped compact form.

    (:func:`load_packaged_toms_map`).

    ``mean_u16`` / ``std_u16``: ``(n_lat, n_lon)`` uint16 codes, fraction = code ·
    :data:`TOMS_QUANTUM`, ascending latitude (row 0 = −89.5°), longitude from −179.375° (east
    positive), the layout of :class:`ReflectivityMap`; ``lat_deg`` / ``lon_deg``: the cell centres;
    zlib-compressed npz.

    :raises ConfigError: the map has no ``std`` layer.
    """
    if refl_map.std is None:
        raise ConfigError(
            'std', 'the packed file holds both layers: load the map with its std map'
        )
    np.savez_compressed(
        Path(path),
        mean_u16=np.round(refl_map.reflectivity / TOMS_QUANTUM).astype(np.uint16),
        std_u16=np.round(refl_map.std / TOMS_QUANTUM).astype(np.uint16),
        lat_deg=np.rad2deg(refl_map.lat_rad),
        lon_deg=np.rad2deg(refl_map.lon_rad),
    )


def load_packaged_toms_map(
    path: str | Path | None = None, *, with_std: bool = True
) -> ReflectivityMap:
    """
    Return the TOMS-EP mean (and standard-deviation) reflectivity map shipped with the package.

    (Fig. 9).

    The same data as :func:`load_toms_map` of the Earth Albedo Toolbox files, stored as uint16
    codes (:func:`pack_toms_map`; ≤ 7.6e-6 rounding, tested against the original files).

    :param path: a packed file; ``None`` = :data:`PACKAGED_TOMS_FILE`.
    :param with_std: also load the day-to-day standard-deviation layer.
    :raises ConfigError: the file is missing or not a packed map.
    """
    p = PACKAGED_TOMS_FILE if path is None else Path(path)
    try:
        with np.load(p) as data:
            mean = data['mean_u16'].astype(float) * TOMS_QUANTUM
            std = data['std_u16'].astype(float) * TOMS_QUANTUM if with_std else None
            lat_deg, lon_deg = data['lat_deg'], data['lon_deg']
    except (OSError, KeyError, ValueError) as exc:
        raise ConfigError(
            'albedo_map_file', f'cannot read the packed TOMS map {p}: {exc}'
        ) from None
    # the centres exactly as load_toms_map computes them, checked against the stored ones
    n_lat, n_lon = lat_deg.size, lon_deg.size
    lat = -0.5 * np.pi + (np.arange(n_lat) + 0.5) * (np.pi / n_lat)
    lon = -np.pi + (np.arange(n_lon) + 0.5) * (2.0 * np.pi / n_lon)
    if not (
        np.allclose(np.rad2deg(lat), lat_deg, rtol=0.0, atol=1e-9)
        and np.allclose(np.rad2deg(lon), lon_deg, rtol=0.0, atol=1e-9)
    ):
        raise ConfigError(
            'albedo_map_file',
            f'{p}: the stored cell centres are not a global grid from the south pole and −180°',
        )
    return ReflectivityMap(lat_rad=lat, lon_rad=lon, reflectivity=mean, std=std)


#: ``albedo_map_file`` value selecting the built-in zonal reflectivity model (the fallback).
ZONAL_MAP = 'zonal'


def reflectivity_map(map_file: str = '', std_file: str = '') -> ReflectivityMap:
    """
    Return the reflectivity map a ``albedo_map_file`` parameter names.

    Empty = the TOMS-EP maps shipped with the package (:func:`load_packaged_toms_map`),
    :data:`ZONAL_MAP` = the built-in zonal fallback (:func:`fallback_map`), else TOMS-format files
    (:func:`load_toms_map`).

    :param map_file: the mean map, as above.
    :param std_file: a TOMS-format standard-deviation map replacing the shipped one (or the
        one of ``map_file``); empty = none beyond what ``map_file`` brings.
    :raises ConfigError: a file is missing or malformed, or ``std_file`` with the zonal model.
    """
    if map_file == ZONAL_MAP:
        if std_file:
            raise ConfigError(
                'albedo_std_file', f'{ZONAL_MAP!r} is a value of albedo_map_file only'
            )
        return fallback_map()
    if not map_file:
        shipped = load_packaged_toms_map()
        if std_file:
            return ReflectivityMap(
                lat_rad=shipped.lat_rad,
                lon_rad=shipped.lon_rad,
                reflectivity=shipped.reflectivity,
                std=load_toms_map(std_file, None).reflectivity,
            )
        return shipped
    return load_toms_map(map_file, std_file or None)


def fallback_map(n_lat: int = 180, n_lon: int = 288) -> ReflectivityMap:
    """
    Built-in zonal reflectivity model used when no map file is configured.

    A latitude profile without longitude dependence (the paper notes the reflectivity "has a large
    dependency on latitude, and only a small dependency on longitude", Fig. 9): the area-weighted
    zonal means of the TOMS-EP mean reflectivity map (Earth Albedo Toolbox, Bhanderi & Bak 2005)
    over 5° latitude bands, rounded to 0.01, linearly interpolated between band centres and held
    constant poleward of ±87.5°. Global area-weighted mean ≈ 0.31. No standard-deviation layer.

    :param n_lat: latitude rows (cells of 180°/n_lat).
    :param n_lon: longitude columns (cells of 360°/n_lon), centres from −180° + half a cell.
    :return: the zonal map.
    """
    if int(n_lat) != n_lat or n_lat < 1:
        raise ConfigError('n_lat', f'must be a positive integer, got {n_lat}')
    if int(n_lon) != n_lon or n_lon < 1:
        raise ConfigError('n_lon', f'must be a positive integer, got {n_lon}')
    lat = -0.5 * np.pi + (np.arange(n_lat) + 0.5) * (np.pi / n_lat)
    lon = -np.pi + (np.arange(n_lon) + 0.5) * (2.0 * np.pi / n_lon)
    profile = np.interp(np.rad2deg(lat), _ZONAL_LAT_DEG, _ZONAL_REFLECTIVITY)
    return ReflectivityMap(
        lat_rad=lat, lon_rad=lon, reflectivity=np.repeat(profile[:, None], n_lon, axis=1)
    )


def _overlap_matrix(new_edges: FloatArray, old_edges: FloatArray) -> FloatArray:
    lo = np.maximum(new_edges[:-1, None], old_edges[None, :-1])
    hi = np.minimum(new_edges[1:, None], old_edges[None, 1:])
    return np.clip(hi - lo, 0.0, None)


def regrid(refl_map: ReflectivityMap, *, n_lat: int, n_lon: int) -> ReflectivityMap:
    """
    Conservative (area-weighted) remapping of a map onto an ``n_lat × n_lon`` global grid.

    Cell areas are separable (``Δλ · Δsin φ``), so the overlap weights are a product of a latitude
    weight (overlap in ``sin φ``) and a longitude weight (overlap in ``λ``); the global
    area-weighted mean reflectivity is preserved exactly. The new longitude edges start at the old
    first edge. The standard deviation is remapped the same way (the area mean of ``std``: the
    day-to-day spread of a larger cell if anomalies are fully correlated inside it, an upper
    bound).

    :param refl_map: source map.
    :param n_lat: new number of latitude rows (≥ 1).
    :param n_lon: new number of longitude columns (≥ 1).
    :return: the remapped map.
    """
    if int(n_lat) != n_lat or n_lat < 1:
        raise ConfigError('n_lat', f'must be a positive integer, got {n_lat}')
    if int(n_lon) != n_lon or n_lon < 1:
        raise ConfigError('n_lon', f'must be a positive integer, got {n_lon}')
    n_lat, n_lon = int(n_lat), int(n_lon)
    old_lat_edges = np.sin(np.linspace(-0.5 * np.pi, 0.5 * np.pi, refl_map.n_lat + 1))
    new_lat_edges = np.sin(np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_lat + 1))
    lon_start = refl_map.lon_rad[0] - 0.5 * refl_map.dlon_rad
    old_lon_edges = lon_start + np.linspace(0.0, 2.0 * np.pi, refl_map.n_lon + 1)
    new_lon_edges = lon_start + np.linspace(0.0, 2.0 * np.pi, n_lon + 1)
    w_lat = _overlap_matrix(new_lat_edges, old_lat_edges)
    w_lon = _overlap_matrix(new_lon_edges, old_lon_edges)
    w_lat /= w_lat.sum(axis=1, keepdims=True)
    w_lon /= w_lon.sum(axis=1, keepdims=True)

    def remap(a: FloatArray) -> FloatArray:
        return np.clip(w_lat @ a @ w_lon.T, 0.0, 1.0)

    lat = -0.5 * np.pi + (np.arange(n_lat) + 0.5) * (np.pi / n_lat)
    lon = lon_start + (np.arange(n_lon) + 0.5) * (2.0 * np.pi / n_lon)
    std = None if refl_map.std is None else remap(refl_map.std)
    return ReflectivityMap(
        lat_rad=lat, lon_rad=lon, reflectivity=remap(refl_map.reflectivity), std=std
    )


def coarsen(refl_map: ReflectivityMap, factor: int) -> ReflectivityMap:
    """
    Return a map with cells ``factor`` times larger in each direction (for speed studies).

    The new grid has ``n_lat // factor`` rows and ``n_lon // factor`` columns (so factor 8 of the
    180 × 288 TOMS grid gives 22 × 36 cells of 8.18° × 10°), filled by :func:`regrid`.

    :param refl_map: source map.
    :param factor: integer ≥ 1; ``factor == 1`` returns the map itself.
    :return: the coarser map.
    """
    if int(factor) != factor or factor < 1:
        raise ConfigError('factor', f'must be a positive integer, got {factor}')
    if factor == 1:
        return refl_map
    n_lat, n_lon = refl_map.n_lat // int(factor), refl_map.n_lon // int(factor)
    if n_lat < 1 or n_lon < 1:
        raise ConfigError(
            'factor', f'{factor} leaves no cell of the {refl_map.n_lat} × {refl_map.n_lon} grid'
        )
    return regrid(refl_map, n_lat=n_lat, n_lon=n_lon)


def correlated_unit_field(
    refl_map: ReflectivityMap,
    rng: np.random.Generator,
    *,
    correlation_length_m: float,
    radius_m: float = EARTH_RADIUS_M,
) -> FloatArray:
    """
    Return a zero-mean, unit-variance Gaussian random field on the map's grid.

    (smoothed white noise).

    White Gaussian noise is smoothed along each latitude row by a circular Gaussian filter (in the
    Fourier domain) of standard deviation ``L / √2`` measured along the row (``L / (√2 R cos φ
    Δλ)`` cells, so the polar rows, whose ring is short, become nearly uniform) and then along
    latitude by a Gaussian of ``L / (√2 R Δφ)`` cells truncated at 4σ. Smoothing white noise by a
    Gaussian of standard deviation ``L/√2`` gives the correlation ``exp(−d²/(2L²))`` at a distance
    ``d`` along either direction. Each stage is divided by its exact output standard deviation
    (Parseval for the circular filter, the truncated kernel's norm near the poles), so every cell
    has variance 1. Rows are filtered independently across the poles (no smoothing over the pole
    itself).

    :param refl_map: the grid.
    :param rng: seeded generator.
    :param correlation_length_m: ``L`` [m], > 0.
    :param radius_m: sphere radius [m].
    :return: ``(n_lat, n_lon)`` field.
    """
    if not (math.isfinite(correlation_length_m) and correlation_length_m > 0.0):
        raise ConfigError('correlation_length_m', f'must be > 0, got {correlation_length_m}')
    n_lat, n_lon = refl_map.n_lat, refl_map.n_lon
    kernel_std_m = correlation_length_m / math.sqrt(2.0)
    white = rng.standard_normal((n_lat, n_lon))
    # longitude: circular Gaussian filter, transfer exp(−2π² f² σ²) with f in cycles per cell
    sigma_lon = kernel_std_m / (radius_m * np.cos(refl_map.lat_rad) * refl_map.dlon_rad)
    freq = np.fft.rfftfreq(n_lon)
    transfer = np.exp(-2.0 * np.pi**2 * freq[None, :] ** 2 * sigma_lon[:, None] ** 2)
    rows = np.fft.irfft(np.fft.rfft(white, axis=1) * transfer, n=n_lon, axis=1)
    mult = np.full(freq.size, 2.0)
    mult[0] = 1.0
    if n_lon % 2 == 0:
        mult[-1] = 1.0
    rows /= np.sqrt((transfer**2 @ mult) / n_lon)[:, None]  # exact row variance (Parseval)
    # latitude: truncated Gaussian kernel, zero outside the grid, exact renormalisation
    sigma_lat = kernel_std_m / (radius_m * refl_map.dlat_rad)
    half = max(1, math.ceil(4.0 * sigma_lat))
    offsets = np.arange(-half, half + 1)
    kernel = np.exp(-0.5 * (offsets / sigma_lat) ** 2)
    field = np.zeros((n_lat, n_lon))
    norm2 = np.zeros(n_lat)
    for off, k in zip(offsets.tolist(), kernel.tolist()):
        lo, hi = max(0, -off), min(n_lat, n_lat - off)
        if lo < hi:
            field[lo:hi] += k * rows[lo + off: hi + off]
            norm2[lo:hi] += k * k
    return field / np.sqrt(norm2)[:, None]


def with_cloud_variability(
    refl_map: ReflectivityMap,
    rng: np.random.Generator,
    *,
    correlation_length_m: float = 500e3,
    std_scale: float = 1.0,
    radius_m: float = EARTH_RADIUS_M,
) -> ReflectivityMap:
    """
    One day's reflectivity: the mean map plus a spatially correlated anomaly scaled by ``std``.

    ``ρ'_k = clip(ρ_k + std_scale · σ_k · z_k, 0, 1)`` with ``σ`` the TOMS day-to-day standard
    deviation map and ``z`` the unit Gaussian field of :func:`correlated_unit_field` (correlation
    ``exp(−d²/(2L²))``). The default ``L`` = 500 km is a synoptic cloud-system scale (an
    assumption: the TOMS files carry no correlation length). Clipping to [0, 1] makes the mean and
    spread of ``ρ'`` those of a censored normal where ``ρ ± σ`` reaches the bounds.

    :param refl_map: map with a ``std`` layer (e.g. :func:`load_toms_map` with ``std_path``).
    :param rng: seeded generator (the only source of randomness).
    :param correlation_length_m: ``L`` [m], > 0.
    :param std_scale: multiplier of ``σ`` (≥ 0).
    :param radius_m: sphere radius [m].
    :return: a new map (same grid and ``std``) with the perturbed reflectivity.
    """
    if refl_map.std is None:
        raise ConfigError('std', 'the map has no standard-deviation layer (load it with std_path)')
    if not (math.isfinite(std_scale) and std_scale >= 0.0):
        raise ConfigError('std_scale', f'must be ≥ 0, got {std_scale}')
    z = correlated_unit_field(
        refl_map, rng, correlation_length_m=correlation_length_m, radius_m=radius_m
    )
    return ReflectivityMap(
        lat_rad=refl_map.lat_rad,
        lon_rad=refl_map.lon_rad,
        reflectivity=np.clip(refl_map.reflectivity + std_scale * refl_map.std * z, 0.0, 1.0),
        std=refl_map.std,
    )


@dataclass(frozen=True, eq=False)
class AlbedoResult:
    """
    Albedo irradiance for ``N`` satellite states and ``M`` sensor cells (ratios to ``E_sun``).

    :ivar cell_ratio: ``(N, M)`` irradiance each cell responds to, ``Σ_k E_k response(u_k·n_j)``.
    :ivar total_ratio: ``(N,)`` unprojected total ``Σ_k E_k``: each grid cell's irradiance on a
        surface facing it, summed (Basilisk's ``albedoAtInstrumentMax``, no instrument projection).
    :ivar mean_dir_e: ``(N, 3)`` unit irradiance-weighted mean direction ``Σ_k E_k u_k`` normalised
        (satellite → Earth, frame ``e``); NaN where ``total_ratio == 0`` (no sunlit visible cell).
    """

    cell_ratio: FloatArray
    total_ratio: FloatArray
    mean_dir_e: FloatArray


class AlbedoModel:
    """
    Cell-wise Earth albedo integrator for one reflectivity map (constants precomputed once).

    :param refl_map: the reflectivity grid.
    :param radius_m: radius [m] of the spherical Earth.
    """

    def __init__(self, refl_map: ReflectivityMap, *, radius_m: float = EARTH_RADIUS_M) -> None:
        if not (math.isfinite(radius_m) and radius_m > 0.0):
            raise ConfigError('radius_m', f'must be > 0, got {radius_m}')
        self.refl_map = refl_map
        self.radius_m = float(radius_m)
        # (3, n_lat·n_lon): gathers and products along the long axis stay contiguous
        self._cell_t = np.ascontiguousarray(_cell_unit_vectors_e(refl_map).reshape(-1, 3).T)
        self._rho_area_flat = np.ascontiguousarray(
            (refl_map.reflectivity * cell_areas_m2(refl_map, radius_m=radius_m)[:, None]).reshape(
                -1
            )
        )
        self._sin_lat = np.sin(refl_map.lat_rad)
        self._cos_lat = np.cos(refl_map.lat_rad)
        self._n_lat = refl_map.n_lat
        self._n_lon = refl_map.n_lon
        self._dlat = refl_map.dlat_rad
        self._dlon = refl_map.dlon_rad
        self._lon0 = float(refl_map.lon_rad[0])

    def visible_cells(self, r_sat_e_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """
        Candidate cells for one satellite position: the latitude band, each row's longitude window.

        :param r_sat_e_m: satellite position ``(3,)`` [m], frame ``e``.
        :return: ``(cell unit vectors (K, 3), ρ·dA [m²] (K,))`` of a superset of the cells whose
            centres lie inside the visibility cap.
        """
        r_vec = np.asarray(r_sat_e_m, dtype=float)
        r = math.sqrt(float(r_vec @ r_vec))
        flat = self._window(r_vec, r)
        return self._cell_t[:, flat].T, self._rho_area_flat[flat]

    def _window(self, r_vec: FloatArray, r: float) -> NDArray[np.int64]:
        x, y, z = r_vec.tolist()
        cos_cap = self.radius_m / r
        cap = math.acos(cos_cap)
        sin_s = max(-1.0, min(1.0, z / r))
        lat_s = math.asin(sin_s)
        cos_s = math.cos(lat_s)
        # rows whose centre latitude lies in [lat_s − cap, lat_s + cap] (plus up to one row each
        # side)
        i_lo = max(0, math.floor((lat_s - cap + 0.5 * math.pi) / self._dlat - 0.5))
        i_hi = min(self._n_lat - 1, math.ceil((lat_s + cap + 0.5 * math.pi) / self._dlat - 0.5))
        # In each row the cap spans |Δλ| ≤ arccos((cos cap − sin φs sin φ) / (cos φs cos φ)): an
        # argument above 1 means no centre of the row is inside the cap, below −1 the whole row is
        # (so is every row of the band when the satellite is over a pole). One cell of margin.
        num = cos_cap - sin_s * self._sin_lat[i_lo: i_hi + 1]
        if cos_s > 1e-12:
            cos_dlon = num / (cos_s * self._cos_lat[i_lo: i_hi + 1])
        else:
            cos_dlon = np.where(num <= 0.0, -2.0, 2.0)
        half = np.arccos(np.clip(cos_dlon, -1.0, 1.0)) * (1.0 / self._dlon)
        centre = (math.atan2(y, x) - self._lon0) / self._dlon
        j_lo = np.floor(centre - half).astype(np.int64) - 1
        count = np.ceil(centre + half).astype(np.int64) + 2 - j_lo
        full = count >= self._n_lon
        j_lo[full] = 0
        count[full] = self._n_lon
        count[cos_dlon > 1.0] = 0
        first = np.cumsum(count) - count
        col = np.arange(int(first[-1] + count[-1])) - np.repeat(first - j_lo, count)
        col %= self._n_lon
        col += np.repeat(np.arange(i_lo, i_hi + 1) * self._n_lon, count)
        return col

    def _one(
        self, r_vec: FloatArray, sun_e: FloatArray, normals_e: FloatArray, response: Response
    ) -> tuple[FloatArray, float, FloatArray]:
        r = math.sqrt(float(r_vec @ r_vec))
        if not math.isfinite(r) or r <= self.radius_m:
            raise InputError(
                'satellite position',
                f'|r| = {r:.6g} m is not above the Earth radius {self.radius_m} m',
            )
        h_e = r_vec / r
        cos_cap = self.radius_m / r
        # every cell centre inside the cap is in night when the Sun is more than 90° + cap from
        # nadir
        if float(h_e @ sun_e) < -math.sqrt(1.0 - cos_cap * cos_cap):
            return np.zeros(normals_e.shape[0]), 0.0, np.full(3, np.nan)
        flat = self._window(r_vec, r)
        cells = self._cell_t[:, flat]
        cos_h = h_e @ cells
        cos_sza = sun_e @ cells
        keep = np.flatnonzero((cos_sza > 0.0) & (cos_h > cos_cap))
        if keep.size == 0:
            return np.zeros(normals_e.shape[0]), 0.0, np.full(3, np.nan)
        c = cells[:, keep]
        cos_h = cos_h[keep]
        d2 = (self.radius_m**2 + r * r) - (2.0 * self.radius_m * r) * cos_h
        d = np.sqrt(d2)
        # E_k / E_sun = ρ dA cos(sza) cos(view) / (π d²), cos(view) = (r cos h − R) / d
        e_k = self._rho_area_flat[flat[keep]] * cos_sza[keep]
        e_k *= (r * cos_h - self.radius_m) / (math.pi * d2 * d)
        u_k = c * self.radius_m  # (3, K) unit vectors satellite → cell
        u_k -= r_vec[:, None]
        u_k /= d
        cell = response(normals_e @ u_k) @ e_k
        total = float(e_k.sum())
        v = u_k @ e_k
        norm_v = math.sqrt(float(v @ v))
        mean = v / norm_v if norm_v > 0.0 else np.full(3, np.nan)
        return cell, total, mean

    def irradiance(
        self,
        *,
        r_sat_e_m: ArrayLike,
        sun_dir_e: ArrayLike,
        normals_e: ArrayLike,
        response: Response = cosine_response,
        sun_distance_ratio_sq: float = 1.0,
    ) -> AlbedoResult:
        """
        Compute each cell's albedo irradiance, as a ratio to the solar one (Sect. 3.1 part 4).

        :param r_sat_e_m: satellite position [m], frame ``e``: ``(3,)`` or ``(N, 3)``.
        :param sun_dir_e: unit Earth → Sun direction, frame ``e``: ``(3,)`` or ``(N, 3)``
            (normalised here; parallel rays).
        :param normals_e: outward cell normals (unit), frame ``e``: ``(M, 3)`` or ``(N, M, 3)``.
        :param response: cosine of incidence → relative response (array in, same shape out).
        :param sun_distance_ratio_sq: factor applied to every ratio, e.g. ``(1 au / d_sun)²`` to
            refer the ratios to the solar constant at 1 au; 1.0 refers them to the Sun's
            irradiance at the Earth at that instant.
        :return: :class:`AlbedoResult` with a leading axis ``N`` (1 for a single state).
        :raises InputError: satellite not above the sphere, or a zero/non-finite Sun vector.
        """
        if not (math.isfinite(sun_distance_ratio_sq) and sun_distance_ratio_sq > 0.0):
            raise InputError(
                'sun_distance_ratio_sq', f'must be finite and > 0, got {sun_distance_ratio_sq}'
            )
        r_all = np.asarray(r_sat_e_m, dtype=float)
        r_all = r_all.reshape(1, 3) if r_all.shape == (3,) else r_all
        if r_all.ndim != 2 or r_all.shape[1] != 3:
            raise ValueError(f'r_sat_e_m: expected (3,) or (N, 3), got {np.shape(r_sat_e_m)}')
        n = r_all.shape[0]
        sun = np.asarray(sun_dir_e, dtype=float)
        sun = sun.reshape(1, 3) if sun.shape == (3,) else sun
        if sun.shape not in ((1, 3), (n, 3)):
            raise ValueError(f'sun_dir_e: expected (3,) or ({n}, 3), got {np.shape(sun_dir_e)}')
        sun_norm = np.sqrt(np.einsum('ij,ij->i', sun, sun))
        if not np.all(np.isfinite(sun_norm) & (sun_norm > 0.0)):
            raise InputError('sun direction', 'must be finite and non-zero')
        sun = sun / sun_norm[:, None]
        normals = np.asarray(normals_e, dtype=float)
        normals = normals[None] if normals.ndim == 2 else normals
        if normals.ndim != 3 or normals.shape[0] not in (1, n) or normals.shape[2] != 3:
            raise ValueError(
                f'normals_e: expected (M, 3) or ({n}, M, 3), got {np.shape(normals_e)}'
            )
        cell_ratio = np.empty((n, normals.shape[1]))
        total_ratio = np.empty(n)
        mean_dir = np.empty((n, 3))
        shared_sun, shared_normals = sun.shape[0] == 1, normals.shape[0] == 1
        for i in range(n):
            cell_ratio[i], total_ratio[i], mean_dir[i] = self._one(
                r_all[i],
                sun[0 if shared_sun else i],
                normals[0 if shared_normals else i],
                response,
            )
        if sun_distance_ratio_sq != 1.0:
            cell_ratio *= sun_distance_ratio_sq
            total_ratio *= sun_distance_ratio_sq
        return AlbedoResult(cell_ratio=cell_ratio, total_ratio=total_ratio, mean_dir_e=mean_dir)

    __call__ = irradiance


_MODELS: weakref.WeakKeyDictionary[ReflectivityMap, AlbedoModel] = weakref.WeakKeyDictionary()


def albedo_irradiance(
    *,
    r_sat_e_m: ArrayLike,
    sun_dir_e: ArrayLike,
    normals_e: ArrayLike,
    refl_map: ReflectivityMap,
    response: Response = cosine_response,
    sun_distance_ratio_sq: float = 1.0,
) -> AlbedoResult:
    """
    Functional form of :meth:`AlbedoModel.irradiance`.

    (the model of each map is built once and cached).

    :param r_sat_e_m: satellite position [m], frame ``e``: ``(3,)`` or ``(N, 3)``.
    :param sun_dir_e: unit Earth → Sun direction, frame ``e``: ``(3,)`` or ``(N, 3)``.
    :param normals_e: outward cell normals, frame ``e``: ``(M, 3)`` or ``(N, M, 3)``.
    :param refl_map: reflectivity grid (spherical Earth of :data:`EARTH_RADIUS_M`).
    :param response: cosine of incidence → relative response.
    :param sun_distance_ratio_sq: factor applied to every ratio, e.g. ``(1 au / d_sun)²``.
    :return: :class:`AlbedoResult`.
    """
    model = _MODELS.get(refl_map)
    if model is None:
        model = AlbedoModel(refl_map)
        _MODELS[refl_map] = model
    return model.irradiance(
        r_sat_e_m=r_sat_e_m,
        sun_dir_e=sun_dir_e,
        normals_e=normals_e,
        response=response,
        sun_distance_ratio_sq=sun_distance_ratio_sq,
    )
