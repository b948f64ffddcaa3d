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
The simulated Q-SAT: orbit, sun, albedo, field, attitude, thermal and ADC in one loop (numpy only).

Truth and measurements are kept apart: every :class:`SimStep` carries the true
state (``*_true`` / ``truth``-side fields) and, separately, what the sensors report
(``voltage_v``, ``temp_meas_c``, ``mag_meas_b_t``, ``gnss_*``). The IPSS hardware uses
the *true* (perturbed) cells of :func:`ipss_sensor.realise_cells`; estimators get only
the nominal parameters from their own configuration.

Time-dependent geometry (orbit, Sun, Earth orientation, eclipse, IGRF) is computed
in vectorised blocks of :data:`BLOCK_STEPS` epochs ahead of the loop, since the
libraries are fast per batch and slow per call.

Attitude modes: ``controlled`` (rigid body with wheel, gravity gradient, a residual
dipole and the magnetorquer controller of :mod:`control`, by default — a simplification —
fed the true attitude and field, so the truth attitude behaves like Fig. 19),
``lvlh`` (ideal Earth pointing), ``inertial`` (fixed in the inertial frame) and
``tumble`` (torque-free with the wheel).

Truth-only perturbations (:mod:`ipss_ros.core.sim.perturbations`, ``SimConfig.perturbations``,
all off by default): a geomagnetic model error added to the IGRF truth field, thermistor
offsets, magnetorquer scale and misalignment, an orbit- and illumination-varying residual
dipole, drag and radiation-pressure torques, a per-element inertia error, wheel speed jitter
and a controller that steers with an estimate. Each draws from its own random stream, so the
unperturbed simulation is unchanged bit for bit.

Albedo: ``albedo_map_file`` empty = the TOMS-EP maps shipped with the package
(:data:`ipss_ros.core.world.albedo.PACKAGED_TOMS_FILE`), :data:`ZONAL_MAP` = the built-in
zonal model (a fallback), otherwise a TOMS ``.dat`` file.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
import datetime as dt
import math
from pathlib import Path
from typing import Any, Iterator

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import normalize, quat_multiply, quat_to_dcm, rotvec_to_quat
from ipss_ros.core.sim.control import (
    magnetic_control,
    MagneticControlConfig,
    qsat_controller_config,
)
from ipss_ros.core.sim.ipss_sensor import (
    AdcModel,
    cell_currents_a,
    CellFaults,
    HardwareErrors,
    realise_cells,
    sense,
    ThermalModel,
)
from ipss_ros.core.sim.perturbations import (
    GaussMarkov,
    magnetorquer_dcm,
    perturbed_inertia,
    STREAMS,
    TruthPerturbations,
)
from ipss_ros.core.sun.cell_model import CellParams, relative_response
from ipss_ros.core.world import ephemeris
from ipss_ros.core.world.albedo import (
    AlbedoModel,
    reflectivity_map,
    ReflectivityMap,
    with_cloud_variability,
    ZONAL_MAP,
)
from ipss_ros.core.world.disturbances import (
    atmosphere_density_kg_m3,
    drag_force_i_n,
    solar_pressure_force_i_n,
)
from ipss_ros.core.world.dynamics import (
    AttitudeState,
    environment_torque_fn,
    ideal_lvlh_attitude,
    propagate,
    qsat_inertia,
    SpacecraftInertia,
)
from ipss_ros.core.world.field_error import FieldModelError
from ipss_ros.core.world.magfield import field_i_t, MagnetometerModel
from ipss_ros.core.world.orbit import (
    Orbit,
    OrbitElements,
    QSAT_SEMI_MAJOR_AXIS_M,
    sun_synchronous_elements,
)
import numpy as np
from numpy.typing import NDArray
import yaml

FloatArray = NDArray[np.float64]

BLOCK_STEPS = 600
ATTITUDE_MODES = ('controlled', 'lvlh', 'inertial', 'tumble')
#: Solar illuminance at 1 AU [lx] (for the ``sensor_msgs/Illuminance`` truth topic).
SOLAR_ILLUMINANCE_LX = 128_000.0


_UNIX_EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)


def utc_to_ns(text: str) -> int:
    """``'2021-03-25T03:04:45Z'`` → UNIX-epoch nanoseconds (UTC), exact to the microsecond."""
    try:
        t = dt.datetime.fromisoformat(str(text).replace('Z', '+00:00'))
    except ValueError as exc:
        raise ConfigError('epoch_utc', f'not an ISO-8601 UTC time: {text!r} ({exc})') from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.timezone.utc)
    d = t - _UNIX_EPOCH
    return ((d.days * 86_400 + d.seconds) * 1_000_000 + d.microseconds) * 1000


@dataclass(frozen=True)
class Scenario:
    """
    One named simulation case (an entry of ``config/scenarios.yaml``).

    :param pass_latitude_deg: if given, the orbit phase is chosen so that the satellite
        crosses this geodetic latitude (descending) at ``pass_utc``.
    :param semi_major_axis_m: orbit size (Table 1: 6871 km).
    :param inclination_deg: None = the J2 sun-synchronous inclination for that size.
    :param perturbations: truth-only perturbations of this case, as ``truth_sim`` parameter
        values (key → value); :func:`ipss_ros.params.truth_sim.build_sim_config` applies them
        (the simulator reads only :attr:`SimConfig.perturbations`).
    """

    name: str
    epoch_utc: str
    duration_s: float
    ltdn_hours: float
    attitude_mode: str = 'controlled'
    step_s: float = 1.0
    initial_error_deg: float = 3.0
    tumble_rate_deg_s: float = 2.0
    pass_utc: str | None = None
    pass_latitude_deg: float | None = None
    semi_major_axis_m: float = QSAT_SEMI_MAJOR_AXIS_M
    inclination_deg: float | None = None
    description: str = ''
    perturbations: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.attitude_mode not in ATTITUDE_MODES:
            raise ConfigError(
                'attitude_mode',
                f'scenario {self.name!r}: must be one of {ATTITUDE_MODES}, got '
                f'{self.attitude_mode!r}',
            )
        if not self.duration_s > 0.0:
            raise ConfigError('duration_s', f'scenario {self.name!r}: must be > 0')
        if not 0.0 < self.step_s <= 60.0:
            raise ConfigError('step_s', f'scenario {self.name!r}: must be in (0, 60] s')
        if not isinstance(self.perturbations, Mapping):
            raise ConfigError(
                'perturbations',
                f'scenario {self.name!r}: must be a mapping of parameter names to values',
            )
        utc_to_ns(self.epoch_utc)

    @property
    def epoch_ns(self) -> int:
        """Start of the simulation [ns, UTC]."""
        return utc_to_ns(self.epoch_utc)

    @property
    def n_steps(self) -> int:
        """Return the number of epochs (both ends included)."""
        return int(round(self.duration_s / self.step_s)) + 1


def load_scenarios(path: str | Path) -> dict[str, Scenario]:
    """Read a scenarios YAML file (mapping of name → fields)."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError('scenarios_file', f'cannot read {p}: {exc}') from None
    if not isinstance(data, dict) or not data:
        raise ConfigError('scenarios_file', f'{p}: expected a mapping of scenario names')
    out = {}
    for name, fields in data.items():
        if not isinstance(fields, dict):
            raise ConfigError('scenarios_file', f'{p}: scenario {name!r} must be a mapping')
        try:
            out[str(name)] = Scenario(name=str(name), **fields)
        except TypeError as exc:
            raise ConfigError('scenarios_file', f'{p}: scenario {name!r}: {exc}') from None
    return out


def default_scenarios_path() -> Path:
    """``config/scenarios.yaml`` next to the package (source tree) or in its share directory."""
    parents = Path(__file__).resolve().parents
    candidates = [parents[3] / 'config' / 'scenarios.yaml']  # source tree / editable install
    if (
        len(parents) > 6
    ):  # <prefix>/lib/pythonX.Y/site-packages/ipss_ros/core/sim: colcon or pip install
        candidates.append(parents[6] / 'share' / 'ipss_ros' / 'config' / 'scenarios.yaml')
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ConfigError(
        'scenarios_file', 'config/scenarios.yaml not found next to the package; set scenarios_file'
    )


@dataclass(frozen=True)
class SimConfig:
    """
    Everything that defines a simulation run (scenario + models + seed).

    ``albedo_map_file``: empty = the shipped TOMS maps, :data:`ZONAL_MAP` = the zonal fallback,
    else a TOMS ``.dat`` file (``albedo_std_file`` its std map). ``cloud_std_scale``: the
    multiple of the std map in the ``cloud_variability`` field (1: the TOMS day-to-day spread; 2: a
    truth that departs twice as far from the mean map). ``perturbations``: the
    truth-only perturbations (:mod:`ipss_ros.core.sim.perturbations`; none by default).
    """

    scenario: Scenario
    cells: CellParams
    seed: int = 1
    hardware_errors: HardwareErrors = field(default_factory=HardwareErrors)
    adc: AdcModel = field(default_factory=AdcModel)
    thermal: ThermalModel = field(default_factory=ThermalModel)
    magnetometer: MagnetometerModel = field(default_factory=MagnetometerModel)
    albedo: bool = True
    albedo_map_file: str = ''
    albedo_std_file: str = ''
    cloud_variability: bool = False
    cloud_std_scale: float = 1.0
    cell_faults: tuple[str, ...] = ()
    cell_fault_onset_s: float = (
        0.0  # the faults act from this simulated time on [s since the start]
    )
    cell_fault_end_s: float = math.inf  # ... until this one (finite: an intermittent fault) [s]
    inertia: SpacecraftInertia = field(default_factory=qsat_inertia)
    controller: MagneticControlConfig = field(default_factory=qsat_controller_config)
    residual_dipole_am2: tuple[float, float, float] = (0.05, 0.05, 0.05)
    gnss_position_noise_m: float = 5.0
    gnss_velocity_noise_m_s: float = 0.05
    perturbations: TruthPerturbations = field(default_factory=TruthPerturbations)

    def __post_init__(self) -> None:
        if not 0 <= self.seed < 2**63:
            raise ConfigError('seed', f'must be a non-negative integer, got {self.seed}')
        if self.cell_faults and len(self.cell_faults) != self.cells.n_cells:
            raise ConfigError(
                'cell_faults', f'expected {self.cells.n_cells} modes, got {len(self.cell_faults)}'
            )
        if not (math.isfinite(self.cell_fault_onset_s) and self.cell_fault_onset_s >= 0.0):
            raise ConfigError(
                'cell_fault_onset_s', f'must be finite and >= 0, got {self.cell_fault_onset_s}'
            )
        if not self.cell_fault_end_s > self.cell_fault_onset_s:
            raise ConfigError(
                'cell_fault_end_s',
                f'must be after cell_fault_onset_s, got {self.cell_fault_end_s}',
            )
        if not (math.isfinite(self.cloud_std_scale) and self.cloud_std_scale >= 0.0):
            raise ConfigError(
                'cloud_std_scale', f'must be finite and >= 0, got {self.cloud_std_scale}'
            )
        for key in ('gnss_position_noise_m', 'gnss_velocity_noise_m_s'):
            if not getattr(self, key) >= 0.0:
                raise ConfigError(key, 'must be >= 0')
        for key in ('albedo_map_file', 'albedo_std_file'):
            path = getattr(self, key)
            if path and path != ZONAL_MAP and not Path(path).is_file():
                raise ConfigError(key, f'map file not found: {path}')
        if self.albedo_std_file == ZONAL_MAP:
            raise ConfigError(
                'albedo_std_file', f'{ZONAL_MAP!r} is a value of albedo_map_file only'
            )
        if (
            self.cloud_variability
            and self.albedo
            and self.albedo_map_file
            and not self.albedo_std_file
        ):
            raise ConfigError(
                'cloud_variability',
                'needs albedo_std_file (the TOMS standard-deviation map) with a map file or the '
                'zonal model',
            )


@dataclass(frozen=True)
class SimStep:
    """One epoch of the simulation: truth, then measurements."""

    stamp_ns: int
    # truth
    q_ib: FloatArray
    omega_b_rad_s: FloatArray
    r_i_m: FloatArray
    v_i_m_s: FloatArray
    lat_rad: float
    lon_rad: float
    alt_m: float
    sun_i: FloatArray
    sun_b: FloatArray
    sun_visible_fraction: float
    irradiance_ratio: float
    mag_i_t: FloatArray
    mag_b_t: FloatArray
    albedo_cell_ratio: FloatArray
    albedo_total_ratio: float
    current_true_a: FloatArray
    albedo_current_a: FloatArray
    temp_true_c: FloatArray
    dipole_b_am2: FloatArray  # magnetorquer command from this epoch until the next (A·m², body)
    # measurements
    voltage_v: FloatArray
    temp_meas_c: FloatArray
    mag_meas_b_t: FloatArray
    gnss_r_i_m: FloatArray
    gnss_v_i_m_s: FloatArray


def _phase_to_latitude(elements: OrbitElements, *, pass_ns: int, lat_rad: float) -> OrbitElements:
    """Shift the mean anomaly: the satellite crosses ``lat_rad`` descending at ``pass_ns``."""
    orbit = Orbit(elements)
    period = orbit.period_s
    t = pass_ns + np.arange(-period, period, 5.0) * 1e9
    st = orbit.propagate(t.astype(np.int64))
    lat = st.lat_rad
    cross = np.flatnonzero((lat[:-1] >= lat_rad) & (lat[1:] < lat_rad))
    if cross.size == 0:
        raise ConfigError(
            'pass_latitude_deg', f'the orbit never descends through {np.degrees(lat_rad):.2f} deg'
        )
    k = cross[np.argmin(np.abs(t[cross] - pass_ns))]
    frac = (lat[k] - lat_rad) / (lat[k] - lat[k + 1])
    t_cross = t[k] + frac * (t[k + 1] - t[k])
    shift = (t_cross - pass_ns) / 1e9 * orbit.orbit_rate_rad_s
    return OrbitElements(
        epoch_ns=elements.epoch_ns,
        semi_major_axis_m=elements.semi_major_axis_m,
        eccentricity=elements.eccentricity,
        inclination_rad=elements.inclination_rad,
        raan_rad=elements.raan_rad,
        arg_perigee_rad=elements.arg_perigee_rad,
        mean_anomaly_rad=(elements.mean_anomaly_rad + shift) % (2 * np.pi),
    )


class Simulator:
    """Iterates the simulation of one :class:`SimConfig`; reproducible for a given seed."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        sc = cfg.scenario
        self.rng = np.random.default_rng(cfg.seed)
        self.true_cells = realise_cells(cfg.cells, cfg.hardware_errors, self.rng)
        self.faults = (
            CellFaults(
                list(cfg.cell_faults), onset_s=cfg.cell_fault_onset_s, end_s=cfg.cell_fault_end_s
            )
            if cfg.cell_faults
            else CellFaults.nominal(cfg.cells.n_cells)
        )
        elements = sun_synchronous_elements(
            epoch_ns=sc.epoch_ns,
            ltdn_hours=sc.ltdn_hours,
            semi_major_axis_m=sc.semi_major_axis_m,
            inclination_rad=(
                None if sc.inclination_deg is None else float(np.radians(sc.inclination_deg))
            ),
        )
        if sc.pass_latitude_deg is not None:
            elements = _phase_to_latitude(
                elements,
                pass_ns=utc_to_ns(sc.pass_utc or sc.epoch_utc),
                lat_rad=float(np.radians(sc.pass_latitude_deg)),
            )
        self.orbit = Orbit(elements)
        self.albedo_model: AlbedoModel | None = None
        if cfg.albedo:
            refl: ReflectivityMap = reflectivity_map(cfg.albedo_map_file, cfg.albedo_std_file)
            if cfg.cloud_variability:
                if refl.std is None:
                    raise ConfigError(
                        'cloud_variability',
                        'needs albedo_std_file (the TOMS standard-deviation map)',
                    )
                refl = with_cloud_variability(refl, self.rng, std_scale=cfg.cloud_std_scale)
            self.albedo_model = AlbedoModel(refl)
        self.stamps_ns = sc.epoch_ns + np.round(np.arange(sc.n_steps) * sc.step_s * 1e9).astype(
            np.int64
        )
        self._block: dict[str, FloatArray] = {}
        self._block_start = -1
        self._residual_dipole = np.asarray(cfg.residual_dipole_am2, dtype=float)
        self._state: AttitudeState | None = None
        self._dipole = np.zeros(3)
        self._temp_c: FloatArray | None = None
        self._stamp_ns = int(self.stamps_ns[0])  # the epoch being stepped
        self._init_perturbations()

    def _init_perturbations(self) -> None:
        """Set up the truth-only perturbations, each from its stream ``default_rng([seed, i])``."""
        p = self.cfg.perturbations
        seed = self.cfg.seed

        def stream(name: str) -> np.random.Generator:
            return np.random.default_rng([seed, STREAMS[name]])

        self._field_error = (
            FieldModelError(p.field_error, stream('field_error'))
            if p.field_error.enabled
            else None
        )
        n_cells = self.cfg.cells.n_cells
        self._thermistor_bias_c = (
            stream('thermistor').uniform(-1.0, 1.0, n_cells) * p.thermistor_bias_max_c
            if p.thermistor_bias_max_c > 0.0
            else None
        )
        self._mtq_dcm = (
            magnetorquer_dcm(p)
            if any(p.magnetorquer_scale_error) or any(p.magnetorquer_misalignment_rad)
            else None
        )
        self._dipole_varies = (
            p.residual_dipole_orbit_variation > 0.0
            or p.residual_dipole_illumination_variation > 0.0
        )
        self._dipole_phase = stream('residual_dipole').uniform(0.0, 2.0 * np.pi, 3)
        self._sunlit_lp: float | None = None
        self.inertia: SpacecraftInertia = self.cfg.inertia
        if p.inertia_error_diagonal > 0.0 or p.inertia_error_products_kg_m2 > 0.0:
            self.inertia = perturbed_inertia(
                self.cfg.inertia,
                diagonal_sigma=p.inertia_error_diagonal,
                products_sigma_kg_m2=p.inertia_error_products_kg_m2,
                rng=stream('inertia'),
            )
        self._wheel = (
            GaussMarkov(
                sigma=p.wheel_speed_jitter,
                tau_s=p.wheel_speed_jitter_time_constant_s,
                size=1,
                rng=stream('wheel'),
            )
            if p.wheel_speed_jitter > 0.0
            else None
        )
        self._wheel_h_b = self.inertia.wheel_momentum_b_nms
        if self._wheel is not None:  # the wheel starts at its jittered speed
            self._wheel_h_b = self._wheel_h_b * (1.0 + float(self._wheel.x[0]))
        self._surface = p.surface_forces if p.surface_forces.enabled else None
        self._control_source = p.control_attitude_source
        rng_c = stream('control')
        self._control_att = GaussMarkov(
            sigma=p.control_estimate_error_rad,
            tau_s=p.control_estimate_time_constant_s,
            size=3,
            rng=rng_c,
        )
        self._control_rate = GaussMarkov(
            sigma=p.control_rate_error_rad_s,
            tau_s=p.control_estimate_time_constant_s,
            size=3,
            rng=rng_c,
        )
        self._estimate: tuple[int, FloatArray, FloatArray] | None = None

    def supply_estimate(
        self, *, stamp_ns: int, q_ib: FloatArray, omega_b_rad_s: FloatArray
    ) -> None:
        """
        Return the attitude estimate the controller steers with.

        (``control_attitude_source = external``).

        The next commands use it, propagated to their epoch with its own rate (a stale estimate
        is used as it is: the caller decides how often to supply one).

        :raises InputError: a non-finite estimate.
        """
        q = np.asarray(q_ib, dtype=float)
        w = np.asarray(omega_b_rad_s, dtype=float)
        if (
            q.shape != (4,)
            or w.shape != (3,)
            or not (np.all(np.isfinite(q)) and np.all(np.isfinite(w)))
        ):
            raise InputError('estimate', 'q_ib (4) and omega_b_rad_s (3) must be finite')
        self._estimate = (int(stamp_ns), q / np.linalg.norm(q), w)

    def __len__(self) -> int:
        return int(self.stamps_ns.size)

    # -- geometry, vectorised per block ----------------------------------------------------

    def _geometry(self, k: int) -> dict[str, FloatArray]:
        start = (k // BLOCK_STEPS) * BLOCK_STEPS
        if start != self._block_start:
            st = self.stamps_ns[start: start + BLOCK_STEPS]
            orb = self.orbit.propagate(st)
            table = ephemeris.ephemeris_table(st)
            sun_i = ephemeris.sun_direction_from_sat_i(st, orb.r_i_m, sun_i_m=table.sun_i_m)
            self._block = {
                'r_i_m': orb.r_i_m,
                'v_i_m_s': orb.v_i_m_s,
                'r_e_m': orb.r_e_m,
                'lat_rad': orb.lat_rad,
                'lon_rad': orb.lon_rad,
                'alt_m': orb.alt_m,
                'dcm_ei': orb.dcm_ei,
                'sun_i': sun_i,
                'sun_earth_e': np.einsum('nij,nj->ni', orb.dcm_ei, normalize(table.sun_i_m)),
                'visible': ephemeris.eclipse_fraction(
                    st, orb.r_i_m, sun_i_m=table.sun_i_m, dcm_ei=orb.dcm_ei
                ),
                'irradiance': ephemeris.solar_irradiance_ratio(
                    st, r_i_m=orb.r_i_m, sun_i_m=table.sun_i_m
                ),
                'mag_i_t': field_i_t(orb.r_i_m, st, dcm_ei=orb.dcm_ei),
            }
            if self._field_error is not None:  # the real field: IGRF + what IGRF does not have
                err_e = self._field_error.sample_e(st, orb.r_e_m)
                self._block['mag_i_t'] = self._block['mag_i_t'] + np.einsum(
                    'nji,nj->ni', orb.dcm_ei, err_e
                )
            if self._surface is not None and self._surface.aerodynamic:
                self._block['density'] = atmosphere_density_kg_m3(
                    st,
                    lat_rad=orb.lat_rad,
                    lon_rad=orb.lon_rad,
                    alt_m=orb.alt_m,
                    f107_sfu=self._surface.f107_sfu,
                    ap=self._surface.ap,
                )
            self._block_start = start
        return {key: value[k - start] for key, value in self._block.items()}

    # -- attitude ----------------------------------------------------------------------------

    def _initial_state(self, g: dict[str, FloatArray]) -> AttitudeState:
        sc = self.cfg.scenario
        q_lvlh, w_lvlh = ideal_lvlh_attitude(g['r_i_m'], g['v_i_m_s'])
        tilt = normalize(self.rng.normal(size=3)) * np.radians(sc.initial_error_deg)
        q0 = quat_multiply(q_lvlh, rotvec_to_quat(tilt))
        if sc.attitude_mode == 'tumble':
            return AttitudeState(
                q_ib=q0,
                omega_b_rad_s=normalize(self.rng.normal(size=3))
                * np.radians(sc.tumble_rate_deg_s),
            )
        if sc.attitude_mode == 'inertial':
            return AttitudeState(q_ib=q0, omega_b_rad_s=np.zeros(3))
        return AttitudeState(q_ib=q0, omega_b_rad_s=w_lvlh)

    def _advance_attitude(self, g: dict[str, FloatArray], dt_s: float) -> None:
        """Move ``self._state`` from the previous epoch to this one under the held dipole."""
        mode = self.cfg.scenario.attitude_mode
        assert self._state is not None
        if mode == 'lvlh':
            q, w = ideal_lvlh_attitude(g['r_i_m'], g['v_i_m_s'])
            self._state = AttitudeState(q_ib=q, omega_b_rad_s=w)
            return
        if mode == 'inertial':
            return
        inertia = self.inertia
        extra = None
        if (
            self._wheel is not None
        ):  # the wheel's speed loop: new momentum, its change reacts on the body
            speed = self.inertia.wheel_speed_rad_s * (1.0 + float(self._wheel.step(dt_s)[0]))
            inertia = SpacecraftInertia(
                inertia_b_kg_m2=self.inertia.inertia_b_kg_m2,
                wheel_inertia_kg_m2=self.inertia.wheel_inertia_kg_m2,
                wheel_speed_rad_s=speed,
                wheel_axis_b=self.inertia.wheel_axis_b,
            )
            extra = -(inertia.wheel_momentum_b_nms - self._wheel_h_b) / dt_s
            self._wheel_h_b = inertia.wheel_momentum_b_nms
        if mode == 'controlled':
            if self._surface is not None:
                surface = self._surface_torque_b(g)
                extra = surface if extra is None else extra + surface
            dipole = self._dipole if self._mtq_dcm is None else self._mtq_dcm @ self._dipole
            torque = environment_torque_fn(
                inertia=inertia,
                r_i_m=g['r_i_m'],
                mag_i_t=g['mag_i_t'],
                dipole_b_am2=dipole + self._residual_dipole_at(g, dt_s),
                extra_torque_b_nm=extra,
            )
        else:
            torque = np.zeros(3) if extra is None else extra
        self._state = propagate(
            self._state,
            torque,
            dt_s=dt_s,
            inertia=inertia,
            substeps=max(1, int(np.ceil(dt_s / 0.5))),
        )

    def _residual_dipole_at(self, g: dict[str, FloatArray], dt_s: float) -> FloatArray:
        """
        Return the residual dipole over the step ending at this epoch.

        (constant unless it varies).
        """
        if not self._dipole_varies:
            return self._residual_dipole
        p = self.cfg.perturbations
        visible = float(g['visible'])
        if self._sunlit_lp is None:
            self._sunlit_lp = visible
        else:
            self._sunlit_lp += (
                1.0 - np.exp(-dt_s / p.residual_dipole_thermal_time_constant_s)
            ) * (visible - self._sunlit_lp)
        t_s = (self._stamp_ns - int(self.stamps_ns[0])) / 1e9
        factor = (
            1.0
            + p.residual_dipole_orbit_variation
            * np.sin(self.orbit.orbit_rate_rad_s * t_s + self._dipole_phase)
            + p.residual_dipole_illumination_variation * (2.0 * self._sunlit_lp - 1.0)
        )
        return self._residual_dipole * factor

    def _surface_torque_b(self, g: dict[str, FloatArray]) -> FloatArray:
        """Drag + radiation-pressure torque at the start of the step, held over it [N·m, body]."""
        sf = self._surface
        assert sf is not None and self._state is not None
        force_i = np.zeros(3)
        if sf.aerodynamic:
            force_i += drag_force_i_n(
                density_kg_m3=float(g['density']),
                r_i_m=g['r_i_m'],
                v_i_m_s=g['v_i_m_s'],
                area_m2=sf.area_m2,
                drag_coefficient=sf.drag_coefficient,
            )
        if sf.solar_pressure:
            force_i += solar_pressure_force_i_n(
                sun_i=g['sun_i'],
                irradiance_ratio=float(g['irradiance']) * float(g['visible']),
                area_m2=sf.area_m2,
                radiation_coefficient=sf.radiation_coefficient,
            )
        force_b = quat_to_dcm(self._state.q_ib).T @ force_i
        return np.cross(np.asarray(sf.cp_offset_b_m), force_b)

    def _command(
        self, g: dict[str, FloatArray], mag_meas_b_t: FloatArray | None = None
    ) -> FloatArray:
        """
        Magnetorquer dipole commanded at this epoch and held until the next (controlled mode).

        :param mag_meas_b_t: the magnetometer reading of this epoch, which the controller uses
            when it steers with an estimate (``control_attitude_source`` not ``truth``).
        """
        if self.cfg.scenario.attitude_mode != 'controlled':
            return np.zeros(3)
        assert self._state is not None
        q_ib, omega = self._state.q_ib, self._state.omega_b_rad_s
        if self._control_source == 'truth':
            mag_b = quat_to_dcm(self._state.q_ib).T @ g['mag_i_t']
        else:
            assert mag_meas_b_t is not None
            mag_b = mag_meas_b_t
            if self._control_source == 'modelled':
                q_ib = quat_multiply(q_ib, rotvec_to_quat(self._control_att.x))
                omega = omega + self._control_rate.x
            else:  # external
                if self._estimate is None:
                    return np.zeros(3)  # nothing to steer with yet
                t_est, q_est, w_est = self._estimate
                q_ib = quat_multiply(
                    q_est, rotvec_to_quat(w_est * ((self._stamp_ns - t_est) / 1e9))
                )
                omega = w_est
        try:
            return magnetic_control(
                q_ib=q_ib,
                omega_b_rad_s=omega,
                r_i_m=g['r_i_m'],
                v_i_m_s=g['v_i_m_s'],
                mag_b_t=mag_b,
                config=self.cfg.controller,
            ).dipole_b_am2
        except InputError:
            return np.zeros(3)  # weak field: no command this period

    # -- the loop ----------------------------------------------------------------------------

    def step(self, k: int) -> SimStep:
        """Epoch ``k`` (call with k = 0, 1, 2, … in order)."""
        g = self._geometry(k)
        self._stamp_ns = int(self.stamps_ns[k])
        if k == 0 or self._state is None:
            self._state = self._initial_state(g)
        else:
            dt_s = (self.stamps_ns[k] - self.stamps_ns[k - 1]) / 1e9
            self._advance_attitude(g, dt_s)
            if self._control_source == 'modelled':
                self._control_att.step(dt_s)
                self._control_rate.step(dt_s)
        state = self._state
        dcm_bi = quat_to_dcm(state.q_ib).T
        sun_b = dcm_bi @ g['sun_i']
        mag_b = dcm_bi @ g['mag_i_t']
        mag_meas = None
        if self._control_source != 'truth':  # the controller needs this epoch's reading first
            mag_meas = self.cfg.magnetometer.measure(mag_b, self.rng)
        self._dipole = self._command(g, mag_meas)
        cells = self.true_cells
        irr = float(g['irradiance'])
        direct = irr * float(g['visible'])
        first = self._temp_c is None
        temp = self.cfg.thermal.initial_c(cells.n_cells) if self._temp_c is None else self._temp_c
        if self.albedo_model is not None:
            normals_e = (g['dcm_ei'] @ dcm_bi.T @ cells.normals_b.T).T
            alb = self.albedo_model.irradiance(
                r_sat_e_m=g['r_e_m'],
                sun_dir_e=g['sun_earth_e'],
                normals_e=normals_e,
                response=lambda c: relative_response(cells, c.T, temp).T,
                sun_distance_ratio_sq=irr,
            )
            albedo_ratio, albedo_total = alb.cell_ratio[0], float(alb.total_ratio[0])
        else:
            albedo_ratio, albedo_total = np.zeros(cells.n_cells), 0.0
        absorbed = direct * np.maximum(cells.normals_b @ sun_b, 0.0) + albedo_ratio
        if not first:
            temp = self.cfg.thermal.step(
                temp, absorbed, (self.stamps_ns[k] - self.stamps_ns[k - 1]) / 1e9
            )
        self._temp_c = temp
        current, albedo_current = cell_currents_a(
            cells,
            sun_b=sun_b,
            temp_c=temp,
            irradiance_ratio=direct,
            albedo_cell_ratio=albedo_ratio,
        )
        voltage, temp_meas, _ = sense(
            cells,
            self.cfg.adc,
            self.faults,
            current_a=current,
            temp_c=temp,
            rng=self.rng,
            time_s=(self.stamps_ns[k] - self.stamps_ns[0]) / 1e9,
        )
        if self._thermistor_bias_c is not None:
            temp_meas = temp_meas + self._thermistor_bias_c
        return SimStep(
            stamp_ns=int(self.stamps_ns[k]),
            q_ib=state.q_ib,
            omega_b_rad_s=state.omega_b_rad_s,
            r_i_m=g['r_i_m'],
            v_i_m_s=g['v_i_m_s'],
            lat_rad=float(g['lat_rad']),
            lon_rad=float(g['lon_rad']),
            alt_m=float(g['alt_m']),
            sun_i=g['sun_i'],
            sun_b=sun_b,
            sun_visible_fraction=float(g['visible']),
            irradiance_ratio=direct,
            mag_i_t=g['mag_i_t'],
            mag_b_t=mag_b,
            albedo_cell_ratio=albedo_ratio,
            albedo_total_ratio=albedo_total,
            current_true_a=current,
            albedo_current_a=albedo_current,
            temp_true_c=temp,
            dipole_b_am2=self._dipole,
            voltage_v=voltage,
            temp_meas_c=temp_meas,
            mag_meas_b_t=(
                self.cfg.magnetometer.measure(mag_b, self.rng) if mag_meas is None else mag_meas
            ),
            gnss_r_i_m=g['r_i_m'] + self.rng.normal(scale=self.cfg.gnss_position_noise_m, size=3),
            gnss_v_i_m_s=g['v_i_m_s']
            + self.rng.normal(scale=self.cfg.gnss_velocity_noise_m_s, size=3),
        )

    def __iter__(self) -> Iterator[SimStep]:
        for k in range(len(self)):
            yield self.step(k)
