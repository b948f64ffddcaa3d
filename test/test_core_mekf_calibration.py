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
Magnetometer calibration states of the MEKF (bias and scale matrix, the field update).

Truth from the MEKF tests' generator (``test_core_mekf.simulate``) with a magnetometer that
reads ``(I + D) B_b + b_m + noise``: the realistic scenarios' magnitudes (bias 200-400 nT,
scale 1-2 %, ~0.7 deg misalignment as the antisymmetric part of ``D``).
"""

from __future__ import annotations

import math
from pathlib import Path
import sys

from ipss_ros.core.attitude import mekf
from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.tools.inprocess import consistency
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_core_mekf as tm  # noqa: E402  (the MEKF tests' truth scenario)

MAG_BIAS_T = np.array([3.0e-7, -2.0e-7, 4.0e-7])
MAG_SCALE = np.array([[0.015, 0.006, -0.01], [-0.006, -0.01, 0.008], [0.01, -0.008, 0.02]])
DURATION_S = 3000
SETTLE_S = 600


def _run(truth: tm.Truth, calibrated: bool) -> tuple[mekf.Mekf, list[float]]:
    """Filter the truth at 1 Hz (sun, then the field update or the direction update)."""
    cfg = mekf.MekfConfig(
        inertia=tm.FILTER_INERTIA,
        estimate_magnetometer_bias=calibrated,
        estimate_magnetometer_scale=calibrated,
    )
    f = mekf.Mekf(cfg)
    f.initialise(
        t_ns=0,
        q_ib=truth.q_ib[0],
        p_theta_rad2=np.eye(3) * math.radians(2.0) ** 2,
        omega_b_rad_s=truth.omega_b[0],
        p_omega_rad2_s2=np.eye(3) * 1e-8,
    )
    nees = []
    for k in range(1, truth.t_s.size):
        f.predict(k * tm.NS_PER_S, r_i_m=lambda tn: tm.orbit_rv(tn * 1e-9)[0])
        f.update_vector(
            b_meas_b=truth.sun_b[k], r_ref_i=tm.SUN_I, sigma_rad=tm.SUN_SIGMA_RAD, label='sun'
        )
        if calibrated:
            f.update_field(
                mag_b_t=truth.mag_t[k], ref_i_t=truth.mag_ref_t[k], sigma_t=tm.MAG_NOISE_T
            )
        else:
            f.update_vector(
                b_meas_b=truth.mag_b[k],
                r_ref_i=truth.mag_ref_i[k],
                sigma_rad=truth.mag_sigma[k],
                label='mag',
            )
        if k >= SETTLE_S:
            st = f.state
            e = tm.attitude_error_b(st.q_ib, truth.q_ib[k])
            nees.append(float(e @ np.linalg.solve(st.cov[:3, :3], e)))
    return f, nees


@pytest.fixture(scope='module')
def truth() -> tm.Truth:
    """Half an orbit with a biased, scaled and misaligned magnetometer."""
    return tm.simulate(DURATION_S, seed=21, mag_bias_t=tuple(MAG_BIAS_T), mag_scale=MAG_SCALE)


def test_bias_and_scale_converge_to_the_truth(truth: tm.Truth) -> None:
    """
    Check that the estimated bias and scale matrix converge to the truth's.

    Tolerances: every element within 4 sigma of the filter's own covariance (a consistent
    estimate is there with probability 1 - 6e-5 per element); the bias sigma must have
    shrunk below 100 nT per axis (prior 500 nT) and the bias error below 30 % of the
    bias (539 nT), so a filter that learns nothing fails. ``D``'s diagonal x and z elements
    (the field has large x and z body components on this polar, Earth-pointing orbit) must
    be within 0.004 of the truth (1.5 % and 2 %); the y column is weakly observed there and
    is held to its sigma only.
    """
    f, _ = _run(truth, calibrated=True)
    st = f.state
    cfg = f.config
    sb = np.sqrt(np.diag(st.cov[cfg.magnetometer_bias_slice, cfg.magnetometer_bias_slice]))
    err_b = st.magnetometer_bias_t - MAG_BIAS_T
    assert np.all(np.abs(err_b) <= 4.0 * sb), (err_b, sb)
    assert np.all(sb < 1e-7), sb
    assert np.linalg.norm(err_b) < 0.3 * np.linalg.norm(MAG_BIAS_T), err_b
    sd = np.sqrt(
        np.diag(st.cov[cfg.magnetometer_scale_slice, cfg.magnetometer_scale_slice])
    ).reshape(3, 3)
    err_d = st.magnetometer_scale - MAG_SCALE
    assert np.all(np.abs(err_d) <= 4.0 * sd), (err_d, sd)
    assert abs(err_d[0, 0]) < 0.004 and abs(err_d[2, 2]) < 0.004, err_d


def test_nees_is_consistent_with_the_calibration_and_not_without(truth: tm.Truth) -> None:
    """
    Check the attitude NEES on the miscalibrated magnetometer.

    With the calibration states the mean NEES (3 DOF) is inside the 99 % band of the mean
    for the run's effective number of independent samples; the direction-only filter on the
    same readings is not (its field errors of ~1 % are taken for attitude information).
    """
    _, nees_cal = _run(truth, calibrated=True)
    _, nees_dir = _run(truth, calibrated=False)
    cal = consistency(nees_cal, 3)
    direction = consistency(nees_dir, 3)
    assert cal.consistent, (cal.mean, cal.band)
    assert direction.mean > direction.band[1], (direction.mean, direction.band)


def test_reinitialisation_keeps_the_calibration() -> None:
    """Check that ``calibration()`` of one filter initialises another with the same values."""
    cfg = mekf.MekfConfig(
        inertia=tm.FILTER_INERTIA,
        estimate_magnetometer_bias=True,
        estimate_magnetometer_scale=True,
    )
    a = mekf.Mekf(cfg)
    assert a.calibration() is None
    kw = dict(  # noqa: C408
        t_ns=0,
        q_ib=[0.0, 0.0, 0.0, 1.0],
        p_theta_rad2=np.eye(3) * 1e-4,
        omega_b_rad_s=[0.0, -1e-3, 0.0],
        p_omega_rad2_s2=np.eye(3) * 1e-8,
    )
    values = np.r_[MAG_BIAS_T, MAG_SCALE.ravel()]
    cov = np.diag(np.r_[np.full(3, 1e-16), np.full(9, 1e-6)])
    a.initialise(**kw, calibration=(values, cov))
    got_values, got_cov = a.calibration()
    np.testing.assert_array_equal(got_values, values)
    np.testing.assert_array_equal(got_cov, cov)
    np.testing.assert_array_equal(a.state.magnetometer_scale, MAG_SCALE)
    b = mekf.Mekf(cfg)
    b.initialise(**kw)
    assert not np.any(b.state.magnetometer_bias_t)
    with pytest.raises(InputError) as err:
        b.initialise(**kw, calibration=(values[:5], cov))
    assert err.value.reason == 'invalid_calibration'
    with pytest.raises(InputError) as err:
        b.initialise(**kw, calibration=(values, -cov))
    assert err.value.reason == 'invalid_covariance'


def test_field_update_input_checks() -> None:
    """Check that bad inputs of ``update_field`` raise with the state unchanged."""
    kw = dict(  # noqa: C408
        t_ns=0,
        q_ib=[0.0, 0.0, 0.0, 1.0],
        p_theta_rad2=np.eye(3) * 1e-4,
        omega_b_rad_s=[0.0, -1e-3, 0.0],
        p_omega_rad2_s2=np.eye(3) * 1e-8,
    )
    plain = mekf.Mekf(mekf.MekfConfig(inertia=tm.FILTER_INERTIA))
    plain.initialise(**kw)
    with pytest.raises(InputError) as err:
        plain.update_field(mag_b_t=[2e-5, 0.0, 0.0], ref_i_t=[2e-5, 0.0, 0.0], sigma_t=2.5e-7)
    assert err.value.reason == 'no_calibration_state'
    f = mekf.Mekf(mekf.MekfConfig(inertia=tm.FILTER_INERTIA, estimate_magnetometer_bias=True))
    f.initialise(**kw)
    before = f.to_arrays()
    for args, reason in (
        (((np.nan, 0.0, 0.0), [2e-5, 0.0, 0.0], 2.5e-7), 'invalid_vector'),
        (([2e-5, 0.0, 0.0], (0.0, 0.0, 0.0), 2.5e-7), 'invalid_field'),
        (([2e-5, 0.0, 0.0], [2e-5, 0.0, 0.0], 0.0), 'invalid_weight'),
    ):
        with pytest.raises(InputError) as err:
            f.update_field(mag_b_t=args[0], ref_i_t=args[1], sigma_t=args[2])
        assert err.value.reason == reason
    after = f.to_arrays()
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])
    res = f.update_field(mag_b_t=[2e-5, 1e-6, 0.0], ref_i_t=[2e-5, 0.0, 0.0], sigma_t=2.5e-7)
    assert res.dof == 3 and res.gate_nis == pytest.approx(
        mekf.gate_for_dof(mekf.DEFAULT_GATE_NIS, 3)
    )


def test_gate_for_dof_matches_the_chi_square_quantile() -> None:
    """Check the 3-DOF gate against scipy's chi-square quantile at the 2-DOF gate's probability."""
    from scipy.stats import chi2

    assert mekf.gate_for_dof(mekf.DEFAULT_GATE_NIS, 3) == pytest.approx(
        chi2.ppf(0.999, 3), rel=1e-9
    )
    assert mekf.gate_for_dof(mekf.DEFAULT_GATE_NIS, 2) == pytest.approx(
        mekf.DEFAULT_GATE_NIS, rel=1e-9
    )


@pytest.mark.parametrize(
    'key, value',
    [
        ('residual_dipole_time_constant_s', -1.0),
        ('residual_dipole_time_constant_s', math.inf),
        ('initial_magnetometer_bias_sigma_t', 0.0),
        ('magnetometer_bias_noise_t_rt_s', math.nan),
        ('initial_magnetometer_scale_sigma', -0.1),
        ('magnetometer_scale_noise_rt_s', 0.0),
    ],
)
def test_bad_calibration_config_names_the_key(key: str, value: float) -> None:
    """Check that a bad value of a new setting raises ConfigError naming it."""
    with pytest.raises(ConfigError) as err:
        mekf.MekfConfig(
            inertia=tm.FILTER_INERTIA,
            estimate_residual_dipole=True,
            estimate_magnetometer_bias=True,
            estimate_magnetometer_scale=True,
            **{key: value},
        )
    assert key in str(err.value)


def test_field_error_state_needs_the_field_update() -> None:
    """Check that the field-error state without a calibration state is a ConfigError naming it."""
    with pytest.raises(ConfigError) as err:
        mekf.MekfConfig(inertia=tm.FILTER_INERTIA, field_error_sigma_t=1e-7)
    assert 'field_error_sigma_t' in str(err.value)
    cfg = mekf.MekfConfig(
        inertia=tm.FILTER_INERTIA,
        estimate_magnetometer_bias=True,
        field_error_sigma_t=1e-7,
        field_error_time_constant_s=600.0,
    )
    assert cfg.n_error == 9 + 3 + 3 and cfg.decay_rates[3] == pytest.approx(1.0 / 600.0)
