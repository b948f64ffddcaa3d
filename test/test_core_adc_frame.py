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
Screening of raw ADC frames (ipss_ros.core.sun.adc_frame): reasons, stamps, averaging.

Limits come from the shipped ``config/qsat.yaml`` (min/max voltage and temperature).
"""

from __future__ import annotations

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.sun.adc_frame import (
    average_frames,
    CELL_OK,
    CELL_REASONS,
    check_lengths,
    FRAME_REASONS,
    FrameAverager,
    FrameLimits,
    moving_average_batch,
    screen_cells,
    screen_cells_one,
    StampGate,
)
import numpy as np
import pytest
import truth

P = truth.driver_parameters()
LIMITS = FrameLimits(
    n_cells=16,
    min_voltage_v=P['min_voltage_v'],
    max_voltage_v=P['max_voltage_v'],
    min_temp_c=P['min_temp_c'],
    max_temp_c=P['max_temp_c'],
)
CODE = {name: i for i, name in enumerate(CELL_REASONS)}


def good_frame() -> tuple[np.ndarray, np.ndarray]:
    tr = truth.make_truth(truth.cell_params(P), n=1, seed=3, noise_v=0.005)
    return tr.voltage_v[0].copy(), tr.temp_c[0].copy()


def test_shipped_limits() -> None:
    # The constant-current region ends at ≈ 0.45 V (Fig. 4); full scale at normal
    # incidence and −25 °C is 0.1955 A · 2 Ω = 0.391 V, so 0.5 V is above any real reading.
    assert (LIMITS.min_voltage_v, LIMITS.max_voltage_v) == (-0.02, 0.5)
    assert (LIMITS.min_temp_c, LIMITS.max_temp_c) == (-80.0, 125.0)
    assert CELL_REASONS[CELL_OK] == 'ok'


@pytest.mark.parametrize(
    ('voltage_v', 'temp_c', 'reason'),
    [
        (0.2, 20.0, 'ok'),
        (-0.02, 20.0, 'ok'),  # boundary: still noise around 0 V
        (0.5, 20.0, 'ok'),  # boundary: highest accepted reading
        (0.0, -80.0, 'ok'),
        (0.0, 125.0, 'ok'),
        (np.nan, 20.0, 'nonfinite_voltage'),
        (np.inf, 20.0, 'nonfinite_voltage'),
        (-np.inf, 20.0, 'nonfinite_voltage'),
        (-0.0201, 20.0, 'negative_voltage'),
        (-1.0, 20.0, 'negative_voltage'),
        (0.5001, 20.0, 'voltage_out_of_range'),  # saturated / corrupt ADC word
        (3.3, 20.0, 'voltage_out_of_range'),
        (0.2, np.nan, 'nonfinite_temperature'),
        (0.2, np.inf, 'nonfinite_temperature'),
        (0.2, -80.01, 'temperature_out_of_range'),
        (0.2, 125.01, 'temperature_out_of_range'),
        (0.2, -273.15, 'temperature_out_of_range'),
        (np.nan, np.nan, 'nonfinite_voltage'),  # voltage reasons take precedence
        (3.3, 200.0, 'voltage_out_of_range'),
    ],
)
def test_every_cell_reason(voltage_v: float, temp_c: float, reason: str) -> None:
    v, t = good_frame()
    v[5], t[5] = voltage_v, temp_c
    code = screen_cells(LIMITS, v, t)
    assert code.dtype == np.int8
    assert CELL_REASONS[code[5]] == reason
    assert np.all(np.delete(code, 5) == CELL_OK)


def test_all_cell_reasons_covered_and_batch_shape() -> None:
    rng = np.random.default_rng(4)
    v = rng.uniform(0.0, 0.35, size=(6, 16))
    t = rng.uniform(-25.0, 60.0, size=(6, 16))
    v[1, 0], v[2, 1], v[3, 2] = np.nan, -0.5, 0.9
    t[4, 3], t[5, 4] = np.nan, 500.0
    code = screen_cells(LIMITS, v, t)
    assert code.shape == (6, 16)
    assert {CELL_REASONS[c] for c in np.unique(code)} == set(CELL_REASONS)
    assert [
        CELL_REASONS[c] for c in (code[1, 0], code[2, 1], code[3, 2], code[4, 3], code[5, 4])
    ] == list(CELL_REASONS[1:])
    assert np.count_nonzero(code) == 5


def test_frame_screening_equals_the_batch_screening() -> None:
    """
    Check the per-frame screening (the driver's) against the array path.

    The per-frame path has a shortcut for frames without any bad reading.

    Frames with no problem, one or several bad readings, values at the limits and huge finite
    values whose sum overflows to infinity.
    """
    rng = np.random.default_rng(11)
    v = rng.uniform(0.0, 0.35, size=(400, 16))
    t = rng.uniform(-25.0, 60.0, size=(400, 16))
    specials_v = [np.nan, np.inf, -np.inf, -0.0201, 0.5001, -0.02, 0.5, 1e308, -1e308]
    specials_t = [np.nan, np.inf, -np.inf, -80.01, 125.01, -80.0, 125.0, 1e308, -1e308]
    for i in range(1, 400):
        for _ in range(int(rng.integers(0, 4))):
            j = int(rng.integers(16))
            if rng.random() < 0.5:
                v[i, j] = specials_v[int(rng.integers(len(specials_v)))]
            else:
                t[i, j] = specials_t[int(rng.integers(len(specials_t)))]
    v[1, :2] = 1e308  # finite readings whose sum is infinite
    t[2, :2] = 1e308
    batch = screen_cells(LIMITS, v, t)
    assert np.count_nonzero(batch[0]) == 0 and np.count_nonzero(batch) > 300
    for i in range(400):
        assert screen_cells_one(LIMITS, v[i].tolist(), t[i].tolist()) == batch[i].tolist(), i


@pytest.mark.parametrize(
    ('n_v', 'n_t', 'reason'),
    [
        (15, 16, 'bad_voltage_length'),
        (17, 16, 'bad_voltage_length'),
        (0, 16, 'bad_voltage_length'),
        (16, 15, 'bad_temperature_length'),
        (16, 0, 'bad_temperature_length'),  # missing temperature array
        (3, 0, 'bad_voltage_length'),  # the voltage check comes first
    ],
)
def test_length_errors(n_v: int, n_t: int, reason: str) -> None:
    with pytest.raises(InputError) as e:
        check_lengths(LIMITS, np.zeros(n_v), np.zeros(n_t))
    assert e.value.reason == reason
    assert e.value.reason in FRAME_REASONS
    assert str(n_v if 'voltage' in reason else n_t) in e.value.detail


def test_lengths_ok_returns_float_vectors() -> None:
    v, t = check_lengths(LIMITS, [0] * 16, list(range(16)))
    assert v.dtype == np.float64 and t.dtype == np.float64
    assert v.shape == t.shape == (16,)


def test_stamp_gate() -> None:
    gate = StampGate()
    # a negative stamp is its own reason (before 1970, or a time after 2038 wrapped in the int32
    # seconds), no longer reported as a zero stamp
    for bad, reason in ((0, 'zero_stamp'), (-5, 'negative_stamp')):
        with pytest.raises(InputError) as e:
            gate.check(bad)
        assert e.value.reason == reason
    gate.check(1_000)
    assert gate.last_ns is None  # check() alone does not accept
    gate.accept(1_000)
    with pytest.raises(InputError) as e:
        gate.check(1_000)
    assert e.value.reason == 'duplicate_stamp'
    with pytest.raises(InputError) as e:
        gate.check(999)
    assert e.value.reason == 'out_of_order_stamp'
    assert gate.last_ns == 1_000  # rejections leave the gate unchanged
    gate.check(1_001)
    gate.accept(1_001)
    with pytest.raises(InputError) as e:
        gate.check(0)
    assert e.value.reason == 'zero_stamp'
    assert {'zero_stamp', 'duplicate_stamp', 'out_of_order_stamp'} <= set(FRAME_REASONS)


def _random_frames(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    v = rng.uniform(0.0, 0.35, size=(n, 16))
    t = rng.uniform(-25.0, 60.0, size=(n, 16))
    u = rng.random((n, 16)) > 0.1
    v[~u & (rng.random((n, 16)) > 0.5)] = np.nan  # unusable entries may be garbage
    return v, t, u


@pytest.mark.parametrize('window', [1, 2, 5, 8])
def test_frame_averager_equals_moving_average_batch(window: int) -> None:
    v, t, u = _random_frames(60, seed=window)
    avg = FrameAverager(window)
    got = [avg.push(v[i], t[i], u[i]) for i in range(len(v))]
    bv, bt, bu = moving_average_batch(v, t, u, window)
    np.testing.assert_array_equal(np.stack([g[0] for g in got]), bv)  # NaN == NaN here
    np.testing.assert_array_equal(np.stack([g[1] for g in got]), bt)
    np.testing.assert_array_equal(np.stack([g[2] for g in got]), bu)


def test_window_semantics() -> None:
    window = 5
    v, t, u = _random_frames(30, seed=11)
    u[:] = True
    v = np.abs(v) + 0.0
    v[np.isnan(v)] = 0.1
    u[10, 3] = False  # channel 3 bad in frame 10 only
    v[10, 3] = np.nan
    avg = FrameAverager(window)
    for i in range(len(v)):
        ov, ot, ou = avg.push(v[i], t[i], u[i])
        lo = max(0, i - window + 1)
        # usable only if usable in every frame of the window
        in_window = lo <= 10 <= i
        assert ou[3] == (not in_window)
        assert np.all(np.delete(ou, 3))
        # values are the plain mean of the frames in the (possibly still filling) window
        np.testing.assert_allclose(
            np.delete(ov, 3), np.delete(v[lo: i + 1].mean(axis=0), 3), rtol=1e-15
        )
        np.testing.assert_allclose(
            np.delete(ot, 3), np.delete(t[lo: i + 1].mean(axis=0), 3), rtol=1e-15
        )
        if in_window:
            assert np.isnan(ov[3]) and np.isnan(ot[3])
        else:
            assert ov[3] == pytest.approx(v[lo: i + 1, 3].mean(), rel=1e-15)
            assert ot[3] == pytest.approx(t[lo: i + 1, 3].mean(), rel=1e-15)
    # reset forgets the window: the next output is the next frame itself
    avg.reset()
    ov, _, _ = avg.push(v[0], t[0], u[0])
    np.testing.assert_array_equal(ov, v[0])


def test_average_frames_direct() -> None:
    v = np.array([[0.1, 0.2], [0.3, np.nan]])
    t = np.array([[10.0, 20.0], [30.0, 40.0]])
    u = np.array([[True, True], [True, False]])
    ov, ot, ou = average_frames(v, t, u)
    assert ou.tolist() == [True, False]
    assert ov[0] == pytest.approx(0.2) and ot[0] == pytest.approx(20.0)
    assert np.isnan(ov[1]) and np.isnan(ot[1])


def test_window_one_is_pass_through() -> None:
    v, t, u = _random_frames(3, seed=12)
    avg = FrameAverager(1)
    for i in range(3):
        ov, ot, ou = avg.push(v[i], t[i], u[i])
        # the frame itself, unchanged (unusable entries keep whatever they held)
        np.testing.assert_array_equal(ov, v[i])
        np.testing.assert_array_equal(ot, t[i])
        np.testing.assert_array_equal(ou, u[i])


def test_bad_limits_and_window_raise_config_error() -> None:
    with pytest.raises(ConfigError) as e:
        FrameAverager(0)
    assert e.value.key == 'averaging_window'
    with pytest.raises(ConfigError) as e:
        FrameLimits(max_voltage_v=0.0)
    assert e.value.key == 'max_voltage_v'
    with pytest.raises(ConfigError) as e:
        FrameLimits(min_temp_c=50.0, max_temp_c=40.0)
    assert e.value.key == 'max_temp_c'
    with pytest.raises(ConfigError) as e:
        FrameLimits(n_cells=2)
    assert e.value.key == 'n_cells'
