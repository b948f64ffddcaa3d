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

"""Truth → sensed IPSS hardware model (ipss_ros.core.sim.ipss_sensor)."""

from __future__ import annotations

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.frames import angle_between_rad
from ipss_ros.core.sim.ipss_sensor import (
    AdcModel,
    cell_currents_a,
    CellFaults,
    HardwareErrors,
    realise_cells,
    sense,
    ThermalModel,
)
from ipss_ros.core.sun import cell_model as cm
from ipss_ros.core.sun.layout import thomson_normals
import numpy as np
import pytest

NOMINAL = cm.CellParams.create(
    normals_b=thomson_normals(16),
    i_max_t0_a=0.169,
    temp_coeff_a_per_c=0.00053,
    t0_c=25.0,
    kelly_a_a_per_rad=0.014,
    kelly_threshold_rad=np.radians(55.0),
    sense_resistance_ohm=2.0,
)


def test_realised_cells_follow_table2_magnitudes() -> None:
    err = HardwareErrors()
    true = realise_cells(NOMINAL, err, np.random.default_rng(3))
    tilt = angle_between_rad(true.normals_b, NOMINAL.normals_b)
    np.testing.assert_allclose(
        tilt, err.installation_error_rad, atol=1e-12
    )  # exact tilt, random axis
    assert np.all((true.i_max_t0_a >= 0.167) & (true.i_max_t0_a <= 0.171))
    assert np.all(np.abs(true.sense_resistance_ohm / 2.0 - 1.0) <= 0.005)
    assert np.all(np.abs(true.temp_coeff_a_per_c / 0.00053 - 1.0) <= 0.10)
    again = realise_cells(NOMINAL, err, np.random.default_rng(3))
    np.testing.assert_array_equal(again.normals_b, true.normals_b)  # seeded: reproducible
    perfect = realise_cells(NOMINAL, HardwareErrors.none(), np.random.default_rng(0))
    # no installation error: the nominal normals, up to the rounding of an identity rotation
    np.testing.assert_allclose(perfect.normals_b, NOMINAL.normals_b, rtol=0, atol=1e-15)


def test_adc_quantises_to_the_lsb_grid_and_clips() -> None:
    adc = AdcModel(frame_noise_v=0.0)
    v = np.linspace(-0.1, 3.0, 500)
    q = adc.convert(v, np.random.default_rng(0))
    inside = (v >= 0) & (v < adc.reference_voltage_v - adc.lsb_v)
    assert np.all(np.abs(q[inside] - v[inside]) <= adc.lsb_v / 2 + 1e-15)
    np.testing.assert_allclose(np.round(q / adc.lsb_v), q / adc.lsb_v, atol=1e-9)
    assert np.all(q[v < 0] == 0.0)  # unipolar converter
    assert q.max() == pytest.approx((2**12 - 1) * adc.lsb_v)  # saturates at full scale


def test_adc_frame_noise_is_the_average_of_five_conversions() -> None:
    adc = AdcModel()
    rng = np.random.default_rng(1)
    n = 20000
    frames = np.array([adc.convert(np.full(16, 0.2), rng) for _ in range(n // 16)]).reshape(-1)
    std = frames.std(ddof=1)
    # frame noise 5 mV (quantisation adds LSB²/12/5, negligible); the sample std of
    # N ≈ 20000 values has relative standard error 1/√(2N) ≈ 0.5 %: allow 3 %.
    assert std == pytest.approx(adc.frame_noise_v, rel=0.03)
    assert frames.mean() == pytest.approx(
        0.2, abs=4 * adc.frame_noise_v / np.sqrt(frames.size) + adc.lsb_v / 2
    )


def test_thermal_model_steps_exactly_and_reaches_equilibrium() -> None:
    th = ThermalModel()
    q = np.linspace(0.0, 1.0, 16)
    t0 = np.full(16, 0.0)
    one = th.step(t0, q, 60.0)
    two = th.step(th.step(t0, q, 30.0), q, 30.0)
    np.testing.assert_allclose(one, two, atol=1e-12)  # exact exponential update composes
    t = t0
    for _ in range(200):  # 20 time constants: the remaining transient is e^-20 of the initial gap
        t = th.step(t, q, 0.1 * th.time_constant_s)
    np.testing.assert_allclose(t, th.equilibrium_c(q), atol=1e-6)
    assert th.equilibrium_c(np.zeros(16)).max() == th.dark_c
    with pytest.raises(ConfigError, match='thermal_coupling'):
        ThermalModel(coupling=2.0)


def test_fault_modes() -> None:
    rng = np.random.default_rng(2)
    faults = CellFaults(
        ['nominal', 'dead', 'stuck_current', 'stuck_max', 'stuck_random', 'random']
        + ['nominal'] * 10
    )
    imax = np.full(16, 0.17)
    first = faults.apply(np.full(16, 0.1), imax, rng)
    second = faults.apply(np.full(16, 0.05), imax, rng)
    assert first[0] == 0.1 and second[0] == 0.05  # nominal follows the truth
    assert first[1] == 0.0 and second[1] == 0.0
    assert first[2] == 0.1 and second[2] == 0.1  # frozen at the value when the fault began
    assert first[3] == 0.17 and second[3] == 0.17
    assert first[4] == second[4] and 0.0 <= first[4] <= 0.17
    assert first[5] != second[5] and 0.0 <= first[5] <= 0.17
    with pytest.raises(ConfigError, match='cell 0'):
        CellFaults(['broken'] + ['nominal'] * 15)


def test_sensed_frame_matches_the_shared_cell_model() -> None:
    sun_b = np.array([0.3, -0.2, 0.93])
    sun_b /= np.linalg.norm(sun_b)
    temp = np.full(16, 10.0)
    total, albedo = cell_currents_a(
        NOMINAL, sun_b=sun_b, temp_c=temp, irradiance_ratio=1.0, albedo_cell_ratio=np.zeros(16)
    )
    np.testing.assert_array_equal(albedo, 0.0)
    np.testing.assert_allclose(
        total, cm.photocurrent_a(NOMINAL, cos_incidence=NOMINAL.normals_b @ sun_b, temp_c=temp)
    )
    total_alb, albedo = cell_currents_a(
        NOMINAL, sun_b=sun_b, temp_c=temp, irradiance_ratio=1.0, albedo_cell_ratio=np.full(16, 0.1)
    )
    np.testing.assert_allclose(total_alb - total, 0.1 * cm.i_max_a(NOMINAL, temp))
    adc = AdcModel(frame_noise_v=0.0, thermistor_noise_c=0.0)
    v, t, faulty = sense(
        NOMINAL,
        adc,
        CellFaults.nominal(16),
        current_a=total,
        temp_c=temp,
        rng=np.random.default_rng(0),
    )
    np.testing.assert_allclose(v, total * 2.0, atol=adc.lsb_v / 2)
    np.testing.assert_array_equal(t, temp)
    np.testing.assert_array_equal(faulty, total)
