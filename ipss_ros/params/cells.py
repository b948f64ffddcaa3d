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
The IPSS cell-model parameters shared by every node that needs the cells.

``ipss_driver`` (the estimator's nominal model) and ``truth_sim`` (the nominal model that
the simulated hardware perturbs) declare the same rows, and ``config/qsat.yaml`` holds
them once, in its ``/**`` block that applies to every node.
"""

from __future__ import annotations

from collections.abc import Mapping
import math
from typing import Any

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sun.cell_model import CellParams
from ipss_ros.params.spec import ParamSpec
import numpy as np
from rclpy.parameter import Parameter

#: Number of IPSS cells (ADC channels).
N_CELLS = 16
_RO = True

#: Cell-model rows of a node's parameter table (eqs. 4–6, Fig. 3).
CELL_PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec(
        'cell_normals',
        Parameter.Type.DOUBLE_ARRAY,
        'unit normals n_i of the 16 cells in the body frame, cell (ADC channel) order, '
        'flattened x0, y0, z0, x1, ... (48 doubles) [1]',
        read_only=_RO,
        constraints='48 values; each normal of unit length; every direction within '
        'max_incidence_deg of >= 3 cells',
    ),
    ParamSpec(
        'sense_resistance_ohm',
        2.0,
        'sense (payload) resistor R_p, V = I * R_p (Fig. 3) [ohm]',
        (0.01, 1000.0),
        _RO,
    ),
    ParamSpec(
        'i_max_t0_a',
        0.169,
        'I_max,T0: photocurrent at normal incidence and t0_c (eq. 5) [A]',
        (1e-4, 10.0),
        _RO,
    ),
    ParamSpec(
        'temp_coeff_a_per_c',
        0.00053,
        'K of eq. 5: I_max = I_max,T0 - K (T - T0) [A/degC]',
        (0.0, 0.1),
        _RO,
    ),
    ParamSpec(
        't0_c', 25.0, 'T0 of eqs. 4-5, the calibration temperature [degC]', (-100.0, 150.0), _RO
    ),
    ParamSpec('kelly_a_a_per_rad', 0.014, 'Kelly slope a of eq. 4 [A/rad]', (0.0, 10.0), _RO),
    ParamSpec(
        'kelly_threshold_deg',
        55.0,
        'theta_th of eq. 4: Kelly threshold incidence [deg]',
        (1.0, 89.0),
        _RO,
    ),
)


def cells_from_values(values: Mapping[str, Any]) -> CellParams:
    """
    :class:`CellParams` from the values of :data:`CELL_PARAMETERS`.

    :raises ConfigError: naming the key (missing or miscounted normals, non-unit normals, …).
    """
    normals = values['cell_normals']
    if normals is None:
        raise ConfigError(
            'cell_normals',
            f'not set: {3 * N_CELLS} doubles ({N_CELLS} cells x (x, y, z)) are required',
        )
    if len(normals) != 3 * N_CELLS:
        raise ConfigError(
            'cell_normals',
            f'expected {3 * N_CELLS} doubles ({N_CELLS} cells x (x, y, z)), got {len(normals)}',
        )
    return CellParams.create(
        normals_b=np.reshape(np.asarray(normals, dtype=float), (N_CELLS, 3)),
        i_max_t0_a=values['i_max_t0_a'],
        temp_coeff_a_per_c=values['temp_coeff_a_per_c'],
        t0_c=values['t0_c'],
        kelly_a_a_per_rad=values['kelly_a_a_per_rad'],
        kelly_threshold_rad=math.radians(values['kelly_threshold_deg']),
        sense_resistance_ohm=values['sense_resistance_ohm'],
    )
