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
Truth-only perturbations of the simulator.

(ipss_ros.core.sim.perturbations, core.world.field_error, core.world.disturbances).

Each check compares against an expectation computed independently of the simulator's code
path: the unperturbed run (the perturbation must change only what it perturbs), IGRF itself
(the field error is truth minus IGRF), closed-form forces, conservation of the total angular
momentum, the statistics of the draws.
"""

from __future__ import annotations

from dataclasses import replace
import math
from pathlib import Path

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import quat_to_dcm
from ipss_ros.core.sim.perturbations import perturbed_inertia, TruthPerturbations
from ipss_ros.core.sim.simulator import (
    default_scenarios_path,
    load_scenarios,
    SimConfig,
    Simulator,
)
from ipss_ros.core.world.disturbances import (
    atmosphere_density_kg_m3,
    drag_force_i_n,
    QSAT_CROSS_SECTION_M2,
    SOLAR_PRESSURE_1AU_N_M2,
    solar_pressure_force_i_n,
    SurfaceForceConfig,
)
from ipss_ros.core.world.dynamics import (
    AttitudeState,
    inertial_momentum_i,
    qsat_inertia,
    SpacecraftInertia,
)
from ipss_ros.core.world.field_error import FieldErrorConfig, FieldModelError
from ipss_ros.core.world.magfield import field_i_t, MagnetometerModel
from ipss_ros.params.files import DEFAULT_PARAMS, node_values
from ipss_ros.params.truth_sim import build_sim_config, PERTURBATION_KEYS
import numpy as np
import pytest
from truth import cell_params
import yaml

SCENARIOS = load_scenarios(default_scenarios_path())
CELLS = cell_params()
N = 120  # epochs per run: two minutes at 1 Hz keep each test to a second or two


def sim_cfg(scenario: str = 'equinox_ltdn18', **kw) -> SimConfig:
    return SimConfig(scenario=SCENARIOS[scenario], cells=CELLS, albedo=False, **kw)


def run(cfg: SimConfig, n: int = N) -> list:
    sim = Simulator(cfg)
    return [sim.step(k) for k in range(n)]


def test_defaults_perturb_nothing() -> None:
    p = TruthPerturbations()
    assert (
        not p.field_error.enabled
        and not p.surface_forces.enabled
        and p.control_attitude_source == 'truth'
    )
    a, b = run(sim_cfg(), 30), run(
        sim_cfg(perturbations=TruthPerturbations.from_flat(p.to_flat())), 30
    )
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.voltage_v, y.voltage_v)
        np.testing.assert_array_equal(x.q_ib, y.q_ib)


def test_thermistor_offsets_change_only_the_temperature_readings() -> None:
    base = run(sim_cfg(), 40)
    pert = run(sim_cfg(perturbations=TruthPerturbations(thermistor_bias_max_c=3.0)), 40)
    offsets = np.array([p.temp_meas_c - b.temp_meas_c for b, p in zip(base, pert)])
    # one constant offset per cell (its own random stream: the noise draws are the same) ...
    np.testing.assert_allclose(offsets, np.broadcast_to(offsets[0], offsets.shape), atol=1e-12)
    # ... inside the ±3 °C bound and not all tiny (16 uniform draws: P(all < 0.5 °C) = (1/6)^16)
    assert np.max(np.abs(offsets[0])) <= 3.0 and np.max(np.abs(offsets[0])) > 0.5
    for b, p in zip(base, pert):
        np.testing.assert_array_equal(b.voltage_v, p.voltage_v)
        np.testing.assert_array_equal(b.mag_meas_b_t, p.mag_meas_b_t)


def test_field_error_is_truth_minus_igrf_with_the_configured_rms() -> None:
    rms = 200e-9
    orbit = replace(
        SCENARIOS['equinox_ltdn18'], step_s=10.0, duration_s=5670.0, attitude_mode='lvlh'
    )  # one orbit every 10 s
    cfg = SimConfig(
        scenario=orbit,
        cells=CELLS,
        albedo=False,
        perturbations=TruthPerturbations(field_error=FieldErrorConfig(rms_t=rms)),
    )
    sim = Simulator(cfg)
    steps = [sim.step(k) for k in range(len(sim))]
    st = np.array([s.stamp_ns for s in steps])
    r_i = np.array([s.r_i_m for s in steps])
    err = np.array([s.mag_i_t for s in steps]) - field_i_t(r_i, st)
    got = math.sqrt(float(np.mean(np.sum(err**2, axis=1))))
    # one orbit samples ~40 correlation lengths of the static part and ~3 correlation times of
    # the dynamic one: the sample RMS of one realisation scatters by tens of per cent around the
    # ensemble value; a factor 2 either way still tells 200 nT from 0 or from 1 µT
    assert rms / 2 < got < 2 * rms, got
    # the magnetometer reads the perturbed field (the filter's IGRF does not have it)
    np.testing.assert_allclose(
        steps[10].mag_b_t, quat_to_dcm(steps[10].q_ib).T @ steps[10].mag_i_t, rtol=1e-12
    )


def test_field_error_structure() -> None:
    cfg = FieldErrorConfig(rms_t=150e-9, static_fraction=1.0)
    model = FieldModelError(cfg, np.random.default_rng(3))
    # static part: fixed in the Earth frame and correlated over the correlation length
    x = np.array([7.0e6, 0.0, 0.0])
    a = model.static_e(x)[0]
    np.testing.assert_array_equal(a, model.static_e(x)[0])
    near = model.static_e(x + [0.0, 50e3, 0.0])[0]  # 50 km ≪ L = 1000 km
    assert np.linalg.norm(near - a) < 0.3 * np.linalg.norm(a) + 20e-9
    # ensemble RMS over many points spread over the sphere: the configured value (RFF, K = 256)
    pts = np.random.default_rng(4).normal(size=(4000, 3))
    pts = 6.871e6 * pts / np.linalg.norm(pts, axis=1, keepdims=True)
    got = math.sqrt(float(np.mean(np.sum(model.static_e(pts) ** 2, axis=1))))
    assert got == pytest.approx(150e-9, rel=0.25)
    # dynamic part: larger at high magnetic latitude, by the configured gain at the pole
    dyn = FieldModelError(
        FieldErrorConfig(rms_t=150e-9, high_latitude_gain=3.0), np.random.default_rng(5)
    )
    pole_e = np.array(
        [
            math.cos(math.radians(80.65)) * math.cos(math.radians(-72.68)),
            math.cos(math.radians(80.65)) * math.sin(math.radians(-72.68)),
            math.sin(math.radians(80.65)),
        ]
    )
    eq = np.cross(pole_e, [0.0, 0.0, 1.0])
    g_pole, g_eq = dyn.latitude_gain(np.array([pole_e, eq / np.linalg.norm(eq)]) * 6.871e6)
    assert g_pole / g_eq == pytest.approx(3.0, rel=1e-9)
    with pytest.raises(ConfigError, match='stamp_ns'):
        dyn.sample_e([10, 5], np.array([x, x]))
    with pytest.raises(ConfigError, match='high_latitude_gain'):
        FieldErrorConfig(rms_t=1e-7, high_latitude_gain=0.5)


def test_magnetometer_scale_error() -> None:
    b = np.array([20e-6, -5e-6, 30e-6])
    m = MagnetometerModel(noise_t=0.0, scale_error=(0.01, -0.02, 0.015), bias_t=(1e-7, 0.0, 0.0))
    np.testing.assert_allclose(
        m.measure(b, np.random.default_rng(0)), b * [1.01, 0.98, 1.015] + [1e-7, 0, 0], rtol=1e-14
    )
    with pytest.raises(ConfigError, match='scale_error'):
        MagnetometerModel(scale_error=(0.6, 0.0, 0.0))


def test_surface_forces_closed_form() -> None:
    # NRLMSIS 2.1 at 500 km, moderate activity: 1e-13…2e-12 kg/m³ (CIRA/MSIS tables; day/night
    # spread)
    rho = atmosphere_density_kg_m3(
        [1616212620 * 10**9] * 2,
        lat_rad=[0.0, 1.0],
        lon_rad=[0.0, 2.0],
        alt_m=[500e3, 500e3],
        f107_sfu=80.0,
        ap=10.0,
    )
    assert np.all((rho > 5e-14) & (rho < 2e-12)), rho
    r = np.array([6.871e6, 0.0, 0.0])
    v = np.array(
        [0.0, 0.0, 7612.0]
    )  # polar orbit at the equator: the co-rotation adds 501 m/s along +y
    f = drag_force_i_n(density_kg_m3=1e-12, r_i_m=r, v_i_m_s=v, area_m2=0.2, drag_coefficient=2.2)
    v_rel = v - np.array([0.0, 7.292115e-5 * 6.871e6, 0.0])
    np.testing.assert_allclose(
        f, -0.5 * 1e-12 * 2.2 * 0.2 * np.linalg.norm(v_rel) * v_rel, rtol=1e-12
    )
    s = np.array([0.6, 0.8, 0.0])
    np.testing.assert_allclose(
        solar_pressure_force_i_n(
            sun_i=s, irradiance_ratio=1.0, area_m2=QSAT_CROSS_SECTION_M2, radiation_coefficient=1.3
        ),
        -4.56e-6 * 1.3 * math.pi * 0.255**2 * s,
        rtol=1e-12,
    )
    assert SOLAR_PRESSURE_1AU_N_M2 == pytest.approx(1361.0 / 299_792_458.0, rel=0.005)
    with pytest.raises(ConfigError, match='cp_offset_b_m'):
        SurfaceForceConfig(aerodynamic=True, cp_offset_b_m=(0.3, 0.0, 0.0))


def test_surface_torques_change_the_truth_by_their_size() -> None:
    base = run(sim_cfg(), 60)
    sf = SurfaceForceConfig(
        aerodynamic=True, solar_pressure=True, cp_offset_b_m=(0.005, 0.0, 0.005)
    )
    pert = run(sim_cfg(perturbations=TruthPerturbations(surface_forces=sf)), 60)
    dw = max(np.linalg.norm(p.omega_b_rad_s - b.omega_b_rad_s) for b, p in zip(base, pert))
    # drag ~1e-9…1e-8 N·m plus SRP ~6e-9 N·m on 0.63 kg·m² for 60 s: ≲ 1e-6 rad/s; the closed-loop
    # controller reacts, so only bound it: present, and far below the control torque's 1e-4 rad/s
    # scale
    assert 1e-12 < dw < 1e-5, dw


def test_inertia_errors_per_element() -> None:
    nominal = qsat_inertia()
    rng = np.random.default_rng(11)
    draws = [
        perturbed_inertia(
            nominal, diagonal_sigma=0.05, products_sigma_kg_m2=0.005, rng=rng
        ).inertia_b_kg_m2
        for _ in range(400)
    ]
    rel = np.array([np.diag(m) / np.diag(nominal.inertia_b_kg_m2) - 1.0 for m in draws])
    prod = np.array([[m[0, 1], m[1, 2], m[0, 2]] for m in draws]) - [0.0023, 0.0019, -0.0086]
    # 400 draws: the sample σ is within ±15 % of the true one with overwhelming probability (±3.5
    # standard errors)
    np.testing.assert_allclose(rel.std(axis=0), 0.05, rtol=0.15)
    np.testing.assert_allclose(prod.std(axis=0), 0.005, rtol=0.15)
    assert np.all(np.abs(rel.mean(axis=0)) < 0.01)
    # not a uniform scale: the three moments move independently
    assert np.all(np.abs(np.corrcoef(rel.T)[np.triu_indices(3, 1)]) < 0.2)


def test_wheel_jitter_exchanges_momentum_with_the_body() -> None:
    # torque-free tumble: the wheel's speed loop moves momentum between rotor and body, the
    # total inertial angular momentum R(q)(I ω + h_w) is conserved (the reaction torque −ḣ_w)
    sc = SCENARIOS['equinox_ltdn18']
    tumble = replace(sc, attitude_mode='tumble', tumble_rate_deg_s=0.5)
    jitter = 0.01
    cfg = SimConfig(
        scenario=tumble,
        cells=CELLS,
        albedo=False,
        perturbations=TruthPerturbations(
            wheel_speed_jitter=jitter, wheel_speed_jitter_time_constant_s=20.0
        ),
    )
    sim = Simulator(cfg)
    h0 = None
    drift, swing = 0.0, 0.0
    for k in range(300):
        s = sim.step(k)
        inertia = SpacecraftInertia(
            inertia_b_kg_m2=sim.inertia.inertia_b_kg_m2,
            wheel_inertia_kg_m2=sim.inertia.wheel_inertia_kg_m2,
            wheel_speed_rad_s=float(sim._wheel_h_b @ sim.inertia.wheel_axis_b)
            / sim.inertia.wheel_inertia_kg_m2,
            wheel_axis_b=sim.inertia.wheel_axis_b,
        )
        h = inertial_momentum_i(
            AttitudeState(q_ib=s.q_ib, omega_b_rad_s=s.omega_b_rad_s), inertia=inertia
        )
        h0 = h if h0 is None else h0
        drift = max(drift, float(np.linalg.norm(h - h0)))
        swing = max(
            swing, float(np.linalg.norm(sim._wheel_h_b - sim.inertia.wheel_momentum_b_nms))
        )
    # the wheel's own momentum swings by ~σ|h_w| = 2e-4 N·m·s; what the body takes up cancels it
    # to the first order of the 1 s hold (rotation ω·dt ≈ 0.009 rad per step): ≤ 10 % of the swing
    assert swing > 0.3 * jitter * 0.02235
    assert drift < 0.1 * swing, (drift, swing)


def test_controller_on_an_estimate() -> None:
    quiet = MagnetometerModel(noise_t=0.0)
    truth = run(sim_cfg(magnetometer=quiet), 30)
    # a modelled estimate with zero error and a noiseless magnetometer: the very same commands
    same = run(
        sim_cfg(
            magnetometer=quiet,
            perturbations=TruthPerturbations(control_attitude_source='modelled'),
        ),
        30,
    )
    for a, b in zip(truth, same):
        np.testing.assert_allclose(a.dipole_b_am2, b.dipole_b_am2, rtol=1e-9, atol=1e-15)
    # with an estimation error the commands differ
    off = run(
        sim_cfg(
            magnetometer=quiet,
            perturbations=TruthPerturbations(
                control_attitude_source='modelled', control_estimate_error_rad=0.01
            ),
        ),
        30,
    )
    assert max(np.linalg.norm(a.dipole_b_am2 - b.dipole_b_am2) for a, b in zip(truth, off)) > 1e-3
    # external: nothing commanded before an estimate is supplied, then the estimate is used
    sim = Simulator(
        sim_cfg(
            magnetometer=quiet,
            perturbations=TruthPerturbations(control_attitude_source='external'),
        )
    )
    s0 = sim.step(0)
    assert not np.any(s0.dipole_b_am2)
    sim.supply_estimate(stamp_ns=s0.stamp_ns, q_ib=s0.q_ib, omega_b_rad_s=s0.omega_b_rad_s)
    assert np.any(sim.step(1).dipole_b_am2)
    with pytest.raises(InputError):
        sim.supply_estimate(
            stamp_ns=0, q_ib=[0.0, 0.0, 0.0, math.nan], omega_b_rad_s=[0.0, 0.0, 0.0]
        )


def test_magnetorquer_errors_act_on_the_truth_not_on_the_command() -> None:
    base = run(sim_cfg(), 60)
    pert = run(
        sim_cfg(perturbations=TruthPerturbations(magnetorquer_scale_error=(0.1, 0.1, 0.1))), 60
    )
    np.testing.assert_array_equal(
        base[0].dipole_b_am2, pert[0].dipole_b_am2
    )  # same state → same command
    assert not np.array_equal(base[5].q_ib, pert[5].q_ib)  # a different torque acted


def test_realistic_scenarios_and_parameter_overrides() -> None:
    values = node_values(DEFAULT_PARAMS, 'truth_sim')
    values.update(scenario='solstice_ltdn12_realistic')
    cfg = build_sim_config(values)
    p = cfg.perturbations
    assert (
        p.field_error.rms_t == pytest.approx(150e-9)
        and p.surface_forces.aerodynamic
        and cfg.cloud_variability
    )
    assert p.control_attitude_source == 'modelled' and cfg.magnetometer.scale_error == (
        0.015,
        -0.01,
        0.02,
    )
    # a parameter set to something other than its default wins over the scenario's value
    values.update(field_error_rms_t=300e-9)
    assert build_sim_config(values).perturbations.field_error.rms_t == pytest.approx(300e-9)
    # every realistic scenario sets only perturbation keys, the same ones
    realistic = [sc for name, sc in SCENARIOS.items() if name.endswith('_realistic')]
    assert len(realistic) == 4 and all(
        set(sc.perturbations) == set(realistic[0].perturbations) <= PERTURBATION_KEYS
        for sc in realistic
    )
    with pytest.raises(ConfigError, match='control_attitude_source'):
        build_sim_config({**values, 'control_attitude_source': 'external'})


def test_bad_scenario_perturbation_is_named(tmp_path: Path) -> None:
    path = tmp_path / 's.yaml'
    doc = {
        'x': {
            'epoch_utc': '2021-03-20T09:37:00Z',
            'duration_s': 10.0,
            'ltdn_hours': 18.0,
            'perturbations': {'seed': 3},
        }
    }
    path.write_text(yaml.safe_dump(doc), encoding='utf-8')
    values = node_values(DEFAULT_PARAMS, 'truth_sim')
    values.update(scenario='x', scenarios_file=str(path))
    with pytest.raises(ConfigError, match='seed'):
        build_sim_config(values)
    doc['x']['perturbations'] = {'field_error_rms_t': -1.0}
    path.write_text(yaml.safe_dump(doc), encoding='utf-8')
    with pytest.raises(ConfigError, match='field_error_rms_t'):
        build_sim_config(values)
