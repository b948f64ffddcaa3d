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
The simulated Q-SAT (ipss_ros.core.sim.simulator).

Truth vs measurements, modes, seeds, bad configuration.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.frames import angle_between_rad, quat_angle_rad, quat_to_dcm
from ipss_ros.core.sim.ipss_sensor import AdcModel, HardwareErrors
from ipss_ros.core.sim.simulator import (
    default_scenarios_path,
    load_scenarios,
    SimConfig,
    Simulator,
    utc_to_ns,
)
from ipss_ros.core.sun.cell_model import i_max_a
from ipss_ros.core.world.dynamics import ideal_lvlh_attitude
import numpy as np
import pytest
from truth import cell_params

SCENARIOS = load_scenarios(default_scenarios_path())
CELLS = cell_params()


def run(cfg: SimConfig, n: int) -> list:
    sim = Simulator(cfg)
    return [sim.step(k) for k in range(n)]


def test_shipped_scenarios_cover_table4_and_the_changsha_pass() -> None:
    assert {
        'equinox_ltdn18',
        'equinox_ltdn12',
        'solstice_ltdn18',
        'solstice_ltdn12',
        'changsha_pass_20210325',
    } <= set(SCENARIOS)
    p = SCENARIOS['changsha_pass_20210325']
    assert (
        utc_to_ns(p.epoch_utc) == 1616641485 * 10**9
    )  # 2021-03-25T03:04:45Z, from `date -u -d ... +%s`
    assert p.n_steps == 518  # 03:04:45 to 03:13:22 inclusive at 1 Hz


def test_changsha_pass_geometry_truth_and_measurements() -> None:
    cfg = SimConfig(
        scenario=SCENARIOS['changsha_pass_20210325'],
        cells=CELLS,
        albedo=False,
        hardware_errors=HardwareErrors.none(),
    )
    steps = run(cfg, 518)
    mid = steps[259]
    # phased to descend through 28.2 N at 03:09:03 UTC; Changsha is at 112.9 E and LTDN 10:30 puts
    # the track about 3 deg east of it (the paper gives no elements: a few degrees is the claim)
    assert np.degrees(mid.lat_rad) == pytest.approx(28.2, abs=0.2)
    assert 105.0 < np.degrees(mid.lon_rad) < 120.0
    assert all(450e3 < s.alt_m < 550e3 for s in steps)
    for s in steps[::50]:
        assert np.linalg.norm(s.sun_b) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(s.mag_b_t, quat_to_dcm(s.q_ib).T @ s.mag_i_t, rtol=1e-12)
        np.testing.assert_allclose(s.sun_b, quat_to_dcm(s.q_ib).T @ s.sun_i, atol=1e-12)
    # measurements = truth + noise: 5 mV frame noise, quantisation below a millivolt
    v = np.array([s.voltage_v for s in steps])
    v_true = np.array([s.current_true_a for s in steps]) * 2.0
    lit = v_true > 0.02  # away from the ADC's zero clip
    resid = (v - v_true)[lit]
    assert abs(resid.mean()) < 3 * 0.005 / np.sqrt(resid.size) + 1e-4
    assert resid.std() == pytest.approx(
        0.005, rel=0.05
    )  # ≈ 8000 samples: 1/√(2N) ≈ 0.8 % standard error
    # the day-side pass is sunlit all along; peak cell voltage ≈ 0.34 V (Fig. 18a) at these
    # temperatures
    assert all(s.sun_visible_fraction == 1.0 for s in steps)
    assert 0.30 < v.max() < 0.40


def test_same_seed_same_run_other_seed_other_noise() -> None:
    cfg = SimConfig(scenario=SCENARIOS['changsha_pass_20210325'], cells=CELLS, seed=7)
    a, b = run(cfg, 30), run(cfg, 30)
    np.testing.assert_array_equal(
        np.array([s.voltage_v for s in a]), np.array([s.voltage_v for s in b])
    )
    np.testing.assert_array_equal(np.array([s.q_ib for s in a]), np.array([s.q_ib for s in b]))
    c = run(replace(cfg, seed=8), 30)
    assert not np.array_equal(
        np.array([s.voltage_v for s in a]), np.array([s.voltage_v for s in c])
    )


def test_lvlh_mode_is_ideal_earth_pointing() -> None:
    sc = replace(SCENARIOS['equinox_ltdn18'], attitude_mode='lvlh', duration_s=200.0)
    steps = run(SimConfig(scenario=sc, cells=CELLS, albedo=False), 201)
    for s in steps[1::40]:
        q, w = ideal_lvlh_attitude(s.r_i_m, s.v_i_m_s)
        assert quat_angle_rad(q, s.q_ib) < 1e-9
    # body Z points to nadir
    s = steps[100]
    assert angle_between_rad(quat_to_dcm(s.q_ib) @ np.array([0.0, 0.0, 1.0]), -s.r_i_m) < 1e-9


def test_controlled_mode_holds_earth_pointing_and_temperatures_span_fig18() -> None:
    # two orbits (2 x 95 min) at 10 s steps: the closed loop holds and the thermal cycle settles
    sc = replace(
        SCENARIOS['equinox_ltdn12'], duration_s=11400.0, step_s=10.0, initial_error_deg=3.0
    )
    steps = run(SimConfig(scenario=sc, cells=CELLS, albedo=False), sc.n_steps)
    err = []
    for s in steps:
        q, _ = ideal_lvlh_attitude(s.r_i_m, s.v_i_m_s)
        err.append(np.degrees(quat_angle_rad(q, s.q_ib)))
    # the controller of core.control holds pitch < 0.5 deg and roll/yaw ~1 deg in steady state
    # (test_core_control); from a 3 deg start the total error must stay below 5 deg all orbit
    assert max(err) < 5.0
    temps = np.array([s.temp_true_c for s in steps[570:]])  # second orbit
    # Fig. 18b: -25..25 degC on orbit; the noon orbit has a 36 % eclipse, so cells cycle
    assert temps.min() < -5.0 and temps.max() > 10.0
    assert -40.0 < temps.min() and temps.max() < 50.0
    visible = np.array([s.sun_visible_fraction for s in steps])
    assert 0.25 < np.mean(visible == 0.0) < 0.45  # noon SSO at 500 km: eclipse ≈ 36 % of the orbit


def test_albedo_reaches_the_cells_facing_earth() -> None:
    sc = replace(SCENARIOS['equinox_ltdn12'], attitude_mode='lvlh', duration_s=5700.0, step_s=60.0)
    steps = run(
        SimConfig(scenario=sc, cells=CELLS, hardware_errors=HardwareErrors.none()), sc.n_steps
    )
    s = max(
        steps, key=lambda x: x.sun_i @ x.r_i_m / np.linalg.norm(x.r_i_m)
    )  # nearest the subsolar point
    # satellite near the subsolar meridian: a large albedo on nadir-facing cells, none on
    # zenith-facing
    nadir_b = quat_to_dcm(s.q_ib).T @ (-s.r_i_m / np.linalg.norm(s.r_i_m))
    facing = CELLS.normals_b @ nadir_b
    alb = s.albedo_current_a
    assert alb[np.argmax(facing)] > 0.01  # > 10 mA: several percent of I_max
    # the Earth's disc reaches 68 deg from nadir at 500 km: cells tilted more than 158 deg
    # from nadir see none of it, the zenith-most cell at most a sliver of the limb
    assert np.all(alb[facing < np.cos(np.radians(159.0))] == 0.0)
    assert alb[np.argmin(facing)] < 0.05 * alb[np.argmax(facing)]
    assert np.all(alb[facing > 0.0] > 0.0)
    np.testing.assert_allclose(alb, i_max_a(CELLS, s.temp_true_c) * s.albedo_cell_ratio)


def test_stuck_max_fault_reads_i_max() -> None:
    faults = ('nominal',) * 5 + ('stuck_max',) + ('nominal',) * 10
    cfg = SimConfig(
        scenario=SCENARIOS['changsha_pass_20210325'],
        cells=CELLS,
        cell_faults=faults,
        hardware_errors=HardwareErrors.none(),
        adc=AdcModel(frame_noise_v=0.0),
    )
    steps = run(cfg, 3)
    for s in steps:
        assert s.voltage_v[5] == pytest.approx(
            i_max_a(CELLS, s.temp_true_c)[5] * 2.0, abs=AdcModel().lsb_v
        )


def test_fault_onset_and_end_in_the_simulation() -> None:
    """
    cell_fault_onset_s / cell_fault_end_s.

    The cell reads its true current before the onset and after the end (noise-free ADC: to one
    LSB), I_max in between (a bag shows onset and recovery).
    """
    faults = ('nominal',) * 5 + ('stuck_max',) + ('nominal',) * 10
    sc = SCENARIOS['changsha_pass_20210325']
    cfg = SimConfig(
        scenario=sc,
        cells=CELLS,
        cell_faults=faults,
        cell_fault_onset_s=2.0 * sc.step_s,
        cell_fault_end_s=4.0 * sc.step_s,
        hardware_errors=HardwareErrors.none(),
        adc=AdcModel(frame_noise_v=0.0),
    )
    steps = run(cfg, 6)
    lsb = AdcModel().lsb_v
    for k, s in enumerate(steps):
        stuck = 2 <= k < 4
        expected = i_max_a(CELLS, s.temp_true_c)[5] if stuck else s.current_true_a[5]
        assert s.voltage_v[5] == pytest.approx(expected * 2.0, abs=lsb), k
    with pytest.raises(ConfigError, match='cell_fault_end_s'):
        SimConfig(
            scenario=sc,
            cells=CELLS,
            cell_faults=faults,
            cell_fault_onset_s=5.0,
            cell_fault_end_s=5.0,
        )


@pytest.mark.parametrize(
    ('change', 'key'),
    [
        ({'attitude_mode': 'spinning'}, 'attitude_mode'),
        ({'semi_major_axis_m': 6371e3 + 120e3}, 'semi_major_axis_m'),
        ({'epoch_utc': 'yesterday'}, 'epoch_utc'),
        ({'duration_s': -1.0}, 'duration_s'),
    ],
)
def test_bad_scenario_names_the_key(change: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        Simulator(
            SimConfig(scenario=replace(SCENARIOS['changsha_pass_20210325'], **change), cells=CELLS)
        )
    assert err.value.key == key


def test_bad_sim_config_names_the_key(tmp_path: Path) -> None:
    sc = SCENARIOS['changsha_pass_20210325']
    with pytest.raises(ConfigError, match='albedo_map_file'):
        SimConfig(scenario=sc, cells=CELLS, albedo_map_file=str(tmp_path / 'missing.dat'))
    with pytest.raises(ConfigError, match='seed'):
        SimConfig(scenario=sc, cells=CELLS, seed=-3)
    with pytest.raises(ConfigError, match='cell_faults'):
        SimConfig(scenario=sc, cells=CELLS, cell_faults=('dead',) * 3)
    with pytest.raises(ConfigError, match='cloud_std_scale'):
        SimConfig(scenario=sc, cells=CELLS, cloud_std_scale=-1.0)
    bad = tmp_path / 'scen.yaml'
    bad.write_text('x: [1, 2]\n')
    with pytest.raises(ConfigError, match='scenarios_file'):
        load_scenarios(bad)


def test_cloud_std_scale_scales_the_days_anomaly() -> None:
    # Independent expectation: with_cloud_variability's formula, ρ' = clip(ρ + s·σ·z): one seed
    # gives one z, so where neither run is clipped the anomaly at s = 2 is twice that at s = 1
    # (to rounding); at s = 0 the truth is the mean map.
    sc = SCENARIOS['changsha_pass_20210325']
    maps = {
        scale: Simulator(
            SimConfig(
                scenario=sc,
                cells=CELLS,
                seed=5,
                cloud_variability=True,
                cloud_std_scale=scale,
            )
        ).albedo_model.refl_map
        for scale in (0.0, 1.0, 2.0)
    }
    mean = maps[0.0].reflectivity
    one, two = maps[1.0].reflectivity - mean, maps[2.0].reflectivity - mean
    inside = (maps[2.0].reflectivity > 0.0) & (maps[2.0].reflectivity < 1.0)
    inside &= (maps[1.0].reflectivity > 0.0) & (maps[1.0].reflectivity < 1.0)
    assert inside.mean() > 0.5 and np.abs(one[inside]).max() > 0.05
    np.testing.assert_allclose(two[inside], 2.0 * one[inside], atol=1e-12)
