"""Parameters of ``truth_sim``: the table :data:`PARAMETERS` and :func:`build_sim_config` (the simulator's configuration, used by the node and by the offline tools)."""

from __future__ import annotations

from collections.abc import Mapping
import math
from typing import Any
from rclpy.parameter import Parameter
from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sim.ipss_sensor import FAULT_MODES, AdcModel, HardwareErrors, ThermalModel
from ipss_ros.core.world.magfield import MagnetometerModel
from ipss_ros.core.sim.simulator import ATTITUDE_MODES, Scenario, SimConfig, default_scenarios_path, load_scenarios
from ipss_ros.params.cells import CELL_PARAMETERS, cells_from_values
from ipss_ros.params.spec import ParamSpec


_RO = True


PARAMETERS: tuple[ParamSpec, ...] = CELL_PARAMETERS + (
    ParamSpec("scenario", "changsha_pass_20210325", "scenario name in scenarios_file [-]", read_only=_RO),
    ParamSpec("scenarios_file", "", "scenarios YAML; empty = config/scenarios.yaml of the package [-]", read_only=_RO),
    ParamSpec("seed", 1, "random seed of hardware errors, noise, clouds and initial attitude [-]", (0, 2**62), _RO),
    ParamSpec("real_time_factor", 1.0, "simulated seconds per wall-clock second; 0 = as fast as possible [-]", (0.0, 100000.0)),
    ParamSpec("duration_s", 0.0, "simulated duration; 0 = the scenario's [s]", (0.0, 366 * 86400.0), _RO),
    ParamSpec("attitude_mode", "", "override of the scenario's attitude mode; empty = scenario's [-]", read_only=_RO,
              constraints="empty or one of: " + ", ".join(ATTITUDE_MODES)),
    ParamSpec("albedo", True, "simulate Earth albedo on the cells [-]", read_only=_RO),
    ParamSpec("albedo_map_file", "", "TOMS mean reflectivity map (.dat, percent); empty = built-in zonal model [-]", read_only=_RO),
    ParamSpec("albedo_std_file", "", "TOMS standard-deviation map, for cloud_variability [-]", read_only=_RO),
    ParamSpec("cloud_variability", False, "perturb the map with a seeded cloud field drawn from the std map [-]", read_only=_RO),
    ParamSpec("hardware_errors", True, "apply Table 2 manufacturing/calibration errors to the true cells [-]", read_only=_RO),
    ParamSpec("cell_faults", Parameter.Type.STRING_ARRAY, "per-cell fault modes (16 entries); [] = none [-]", read_only=_RO,
              constraints="each one of: " + ", ".join(FAULT_MODES)),
    ParamSpec("cell_fault_onset_s", 0.0, "cell_faults act from this simulated time on, counted from the start [s]",
              (0.0, 366 * 86400.0), _RO),
    ParamSpec("cell_fault_end_s", 0.0, "cell_faults end at this simulated time (intermittent fault); 0 = never [s]",
              (0.0, 366 * 86400.0), _RO),
    ParamSpec("adc_frame_noise_v", 0.005, "1-sigma error of an averaged ADC frame (Table 2) [V]", (0.0, 1.0), _RO),
    ParamSpec("adc_reference_voltage_v", 2.5, "ADC full-scale reference [V]", (0.01, 100.0), _RO),
    ParamSpec("adc_bits", 12, "ADC resolution [bit]", (4, 24), _RO),
    ParamSpec("adc_samples_per_frame", 5, "conversions averaged per frame (Section 3.1) [-]", (1, 1000), _RO),
    ParamSpec("thermistor_noise_c", 1.0, "1-sigma thermistor error [degC]", (0.0, 50.0), _RO),
    ParamSpec("magnetometer_noise_t", 250e-9, "1-sigma magnetometer noise per axis (Table 3) [T]", (0.0, 1e-3), _RO),
    ParamSpec("magnetometer_bias_t", [0.0, 0.0, 0.0], "constant magnetometer bias, sensor axes (3 doubles) [T]", read_only=_RO),
    ParamSpec("magnetometer_misalignment_rad", [0.0, 0.0, 0.0], "rotation vector of the magnetometer axes w.r.t. the body "
              "axes (3 doubles) [rad]", read_only=_RO),
    ParamSpec("gnss_position_noise_m", 5.0, "1-sigma GNSS position noise per axis [m]", (0.0, 1e5), _RO),
    ParamSpec("gnss_velocity_noise_m_s", 0.05, "1-sigma GNSS velocity noise per axis [m/s]", (0.0, 1e3), _RO),
    ParamSpec("body_frame_id", "qsat_body", "body frame id [-]", read_only=_RO),
    ParamSpec("inertial_frame_id", "eci", "inertial frame id (GCRS axes, Earth-centred) [-]", read_only=_RO),
    ParamSpec("gnss_frame_id", "qsat_gnss", "child_frame_id of gnss/odom: the fix frame at the satellite, axes parallel "
              "to the inertial frame, in which its twist is expressed [-]", read_only=_RO),
    ParamSpec("exit_when_done", True, "shut the node down after the last epoch [-]", read_only=_RO),
    ParamSpec("wait_for_subscribers", 0, "start publishing only once ipss/raw, magnetometer and gnss/odom each have this "
              "many subscribers (0 = start at once), so a fast simulation loses no epoch to discovery [-]", (0, 100), _RO),
)


def build_sim_config(values: Mapping[str, Any]) -> SimConfig:
    """:class:`SimConfig` from the parameter values; :class:`ConfigError` names the key."""
    path = values["scenarios_file"] or default_scenarios_path()
    scenarios = load_scenarios(path)
    name = values["scenario"]
    if name not in scenarios:
        raise ConfigError("scenario", f"unknown scenario {name!r}; {path} defines: {', '.join(sorted(scenarios))}")
    sc = scenarios[name]
    mode = values["attitude_mode"] or sc.attitude_mode
    duration = values["duration_s"] or sc.duration_s
    sc = Scenario(**{**sc.__dict__, "attitude_mode": mode, "duration_s": duration})
    faults = tuple(values["cell_faults"] or ())
    magnetometer_keys = {"noise_t": "magnetometer_noise_t", "bias_t": "magnetometer_bias_t", "misalignment_rad": "magnetometer_misalignment_rad"}
    try:
        magnetometer = MagnetometerModel(**{k: values[key] for k, key in magnetometer_keys.items()})
    except ConfigError as err:  # name the node's parameter, not the model's field
        raise ConfigError(magnetometer_keys.get(err.key, err.key), err.why) from None
    return SimConfig(
        scenario=sc,
        cells=cells_from_values(values),
        seed=int(values["seed"]),
        hardware_errors=HardwareErrors() if values["hardware_errors"] else HardwareErrors.none(),
        adc=AdcModel(
            bits=int(values["adc_bits"]),
            reference_voltage_v=values["adc_reference_voltage_v"],
            frame_noise_v=values["adc_frame_noise_v"],
            samples_per_frame=int(values["adc_samples_per_frame"]),
            thermistor_noise_c=values["thermistor_noise_c"],
        ),
        thermal=ThermalModel(),
        magnetometer=magnetometer,
        albedo=bool(values["albedo"]),
        albedo_map_file=values["albedo_map_file"],
        albedo_std_file=values["albedo_std_file"],
        cloud_variability=bool(values["cloud_variability"]),
        cell_faults=faults,
        cell_fault_onset_s=float(values["cell_fault_onset_s"]),
        cell_fault_end_s=float(values["cell_fault_end_s"]) or math.inf,
        gnss_position_noise_m=values["gnss_position_noise_m"],
        gnss_velocity_noise_m_s=values["gnss_velocity_noise_m_s"],
    )
