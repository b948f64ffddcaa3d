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
Parameters of ``truth_sim``.

The table :data:`PARAMETERS` and :func:`build_sim_config` (the simulator's configuration, used by
the node and by the offline tools).

Truth-only perturbations (:mod:`ipss_ros.core.sim.perturbations`) are parameters like any
other, all neutral by default, and a scenario may carry a ``perturbations`` mapping of the
same keys (:data:`PERTURBATION_KEYS`; the ``*_realistic`` family of ``config/scenarios.yaml``).
The scenario's value applies wherever the parameter is left at its default; a parameter set to
anything else overrides it. :data:`PERTURBATION_GROUPS` splits the keys into the groups of the
mismatch matrix (``bench/bench_mismatch.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
import math
from typing import Any

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sim.ipss_sensor import AdcModel, FAULT_MODES, HardwareErrors, ThermalModel
from ipss_ros.core.sim.perturbations import FLAT_FIELD_ERROR, TruthPerturbations
from ipss_ros.core.sim.simulator import (
    ATTITUDE_MODES,
    default_scenarios_path,
    load_scenarios,
    Scenario,
    SimConfig,
    ZONAL_MAP,
)
from ipss_ros.core.world.magfield import MagnetometerModel
from ipss_ros.params.cells import CELL_PARAMETERS, cells_from_values
from ipss_ros.params.spec import ParamSpec
from rclpy.parameter import Parameter

_RO = True


PARAMETERS: tuple[ParamSpec, ...] = CELL_PARAMETERS + (
    ParamSpec(
        'scenario', 'changsha_pass_20210325', 'scenario name in scenarios_file [-]', read_only=_RO
    ),
    ParamSpec(
        'scenarios_file',
        '',
        'scenarios YAML; empty = config/scenarios.yaml of the package [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'seed',
        1,
        'random seed of hardware errors, noise, clouds and initial attitude [-]',
        (0, 2**62),
        _RO,
    ),
    ParamSpec(
        'real_time_factor',
        1.0,
        'simulated seconds per wall-clock second; 0 = as fast as possible [-]',
        (0.0, 100000.0),
    ),
    ParamSpec(
        'duration_s', 0.0, "simulated duration; 0 = the scenario's [s]", (0.0, 366 * 86400.0), _RO
    ),
    ParamSpec(
        'attitude_mode',
        '',
        "override of the scenario's attitude mode; empty = scenario's [-]",
        read_only=_RO,
        constraints='empty or one of: ' + ', '.join(ATTITUDE_MODES),
    ),
    ParamSpec('albedo', True, 'simulate Earth albedo on the cells [-]', read_only=_RO),
    ParamSpec(
        'albedo_map_file',
        '',
        f'TOMS mean reflectivity map (.dat, percent); empty = the TOMS maps shipped with the '
        f"package, '{ZONAL_MAP}' = the built-in zonal model [-]",
        read_only=_RO,
    ),
    ParamSpec(
        'albedo_std_file',
        '',
        'TOMS standard-deviation map (.dat) for cloud_variability; empty = the shipped one '
        '(with the shipped mean map) [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'cloud_variability',
        False,
        'perturb the map with a seeded cloud field drawn from the std map [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'hardware_errors',
        True,
        'apply Table 2 manufacturing/calibration errors to the true cells [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'cell_faults',
        Parameter.Type.STRING_ARRAY,
        'per-cell fault modes (16 entries); [] = none [-]',
        read_only=_RO,
        constraints='each one of: ' + ', '.join(FAULT_MODES),
    ),
    ParamSpec(
        'cell_fault_onset_s',
        0.0,
        'cell_faults act from this simulated time on, counted from the start [s]',
        (0.0, 366 * 86400.0),
        _RO,
    ),
    ParamSpec(
        'cell_fault_end_s',
        0.0,
        'cell_faults end at this simulated time (intermittent fault); 0 = never [s]',
        (0.0, 366 * 86400.0),
        _RO,
    ),
    ParamSpec(
        'adc_frame_noise_v',
        0.005,
        '1-sigma error of an averaged ADC frame (Table 2) [V]',
        (0.0, 1.0),
        _RO,
    ),
    ParamSpec('adc_reference_voltage_v', 2.5, 'ADC full-scale reference [V]', (0.01, 100.0), _RO),
    ParamSpec('adc_bits', 12, 'ADC resolution [bit]', (4, 24), _RO),
    ParamSpec(
        'adc_samples_per_frame',
        5,
        'conversions averaged per frame (Section 3.1) [-]',
        (1, 1000),
        _RO,
    ),
    ParamSpec('thermistor_noise_c', 1.0, '1-sigma thermistor error [degC]', (0.0, 50.0), _RO),
    ParamSpec(
        'magnetometer_noise_t',
        250e-9,
        '1-sigma magnetometer noise per axis (Table 3) [T]',
        (0.0, 1e-3),
        _RO,
    ),
    ParamSpec(
        'magnetometer_bias_t',
        [0.0, 0.0, 0.0],
        'constant magnetometer bias, sensor axes (3 doubles) [T]',
        read_only=_RO,
    ),
    ParamSpec(
        'magnetometer_misalignment_rad',
        [0.0, 0.0, 0.0],
        'rotation vector of the magnetometer axes w.r.t. the body ' 'axes (3 doubles) [rad]',
        read_only=_RO,
    ),
    ParamSpec(
        'magnetometer_scale_error',
        [0.0, 0.0, 0.0],
        'scale-factor error per magnetometer axis (3 doubles, 0.01 = +1 %) [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'thermistor_bias_max_c',
        0.0,
        'bound of a constant per-cell thermistor offset, drawn uniformly in +-bound [degC]',
        (0.0, 20.0),
        _RO,
    ),
    ParamSpec(
        'field_error_rms_t',
        0.0,
        'geomagnetic model error (crustal + external fields IGRF lacks): RMS magnitude; 0 = off '
        '[T]',
        (0.0, 1e-5),
        _RO,
    ),
    ParamSpec(
        'field_error_static_fraction',
        0.5,
        'share of its variance in the static, Earth-fixed part [-]',
        (0.0, 1.0),
        _RO,
    ),
    ParamSpec(
        'field_error_correlation_length_m',
        1.0e6,
        'correlation length of the static part [m]',
        (1e4, 1e8),
        _RO,
    ),
    ParamSpec(
        'field_error_time_constant_s',
        1800.0,
        'correlation time of the time-varying (external) part [s]',
        (1.0, 1e7),
        _RO,
    ),
    ParamSpec(
        'field_error_high_latitude_gain',
        3.0,
        'time-varying amplitude at the magnetic pole / at the magnetic equator [-]',
        (1.0, 20.0),
        _RO,
    ),
    ParamSpec(
        'magnetorquer_scale_error',
        [0.0, 0.0, 0.0],
        'realised / commanded dipole - 1 per magnetorquer axis (3 doubles) [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'magnetorquer_misalignment_rad',
        [0.0, 0.0, 0.0],
        'rotation vector of the magnetorquer axes w.r.t. the body axes ' '(3 doubles) [rad]',
        read_only=_RO,
    ),
    ParamSpec(
        'residual_dipole_am2',
        [0.05, 0.05, 0.05],
        "constant part of the satellite's residual magnetic dipole, body axes "
        '(3 doubles) [A*m^2]',
        read_only=_RO,
    ),
    ParamSpec(
        'residual_dipole_orbit_variation',
        0.0,
        'orbit-periodic variation of each residual-dipole axis, fraction of its '
        'constant part [-]',
        (0.0, 1.0),
        _RO,
    ),
    ParamSpec(
        'residual_dipole_illumination_variation',
        0.0,
        'illumination/temperature variation of each residual-dipole axis '
        '(sunlit +, eclipse -), fraction of its constant part [-]',
        (0.0, 1.0),
        _RO,
    ),
    ParamSpec(
        'residual_dipole_thermal_time_constant_s',
        1200.0,
        'lag of the illumination variation behind sunlight [s]',
        (1.0, 1e6),
        _RO,
    ),
    ParamSpec(
        'aerodynamic_torque',
        False,
        'add the drag torque (NRLMSIS 2.1 density) through the centre-of-pressure offset [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'solar_pressure_torque',
        False,
        'add the solar radiation pressure torque through the centre-of-pressure offset [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'centre_of_pressure_offset_b_m',
        [0.0, 0.0, 0.0],
        "centre of pressure (the sphere's centre) w.r.t. the centre of "
        'mass, body axes (3 doubles) [m]',
        read_only=_RO,
    ),
    ParamSpec(
        'cross_section_area_m2',
        0.2043,
        'cross-section of the sphere (510 mm, Table 1) [m^2]',
        (0.0, 100.0),
        _RO,
    ),
    ParamSpec('drag_coefficient', 2.2, 'drag coefficient C_D [-]', (0.0, 10.0), _RO),
    ParamSpec(
        'radiation_pressure_coefficient',
        1.3,
        'radiation pressure coefficient C_R (1 black, 2 mirror) [-]',
        (0.0, 2.0),
        _RO,
    ),
    ParamSpec(
        'atmosphere_f107_sfu',
        80.0,
        'solar flux F10.7 (daily = 81-day mean) of the NRLMSIS density [sfu]',
        (60.0, 400.0),
        _RO,
    ),
    ParamSpec(
        'atmosphere_ap',
        10.0,
        'daily geomagnetic index Ap of the NRLMSIS density [-]',
        (0.0, 400.0),
        _RO,
    ),
    ParamSpec(
        'inertia_error_diagonal',
        0.0,
        '1-sigma relative error of each principal moment of the truth inertia [-]',
        (0.0, 0.3),
        _RO,
    ),
    ParamSpec(
        'inertia_error_products_kg_m2',
        0.0,
        '1-sigma error of each product of inertia of the truth [kg*m^2]',
        (0.0, 0.05),
        _RO,
    ),
    ParamSpec(
        'wheel_speed_jitter',
        0.0,
        '1-sigma relative error of the bias-wheel speed (Gauss-Markov) [-]',
        (0.0, 0.1),
        _RO,
    ),
    ParamSpec(
        'wheel_speed_jitter_time_constant_s',
        30.0,
        'correlation time of the wheel speed error [s]',
        (0.1, 1e5),
        _RO,
    ),
    ParamSpec(
        'control_attitude_source',
        'truth',
        'what the magnetic controller steers with: truth (true attitude and field) or '
        'modelled (truth + a Gauss-Markov estimation error, and the measured field) [-]',
        read_only=_RO,
        constraints='one of: truth, modelled',
    ),
    ParamSpec(
        'control_estimate_error_rad',
        0.0,
        '1-sigma per-axis attitude error of the modelled estimate [rad]',
        (0.0, 0.5),
        _RO,
    ),
    ParamSpec(
        'control_rate_error_rad_s',
        0.0,
        '1-sigma per-axis rate error of the modelled estimate [rad/s]',
        (0.0, 0.01),
        _RO,
    ),
    ParamSpec(
        'control_estimate_time_constant_s',
        600.0,
        'correlation time of the modelled estimation errors [s]',
        (1.0, 1e6),
        _RO,
    ),
    ParamSpec(
        'gnss_position_noise_m', 5.0, '1-sigma GNSS position noise per axis [m]', (0.0, 1e5), _RO
    ),
    ParamSpec(
        'gnss_velocity_noise_m_s',
        0.05,
        '1-sigma GNSS velocity noise per axis [m/s]',
        (0.0, 1e3),
        _RO,
    ),
    ParamSpec('body_frame_id', 'qsat_body', 'body frame id [-]', read_only=_RO),
    ParamSpec(
        'inertial_frame_id',
        'eci',
        'inertial frame id (GCRS axes, Earth-centred) [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'gnss_frame_id',
        'qsat_gnss',
        'child_frame_id of gnss/odom: the fix frame at the satellite, axes parallel '
        'to the inertial frame, in which its twist is expressed [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'exit_when_done', True, 'shut the node down after the last epoch [-]', read_only=_RO
    ),
    ParamSpec(
        'wait_for_subscribers',
        0,
        'start publishing only once ipss/raw, magnetometer and gnss/odom each have this '
        'many subscribers (0 = start at once), so a fast simulation loses no epoch to discovery '
        '[-]',
        (0, 100),
        _RO,
    ),
)


#: The perturbation parameters by group (the rows of the mismatch matrix,
#: ``bench/bench_mismatch.py``).
PERTURBATION_GROUPS: dict[str, tuple[str, ...]] = {
    'field_error': tuple(FLAT_FIELD_ERROR),
    'magnetometer': (
        'magnetometer_bias_t',
        'magnetometer_scale_error',
        'magnetometer_misalignment_rad',
    ),
    'thermistor': ('thermistor_bias_max_c',),
    'magnetorquer': ('magnetorquer_scale_error', 'magnetorquer_misalignment_rad'),
    'residual_dipole': (
        'residual_dipole_orbit_variation',
        'residual_dipole_illumination_variation',
        'residual_dipole_thermal_time_constant_s',
    ),
    'aerodynamic': (
        'aerodynamic_torque',
        'centre_of_pressure_offset_b_m',
        'cross_section_area_m2',
        'drag_coefficient',
        'atmosphere_f107_sfu',
        'atmosphere_ap',
    ),
    'solar_pressure': (
        'solar_pressure_torque',
        'centre_of_pressure_offset_b_m',
        'cross_section_area_m2',
        'radiation_pressure_coefficient',
    ),
    'inertia': ('inertia_error_diagonal', 'inertia_error_products_kg_m2'),
    'wheel_jitter': ('wheel_speed_jitter', 'wheel_speed_jitter_time_constant_s'),
    'closed_loop': (
        'control_attitude_source',
        'control_estimate_error_rad',
        'control_rate_error_rad_s',
        'control_estimate_time_constant_s',
    ),
    'cloud_albedo': ('cloud_variability',),
}
#: The keys a scenario's ``perturbations`` mapping may set: every group's, and the constant
#: residual dipole.
PERTURBATION_KEYS: frozenset[str] = frozenset(
    k for keys in PERTURBATION_GROUPS.values() for k in keys
) | {'residual_dipole_am2'}
_DEFAULTS = {spec.name: spec.default for spec in PARAMETERS}
_MAGNETOMETER_KEYS = {
    'noise_t': 'magnetometer_noise_t',
    'bias_t': 'magnetometer_bias_t',
    'misalignment_rad': 'magnetometer_misalignment_rad',
    'scale_error': 'magnetometer_scale_error',
}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return a is not None and b is not None and list(a) == list(b)
    return a == b


def scenario_values(values: Mapping[str, Any], scenario: Scenario) -> dict[str, Any]:
    """
    Return the parameter values with the scenario's ``perturbations`` applied.

    A perturbation applies where its parameter is at its default.

    :raises ConfigError: the scenario sets a key that is not a perturbation parameter.
    """
    out = dict(values)
    for key, value in scenario.perturbations.items():
        if key not in PERTURBATION_KEYS:
            raise ConfigError(
                key,
                f'scenario {scenario.name!r}: not a perturbation parameter (allowed: '
                f"{', '.join(sorted(PERTURBATION_KEYS))})",
            )
        if _same(values.get(key, _DEFAULTS[key]), _DEFAULTS[key]):
            out[key] = value
    return out


def build_sim_config(
    values: Mapping[str, Any], *, allow_external_control: bool = False
) -> SimConfig:
    """
    :class:`SimConfig` from the parameter values; :class:`ConfigError` names the key.

    :param allow_external_control: accept ``control_attitude_source = external`` (an in-process
        caller that feeds :meth:`~ipss_ros.core.sim.simulator.Simulator.supply_estimate`; the
        node cannot).
    """
    path = values['scenarios_file'] or default_scenarios_path()
    scenarios = load_scenarios(path)
    name = values['scenario']
    if name not in scenarios:
        raise ConfigError(
            'scenario',
            f"unknown scenario {name!r}; {path} defines: {', '.join(sorted(scenarios))}",
        )
    sc = scenarios[name]
    values = scenario_values(values, sc)
    values = {
        **_DEFAULTS,
        **values,
    }  # callers built from an older params file get the neutral defaults
    if values['control_attitude_source'] == 'external' and not allow_external_control:
        raise ConfigError(
            'control_attitude_source',
            "'external' needs an in-process caller that supplies the estimate; "
            'truth_sim offers truth or modelled',
        )
    perturbation_keys = (
        set(PERTURBATION_KEYS)
        - set(PERTURBATION_GROUPS['magnetometer'])
        - {'cloud_variability', 'residual_dipole_am2'}
    )
    try:
        perturbations = TruthPerturbations.from_flat({k: values[k] for k in perturbation_keys})
    except TypeError as exc:
        raise ConfigError('perturbations', str(exc)) from None
    residual = values['residual_dipole_am2']
    if residual is None or len(residual) != 3:
        raise ConfigError('residual_dipole_am2', f'expected 3 values, got {residual!r}')
    mode = values['attitude_mode'] or sc.attitude_mode
    duration = values['duration_s'] or sc.duration_s
    sc = Scenario(**{**sc.__dict__, 'attitude_mode': mode, 'duration_s': duration})
    faults = tuple(values['cell_faults'] or ())
    magnetometer_keys = _MAGNETOMETER_KEYS
    try:
        magnetometer = MagnetometerModel(
            **{k: values[key] for k, key in magnetometer_keys.items()}
        )
    except ConfigError as err:  # name the node's parameter, not the model's field
        raise ConfigError(magnetometer_keys.get(err.key, err.key), err.why) from None
    return SimConfig(
        scenario=sc,
        cells=cells_from_values(values),
        seed=int(values['seed']),
        hardware_errors=HardwareErrors() if values['hardware_errors'] else HardwareErrors.none(),
        adc=AdcModel(
            bits=int(values['adc_bits']),
            reference_voltage_v=values['adc_reference_voltage_v'],
            frame_noise_v=values['adc_frame_noise_v'],
            samples_per_frame=int(values['adc_samples_per_frame']),
            thermistor_noise_c=values['thermistor_noise_c'],
        ),
        thermal=ThermalModel(),
        magnetometer=magnetometer,
        albedo=bool(values['albedo']),
        albedo_map_file=values['albedo_map_file'],
        albedo_std_file=values['albedo_std_file'],
        cloud_variability=bool(values['cloud_variability']),
        cell_faults=faults,
        cell_fault_onset_s=float(values['cell_fault_onset_s']),
        cell_fault_end_s=float(values['cell_fault_end_s']) or math.inf,
        gnss_position_noise_m=values['gnss_position_noise_m'],
        gnss_velocity_noise_m_s=values['gnss_velocity_noise_m_s'],
        residual_dipole_am2=tuple(float(x) for x in residual),
        perturbations=perturbations,
    )
