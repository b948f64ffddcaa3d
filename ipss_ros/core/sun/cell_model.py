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
IPSS photocell model: eqs. (3)–(6) of the paper, shared by the simulator and the estimator.

A cell is a constant-current source (eq. 3) read through a sense resistor ``R_p``
(``V = I · R_p``). Its photocurrent at the reference solar irradiance is

    I(θ, T) = max( I_max(T) cos θ − a · u(θ − θ_th) · (θ − θ_th), 0 )      (eqs. 4 and 6)
    I_max(T) = I_max,T0 − K (T − T0)                                        (eq. 5)

with θ the incidence angle of the sunlight on the cell, θ_th the Kelly threshold and
``a`` [A/rad] the Kelly deviation slope. For another irradiance ``E`` the current
scales with ``E / E_ref`` (the Kelly term describes the angular response, so it
scales too). The sign of K follows eq. 5 as printed (current falls as T rises).

All functions broadcast over leading axes: a batch of N samples is ``(N, n_cells)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ipss_ros.core.errors import ConfigError
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CellParams:
    """
    Electrical and geometric parameters of the IPSS cells (one entry per cell).

    :param normals_b: ``(n, 3)`` unit normals in the body frame, cell order.
    :param i_max_t0_a: photocurrent at normal incidence and ``t0_c`` [A] (scalar or per cell).
    :param temp_coeff_a_per_c: K of eq. 5 [A/°C] (scalar or per cell).
    :param t0_c: reference temperature T0 [°C].
    :param kelly_a_a_per_rad: Kelly slope ``a`` of eq. 4 [A/rad] (scalar or per cell).
    :param kelly_threshold_rad: θ_th of eq. 4 [rad].
    :param sense_resistance_ohm: R_p [Ω] (scalar or per cell).
    """

    normals_b: FloatArray
    i_max_t0_a: FloatArray
    temp_coeff_a_per_c: FloatArray
    t0_c: float
    kelly_a_a_per_rad: FloatArray
    kelly_threshold_rad: float
    sense_resistance_ohm: FloatArray
    n_cells: int = field(init=False)

    def __post_init__(self) -> None:
        normals = np.asarray(self.normals_b, dtype=float)
        if normals.ndim != 2 or normals.shape[1] != 3 or normals.shape[0] < 3:
            raise ConfigError(
                'cell_normals', f'expected (n >= 3) x 3 normals, got shape {normals.shape}'
            )
        if not np.all(np.isfinite(normals)):
            raise ConfigError('cell_normals', 'contains NaN or Inf')
        norms = np.linalg.norm(normals, axis=1)
        bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-3)
        if bad.size:
            raise ConfigError(
                'cell_normals',
                f'normals of cells {bad.tolist()} are not unit length (norms '
                f'{norms[bad].round(4).tolist()})',
            )
        n = normals.shape[0]
        object.__setattr__(self, 'n_cells', n)
        object.__setattr__(self, 'normals_b', normals / norms[:, None])
        for key, name, positive in (
            ('i_max_t0_a', 'i_max_t0_a', True),
            ('temp_coeff_a_per_c', 'temp_coeff_a_per_c', False),
            ('kelly_a_a_per_rad', 'kelly_a_a_per_rad', False),
            ('sense_resistance_ohm', 'sense_resistance_ohm', True),
        ):
            value = np.broadcast_to(np.asarray(getattr(self, key), dtype=float), (n,)).copy()
            if not np.all(np.isfinite(value)):
                raise ConfigError(name, 'must be finite')
            if positive and np.any(value <= 0.0):
                raise ConfigError(name, f'must be > 0, got {value.min()}')
            if not positive and np.any(value < 0.0):
                raise ConfigError(name, f'must be >= 0, got {value.min()}')
            value.setflags(write=False)
            object.__setattr__(self, key, value)
        if not 0.0 < self.kelly_threshold_rad < np.pi / 2:
            raise ConfigError(
                'kelly_threshold_deg',
                f'must be in (0, 90) deg, got {np.degrees(self.kelly_threshold_rad)}',
            )
        if not np.isfinite(self.t0_c):
            raise ConfigError('t0_c', 'must be finite')
        self.normals_b.setflags(write=False)

    @classmethod
    def create(
        cls,
        *,
        normals_b: ArrayLike,
        i_max_t0_a: ArrayLike,
        temp_coeff_a_per_c: ArrayLike,
        t0_c: float,
        kelly_a_a_per_rad: ArrayLike,
        kelly_threshold_rad: float,
        sense_resistance_ohm: ArrayLike,
    ) -> 'CellParams':
        """Keyword-only constructor (units in the names)."""
        return cls(
            normals_b=np.asarray(normals_b, dtype=float),
            i_max_t0_a=np.asarray(i_max_t0_a, dtype=float),
            temp_coeff_a_per_c=np.asarray(temp_coeff_a_per_c, dtype=float),
            t0_c=float(t0_c),
            kelly_a_a_per_rad=np.asarray(kelly_a_a_per_rad, dtype=float),
            kelly_threshold_rad=float(kelly_threshold_rad),
            sense_resistance_ohm=np.asarray(sense_resistance_ohm, dtype=float),
        )


def i_max_a(params: CellParams, temp_c: ArrayLike) -> FloatArray:
    """Normal-incidence photocurrent at temperature T [A], eq. (5): ``I_max,T0 − K (T − T0)``."""
    return params.i_max_t0_a - params.temp_coeff_a_per_c * (
        np.asarray(temp_c, dtype=float) - params.t0_c
    )


def kelly_deficit_a(params: CellParams, incidence_rad: ArrayLike) -> FloatArray:
    """Kelly term of eq. (4) [A]: ``a · u(θ − θ_th) · (θ − θ_th)``."""
    return params.kelly_a_a_per_rad * np.maximum(
        np.asarray(incidence_rad, dtype=float) - params.kelly_threshold_rad, 0.0
    )


def photocurrent_a(
    params: CellParams,
    *,
    cos_incidence: ArrayLike,
    temp_c: ArrayLike,
    irradiance_ratio: ArrayLike = 1.0,
) -> FloatArray:
    """
    Cell photocurrent [A], eq. (6), for the direct sun.

    :param cos_incidence: ``n_i · s`` per cell (``(..., n)``); values ≤ 0 give no current.
    :param temp_c: cell temperatures [°C] (``(..., n)``).
    :param irradiance_ratio: solar irradiance over the reference irradiance at which
        ``i_max_t0_a`` was calibrated (e.g. the (1 AU / r)² factor and the eclipse
        fraction), broadcastable to the current: pass ``(N, 1)`` for one value per sample.
    """
    c = np.clip(np.asarray(cos_incidence, dtype=float), -1.0, 1.0)
    theta = np.arccos(c)
    current = i_max_a(params, temp_c) * c - kelly_deficit_a(params, theta)
    return np.asarray(irradiance_ratio, dtype=float) * np.maximum(current, 0.0)


def relative_response(
    params: CellParams, cos_incidence: ArrayLike, temp_c: ArrayLike | float | None = None
) -> FloatArray:
    """
    Angular response normalised to 1 at normal incidence (eq. 4 divided by ``I_max``).

    Used to project diffuse (albedo) irradiance arriving from many directions on each cell.
    ``temp_c`` defaults to T0.
    """
    t = params.t0_c if temp_c is None else temp_c
    imax = i_max_a(params, t)
    c = np.clip(np.asarray(cos_incidence, dtype=float), -1.0, 1.0)
    return np.maximum(imax * c - kelly_deficit_a(params, np.arccos(c)), 0.0) / imax


def voltage_from_current_v(params: CellParams, current_a: ArrayLike) -> FloatArray:
    """Sense-resistor voltage ``V = I · R_p`` [V]."""
    return np.asarray(current_a, dtype=float) * params.sense_resistance_ohm


def current_from_voltage_a(params: CellParams, voltage_v: ArrayLike) -> FloatArray:
    """Cell current ``I = V / R_p`` [A]."""
    return np.asarray(voltage_v, dtype=float) / params.sense_resistance_ohm


def incidence_from_current_rad(
    params: CellParams, *, current_a: ArrayLike, temp_c: ArrayLike, iterations: int = 6
) -> FloatArray:
    """
    Kelly-inverted incidence angle θ [rad] from a measured current (the inversion used by eq. 8).

    Solves ``I_max(T) cos θ − a (θ − θ_th)_+ = I`` for θ. Above ``I_max(T) cos θ_th`` the
    plain arccos is exact; below it Newton's method on the monotone Kelly branch
    converges in a few steps (the function is concave and decreasing there). Currents
    above ``I_max(T)`` give θ = 0, currents ≤ 0 give the zero-current angle.
    """
    # the one implementation is the estimator kernel's (eq. 8 runs it per cell); imported
    # here, not at the top, so that the simulator's users of this module do not load numba
    from ipss_ros.core.sun.kernel import incidence_many

    i, imax, a = np.broadcast_arrays(
        np.asarray(current_a, dtype=float), i_max_a(params, temp_c), params.kelly_a_a_per_rad
    )
    out = np.empty(i.shape)
    incidence_many(
        *(np.array(x, dtype=np.float64, order='C').reshape(-1) for x in (i, imax, a)),
        float(params.kelly_threshold_rad),
        int(iterations),
        out.reshape(-1),
    )
    return out
