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
Truth → sensed model of the IPSS hardware for the simulator (numpy only).

Stages, each from the paper unless said otherwise:

1. **True cells** (:func:`realise_cells`): the nominal :class:`CellParams` perturbed by
   the manufacturing and calibration errors of Table 2 — per-cell I_max,T0 spread
   (167–171 mA, Fig. 4), installation error of the normals (0.5°), R_p error (0.5 %),
   K error (10 %). The estimator keeps using the nominal parameters.
2. **Photocurrent**: direct sun through the shared cell model (eq. 6) times the
   irradiance ratio (Sun distance, eclipse fraction), plus Earth albedo: the
   albedo module's per-cell ratio (already projected with the cell's angular
   response) times I_max(T).
3. **Cell temperature** (:class:`ThermalModel`): a first-order lumped model — not in
   the paper — tuned to the on-orbit range of Fig. 18 (about −25…25 °C).
4. **Faults** (:class:`CellFaults`): Basilisk's coarse-sun-sensor fault modes.
5. **ADC** (:class:`AdcModel`): two 12-bit 8-channel converters with a reference
   voltage, Gaussian conversion noise, quantisation, and the on-board average of 5
   consecutive conversions (Section 3.1); thermistor noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.frames import normalize
from ipss_ros.core.sun.cell_model import CellParams, i_max_a, photocurrent_a
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

FAULT_MODES = ('nominal', 'dead', 'stuck_current', 'stuck_max', 'stuck_random', 'random')


@dataclass(frozen=True)
class HardwareErrors:
    """
    Table 2 manufacturing/calibration error magnitudes (drawn once per simulated unit).

    :param i_max_range_a: true I_max,T0 per cell drawn uniformly in this range (Fig. 4).
    :param installation_error_rad: each normal is tilted by this angle about a random axis.
    :param sense_resistance_error: R_p relative error, uniform in ±this.
    :param temp_coeff_error: K relative error, uniform in ±this.
    """

    i_max_range_a: tuple[float, float] = (0.167, 0.171)
    installation_error_rad: float = float(np.radians(0.5))
    sense_resistance_error: float = 0.005
    temp_coeff_error: float = 0.10

    def __post_init__(self) -> None:
        lo, hi = self.i_max_range_a
        if not 0.0 < lo <= hi:
            raise ConfigError('i_max_range_a', f'need 0 < low <= high, got {self.i_max_range_a}')
        for key in ('installation_error_rad', 'sense_resistance_error', 'temp_coeff_error'):
            if not getattr(self, key) >= 0.0:
                raise ConfigError(key, 'must be >= 0')

    @classmethod
    def none(cls) -> 'HardwareErrors':
        """Return a perfect unit (true cells equal to the nominal ones except I_max)."""
        return cls(
            i_max_range_a=(0.169, 0.169),
            installation_error_rad=0.0,
            sense_resistance_error=0.0,
            temp_coeff_error=0.0,
        )


def realise_cells(
    nominal: CellParams, errors: HardwareErrors, rng: np.random.Generator
) -> CellParams:
    """Return the true cells of one simulated unit: ``nominal`` perturbed by ``errors``."""
    n = nominal.n_cells
    normals = nominal.normals_b
    if errors.installation_error_rad > 0.0:
        axis = normalize(np.cross(normals, rng.normal(size=(n, 3))))
        ang = errors.installation_error_rad
        # Rodrigues rotation of each normal about an axis perpendicular to it
        normals = normals * np.cos(ang) + np.cross(axis, normals) * np.sin(ang)
    return CellParams.create(
        normals_b=normals,
        i_max_t0_a=rng.uniform(*errors.i_max_range_a, size=n),
        temp_coeff_a_per_c=nominal.temp_coeff_a_per_c
        * (1.0 + rng.uniform(-1.0, 1.0, n) * errors.temp_coeff_error),
        t0_c=nominal.t0_c,
        kelly_a_a_per_rad=nominal.kelly_a_a_per_rad,
        kelly_threshold_rad=nominal.kelly_threshold_rad,
        sense_resistance_ohm=nominal.sense_resistance_ohm
        * (1.0 + rng.uniform(-1.0, 1.0, n) * errors.sense_resistance_error),
    )


@dataclass(frozen=True)
class ThermalModel:
    """
    First-order lumped cell temperature model (empirical, tuned to Fig. 18).

    Each cell relaxes with time constant ``time_constant_s`` toward an equilibrium
    set by the light it absorbs, mixed with the mean over all cells (conduction
    through the 1.5 mm aluminium shell):

        T_eq,i = T_dark + (T_sun − T_dark) · ((1 − κ) q_i + κ · mean(q))

    with ``q_i`` the absorbed irradiance on cell i relative to the solar constant at
    normal incidence (direct + albedo), clipped to [0, 1].
    """

    time_constant_s: float = 900.0
    dark_c: float = -35.0
    full_sun_c: float = 60.0
    coupling: float = 0.4

    def __post_init__(self) -> None:
        if not self.time_constant_s > 0.0:
            raise ConfigError('thermal_time_constant_s', 'must be > 0')
        if not self.dark_c < self.full_sun_c:
            raise ConfigError('thermal_full_sun_c', 'must be above thermal_dark_c')
        if not 0.0 <= self.coupling <= 1.0:
            raise ConfigError('thermal_coupling', 'must be in [0, 1]')

    def equilibrium_c(self, absorbed_ratio: ArrayLike) -> FloatArray:
        """Equilibrium temperatures [°C] for absorbed irradiance ratios ``(n,)``."""
        q = np.clip(np.asarray(absorbed_ratio, dtype=float), 0.0, 1.0)
        mix = (1.0 - self.coupling) * q + self.coupling * q.mean(axis=-1, keepdims=True)
        return self.dark_c + (self.full_sun_c - self.dark_c) * mix

    def initial_c(self, n_cells: int) -> FloatArray:
        """
        Start temperatures [°C].

        The equilibrium for the orbit-mean illumination of a cell (a randomly oriented plate sees
        on average 1/4 of the normal-incidence flux).
        """
        return self.equilibrium_c(np.full(n_cells, 0.25))

    def step(self, temp_c: ArrayLike, absorbed_ratio: ArrayLike, dt_s: float) -> FloatArray:
        """Advance temperatures by ``dt_s`` (exact solution of the linear ODE over the step)."""
        t = np.asarray(temp_c, dtype=float)
        return t + (self.equilibrium_c(absorbed_ratio) - t) * (
            1.0 - np.exp(-dt_s / self.time_constant_s)
        )


@dataclass(frozen=True)
class AdcModel:
    """
    Two 12-bit 8-channel converters; each frame is the mean of ``samples_per_frame`` conversions.

    :param bits: converter resolution.
    :param reference_voltage_v: full-scale input [V] (unipolar: 0 … V_ref).
    :param frame_noise_v: 1σ voltage error of the averaged frame (5 mV, Table 2); each
        conversion has ``frame_noise_v · √samples_per_frame``.
    :param samples_per_frame: consecutive conversions averaged on board (5).
    :param thermistor_noise_c: 1σ thermistor error [°C] (Table 2 bounds it by 3 °C).
    """

    bits: int = 12
    reference_voltage_v: float = 2.5
    frame_noise_v: float = 0.005
    samples_per_frame: int = 5
    thermistor_noise_c: float = 1.0
    n_converters: int = 2
    channels_per_converter: int = 8

    def __post_init__(self) -> None:
        if not 4 <= self.bits <= 24:
            raise ConfigError('adc_bits', f'must be in 4..24, got {self.bits}')
        if not self.reference_voltage_v > 0.0:
            raise ConfigError('adc_reference_voltage_v', 'must be > 0')
        if not self.frame_noise_v >= 0.0:
            raise ConfigError('adc_frame_noise_v', 'must be >= 0')
        if self.samples_per_frame < 1:
            raise ConfigError('adc_samples_per_frame', 'must be >= 1')
        if not self.thermistor_noise_c >= 0.0:
            raise ConfigError('thermistor_noise_c', 'must be >= 0')

    @property
    def lsb_v(self) -> float:
        """Voltage of one code step [V]."""
        return self.reference_voltage_v / (2**self.bits)

    @property
    def n_channels(self) -> int:
        """Channels available (16 for the IPSS)."""
        return self.n_converters * self.channels_per_converter

    def convert(self, voltage_v: ArrayLike, rng: np.random.Generator) -> FloatArray:
        """
        One averaged frame.

        ``samples_per_frame`` noisy, quantised, clipped conversions, averaged.
        """
        v = np.asarray(voltage_v, dtype=float)
        sigma = self.frame_noise_v * np.sqrt(self.samples_per_frame)
        raw = (
            v + rng.normal(scale=sigma, size=(self.samples_per_frame,) + v.shape)
            if sigma > 0
            else np.broadcast_to(v, (self.samples_per_frame,) + v.shape)
        )
        codes = np.clip(np.round(raw / self.lsb_v), 0, 2**self.bits - 1)
        return codes.mean(axis=0) * self.lsb_v

    def read_temperature(self, temp_c: ArrayLike, rng: np.random.Generator) -> FloatArray:
        """Thermistor readings [°C] with Gaussian noise."""
        t = np.asarray(temp_c, dtype=float)
        return (
            t + rng.normal(scale=self.thermistor_noise_c, size=t.shape)
            if self.thermistor_noise_c > 0
            else t.copy()
        )


@dataclass
class CellFaults:
    """
    Per-cell fault injection with Basilisk's coarse-sun-sensor modes.

    ``dead`` (Basilisk's OFF; renamed because YAML reads a bare ``off`` as false): no current;
    ``stuck_current``: frozen at the current when the fault is first applied; ``stuck_max``: the
    cell's I_max; ``stuck_random``: one random value in [0, I_max] kept from then on; ``random``: a
    new random value every sample.

    The faults act from ``onset_s`` (simulated seconds since the start) until ``end_s``
    (``math.inf``: for ever; a finite end makes an intermittent fault, the cells healthy
    again afterwards). Before the onset the cells are nominal; the stuck values are drawn
    (``stuck_random``) or frozen (``stuck_current``) at the first faulty sample.
    """

    modes: list[str]
    onset_s: float = 0.0
    end_s: float = math.inf
    _stuck_a: FloatArray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        for i, m in enumerate(self.modes):
            if m not in FAULT_MODES:
                raise ConfigError(
                    'cell_faults',
                    f'cell {i}: unknown fault mode {m!r}; expected one of {FAULT_MODES}',
                )
        if not (math.isfinite(self.onset_s) and self.onset_s >= 0.0):
            raise ConfigError('cell_fault_onset_s', f'must be finite and >= 0, got {self.onset_s}')
        if not self.end_s > self.onset_s:
            raise ConfigError(
                'cell_fault_end_s',
                f'must be after cell_fault_onset_s ({self.onset_s} s), got {self.end_s}',
            )

    def active(self, time_s: float) -> bool:
        """Return the faults act at ``time_s`` (simulated seconds since the start)."""
        return self.onset_s <= time_s < self.end_s

    @classmethod
    def nominal(cls, n_cells: int) -> 'CellFaults':
        """No faults."""
        return cls(['nominal'] * n_cells)

    def apply(
        self,
        current_a: FloatArray,
        i_max_now_a: FloatArray,
        rng: np.random.Generator,
        time_s: float = 0.0,
    ) -> FloatArray:
        """Faulty currents for one sample (``(n,)``) at ``time_s`` [s since the start]."""
        if not self.active(time_s):
            return current_a
        modes = np.asarray(self.modes)
        if self._stuck_a is None:
            self._stuck_a = np.where(
                modes == 'stuck_random', rng.uniform(0.0, 1.0, len(modes)) * i_max_now_a, current_a
            )
        out = current_a.copy()
        out[modes == 'dead'] = 0.0
        out[modes == 'stuck_current'] = self._stuck_a[modes == 'stuck_current']
        out[modes == 'stuck_max'] = i_max_now_a[modes == 'stuck_max']
        out[modes == 'stuck_random'] = self._stuck_a[modes == 'stuck_random']
        rand = modes == 'random'
        out[rand] = rng.uniform(0.0, 1.0, int(rand.sum())) * i_max_now_a[rand]
        return out


def cell_currents_a(
    cells: CellParams,
    *,
    sun_b: ArrayLike,
    temp_c: ArrayLike,
    irradiance_ratio: float,
    albedo_cell_ratio: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """(total, albedo part) true currents [A]: eq. 6 for the direct sun plus the albedo term."""
    direct = photocurrent_a(
        cells,
        cos_incidence=cells.normals_b @ np.asarray(sun_b, dtype=float),
        temp_c=temp_c,
        irradiance_ratio=irradiance_ratio,
    )
    albedo = i_max_a(cells, temp_c) * np.asarray(albedo_cell_ratio, dtype=float)
    return direct + albedo, albedo


def sense(
    cells: CellParams,
    adc: AdcModel,
    faults: CellFaults,
    *,
    current_a: FloatArray,
    temp_c: FloatArray,
    rng: np.random.Generator,
    time_s: float = 0.0,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """
    Return (ADC voltages [V], thermistor readings [°C], currents after faults [A]) of a frame.

    The frame is at ``time_s`` [s since the start of the simulation; the faults' onset and end
    refer to it].
    """
    faulty = faults.apply(current_a, i_max_a(cells, temp_c), rng, time_s)
    voltage = adc.convert(faulty * cells.sense_resistance_ohm, rng)
    return voltage, adc.read_temperature(temp_c, rng), faulty
