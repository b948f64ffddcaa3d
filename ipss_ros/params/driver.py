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
Parameters of ``ipss_driver``.

The table :data:`PARAMETERS` and :func:`build_config`, which validates the values and builds the
driver's configuration (used by the node and by the offline tools).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any

from ipss_ros.core.attitude.input_frames import InputFrames
from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sun.adc_frame import (
    FrameLimits,
)
from ipss_ros.core.sun.estimator import ALBEDO_SCALE_SIGMA, EstimatorConfig
from ipss_ros.core.sun.health import HealthConfig
from ipss_ros.core.sun.layout import check_layout_covers, coverage
from ipss_ros.core.world.albedo import ZONAL_MAP
from ipss_ros.params.cells import CELL_PARAMETERS, cells_from_values, N_CELLS
from ipss_ros.params.spec import ParamSpec
import numpy as np
from rclpy.parameter import Parameter

#: Values of ``albedo_mode``.
ALBEDO_MODES = ('model', 'cull', 'threshold')

_RO = True  # every parameter is read-only after start-up (see the module docstring)


#: The node's parameters: name, default (or type for "no default"), description with unit,
#: inclusive range, read_only. ``config/qsat.yaml`` has one commented entry per row.
PARAMETERS: tuple[ParamSpec, ...] = CELL_PARAMETERS + (
    ParamSpec(
        'method',
        'ml',
        'estimator: ml (constrained maximum likelihood, eq. 6 model), '
        'eq8 (Kelly-inverted WLS) or eq10 (normalised-current WLS) [-]',
        read_only=_RO,
        constraints='one of: ml, eq8, eq10',
    ),
    ParamSpec(
        'weighting',
        'binary',
        'weights of eq8/eq10: binary (eq. 9) or sin2 [-]',
        read_only=_RO,
        constraints='one of: binary, sin2',
    ),
    ParamSpec(
        'max_incidence_deg',
        75.0,
        'theta_d of eq. 9 (eq8/eq10 cut-off) and the layout-coverage '
        'angle checked at start-up [deg]',
        (1.0, 90.0),
        _RO,
    ),
    ParamSpec(
        'min_current_a',
        0.0125,
        'smallest current of a used cell; no cell above it = eclipse '
        "(the paper's albedo threshold) [A]",
        (0.0, 1.0),
        _RO,
    ),
    ParamSpec(
        'nadir_b',
        [0.0, 0.0, 1.0],
        'fixed nadir direction in the body frame for the opt-in fixed '
        'culling albedo_cull_angle_deg (right only while Earth-pointing) (unit) [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'albedo_cull_angle_deg',
        0.0,
        'opt-in fixed culling: cells whose normal is within this angle of '
        'nadir_b are never used, whatever the attitude; 0 = off [deg]',
        (0.0, 180.0),
        _RO,
    ),
    ParamSpec(
        'albedo_mode',
        'model',
        'albedo handling while attitude and position are fresh: model (predicted '
        'albedo current per cell fitted in the ML model), cull (cells seeing the sunlit Earth '
        'not used) or '
        'threshold (no aiding: attitude and gnss/odom not subscribed) [-]',
        read_only=_RO,
        constraints='one of: model, cull, threshold',
    ),
    ParamSpec(
        'albedo_map_file',
        '',
        'TOMS-format mean reflectivity map (288 x 180, percent) the albedo '
        'prediction integrates; empty = the TOMS-EP map shipped with the package, zonal = the '
        'built-in zonal model [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'albedo_cull_ratio',
        0.03,
        'albedo_mode cull: a cell whose predicted albedo irradiance exceeds '
        'this fraction of the normal-incidence solar irradiance sees the sunlit Earth [-]',
        (0.0, 1.0),
        _RO,
    ),
    ParamSpec(
        'albedo_fit_scale',
        True,
        'albedo_mode model: the ML fit also estimates a scale on the predicted albedo '
        'currents (prior around 1 of 1-sigma albedo_scale_sigma; the map is a climatological '
        'mean, the day differs); false = the prediction taken as it is [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'albedo_scale_sigma',
        ALBEDO_SCALE_SIGMA,
        'prior 1-sigma of the fitted albedo scale (default: the TOMS std/mean ratio, '
        'area-weighted) [-]',
        (0.01, 10.0),
        _RO,
    ),
    ParamSpec(
        'albedo_update_period_s',
        1.0,
        'the albedo prediction is made when an attitude or a fix arrives, at most once per '
        'this period of stamps, and cached for the frames [s]',
        (0.0, 60.0),
        _RO,
    ),
    ParamSpec(
        'attitude_timeout_s',
        2.0,
        'attitude older than this (frame stamp minus attitude stamp) is stale: '
        'threshold mode [s]',
        (0.0, 3600.0),
        _RO,
    ),
    ParamSpec(
        'position_timeout_s',
        30.0,
        'gnss/odom fix older than this is stale (a fresher one is '
        'extrapolated linearly to the frame stamp) [s]',
        (0.0, 3600.0),
        _RO,
    ),
    ParamSpec(
        'inertial_frame_id',
        'eci',
        'header.frame_id of attitude, and an accepted frame of gnss/odom '
        '(inertial, GCRS axes) [-]',
        read_only=_RO,
        constraints='non-empty',
    ),
    ParamSpec(
        'ecef_frame_id',
        'ecef',
        'the other accepted frame of gnss/odom (ITRS), converted; empty = ' 'not accepted [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'gnss_frame_id',
        'qsat_gnss',
        'child_frame_id of gnss/odom [-]',
        read_only=_RO,
        constraints='non-empty',
    ),
    ParamSpec(
        'disabled_cells',
        Parameter.Type.INTEGER_ARRAY,
        'cells excluded from every estimate, 0-based channel numbers; [] = none [-]',
        read_only=_RO,
        constraints='each in 0..15, no repeats',
    ),
    ParamSpec(
        'averaging_window',
        1,
        'moving average over this many consecutive frames, 1 = off [frames]',
        (1, 1000),
        _RO,
    ),
    ParamSpec(
        'voltage_noise_v',
        0.005,
        '1-sigma voltage error of one frame (Table 2), ML noise model '
        'and reported uncertainty [V]',
        (1e-6, 1.0),
        _RO,
    ),
    ParamSpec(
        'estimate_irradiance',
        True,
        'ML: estimate a common irradiance scale jointly [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'model_error_a',
        0.003,
        'ML residual test: 1-sigma per-cell model error besides noise '
        '(Table 2 calibration errors) [A]',
        (0.0, 1.0),
        _RO,
    ),
    ParamSpec('ml_iterations', 6, 'ML: Gauss-Newton iterations [-]', (1, 50), _RO),
    ParamSpec(
        'max_excluded_cells',
        6,
        'ML: cells the residual test may exclude before the frame is '
        'reported inconsistent [cells]',
        (0, 13),
        _RO,
    ),
    ParamSpec(
        'min_conditioning',
        0.02,
        "smallest lambda_min/lambda_max of the used normals' scatter "
        'matrix; rejects coplanar or clustered cell sets [-]',
        (0.0, 0.99),
        _RO,
    ),
    ParamSpec(
        'min_voltage_v',
        -0.02,
        'readings below this are not noise around 0 V: cell masked [V]',
        (-10.0, 0.0),
        _RO,
    ),
    ParamSpec(
        'max_voltage_v',
        0.5,
        'readings above this are saturated or corrupt ADC words: cell '
        'masked (constant-current region ends at 0.45 V, Fig. 4) [V]',
        (1e-3, 100.0),
        _RO,
    ),
    ParamSpec(
        'min_temp_c',
        -80.0,
        'thermistor readings below this are impossible: cell masked [degC]',
        (-273.15, 500.0),
        _RO,
    ),
    ParamSpec(
        'max_temp_c',
        125.0,
        'thermistor readings above this are impossible: cell masked [degC]',
        (-273.15, 500.0),
        _RO,
    ),
    ParamSpec(
        'max_future_s',
        5.0,
        'frames stamped further ahead of the node clock (wall time, or /clock with '
        'use_sim_time) are dropped as future_stamp [s]',
        (0.0, 1e6),
        _RO,
    ),
    ParamSpec(
        'frame_id',
        'qsat_body',
        'header.frame_id of ipss/sun_vector and ipss/sun_quality [-]',
        read_only=_RO,
        constraints='non-empty',
    ),
    ParamSpec(
        'hardware_id',
        'ipss',
        'hardware_id of the /diagnostics status: the IPSS unit read [-]',
        read_only=_RO,
        constraints='non-empty',
    ),
    ParamSpec(
        'diagnostics_period_s', 1.0, 'period of the /diagnostics status [s]', (0.05, 60.0), _RO
    ),
    ParamSpec(
        'fdi',
        True,
        'fault detection and isolation across frames: failed cells are excluded until they '
        'agree again (core/sun/health.py); false = the per-frame chi-square test alone [-]',
        read_only=_RO,
    ),
    ParamSpec(
        'fdi_gate_sigma',
        8.0,
        'a cell disagrees with the fit when its residual exceeds this many '
        'sqrt(sigma_I^2 + model_error_a^2) [-]',
        (1.0, 1000.0),
        _RO,
    ),
    ParamSpec(
        'fdi_fail_evidence',
        10.0,
        'net disagreeing frames (+1 each, -fdi_evidence_decay per agreeing '
        'frame) at which a cell is declared failed [frames]',
        (1.0, 100000.0),
        _RO,
    ),
    ParamSpec(
        'fdi_evidence_decay',
        0.5,
        'evidence removed by an agreeing frame [frames]',
        (0.0, 1000.0),
        _RO,
    ),
    ParamSpec(
        'fdi_max_evidence',
        30.0,
        'cap of the evidence, >= fdi_fail_evidence [frames]',
        (1.0, 100000.0),
        _RO,
    ),
    ParamSpec(
        'fdi_recover_frames',
        100,
        'consecutive agreeing frames before a failed cell is used again ' '[frames]',
        (1, 10000000),
        _RO,
    ),
    ParamSpec(
        'fdi_recover_sun_motion_deg',
        20.0,
        'the fitted sun must also move this far during those frames, '
        'so a constant reading cannot recover [deg]',
        (0.0, 180.0),
        _RO,
    ),
    ParamSpec('fdi_max_failed', 6, 'most cells excluded at once [cells]', (0, 13), _RO),
    ParamSpec(
        'fdi_search_depth',
        2,
        'cells left out on top of the failed ones to find a consistent reference fit '
        'when a frame is inconsistent (0, 1 or 2; the fit found is never published) [cells]',
        (0, 2),
        _RO,
    ),
    ParamSpec(
        'fdi_impossible_current_ratio',
        1.5,
        'a current above this times I_max(T) disagrees in any frame ' '[-]',
        (1.0001, 1000.0),
        _RO,
    ),
    ParamSpec(
        'fdi_track_confirm_frames',
        10,
        'sun track: consecutive published fits on the track before it tests the frames '
        '(0 = no track) [frames]',
        (0, 1000000),
        _RO,
    ),
    ParamSpec(
        'fdi_track_rate_deg_s',
        0.1,
        'sun track: 1-sigma of the body-frame sun rate before the track has measured it '
        '(Earth pointing: at most the orbit rate, 0.065) [deg/s]',
        (1e-6, 180.0),
        _RO,
    ),
    ParamSpec(
        'fdi_track_accel_deg_s2',
        0.001,
        'sun track: white angular acceleration of the body-frame sun direction the track '
        'allows at least, 1-sigma density [deg/s^2/sqrt(Hz)]',
        (1e-9, 100.0),
        _RO,
    ),
    ParamSpec(
        'fdi_track_adapt_gain',
        0.1,
        'sun track: weight of the innovation of a frame without fault in the fading mean that '
        'adapts the process noise to the body rates (0 = fixed fdi_track_accel_deg_s2) [-]',
        (0.0, 0.999),
        _RO,
    ),
    ParamSpec(
        'fdi_track_accel_max_deg_s2',
        1.0,
        'sun track: the largest angular acceleration density the adaptation reaches '
        '[deg/s^2/sqrt(Hz)]',
        (1e-9, 1000.0),
        _RO,
    ),
    ParamSpec(
        'fdi_albedo_tolerance_ratio',
        0.2,
        'under a confirmed sun track, a frame without albedo prediction: a reading may exceed '
        'the fit by this x I_max(T) beyond the gate before it disagrees (albedo only adds '
        'current) [-]',
        (0.0, 1.5),
        _RO,
    ),
    ParamSpec(
        'fdi_track_gate_sigma',
        3.0,
        'sun track: a fit farther from the predicted direction than this many '
        'sqrt(track variance + fit sigma^2) is not published [-]',
        (0.5, 1000.0),
        _RO,
    ),
    ParamSpec(
        'fdi_track_reacquire_frames',
        10,
        'sun track: off-track frames, every cell agreeing with the fit while most cells '
        'departed from the track, before the track restarts there [frames]',
        (1, 10000000),
        _RO,
    ),
    ParamSpec(
        'fdi_track_max_gap_s',
        60.0,
        'sun track: dropped after this long without a fit on it (or a stamp going back) ' '[s]',
        (0.001, 1e6),
        _RO,
    ),
    ParamSpec(
        'fdi_max_rate_deg_s',
        10.0,
        'a cell whose reading steps by more than a body rate this fast explains is blamed '
        'even when most cells departed from the track [deg/s]',
        (1e-3, 1e4),
        _RO,
    ),
)


@dataclass(frozen=True)
class DriverConfig:
    """Everything the driver needs, built and validated once from the parameters."""

    estimator: EstimatorConfig
    limits: FrameLimits
    disabled_cells: tuple[int, ...]
    culled_cells: tuple[int, ...]  # albedo culling around nadir_b
    averaging_window: int
    max_future_ns: int  # frames stamped further ahead of the node clock are dropped
    frame_id: str
    hardware_id: str
    diagnostics_period_s: float
    enabled_min_cells: (
        int  # min cells within max_incidence_deg over all directions, enabled cells only
    )
    albedo_mode: str  # 'model', 'cull' or 'threshold' (with fresh attitude and position)
    albedo_map_file: str
    albedo_cull_ratio: float
    albedo_update_period_s: float
    attitude_timeout_s: float
    position_timeout_s: float
    frames: InputFrames  # frames of the attitude and gnss/odom inputs
    health: HealthConfig | None  # cell health across frames; None = off (parameter fdi)


def build_config(values: Mapping[str, Any]) -> DriverConfig:
    """
    Build the cell model, estimator settings and frame limits from parameter values.

    Cross-field checks: 48 normals (16 cells x 3), unit normals (:class:`CellParams`), every
    direction within ``max_incidence_deg`` of at least 3 cells (Fig. 14 coverage),
    disabled cells in 0..15 without repeats, ``averaging_window >= 1``, non-empty ``frame_id`` and
    ``hardware_id``.
    ``voltage_noise_v`` is the noise of one frame; the estimator is given that of the mean
    of ``averaging_window`` frames, ``voltage_noise_v / √averaging_window``.

    :param values: ``{name: value}`` for every row of :data:`PARAMETERS` (``None`` = not set).
    :raises ConfigError: naming the offending key.
    """
    cells = cells_from_values(values)
    max_incidence_deg = float(values['max_incidence_deg'])
    check_layout_covers(cells.normals_b, max_incidence_deg=max_incidence_deg)

    disabled = tuple(int(i) for i in (values['disabled_cells'] or ()))
    bad = [i for i in disabled if not 0 <= i < N_CELLS]
    if bad:
        raise ConfigError('disabled_cells', f'cell numbers must be in 0..{N_CELLS - 1}, got {bad}')
    if len(set(disabled)) != len(disabled):
        raise ConfigError('disabled_cells', f'repeated cell numbers in {list(disabled)}')
    enabled = np.ones(N_CELLS, dtype=bool)
    enabled[list(disabled)] = False
    nadir = np.asarray(values['nadir_b'], dtype=float)
    if nadir.shape != (3,) or not math.isclose(float(np.linalg.norm(nadir)), 1.0, abs_tol=1e-6):
        raise ConfigError('nadir_b', f'expected a unit 3-vector, got {nadir.tolist()}')
    cull_deg = float(values['albedo_cull_angle_deg'])
    culled = (
        cells.normals_b @ nadir > math.cos(math.radians(cull_deg))
        if cull_deg > 0.0
        else np.zeros(N_CELLS, dtype=bool)
    )
    if N_CELLS - int(np.sum(culled | ~enabled)) < 3:
        raise ConfigError(
            'albedo_cull_angle_deg',
            f'{cull_deg:g} deg around nadir_b leaves fewer than 3 usable cells',
        )

    window = int(values['averaging_window'])
    if window < 1:
        raise ConfigError('averaging_window', f'must be >= 1, got {window}')
    frame_id = str(values['frame_id'])
    if not frame_id.strip():
        raise ConfigError('frame_id', 'must not be empty')
    hardware_id = str(values['hardware_id'])
    if not hardware_id:
        raise ConfigError('hardware_id', 'must not be empty')
    albedo_mode = str(values['albedo_mode'])
    if albedo_mode not in ALBEDO_MODES:
        raise ConfigError('albedo_mode', f'must be one of {ALBEDO_MODES}, got {albedo_mode!r}')
    albedo_map_file = str(values['albedo_map_file'] or '')
    if albedo_map_file and albedo_map_file != ZONAL_MAP and not Path(albedo_map_file).is_file():
        raise ConfigError('albedo_map_file', f'{albedo_map_file!r} is not a file')
    try:
        frames = InputFrames(
            body_frame_id=frame_id,
            inertial_frame_id=str(values['inertial_frame_id']),
            ecef_frame_id=str(values['ecef_frame_id'] or ''),
            gnss_frame_id=str(values['gnss_frame_id']),
            magnetometer_frame_id='',
        )
    except (
        ConfigError
    ) as err:  # InputFrames names the body frame body_frame_id; here it is frame_id
        raise ConfigError('frame_id' if err.key == 'body_frame_id' else err.key, err.why) from None

    estimator = EstimatorConfig(
        cells=cells,
        method=str(values['method']),
        weighting=str(values['weighting']),
        max_incidence_rad=math.radians(max_incidence_deg),
        min_current_a=float(values['min_current_a']),
        enabled=enabled & ~culled,
        # the estimator sees the mean of `window` frames: its noise is σ_V / √window
        voltage_noise_v=float(values['voltage_noise_v']) / math.sqrt(window),
        min_conditioning=float(values['min_conditioning']),
        estimate_irradiance=bool(values['estimate_irradiance']),
        model_error_a=float(values['model_error_a']),
        max_excluded_cells=int(values['max_excluded_cells']),
        iterations=int(values['ml_iterations']),
        albedo_scale_sigma=(
            float(values['albedo_scale_sigma']) if values['albedo_fit_scale'] else 0.0
        ),
    )
    limits = FrameLimits(
        n_cells=N_CELLS,
        min_voltage_v=float(values['min_voltage_v']),
        max_voltage_v=float(values['max_voltage_v']),
        min_temp_c=float(values['min_temp_c']),
        max_temp_c=float(values['max_temp_c']),
    )
    # coverage of the cells that are not failed (culling removes only Earth-facing cells, which
    # the sun never reaches while the satellite is sunlit)
    health = (
        HealthConfig(
            gate_sigma=float(values['fdi_gate_sigma']),
            fail_evidence=float(values['fdi_fail_evidence']),
            evidence_decay=float(values['fdi_evidence_decay']),
            max_evidence=float(values['fdi_max_evidence']),
            recover_frames=int(values['fdi_recover_frames']),
            recover_sun_motion_rad=math.radians(float(values['fdi_recover_sun_motion_deg'])),
            max_failed=int(values['fdi_max_failed']),
            search_depth=int(values['fdi_search_depth']),
            impossible_current_ratio=float(values['fdi_impossible_current_ratio']),
            track_confirm_frames=int(values['fdi_track_confirm_frames']),
            track_rate_rad_s=math.radians(float(values['fdi_track_rate_deg_s'])),
            track_accel_rad_s2=math.radians(float(values['fdi_track_accel_deg_s2'])),
            track_gate_sigma=float(values['fdi_track_gate_sigma']),
            track_reacquire_frames=int(values['fdi_track_reacquire_frames']),
            track_max_gap_s=float(values['fdi_track_max_gap_s']),
            max_rate_rad_s=math.radians(float(values['fdi_max_rate_deg_s'])),
            track_adapt_gain=float(values['fdi_track_adapt_gain']),
            track_accel_max_rad_s2=math.radians(float(values['fdi_track_accel_max_deg_s2'])),
            albedo_tolerance_ratio=float(values['fdi_albedo_tolerance_ratio']),
        )
        if values['fdi']
        else None
    )
    enabled_min_cells = coverage(
        cells.normals_b[enabled], max_incidence_deg, n_directions=20_000
    ).min_cells
    return DriverConfig(
        estimator=estimator,
        limits=limits,
        disabled_cells=disabled,
        averaging_window=window,
        max_future_ns=int(float(values['max_future_s']) * 1e9),
        frame_id=frame_id,
        hardware_id=hardware_id,
        diagnostics_period_s=float(values['diagnostics_period_s']),
        enabled_min_cells=enabled_min_cells,
        culled_cells=tuple(int(i) for i in np.flatnonzero(culled)),
        albedo_mode=albedo_mode,
        albedo_map_file=albedo_map_file,
        albedo_cull_ratio=float(values['albedo_cull_ratio']),
        albedo_update_period_s=float(values['albedo_update_period_s']),
        attitude_timeout_s=float(values['attitude_timeout_s']),
        position_timeout_s=float(values['position_timeout_s']),
        frames=frames,
        health=health,
    )
