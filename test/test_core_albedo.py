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
Tests of ``ipss_ros.core.world.albedo``.

Earth albedo per cell (paper Sect. 3.1 part 4, Figs. 9–11).

Independent expectations: a closed-form view-factor integral (checked itself against scipy
quadrature), a brute-force full-grid sum written here, physical features of the TOMS map, and the
statistics of a censored Gaussian (scipy.stats).
"""

from __future__ import annotations

import math
from pathlib import Path

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.world import albedo
from ipss_ros.core.world.albedo import (
    albedo_irradiance,
    AlbedoModel,
    coarsen,
    correlated_unit_field,
    EARTH_RADIUS_M,
    fallback_map,
    load_packaged_toms_map,
    load_toms_map,
    pack_toms_map,
    PACKAGED_TOMS_FILE,
    ReflectivityMap,
    regrid,
    TOMS_QUANTUM,
    with_cloud_variability,
)
import numpy as np
import pytest
from scipy import integrate, stats

R_M = 6371.01e3  # the sphere of the model (Earth Albedo Toolbox mean radius), restated on purpose
DATA_DIR = Path(__file__).resolve().parents[1] / '..' / 'shared' / 'data' / 'albedo'
MEAN_FILE = DATA_DIR / 'toms_reflectivity_mean_1p25x1.dat'
STD_FILE = DATA_DIR / 'toms_reflectivity_std_1p25x1.dat'
#: Only the comparison of the shipped maps with the original files needs ../shared; every other
#: TOMS test runs on the maps shipped with the package (ipss_ros/data/albedo).
needs_original_files = pytest.mark.skipif(
    not (MEAN_FILE.is_file() and STD_FILE.is_file()),
    reason=f'original TOMS files not found in {DATA_DIR}',
)


def unit(lat_deg: float | np.ndarray, lon_deg: float | np.ndarray) -> np.ndarray:
    lat, lon = np.deg2rad(lat_deg), np.deg2rad(lon_deg)
    return np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], axis=-1)


def grid(n_lat: int = 180, n_lon: int = 288) -> tuple[np.ndarray, np.ndarray]:
    lat = np.deg2rad(-90.0 + (np.arange(n_lat) + 0.5) * 180.0 / n_lat)
    lon = np.deg2rad(-180.0 + (np.arange(n_lon) + 0.5) * 360.0 / n_lon)
    return lat, lon


def uniform_map(rho: float) -> ReflectivityMap:
    lat, lon = grid()
    return ReflectivityMap(
        lat_rad=lat, lon_rad=lon, reflectivity=np.full((lat.size, lon.size), rho)
    )


def random_map(seed: int) -> ReflectivityMap:
    lat, lon = grid()
    rng = np.random.default_rng(seed)
    return ReflectivityMap(
        lat_rad=lat, lon_rad=lon, reflectivity=rng.uniform(0.0, 1.0, (lat.size, lon.size))
    )


def random_normals(seed: int, m: int = 16) -> np.ndarray:
    n = np.random.default_rng(seed).normal(size=(m, 3))
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def brute_force(
    refl_map: ReflectivityMap,
    r_sat: np.ndarray,
    sun: np.ndarray,
    normals: np.ndarray,
    response=lambda c: np.maximum(c, 0.0),
) -> tuple[np.ndarray, float, np.ndarray]:
    """
    Every grid cell, no pre-selection.

    Lambertian reflection E = ρ cos(in) cos(out) dA / (π d²).
    """
    lat = refl_map.lat_rad[:, None]
    lon = refl_map.lon_rad[None, :]
    dlat, dlon = math.pi / lat.size, 2.0 * math.pi / lon.size
    area = R_M**2 * dlon * (np.sin(lat + dlat / 2) - np.sin(lat - dlat / 2)) * np.ones_like(lon)
    vertical = np.stack(
        np.broadcast_arrays(np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)), -1
    )
    to_sat = r_sat - R_M * vertical
    dist = np.linalg.norm(to_sat, axis=-1)
    cos_in = vertical @ (sun / np.linalg.norm(sun))
    cos_out = np.sum(vertical * to_sat, axis=-1) / dist
    lit_and_seen = (cos_in > 0) & (cos_out > 0)
    e = np.where(
        lit_and_seen, refl_map.reflectivity * area * cos_in * cos_out / (math.pi * dist**2), 0.0
    )
    u = -to_sat / dist[..., None]
    cell = np.einsum('ab,abm->m', e, response(u @ normals.T))
    v = np.einsum('ab,abi->i', e, u)
    return cell, float(e.sum()), v / np.linalg.norm(v)


def nadir_plate_closed_form(rho: float, h_m: float) -> float:
    """
    Nadir-facing plate over the subsolar point, uniform Lambertian sphere.

    A surface point at central angle θ from the sub-satellite point (r = R + h) has
    cos(sza) = cos θ, d² = R² + r² − 2Rr cos θ, cos(view) = (r cos θ − R)/d, incidence on the plate
    cos β = (r − R cos θ)/d, dA = 2πR² sin θ dθ; visible (and all lit) for cos θ > R/r. Hence
    E/E_sun = 2ρR² ∫_{R/r}^{1} x (r x − R)(r − R x) / (R² + r² − 2Rr x)² dx (x = cos θ).
    With u = d², s = R² + r², k = r² − R²: x = (s − u)/(2Rr), r x − R = (k − u)/(2R),
    r − R x = (k + u)/(2r), dx = −du/(2Rr), and the limits become u = k … h², so
    E/E_sun = ρ/(8 R r³) ∫_{h²}^{k} (s − u)(k² − u²)/u² du = ρ/(8 R r³) [F(k) − F(h²)],
    F(u) = −s k²/u − s u − k² ln u + u²/2.
    """
    r = R_M + h_m
    s, k = R_M**2 + r**2, r**2 - R_M**2

    def f(u: float) -> float:
        return -s * k**2 / u - s * u - k**2 * math.log(u) + u**2 / 2

    return rho / (8 * R_M * r**3) * (f(k) - f(h_m**2))


def nadir_plate_quadrature(rho: float, h_m: float, projected: bool = True) -> float:
    """
    Return the same integral over θ with scipy.

    (projected=False drops cos β: the unprojected total).
    """
    r = R_M + h_m

    def integrand(theta: float) -> float:
        d2 = R_M**2 + r**2 - 2 * R_M * r * math.cos(theta)
        d = math.sqrt(d2)
        cos_view = (r * math.cos(theta) - R_M) / d
        cos_beta = (r - R_M * math.cos(theta)) / d if projected else 1.0
        return (
            rho
            * math.cos(theta)
            * cos_view
            * cos_beta
            / (math.pi * d2)
            * 2
            * math.pi
            * R_M**2
            * math.sin(theta)
        )

    value, _ = integrate.quad(
        integrand, 0.0, math.acos(R_M / r), epsabs=0.0, epsrel=1e-12, limit=200
    )
    return value


@pytest.fixture(scope='module')
def toms() -> ReflectivityMap:
    """Return the TOMS-EP mean and std maps shipped with the package."""
    return load_packaged_toms_map()


# --------------------------------------------------------------------------- analytic checks


def test_radius_is_the_toolbox_sphere() -> None:
    assert EARTH_RADIUS_M == R_M


@pytest.mark.parametrize('h_m', [300e3, 500e3, 1000e3])
def test_closed_form_matches_quadrature(h_m: float) -> None:
    # checks the derivation itself; both are exact up to quadrature round-off
    assert nadir_plate_closed_form(0.3, h_m) == pytest.approx(
        nadir_plate_quadrature(0.3, h_m), rel=1e-9
    )


@pytest.mark.parametrize('h_m', [300e3, 500e3, 1000e3])
@pytest.mark.parametrize('lat_deg, lon_deg', [(0.0, 0.0), (3.2, 17.3), (-41.7, -123.4)])
def test_uniform_sphere_nadir_plate(h_m: float, lat_deg: float, lon_deg: float) -> None:
    rho = 0.3
    nadir = unit(lat_deg, lon_deg)
    model = AlbedoModel(uniform_map(rho))
    normals = np.stack([-nadir, nadir])  # plate facing nadir, plate facing zenith
    res = model(r_sat_e_m=(R_M + h_m) * nadir, sun_dir_e=nadir, normals_e=normals)
    # Midpoint rule on 1.25° × 1° cells (≤ 139 km) against an integrand varying on the scale h: the
    # error bound (Δ/h)²/24 is 0.9 % at 300 km, but the integrand is smooth and symmetric, so the
    # first-order errors cancel (observed < 5e-5); 1e-3 is 20× the observed error and well below
    # the bound.
    assert res.cell_ratio[0, 0] == pytest.approx(nadir_plate_closed_form(rho, h_m), rel=1e-3)
    assert res.total_ratio[0] == pytest.approx(
        nadir_plate_quadrature(rho, h_m, projected=False), rel=1e-3
    )
    assert res.cell_ratio[0, 1] == 0.0  # nothing reaches a plate facing away from the Earth
    # symmetric cap: the mean direction is nadir (to the same discretisation order)
    assert np.degrees(math.acos(min(1.0, float(res.mean_dir_e[0] @ -nadir)))) < 0.05


def test_uniform_sphere_over_the_pole_within_grid_error() -> None:
    # Near a pole the cells are slivers whose area sits closer to the pole than their nominal
    # centre (the standard cell-centre quadrature of the method); at 300 km over lat 89.5° this
    # costs ≈ 1.2 %.
    rho, h_m = 0.3, 300e3
    nadir = unit(89.5, 0.0)
    res = albedo_irradiance(
        r_sat_e_m=(R_M + h_m) * nadir,
        sun_dir_e=nadir,
        normals_e=-nadir[None],
        refl_map=uniform_map(rho),
    )
    assert res.cell_ratio[0, 0] == pytest.approx(nadir_plate_closed_form(rho, h_m), rel=0.02)


def test_flat_ground_limit() -> None:
    # h → 0: a plate parallel to an infinite Lambertian plane lit at normal incidence gets ρ·E_sun
    assert nadir_plate_closed_form(0.3, 1.0) == pytest.approx(0.3, rel=1e-6)


# ------------------------------------------------------------------- brute force, wrap, poles


POSITIONS = [  # (lat°, lon°, altitude m): dateline, both poles, near-pole, ordinary, GEO
    (10.0, 179.9, 500e3),
    (-35.0, -179.95, 500e3),
    (0.0, 180.0, 800e3),
    (60.0, 179.0, 500e3),
    (90.0, 0.0, 500e3),
    (-90.0, 0.0, 500e3),
    (89.7, -120.0, 300e3),
    (-88.9, 45.0, 1000e3),
    (25.0, 40.0, 500e3),
    (5.0, -70.0, 35786e3),
]


@pytest.mark.parametrize('lat_deg, lon_deg, h_m', POSITIONS)
def test_matches_brute_force_full_grid(lat_deg: float, lon_deg: float, h_m: float) -> None:
    refl_map = random_map(7)
    normals = random_normals(3)
    if abs(lat_deg) == 90.0:
        r_sat = np.array([0.0, 0.0, math.copysign(R_M + h_m, lat_deg)])  # exactly over the pole
    else:
        r_sat = (R_M + h_m) * unit(lat_deg, lon_deg)
    # oblique Sun so that the terminator crosses the visible cap
    sun = unit(lat_deg - 60.0 if lat_deg > 0 else lat_deg + 60.0, lon_deg + 30.0)
    res = AlbedoModel(refl_map)(r_sat_e_m=r_sat, sun_dir_e=sun, normals_e=normals)
    cell, total, mean = brute_force(refl_map, r_sat, sun, normals)
    assert total > 0.0
    assert np.all(np.isfinite(res.cell_ratio)) and np.all(np.isfinite(res.mean_dir_e))
    # same sum over the same cells in another order: agreement to round-off
    np.testing.assert_allclose(res.cell_ratio[0], cell, rtol=1e-10, atol=1e-15)
    assert res.total_ratio[0] == pytest.approx(total, rel=1e-10)
    np.testing.assert_allclose(res.mean_dir_e[0], mean, atol=1e-10)


@pytest.mark.parametrize('shape', [(180, 288), (22, 36), (7, 13)])
def test_window_contains_every_cell_of_the_cap(shape: tuple[int, int]) -> None:
    refl_map = regrid(random_map(1), n_lat=shape[0], n_lon=shape[1])
    model = AlbedoModel(refl_map)
    lat, lon = np.meshgrid(refl_map.lat_rad, refl_map.lon_rad, indexing='ij')
    all_cells = np.stack(
        [np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], -1
    ).reshape(-1, 3)
    rng = np.random.default_rng(11)
    for _ in range(300):
        nadir = rng.normal(size=3)
        nadir /= np.linalg.norm(nadir)
        r = R_M + rng.choice([150e3, 500e3, 2000e3, 20000e3])
        cells, _ = model.visible_cells(r * nadir)
        inside = lambda c: int(np.count_nonzero(c @ nadir > R_M / r))  # noqa: E731
        assert inside(cells) == inside(all_cells)


def test_longitude_shift_across_the_dateline_is_exact() -> None:
    # A uniform map is invariant under rotations about the polar axis by whole cells (1.25°):
    # the same geometry shifted across ±180° must give the same numbers.
    model = AlbedoModel(uniform_map(0.4))
    normals = random_normals(5)

    def rotz(v: np.ndarray, deg: float) -> np.ndarray:
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        return v @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])

    r_sat, sun = (R_M + 500e3) * unit(20.0, 170.3), unit(0.0, 150.0)
    ref = model(r_sat_e_m=r_sat, sun_dir_e=sun, normals_e=normals)
    for k in (1, 8, 16, 100, -151):
        shift = 1.25 * k
        res = model(
            r_sat_e_m=rotz(r_sat, shift),
            sun_dir_e=rotz(sun, shift),
            normals_e=rotz(normals, shift),
        )
        np.testing.assert_allclose(res.cell_ratio, ref.cell_ratio, rtol=1e-9)
        np.testing.assert_allclose(res.mean_dir_e, rotz(ref.mean_dir_e, shift), atol=1e-9)


def test_north_south_mirror_symmetry() -> None:
    # a uniform map mirrored through the equator: satellite and Sun mirrored give the same totals
    model = AlbedoModel(uniform_map(0.25))
    mirror = np.diag([1.0, 1.0, -1.0])
    r_sat, sun = (R_M + 500e3) * unit(62.0, 10.0), unit(23.44, -20.0)
    a = model(r_sat_e_m=r_sat, sun_dir_e=sun, normals_e=-unit(62.0, 10.0)[None])
    b = model(
        r_sat_e_m=mirror @ r_sat,
        sun_dir_e=mirror @ sun,
        normals_e=-(mirror @ unit(62.0, 10.0))[None],
    )
    assert b.total_ratio[0] == pytest.approx(a.total_ratio[0], rel=1e-12)
    assert b.cell_ratio[0, 0] == pytest.approx(a.cell_ratio[0, 0], rel=1e-12)


# --------------------------------------------------------------------------- night, terminator


def test_zero_when_the_visible_cap_is_in_night() -> None:
    model = AlbedoModel(uniform_map(0.9))
    normals = random_normals(2)
    nadir = unit(-10.0, 100.0)
    res = model(r_sat_e_m=(R_M + 500e3) * nadir, sun_dir_e=-nadir, normals_e=normals)  # midnight
    assert np.all(res.cell_ratio == 0.0) and res.total_ratio[0] == 0.0
    assert np.all(np.isnan(res.mean_dir_e))  # explicit "no direction", not a zero vector
    cap_deg = math.degrees(math.acos(R_M / (R_M + 500e3)))
    # just past the terminator plus the cap radius: still nothing; a little inside: albedo appears
    beyond = model(
        r_sat_e_m=(R_M + 500e3) * unit(0.0, 90.0 + cap_deg + 1.0),
        sun_dir_e=unit(0.0, 0.0),
        normals_e=normals,
    )
    assert beyond.total_ratio[0] == 0.0
    inside_sat, sun = (R_M + 500e3) * unit(0.0, 90.0 + cap_deg - 1.0), unit(0.0, 0.0)
    inside = model(r_sat_e_m=inside_sat, sun_dir_e=sun, normals_e=normals)
    assert inside.total_ratio[0] > 0.0
    assert inside.total_ratio[0] == pytest.approx(
        brute_force(uniform_map(0.9), inside_sat, sun, normals)[1], rel=1e-10
    )


def test_errors_for_bad_states() -> None:
    model = AlbedoModel(uniform_map(0.3))
    with pytest.raises(InputError, match='satellite position'):
        model(
            r_sat_e_m=[R_M - 1.0, 0.0, 0.0], sun_dir_e=[1.0, 0.0, 0.0], normals_e=random_normals(0)
        )
    with pytest.raises(InputError, match='sun direction'):
        model(
            r_sat_e_m=[R_M + 5e5, 0.0, 0.0], sun_dir_e=[0.0, 0.0, 0.0], normals_e=random_normals(0)
        )


# --------------------------------------------------------------------------- API behaviour


def test_batch_equals_single_calls_and_options() -> None:
    refl_map = random_map(2)
    model = AlbedoModel(refl_map)
    rng = np.random.default_rng(4)
    nadirs = rng.normal(size=(6, 3))
    nadirs /= np.linalg.norm(nadirs, axis=1, keepdims=True)
    r_sat = (R_M + 500e3) * nadirs
    suns = unit(rng.uniform(-23.0, 23.0, 6), rng.uniform(-180.0, 180.0, 6))
    normals = np.stack([random_normals(10 + i) for i in range(6)])
    batch = model(r_sat_e_m=r_sat, sun_dir_e=suns, normals_e=normals)
    assert (
        batch.cell_ratio.shape == (6, 16)
        and batch.total_ratio.shape == (6,)
        and batch.mean_dir_e.shape == (6, 3)
    )
    for i in range(6):
        one = model(r_sat_e_m=r_sat[i], sun_dir_e=suns[i], normals_e=normals[i])
        np.testing.assert_array_equal(one.cell_ratio[0], batch.cell_ratio[i])
        np.testing.assert_array_equal(one.total_ratio[0], batch.total_ratio[i])
    # the functional form caches one model per map and gives the same numbers
    again = albedo_irradiance(
        r_sat_e_m=r_sat, sun_dir_e=suns, normals_e=normals, refl_map=refl_map
    )
    np.testing.assert_allclose(again.cell_ratio, batch.cell_ratio, rtol=1e-14)
    # the Sun-distance factor scales every ratio (1/0.967² at perihelion)
    scaled = model(
        r_sat_e_m=r_sat, sun_dir_e=suns, normals_e=normals, sun_distance_ratio_sq=1.0 / 0.967**2
    )
    np.testing.assert_allclose(scaled.cell_ratio, batch.cell_ratio / 0.967**2, rtol=1e-14)


def test_custom_response_is_applied() -> None:
    refl_map = random_map(9)
    normals = random_normals(6)
    r_sat, sun = (R_M + 500e3) * unit(30.0, -60.0), unit(10.0, -40.0)

    def response(c: np.ndarray) -> np.ndarray:
        return np.clip(c, 0.0, None) ** 1.7

    res = AlbedoModel(refl_map)(
        r_sat_e_m=r_sat, sun_dir_e=sun, normals_e=normals, response=response
    )
    cell, _, _ = brute_force(refl_map, r_sat, sun, normals, response=response)
    np.testing.assert_allclose(res.cell_ratio[0], cell, rtol=1e-10, atol=1e-15)


# --------------------------------------------------------------------------- TOMS map


def _orientation_checks(
    refl: np.ndarray, lat_deg: np.ndarray, lon_deg: np.ndarray
) -> dict[str, bool]:
    weight = np.cos(np.deg2rad(lat_deg))

    def box(la0: float, la1: float, lo0: float, lo1: float) -> float:
        i = (lat_deg >= la0) & (lat_deg <= la1)
        j = (lon_deg >= lo0) & (lon_deg <= lo1)
        w = np.repeat(weight[i][:, None], j.sum(), axis=1)
        return float((refl[np.ix_(i, j)] * w).sum() / w.sum())

    return {
        # the Antarctic ice sheet (permanent, high plateau) outshines the Arctic sea ice
        'antarctica brighter than the arctic': box(-90, -80, -180, 180)
        > box(80, 90, -180, 180) + 0.05,
        # Greenland's ice sheet stands out against the same latitudes over Siberia
        'greenland bright': box(65, 78, -50, -30) > 0.8,
        'greenland brighter than siberia': box(65, 78, -50, -30) > box(65, 78, 90, 130) + 0.2,
        # cloud-free deserts are the darkest land
        'sahara dark': box(18, 28, -10, 30) < 0.12,
        'arabia dark': box(17, 27, 40, 55) < 0.12,
        'australia dark': box(-30, -20, 120, 140) < 0.15,
        'sahara darker than the pacific at its latitude': box(18, 28, -10, 30)
        < box(18, 28, -170, -140) - 0.05,
        # the ITCZ cloud band lies north of the equator over the Pacific
        'itcz north of the equator': box(4, 10, -170, -100) > box(-10, -4, -170, -100) + 0.1,
    }


@needs_original_files
def test_shipped_maps_are_the_original_files_to_the_quantum() -> None:
    """
    Check that the package data equals the Earth Albedo Toolbox files.

    Orientation included, to the uint16 rounding (half a quantum, 7.6e-6 in reflectivity).
    """
    raw = np.loadtxt(MEAN_FILE)
    assert raw.shape == (288, 180)
    shipped = load_packaged_toms_map()
    # load_toms_map stores ascending latitude: reflectivity[i, j] = raw[j, 179 − i] / 100
    original = load_toms_map(MEAN_FILE, STD_FILE)
    np.testing.assert_array_equal(original.reflectivity, raw.T[::-1] / 100.0)
    assert original.std is not None and shipped.std is not None
    assert np.max(np.abs(shipped.reflectivity - original.reflectivity)) <= 0.5 * TOMS_QUANTUM * (
        1 + 1e-9
    )
    assert np.max(np.abs(shipped.std - original.std)) <= 0.5 * TOMS_QUANTUM * (1 + 1e-9)
    np.testing.assert_array_equal(shipped.lat_rad, original.lat_rad)
    np.testing.assert_array_equal(shipped.lon_rad, original.lon_rad)


def test_packed_map_roundtrip_is_within_half_a_quantum(tmp_path: Path) -> None:
    # any map in [0, 1] survives pack → load within the documented rounding, layout unchanged
    lat, lon = grid()
    rng = np.random.default_rng(7)
    src = ReflectivityMap(
        lat_rad=lat,
        lon_rad=lon,
        reflectivity=rng.uniform(0, 1, (180, 288)),
        std=rng.uniform(0, 0.4, (180, 288)),
    )
    pack_toms_map(src, tmp_path / 'm.npz')
    back = load_packaged_toms_map(tmp_path / 'm.npz')
    assert back.std is not None
    assert np.max(np.abs(back.reflectivity - src.reflectivity)) <= 0.5 * TOMS_QUANTUM * (1 + 1e-9)
    assert np.max(np.abs(back.std - src.std)) <= 0.5 * TOMS_QUANTUM * (1 + 1e-9)
    assert load_packaged_toms_map(tmp_path / 'm.npz', with_std=False).std is None
    with pytest.raises(ConfigError, match='albedo_map_file'):
        load_packaged_toms_map(tmp_path / 'missing.npz')
    with pytest.raises(ConfigError, match='std'):
        pack_toms_map(fallback_map(), tmp_path / 'no_std.npz')


def test_shipped_file_is_small() -> None:
    # compact package data: two 288 × 180 layers in well under the 1.7 MB of the text files
    assert PACKAGED_TOMS_FILE.stat().st_size < 300_000


def test_toms_orientation(toms: ReflectivityMap) -> None:
    """
    Finding: file row = longitude −179.375° + 1.25°·row (east positive).

    File column = latitude +89.5° − 1°·column (north first). The data README's guess (columns from
    −89.5°) has the latitude reversed: read that way, Greenland's ice sheet lands in the Weddell
    Sea and the Sahara in the South Atlantic. Every alternative reading fails at least one of the
    physical checks below (checked on the shipped maps;
    ``test_shipped_maps_are_the_original_files_to_the_quantum`` ties them to the original files).
    """
    np.testing.assert_allclose(np.rad2deg(toms.lat_rad), -89.5 + np.arange(180), atol=1e-12)
    np.testing.assert_allclose(
        np.rad2deg(toms.lon_rad), -179.375 + 1.25 * np.arange(288), atol=1e-12
    )
    lat, lon = np.rad2deg(toms.lat_rad), np.rad2deg(toms.lon_rad)
    checks = _orientation_checks(toms.reflectivity, lat, lon)
    assert all(checks.values()), checks
    alternatives = {
        "latitude reversed (README's guess)": toms.reflectivity[::-1],
        'longitude shifted by 180°': np.roll(toms.reflectivity, 144, axis=1),
        'longitude reversed': toms.reflectivity[:, ::-1],
    }
    for name, refl in alternatives.items():
        assert not all(_orientation_checks(refl, lat, lon).values()), name
    assert (
        0.0 < toms.std.min() and toms.std.max() < 0.5
    )  # std layer: percent → fraction, same layout


def test_fallback_profile_follows_the_toms_zonal_mean(toms: ReflectivityMap) -> None:
    fb = fallback_map()
    assert fb.reflectivity.shape == toms.reflectivity.shape and fb.std is None
    # zonal: no longitude dependence
    np.testing.assert_array_equal(
        fb.reflectivity, np.broadcast_to(fb.reflectivity[:, :1], fb.reflectivity.shape)
    )
    zonal_toms = toms.reflectivity.mean(axis=1)
    zonal_fb = fb.reflectivity[:, 0]
    w = np.cos(toms.lat_rad)
    diff = zonal_fb - zonal_toms
    # 5° band means, linearly interpolated: the steepest gradient (Antarctic coast, ≈ 0.045 per
    # degree) gives the largest miss; rounding to 0.01 bounds the global mean error by 0.005.
    assert np.max(np.abs(diff)) < 0.05
    assert math.sqrt(float((diff**2 * w).sum() / w.sum())) < 0.015
    assert float((zonal_fb * w).sum() / w.sum()) == pytest.approx(
        float((zonal_toms * w).sum() / w.sum()), abs=0.005
    )
    lat = np.rad2deg(fb.lat_rad)
    tropics = zonal_fb[np.abs(lat) < 30]
    assert 0.15 < tropics.min() and tropics.max() < 0.3
    assert zonal_fb[lat > 85].min() > 0.8 and zonal_fb[lat < -85].min() > 0.85


def test_fallback_map_other_resolution() -> None:
    fb = fallback_map(90, 144)
    assert fb.reflectivity.shape == (90, 144)
    assert 0.15 < fb.reflectivity.min() and fb.reflectivity.max() < 0.95


def _peak_nadir_ratio(
    model: AlbedoModel, dec_deg: float, subsolar_lon_deg: float, h_m: float
) -> float:
    """
    Return the largest nadir-plate albedo ratio near the subsolar point.

    Over sub-satellite points on a 4° × 8° grid within 70° of the subsolar point (the peaks of Fig.
    10 lie within 55° of it).
    """
    lat, lon = np.meshgrid(
        np.arange(-88.0, 90.0, 4.0), np.arange(-180.0, 180.0, 8.0), indexing='ij'
    )
    nadir = unit(lat.ravel(), lon.ravel())
    sun = unit(dec_deg, subsolar_lon_deg)
    nadir = nadir[nadir @ sun > math.cos(math.radians(70.0))]
    res = model(r_sat_e_m=(R_M + h_m) * nadir, sun_dir_e=sun, normals_e=-nadir[:, None, :])
    return float(res.cell_ratio[:, 0].max())


@pytest.mark.parametrize('subsolar_lon_deg', [0.0, 90.0, 180.0, -90.0])
def test_fig10_peak_albedo_at_500_km(toms: ReflectivityMap, subsolar_lon_deg: float) -> None:
    # Paper Fig. 10a/d: zenith-direction albedo at 500 km peaks at ≈ 25 % of the solar constant at
    # the spring equinox and up to ≈ 40 % at the summer solstice. The paper's epoch (subsolar
    # longitude) is not given, so four are tried; the ranges (equinox 18–32 %, solstice 30–48 %)
    # allow for reading values off the colour scale of the figure, the 4° × 8° scan that can
    # miss the exact maximum by a few per cent, and the map's 1.25° × 1° resolution.
    model = AlbedoModel(toms)
    assert 0.18 <= _peak_nadir_ratio(model, 0.0, subsolar_lon_deg, 500e3) <= 0.32
    assert 0.30 <= _peak_nadir_ratio(model, 23.44, subsolar_lon_deg, 500e3) <= 0.48


def test_fig11_albedo_falls_with_altitude(toms: ReflectivityMap) -> None:
    model = AlbedoModel(toms)
    for dec in (0.0, 23.44):
        peaks = [_peak_nadir_ratio(model, dec, 0.0, h) for h in (300e3, 500e3, 800e3, 1000e3)]
        assert all(a > b for a, b in zip(peaks, peaks[1:])), peaks


# --------------------------------------------------------------------------- file errors


def test_load_errors_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / 'nope.dat'
    with pytest.raises(ConfigError, match='nope.dat.*not found'):
        load_toms_map(missing)
    transposed = tmp_path / 'transposed.dat'
    np.savetxt(transposed, np.full((180, 288), 30.0))
    with pytest.raises(ConfigError, match=r'transposed\.dat.*288 rows.*transposed\?'):
        load_toms_map(transposed)
    out_of_range = tmp_path / 'range.dat'
    table = np.full((288, 180), 30.0)
    table[5, 7] = 130.0
    np.savetxt(out_of_range, table)
    with pytest.raises(ConfigError, match=r'range\.dat.*\[0, 100\]'):
        load_toms_map(out_of_range)
    fractions = tmp_path / 'fractions.dat'
    np.savetxt(fractions, np.full((288, 180), 0.3))
    with pytest.raises(ConfigError, match='fractions'):
        load_toms_map(fractions)
    text = tmp_path / 'text.dat'
    text.write_text('a b c\n')
    with pytest.raises(ConfigError, match='numeric'):
        load_toms_map(text)
    good = tmp_path / 'good.dat'
    np.savetxt(good, np.full((288, 180), 30.0))
    with pytest.raises(ConfigError, match='std_missing.dat'):
        load_toms_map(good, tmp_path / 'std_missing.dat')
    assert load_toms_map(good).reflectivity.max() == pytest.approx(0.3)


def test_map_validation() -> None:
    lat, lon = grid(18, 36)
    with pytest.raises(ConfigError, match='lat_rad'):
        ReflectivityMap(lat_rad=lat[::-1], lon_rad=lon, reflectivity=np.zeros((18, 36)))
    with pytest.raises(ConfigError, match='lon_rad'):
        ReflectivityMap(lat_rad=lat, lon_rad=lon * 0.9, reflectivity=np.zeros((18, 36)))
    with pytest.raises(ConfigError, match='reflectivity'):
        ReflectivityMap(lat_rad=lat, lon_rad=lon, reflectivity=np.full((18, 36), 1.5))
    with pytest.raises(ConfigError, match='std'):
        ReflectivityMap(
            lat_rad=lat, lon_rad=lon, reflectivity=np.zeros((18, 36)), std=np.zeros((18, 35))
        )
    m = ReflectivityMap(lat_rad=lat, lon_rad=lon, reflectivity=np.zeros((18, 36)))
    assert not m.reflectivity.flags.writeable


# --------------------------------------------------------------------------- coarsening


def _global_mean(m: ReflectivityMap) -> float:
    w = albedo.cell_areas_m2(m)[:, None] * np.ones((1, m.n_lon))
    return float((m.reflectivity * w).sum() / w.sum())


def test_cell_areas_cover_the_sphere() -> None:
    assert albedo.cell_areas_m2(uniform_map(0.0)).sum() * 288 == pytest.approx(
        4 * math.pi * R_M**2, rel=1e-12
    )


def test_coarsen_is_area_conservative() -> None:
    fine = random_map(5)
    assert coarsen(fine, 1) is fine
    two = coarsen(fine, 2)
    assert (two.n_lat, two.n_lon) == (90, 144)
    # factor 2 cells are exactly 2 × 2 blocks: the area-weighted block mean (cell area ∝ Δ sin φ),
    # written out here
    w = np.sin(fine.lat_rad + math.pi / 360) - np.sin(fine.lat_rad - math.pi / 360)
    blocks = (fine.reflectivity * w[:, None]).reshape(90, 2, 144, 2).sum(axis=(1, 3))
    expected = blocks / (w.reshape(90, 2).sum(axis=1)[:, None] * 2)
    np.testing.assert_allclose(two.reflectivity, expected, rtol=1e-12)
    np.testing.assert_allclose(
        np.rad2deg(two.lon_rad), -180.0 + 1.25 + 2.5 * np.arange(144), atol=1e-9
    )
    eight = coarsen(fine, 8)
    assert (eight.n_lat, eight.n_lon) == (22, 36)  # 180 // 8, 288 // 8
    for m in (two, coarsen(fine, 4), eight, regrid(fine, n_lat=7, n_lon=13)):
        assert _global_mean(m) == pytest.approx(_global_mean(fine), rel=1e-12)
    with pytest.raises(ConfigError, match='factor'):
        coarsen(fine, 0)


def test_coarsened_albedo_stays_close(toms: ReflectivityMap) -> None:
    r_sat, sun = (R_M + 500e3) * unit(45.0, 10.0), unit(15.0, 0.0)
    nadir = -unit(45.0, 10.0)[None]
    full = AlbedoModel(toms)(r_sat_e_m=r_sat, sun_dir_e=sun, normals_e=nadir).total_ratio[0]
    coarse = AlbedoModel(coarsen(toms, 4))(
        r_sat_e_m=r_sat, sun_dir_e=sun, normals_e=nadir
    ).total_ratio[0]
    # 5° × 4° cells against a 2200 km cap: a few per cent (measured ≈ 1 %); 5 % bounds it
    assert coarse == pytest.approx(full, rel=0.05)


# --------------------------------------------------------------------------- cloud variability


def test_unit_field_statistics_and_correlation() -> None:
    lat, lon = grid()
    m = ReflectivityMap(lat_rad=lat, lon_rad=lon, reflectivity=np.full((180, 288), 0.5))
    length = 500e3
    z = np.stack(
        [
            correlated_unit_field(m, np.random.default_rng(s), correlation_length_m=length)
            for s in range(10)
        ]
    )
    w = np.cos(lat)[None, :, None] * np.ones_like(z)
    # ≈ 4πR² / (2πL²) ≈ 325 independent patches per field × 10 fields: standard error of the
    # area-weighted mean ≈ 0.018 and of the standard deviation ≈ 0.02; bounds at ≈ 4 standard
    # errors.
    assert abs(float((z * w).sum() / w.sum())) < 0.08
    assert math.sqrt(float((z**2 * w).sum() / w.sum())) == pytest.approx(1.0, abs=0.08)
    # correlation exp(−d²/(2L²)) along latitude (d = 1°, 4°, 30° of arc) and along the equator
    band = z[:, 60:120]
    for lag, tol in ((1, 0.05), (4, 0.08), (30, 0.08)):
        d = lag * math.pi / 180 * R_M
        r = float(np.mean(band[:, :-lag] * band[:, lag:]))
        assert r == pytest.approx(math.exp(-d * d / (2 * length**2)), abs=tol), lag
    eq = z[:, 85:95]
    d = 3 * 1.25 * math.pi / 180 * R_M
    assert float(np.mean(eq * np.roll(eq, 3, axis=2))) == pytest.approx(
        math.exp(-d * d / (2 * length**2)), abs=0.08
    )


def test_cloud_variability_reproducible_bounded_and_censored_normal(toms: ReflectivityMap) -> None:
    a = with_cloud_variability(toms, np.random.default_rng(42))
    b = with_cloud_variability(toms, np.random.default_rng(42))
    c = with_cloud_variability(toms, np.random.default_rng(43))
    np.testing.assert_array_equal(a.reflectivity, b.reflectivity)
    assert not np.array_equal(a.reflectivity, c.reflectivity)
    np.testing.assert_array_equal(a.std, toms.std)
    for scale in (1.0, 0.5):
        days = np.stack(
            [
                with_cloud_variability(
                    toms, np.random.default_rng(100 + s), std_scale=scale
                ).reflectivity
                for s in range(12)
            ]
        )
        assert days.min() >= 0.0 and days.max() <= 1.0
        # Each cell is clip(ρ + sσZ, 0, 1) with Z ~ N(0, 1): a censored normal. Its mean and
        # variance (scipy.stats) are the expectation; compared as area-weighted global averages
        # over 12 days, whose sampling error (≈ 325 independent patches per day) is ≈ 0.002 for the
        # mean and ≈ 3 % for the variance (spread seen over other seeds: 0.0025 and 2.6 %). The
        # bounds, ≈ 4 standard errors, still tell the censored variance from the unclipped s²σ² (12
        # % larger at s = 1).
        mu, sd = toms.reflectivity, scale * toms.std
        lo, hi = (0.0 - mu) / sd, (1.0 - mu) / sd
        mean_c = (
            mu * (stats.norm.cdf(hi) - stats.norm.cdf(lo))
            + sd * (stats.norm.pdf(lo) - stats.norm.pdf(hi))
            + (1.0 - stats.norm.cdf(hi))
        )
        second = (
            (mu**2 + sd**2) * (stats.norm.cdf(hi) - stats.norm.cdf(lo))
            + sd
            * ((2 * mu + sd * lo) * stats.norm.pdf(lo) - (2 * mu + sd * hi) * stats.norm.pdf(hi))
            + (1.0 - stats.norm.cdf(hi))
        )
        var_c = second - mean_c**2
        w = albedo.cell_areas_m2(toms)[:, None] * np.ones((1, toms.n_lon))
        avg = lambda x: float((x * w).sum() / w.sum())  # noqa: E731
        assert avg(days.mean(axis=0)) == pytest.approx(avg(mean_c), abs=0.008)
        assert avg(days.var(axis=0, ddof=1)) == pytest.approx(avg(var_c), rel=0.08)


def test_cloud_variability_needs_a_std_layer() -> None:
    with pytest.raises(ConfigError, match='std'):
        with_cloud_variability(fallback_map(), np.random.default_rng(0))
