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
Parameters of ``sun_mag_attitude``.

The table :data:`PARAMETERS`, :func:`build_config` (the attitude pipeline's configuration, used by
the node and by the offline tools) and :func:`build_input_frames` (the frames its inputs may be
in).
"""

from __future__ import annotations

from collections.abc import Mapping
import math
from typing import Any

from ipss_ros.core.attitude.input_frames import InputFrames
from ipss_ros.core.attitude.mekf import MekfConfig
from ipss_ros.core.attitude.pipeline import ESTIMATORS, PipelineConfig
from ipss_ros.core.errors import ConfigError
from ipss_ros.core.world.dynamics import SpacecraftInertia
from ipss_ros.params.spec import ParamSpec
import numpy as np

_RO = True


#: Table 3 inertia, row-major [kg·m²]; products of inertia as matrix entries (see core.dynamics).
TABLE3_INERTIA = [0.6349, 0.0023, -0.0086, 0.0023, 0.7960, 0.0019, -0.0086, 0.0019, 0.6238]


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec(
        'estimator',
        'mekf',
        'mekf (gyro-free MEKF, rates estimated) or quest (single frame) [-]',
        read_only=_RO,
        constraints='one of: ' + ', '.join(ESTIMATORS),
    ),
    ParamSpec(
        'inertia_b_kg_m2',
        TABLE3_INERTIA,
        'filter inertia, body frame, row-major 3x3 (Table 3) [kg*m^2]',
        read_only=_RO,
    ),
    ParamSpec(
        'wheel_inertia_kg_m2',
        1.067e-4,
        'bias wheel rotor inertia (Table 3) [kg*m^2]',
        (0.0, 1.0),
        _RO,
    ),
    ParamSpec(
        'wheel_speed_rad_s',
        209.43951,
        'bias wheel speed about wheel_axis_b, 2000 rpm (Table 3) [rad/s]',
        (-2000.0, 2000.0),
        _RO,
    ),
    ParamSpec(
        'wheel_axis_b', [0.0, -1.0, 0.0], 'wheel spin axis, body frame (unit) [-]', read_only=_RO
    ),
    ParamSpec(
        'magnetometer_noise_t',
        250e-9,
        '1-sigma magnetometer noise per axis (Table 3) [T]',
        (1e-12, 1e-3),
        _RO,
    ),
    ParamSpec(
        'sun_sigma_rad',
        0.052,
        'sun 1-sigma when no ipss/sun_quality matches [rad]',
        (1e-6, 1.0),
        _RO,
    ),
    ParamSpec(
        'sun_model_error_rad',
        0.0052,
        "added in quadrature to the driver's a-posteriori 1-sigma [rad]",
        (0.0, 1.0),
        _RO,
    ),
    ParamSpec(
        'sun_bias_sigma_rad',
        0.0175,
        'steady-state 1-sigma of the estimated sun-vector bias (Gauss-Markov state), '
        '0 = not estimated [rad]',
        (0.0, 0.5),
        _RO,
    ),
    ParamSpec(
        'sun_bias_time_constant_s',
        1800.0,
        'correlation time of the sun-vector bias [s]',
        (1.0, 1e6),
        _RO,
    ),
    ParamSpec(
        'torque_noise_nm_rt_hz',
        1e-7,
        'white torque noise density driving the rate (unmodelled torques) [N*m/sqrt(Hz)]',
        (1e-12, 1.0),
        _RO,
    ),
    ParamSpec(
        'estimate_disturbance_torque',
        True,
        'estimate a random-walk body disturbance torque [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'disturbance_noise_nm_rt_s',
        3e-10,
        'random-walk density of the disturbance torque while the magnetorquer '
        'command is known [N*m/sqrt(s)]',
        (1e-15, 1.0),
        _RO,
    ),
    ParamSpec(
        'uncommanded_disturbance_noise_nm_rt_s',
        3e-8,
        'the same without a fresh magnetorquer command (the control '
        'torque is then a disturbance) [N*m/sqrt(s)]',
        (1e-15, 1.0),
        _RO,
    ),
    ParamSpec(
        'estimate_residual_dipole',
        True,
        "estimate the spacecraft's residual magnetic dipole (body frame) [-]",
        read_only=_RO,
    ),
    ParamSpec(
        'residual_dipole_noise_am2_rt_s',
        3e-4,
        'driving-noise density of the residual dipole (random walk, or '
        'Gauss-Markov with residual_dipole_time_constant_s) [A*m^2/sqrt(s)]',
        (1e-15, 1.0),
        _RO,
    ),
    ParamSpec(
        'initial_residual_dipole_sigma_am2',
        0.1,
        '1-sigma of the residual dipole at initialisation [A*m^2]',
        (1e-9, 100.0),
        _RO,
    ),
    ParamSpec(
        'residual_dipole_time_constant_s',
        0.0,
        'correlation time of the residual dipole (first-order Gauss-Markov); '
        '0 = random walk [s]',
        (0.0, 1e7),
        _RO,
    ),
    ParamSpec(
        'estimate_magnetometer_bias',
        True,
        'estimate the magnetometer bias (body axes); the magnetometer then '
        'updates with its reading in tesla (3-DOF) [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'initial_magnetometer_bias_sigma_t',
        5e-7,
        '1-sigma of the magnetometer bias per axis at initialisation [T]',
        (1e-12, 1e-4),
        _RO,
    ),
    ParamSpec(
        'magnetometer_bias_noise_t_rt_s',
        1e-11,
        'random-walk density of the magnetometer bias [T/sqrt(s)]',
        (1e-18, 1e-6),
        _RO,
    ),
    ParamSpec(
        'estimate_magnetometer_scale',
        True,
        'estimate the magnetometer scale / non-orthogonality / misalignment '
        'matrix D (9 states, reading (I + D) B_b + bias) [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'initial_magnetometer_scale_sigma',
        0.02,
        '1-sigma of the symmetric part of D (scale factors, '
        'non-orthogonality) at initialisation [-]',
        (1e-9, 0.5),
        _RO,
    ),
    ParamSpec(
        'initial_magnetometer_misalignment_sigma_rad',
        0.0087,
        '1-sigma per axis of the magnetometer misalignment '
        '(antisymmetric part of D) at initialisation [rad]',
        (1e-9, 0.5),
        _RO,
    ),
    ParamSpec(
        'magnetometer_scale_noise_rt_s',
        1e-8,
        'random-walk density of each element of D [1/sqrt(s)]',
        (1e-15, 1e-2),
        _RO,
    ),
    ParamSpec(
        'field_model_error_t',
        5e-8,
        "1-sigma per axis of the reference field's own error (crustal and external "
        'fields IGRF lacks), added in quadrature to magnetometer_noise_t in the field update [T]',
        (0.0, 1e-4),
        _RO,
    ),
    ParamSpec(
        'field_error_sigma_t',
        1e-7,
        "steady-state 1-sigma per axis of the reference field's error estimated as a "
        'first-order Gauss-Markov state (needs a magnetometer calibration state); 0 = not '
        'estimated [T]',
        (0.0, 1e-5),
        _RO,
    ),
    ParamSpec(
        'field_error_time_constant_s',
        600.0,
        'correlation time of that field-error state [s]',
        (1.0, 1e6),
        _RO,
    ),
    ParamSpec(
        'dipole_command_timeout_s',
        5.0,
        'a magnetorquer command is held at most this long [s]',
        (1e-3, 3600.0),
        _RO,
    ),
    ParamSpec(
        'gate_nis',
        13.82,
        'innovation gate on the 2-DOF NIS (chi-square 99.9 %) [-]',
        (1.0, 1e6),
        _RO,
    ),
    ParamSpec(
        'max_outage_s',
        3600.0,
        're-initialise from QUEST after this long without an accepted update [s]',
        (1.0, 1e6),
        _RO,
    ),
    ParamSpec(
        'pair_window_s',
        0.5,
        'largest stamp difference of the sun/field pair for QUEST [s]',
        (0.0, 60.0),
        _RO,
    ),
    ParamSpec(
        'initial_rate_sigma_rad_s',
        0.002,
        '1-sigma of the orbit-frame rate prior at initialisation (init_epochs > 1: combined '
        'with the fitted rate where they agree) [rad/s]',
        (1e-9, 1.0),
        _RO,
    ),
    ParamSpec(
        'init_epochs',
        30,
        'QUEST solutions the (re-)initialisation fits an attitude and a constant body rate to; '
        '1 = start from one QUEST with the orbit-frame rate [-]',
        (1, 3600),
        _RO,
    ),
    ParamSpec(
        'init_window_s',
        60.0,
        'those solutions lie within this span ending at the initialisation [s]',
        (1e-3, 3600.0),
        _RO,
    ),
    ParamSpec(
        'orbit_max_extrapolation_s',
        30.0,
        'J2 extrapolation limit beyond the GNSS fixes [s]',
        (0.0, 3600.0),
        _RO,
    ),
    ParamSpec(
        'max_future_s',
        5.0,
        'measurements stamped further ahead of the node clock are dropped [s]',
        (0.0, 1e6),
        _RO,
    ),
    ParamSpec(
        'max_wait_s',
        0.2,
        'a stamp is processed at the latest this long (wall time) after its first message [s]',
        (0.0, 10.0),
        _RO,
    ),
    ParamSpec(
        'inertial_frame_id',
        'eci',
        'frame_id of attitude (Earth-centred inertial, GCRS axes) [-]',
        read_only=_RO,
    ),
    ParamSpec('body_frame_id', 'qsat_body', 'child_frame_id of attitude [-]', read_only=_RO),
    ParamSpec('orbit_frame_id', 'orbit', 'frame_id of attitude/euler_orbit [-]', read_only=_RO),
    ParamSpec(
        'ecef_frame_id',
        'ecef',
        'Earth-fixed frame (ITRS) gnss/odom may be in, converted to the inertial '
        'frame; empty = not accepted [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'gnss_frame_id',
        'qsat_gnss',
        'child_frame_id of gnss/odom: the fix frame at the satellite, axes parallel '
        'to its frame_id (the twist is expressed in it) [-]',
        read_only=_RO,
        constraints='non-empty',
    ),
    ParamSpec(
        'magnetometer_frame_id',
        'qsat_magnetometer',
        "the magnetometer's own frame, accepted besides the body "
        'frame and rotated by magnetometer_q_bm; empty = body frame only [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'magnetometer_q_bm',
        [0.0, 0.0, 0.0, 1.0],
        'orientation of the magnetometer frame in the body frame, '
        'x, y, z, w (v_b = R(q_bm) v_m) [-]',
        read_only=_RO,
        constraints='unit quaternion',
    ),
    ParamSpec(
        'hardware_id',
        'sun_mag_attitude',
        'hardware_id of the /diagnostics status [-]',
        read_only=_RO,
        constraints='non-empty',
    ),
    ParamSpec('diagnostics_period_s', 1.0, 'period of /diagnostics [s]', (0.05, 60.0), _RO),
)


def build_input_frames(values: Mapping[str, Any]) -> InputFrames:
    """
    :class:`InputFrames` (the accepted input frames) from the parameter values.

    :class:`ConfigError` names the key.
    """
    q = values['magnetometer_q_bm']
    if q is None or len(q) != 4:
        raise ConfigError(
            'magnetometer_q_bm',
            f'expected 4 doubles (x, y, z, w), got {0 if q is None else len(q)}',
        )
    return InputFrames(
        body_frame_id=str(values['body_frame_id']),
        inertial_frame_id=str(values['inertial_frame_id']),
        ecef_frame_id=str(values['ecef_frame_id']),
        gnss_frame_id=str(values['gnss_frame_id']),
        magnetometer_frame_id=str(values['magnetometer_frame_id']),
        magnetometer_q_bm=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
    )


def build_config(values: Mapping[str, Any]) -> PipelineConfig:
    """:class:`PipelineConfig` from the parameter values; :class:`ConfigError` names the key."""
    if not values['hardware_id']:
        raise ConfigError('hardware_id', 'must not be empty')
    inertia = values['inertia_b_kg_m2']
    if inertia is None or len(inertia) != 9:
        raise ConfigError(
            'inertia_b_kg_m2',
            f'expected 9 doubles (row-major 3x3), got {0 if inertia is None else len(inertia)}',
        )
    axis = np.asarray(values['wheel_axis_b'], dtype=float)
    if axis.shape != (3,) or not math.isclose(float(np.linalg.norm(axis)), 1.0, abs_tol=1e-6):
        raise ConfigError('wheel_axis_b', f'expected a unit 3-vector, got {axis.tolist()}')
    mekf = MekfConfig(
        inertia=SpacecraftInertia(
            inertia_b_kg_m2=np.reshape(np.asarray(inertia, dtype=float), (3, 3)),
            wheel_inertia_kg_m2=values['wheel_inertia_kg_m2'],
            wheel_speed_rad_s=values['wheel_speed_rad_s'],
            wheel_axis_b=axis,
        ),
        torque_noise_nm_rt_hz=values['torque_noise_nm_rt_hz'],
        estimate_disturbance_torque=bool(values['estimate_disturbance_torque']),
        disturbance_noise_nm_rt_s=values['disturbance_noise_nm_rt_s'],
        estimate_residual_dipole=bool(values['estimate_residual_dipole']),
        residual_dipole_noise_am2_rt_s=values['residual_dipole_noise_am2_rt_s'],
        initial_residual_dipole_sigma_am2=values['initial_residual_dipole_sigma_am2'],
        residual_dipole_time_constant_s=values['residual_dipole_time_constant_s'],
        estimate_magnetometer_bias=bool(values['estimate_magnetometer_bias']),
        initial_magnetometer_bias_sigma_t=values['initial_magnetometer_bias_sigma_t'],
        magnetometer_bias_noise_t_rt_s=values['magnetometer_bias_noise_t_rt_s'],
        estimate_magnetometer_scale=bool(values['estimate_magnetometer_scale']),
        initial_magnetometer_scale_sigma=values['initial_magnetometer_scale_sigma'],
        initial_magnetometer_misalignment_sigma_rad=values[
            'initial_magnetometer_misalignment_sigma_rad'
        ],
        magnetometer_scale_noise_rt_s=values['magnetometer_scale_noise_rt_s'],
        field_error_sigma_t=values['field_error_sigma_t'],
        field_error_time_constant_s=values['field_error_time_constant_s'],
        gate_nis=values['gate_nis'],
        max_outage_s=values['max_outage_s'],
        observation_bias_label='sun',
        observation_bias_sigma_rad=values['sun_bias_sigma_rad'],
        observation_bias_time_constant_s=values['sun_bias_time_constant_s'],
    )
    return PipelineConfig(
        mekf=mekf,
        estimator=str(values['estimator']),
        magnetometer_noise_t=values['magnetometer_noise_t'],
        sun_sigma_rad=values['sun_sigma_rad'],
        sun_model_error_rad=values['sun_model_error_rad'],
        pair_window_s=max(values['pair_window_s'], 1e-9),
        initial_rate_sigma_rad_s=values['initial_rate_sigma_rad_s'],
        init_epochs=values['init_epochs'],
        init_window_s=values['init_window_s'],
        orbit_max_extrapolation_s=values['orbit_max_extrapolation_s'],
        dipole_command_timeout_s=values['dipole_command_timeout_s'],
        uncommanded_disturbance_noise_nm_rt_s=values['uncommanded_disturbance_noise_nm_rt_s'],
        field_model_error_t=values['field_model_error_t'],
    )
