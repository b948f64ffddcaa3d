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
Truth-only perturbations.

Where the simulated satellite disagrees with the estimator's models (numpy only).

The attitude filter models the field with IGRF (:mod:`ipss_ros.core.world.magfield`), the
dynamics with :func:`ipss_ros.core.world.dynamics.propagate` and its gravity-gradient and
``(m_cmd + m_r) × B`` torques with a constant residual dipole, the magnetometer as unbiased,
the magnetorquer as exact and the inertia of Table 3. A simulator that shares all of that
grades the filter on its own assumptions. :class:`TruthPerturbations` lists what the truth
does differently; every magnitude is zero / off by default, so a default simulation is the
unperturbed one bit for bit (each perturbation draws from its own random stream, never from
the simulator's). Sources and the "realistic" magnitudes of ``config/scenarios.yaml``:

geomagnetic model error (``field_error``) crustal + external fields IGRF does not have,
:mod:`ipss_ros.core.world.field_error`: 100–300 nT RMS, larger at high magnetic latitudes
(Swarm/CHAMP residuals to main-field models). magnetometer (``bias_t``, ``scale_error``,
``misalignment_rad`` of :class:`ipss_ros.core.world.magfield.MagnetometerModel`) bias of hundreds
of nT (spacecraft soft/hard iron after an imperfect on-ground calibration), scale 1–2 %,
misalignment 0.5–1° (typical of a COTS fluxgate/AMR magnetometer mounted on a small satellite;
Springmann & Cutler, "Attitude-independent magnetometer calibration with time-varying bias", JGCD
35, 2012). thermistors (``thermistor_bias_max_c``) a constant per-cell offset drawn uniformly in
±the bound (Table 2 bounds the temperature error by 3 °C), on top of the white thermistor noise.
magnetorquer (``magnetorquer_scale_error``, ``magnetorquer_misalignment_rad``) the realised dipole
``R(δ) (I + diag s) m_cmd``: coil-constant and current-driver errors of 5–10 %, mounting
misalignment of ~1° (the filter is told ``m_cmd``). residual dipole variation
(``residual_dipole_*_variation``) per axis ``m_r,k(t) = m0_k [1 + a_o sin(n t + φ_k) + a_i (2 x(t)
− 1)]``: an orbit-periodic part (currents of the power system following the orbit, phases φ_k
random) and an illumination part, ``x`` the sunlit fraction low-passed with the thermal time
constant (solar-array currents, temperature-dependent magnetisation); ±20–50 % of the constant
part. aerodynamic and solar-pressure torques (:mod:`ipss_ros.core.world.disturbances`) through a
centre-of-pressure offset of a few mm, NRLMSIS 2.1 density. inertia errors per element
(``inertia_error_*``) the truth inertia is Table 3 with each moment scaled by ``1 + ε_i`` (ε ~ N(0,
σ_d)) and each product shifted by N(0, σ_p): mass-property measurement of a small satellite is good
to a few percent on the moments and ~0.005 kg·m² on the products. wheel speed jitter
(``wheel_speed_jitter*``) the bias wheel's speed relative to the body follows its set point with a
first-order Gauss–Markov relative error (speed-loop jitter, tachometer quantisation); the change of
its momentum reacts on the body (``−ḣ_w``). closed loop (``control_attitude_source``) ``truth``:
the controller steers with the true attitude and field (a simplification); ``modelled``: with the
truth plus an estimation-error process (Gauss–Markov attitude and rate errors of the given 1σ) and
the *measured* field; ``external``: with an estimate supplied by the caller
(:meth:`ipss_ros.core.sim.simulator.Simulator.supply_estimate`, e.g. the stack's own output) and
the measured field; no command before the first estimate. cloud field (``cloud_variability`` of the
simulator) the day's reflectivity is the TOMS mean plus a correlated anomaly scaled by the TOMS
standard-deviation map (:func:`ipss_ros.core.world.albedo.with_cloud_variability`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
import math
from typing import Any

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.frames import quat_to_dcm, rotvec_to_quat
from ipss_ros.core.world.disturbances import SurfaceForceConfig
from ipss_ros.core.world.dynamics import SpacecraftInertia
from ipss_ros.core.world.field_error import FieldErrorConfig
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

CONTROL_SOURCES = ('truth', 'modelled', 'external')

#: Random stream index of each perturbation (``default_rng([seed, index])``): enabling one
#: never changes the draws of another, nor those of the unperturbed simulation.
STREAMS = {
    'field_error': 1,
    'thermistor': 2,
    'residual_dipole': 3,
    'inertia': 4,
    'wheel': 5,
    'control': 6,
}


def _vec3(key: str, value: ArrayLike, *, bound: float) -> tuple[float, float, float]:
    a = np.asarray(value, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ConfigError(key, f'expected 3 finite values, got {np.asarray(value).tolist()}')
    if np.max(np.abs(a)) > bound:
        raise ConfigError(key, f'each value must be within ±{bound}, got {a.tolist()}')
    return (float(a[0]), float(a[1]), float(a[2]))


def _check(key: str, value: float, lo: float, hi: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ConfigError(key, f'must be in [{lo}, {hi}], got {value!r}')
    return v


@dataclass(frozen=True)
class TruthPerturbations:
    """
    Every truth-only perturbation (module docstring); the defaults perturb nothing.

    Field names are the ``truth_sim`` parameter names (and the keys of a scenario's
    ``perturbations`` mapping); units are in the names.
    """

    field_error: FieldErrorConfig = field(default_factory=FieldErrorConfig)
    thermistor_bias_max_c: float = 0.0
    magnetorquer_scale_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    magnetorquer_misalignment_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    residual_dipole_orbit_variation: float = 0.0
    residual_dipole_illumination_variation: float = 0.0
    residual_dipole_thermal_time_constant_s: float = 1200.0
    surface_forces: SurfaceForceConfig = field(default_factory=SurfaceForceConfig)
    inertia_error_diagonal: float = 0.0
    inertia_error_products_kg_m2: float = 0.0
    wheel_speed_jitter: float = 0.0
    wheel_speed_jitter_time_constant_s: float = 30.0
    control_attitude_source: str = 'truth'
    control_estimate_error_rad: float = 0.0
    control_rate_error_rad_s: float = 0.0
    control_estimate_time_constant_s: float = 600.0

    def __post_init__(self) -> None:
        for key, bound in (
            ('magnetorquer_scale_error', 0.5),
            ('magnetorquer_misalignment_rad', 0.2),
        ):
            object.__setattr__(self, key, _vec3(key, getattr(self, key), bound=bound))
        for key, lo, hi in (
            ('thermistor_bias_max_c', 0.0, 20.0),
            ('residual_dipole_orbit_variation', 0.0, 1.0),
            ('residual_dipole_illumination_variation', 0.0, 1.0),
            ('residual_dipole_thermal_time_constant_s', 1.0, 1e6),
            ('inertia_error_diagonal', 0.0, 0.3),
            ('inertia_error_products_kg_m2', 0.0, 0.05),
            ('wheel_speed_jitter', 0.0, 0.1),
            ('wheel_speed_jitter_time_constant_s', 0.1, 1e5),
            ('control_estimate_error_rad', 0.0, 0.5),
            ('control_rate_error_rad_s', 0.0, 0.01),
            ('control_estimate_time_constant_s', 1.0, 1e6),
        ):
            object.__setattr__(self, key, _check(key, getattr(self, key), lo, hi))
        if self.control_attitude_source not in CONTROL_SOURCES:
            raise ConfigError(
                'control_attitude_source',
                f'must be one of {CONTROL_SOURCES}, got {self.control_attitude_source!r}',
            )

    @classmethod
    def from_flat(cls, values: Mapping[str, Any]) -> TruthPerturbations:
        """
        From flat keys (``truth_sim`` parameter names / a scenario's ``perturbations`` mapping).

        ``field_error_*`` keys go to :class:`FieldErrorConfig` (``field_error_rms_t`` → ``rms_t``),
        the surface-force keys (``aerodynamic_torque``, ``solar_pressure_torque``,
        ``centre_of_pressure_offset_b_m``, ``cross_section_area_m2``, ``drag_coefficient``,
        ``radiation_pressure_coefficient``, ``atmosphere_f107_sfu``, ``atmosphere_ap``) to
        :class:`SurfaceForceConfig`.

        :raises ConfigError: an unknown key (named) or a bad value (the flat key is named).
        """
        top, fe, sf = {}, {}, {}
        for key, value in values.items():
            if key in FLAT_FIELD_ERROR:
                fe[FLAT_FIELD_ERROR[key]] = value
            elif key in FLAT_SURFACE:
                sf[FLAT_SURFACE[key]] = value
            elif key in _TOP_FIELDS:
                top[key] = value
            else:
                raise ConfigError(
                    key, 'not a truth perturbation (see ipss_ros.core.sim.perturbations)'
                )
        try:
            field_error = FieldErrorConfig(**fe)
        except ConfigError as err:
            raise ConfigError(_flat_name(FLAT_FIELD_ERROR, err.key), err.why) from None
        try:
            surface = SurfaceForceConfig(**sf)
        except ConfigError as err:
            raise ConfigError(_flat_name(FLAT_SURFACE, err.key), err.why) from None
        return cls(field_error=field_error, surface_forces=surface, **top)

    def changed(self) -> list[str]:
        """Return the flat keys that differ from the neutral defaults (for a start-up log line)."""
        neutral = TruthPerturbations().to_flat()
        return [k for k, v in self.to_flat().items() if v != neutral[k]]

    def to_flat(self) -> dict[str, Any]:
        """Return the inverse of :meth:`from_flat`."""
        out: dict[str, Any] = {k: getattr(self, k) for k in _TOP_FIELDS}
        out.update({flat: getattr(self.field_error, k) for flat, k in FLAT_FIELD_ERROR.items()})
        out.update({flat: getattr(self.surface_forces, k) for flat, k in FLAT_SURFACE.items()})
        return out


FLAT_FIELD_ERROR = {
    'field_error_rms_t': 'rms_t',
    'field_error_static_fraction': 'static_fraction',
    'field_error_correlation_length_m': 'correlation_length_m',
    'field_error_time_constant_s': 'time_constant_s',
    'field_error_high_latitude_gain': 'high_latitude_gain',
}
FLAT_SURFACE = {
    'aerodynamic_torque': 'aerodynamic',
    'solar_pressure_torque': 'solar_pressure',
    'centre_of_pressure_offset_b_m': 'cp_offset_b_m',
    'cross_section_area_m2': 'area_m2',
    'drag_coefficient': 'drag_coefficient',
    'radiation_pressure_coefficient': 'radiation_coefficient',
    'atmosphere_f107_sfu': 'f107_sfu',
    'atmosphere_ap': 'ap',
}
_TOP_FIELDS = tuple(
    f.name for f in fields(TruthPerturbations) if f.name not in ('field_error', 'surface_forces')
)


def _flat_name(table: Mapping[str, str], inner: str) -> str:
    return next((flat for flat, k in table.items() if k == inner), inner)


def perturbed_inertia(
    nominal: SpacecraftInertia,
    *,
    diagonal_sigma: float,
    products_sigma_kg_m2: float,
    rng: np.random.Generator,
) -> SpacecraftInertia:
    """
    Return the truth inertia.

    Each moment × (1 + N(0, σ_d)), each product + N(0, σ_p) (module docstring).

    Draws again (at most 100 times) while the result is not a physical inertia (positive
    definite, triangle inequality), which only happens for σ far beyond the ranges allowed.
    """
    m0 = nominal.inertia_b_kg_m2
    for _ in range(100):
        d = np.diag(m0) * (1.0 + rng.normal(0.0, diagonal_sigma, 3))
        p = rng.normal(0.0, products_sigma_kg_m2, 3)
        m = np.array(m0, dtype=float)
        m[np.diag_indices(3)] = d
        for (i, j), dp in zip(((0, 1), (1, 2), (0, 2)), p):
            m[i, j] = m[j, i] = m0[i, j] + dp
        try:
            return SpacecraftInertia(
                inertia_b_kg_m2=m,
                wheel_inertia_kg_m2=nominal.wheel_inertia_kg_m2,
                wheel_speed_rad_s=nominal.wheel_speed_rad_s,
                wheel_axis_b=nominal.wheel_axis_b,
            )
        except ConfigError:
            continue
    raise ConfigError('inertia_error_diagonal', 'no physical inertia drawn in 100 tries')


class GaussMarkov:
    """
    A vector first-order Gauss–Markov process.

    Its stationary 1σ is ``sigma``, its correlation time ``tau_s``.

    Exact discretisation ``x_{k+1} = φ x_k + σ √(1 − φ²) w_k``, ``φ = exp(−Δt/τ)``; starts from
    a stationary draw.
    """

    def __init__(self, *, sigma: float, tau_s: float, size: int, rng: np.random.Generator) -> None:
        self.sigma, self.tau_s, self.rng = float(sigma), float(tau_s), rng
        self.x = self.sigma * rng.standard_normal(size)

    def step(self, dt_s: float) -> FloatArray:
        """Advance by ``dt_s`` [s] and return the new value."""
        phi = math.exp(-dt_s / self.tau_s)
        self.x = phi * self.x + self.sigma * math.sqrt(1.0 - phi * phi) * self.rng.standard_normal(
            self.x.size
        )
        return self.x


def magnetorquer_dcm(p: TruthPerturbations) -> FloatArray:
    """``R(δ) (I + diag s)``: commanded → realised dipole (module docstring)."""
    return quat_to_dcm(rotvec_to_quat(np.asarray(p.magnetorquer_misalignment_rad))) @ np.diag(
        1.0 + np.asarray(p.magnetorquer_scale_error)
    )


__all__ = [
    'CONTROL_SOURCES',
    'FLAT_FIELD_ERROR',
    'FLAT_SURFACE',
    'STREAMS',
    'GaussMarkov',
    'TruthPerturbations',
    'magnetorquer_dcm',
    'perturbed_inertia',
]
