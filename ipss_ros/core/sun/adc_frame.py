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
Screening of raw IPSS ADC frames before estimation (numpy only).

A frame is one sample of the 16 sense voltages [V] and 16 thermistor temperatures
[°C]. Problems are split in two kinds:

* **frame errors** make the whole frame unusable (wrong array lengths, a missing
  temperature array, a stamp the :class:`~ipss_ros.core.stamps.StampGate` refuses: zero,
  negative, too far ahead of the clock, duplicate or out of order): :class:`InputError`
  with a reason from :data:`FRAME_REASONS`;
* **cell errors** make one channel unusable (NaN/Inf, a voltage more negative than
  noise allows, a voltage no cell can produce — saturated or corrupt ADC words —,
  a NaN or impossible temperature): the channel is masked out, counted under a
  reason from :data:`CELL_REASONS`, and the estimate goes on with the other cells.
"""

from __future__ import annotations

import array
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
import math

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.stamps import (  # noqa: F401  (StampGate: the frames' gate, re-exported)
    STAMP_REASONS,
    StampGate,
)
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

FRAME_REASONS = ('bad_voltage_length', 'bad_temperature_length') + STAMP_REASONS
CELL_OK = 0
CELL_REASONS = (
    'ok',
    'nonfinite_voltage',
    'negative_voltage',
    'voltage_out_of_range',
    'nonfinite_temperature',
    'temperature_out_of_range',
)


@dataclass(frozen=True)
class FrameLimits:
    """
    Physical limits of a raw reading.

    :param n_cells: number of channels.
    :param min_voltage_v: most negative voltage still taken as noise around 0 V.
    :param max_voltage_v: highest voltage a cell can produce across R_p; above the
        constant-current region (Fig. 4: ≈ 0.45 V) a reading is not a photocurrent.
    :param min_temp_c: lowest plausible thermistor reading [°C].
    :param max_temp_c: highest plausible thermistor reading [°C].
    """

    n_cells: int = 16
    min_voltage_v: float = -0.02
    max_voltage_v: float = 0.5
    min_temp_c: float = -80.0
    max_temp_c: float = 125.0

    def __post_init__(self) -> None:
        if self.n_cells < 3:
            raise ConfigError('n_cells', 'must be >= 3')
        if not self.min_voltage_v <= 0.0 < self.max_voltage_v:
            raise ConfigError(
                'max_voltage_v',
                f'need min_voltage_v <= 0 < max_voltage_v, got {self.min_voltage_v}, '
                f'{self.max_voltage_v}',
            )
        if not self.min_temp_c < self.max_temp_c:
            raise ConfigError('max_temp_c', 'must be above min_temp_c')


def check_lengths(
    limits: FrameLimits, voltage_v: ArrayLike, temp_c: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """
    Arrays of one frame as float vectors, or :class:`InputError` for wrong lengths.

    (see :func:`check_lengths_one`).
    """
    v, t = check_lengths_one(limits, voltage_v, temp_c)
    return np.array(v, dtype=float), np.array(t, dtype=float)


def check_lengths_one(
    limits: FrameLimits, voltage_v: ArrayLike, temp_c: ArrayLike
) -> tuple[list[float], list[float]]:
    """
    Arrays of one frame as lists of Python floats, or :class:`InputError` for wrong lengths.

    The per-sample path of the driver node (numpy's per-call overhead is far larger than
    the work on 16 values). The values are the doubles ``np.asarray(x, dtype=float)`` gives;
    an ``array.array`` of floats (what rclpy uses for ``float32[]`` / ``float64[]`` message
    fields) converts exactly without numpy.

    :param voltage_v: the sense voltages [V], any array-like (flattened).
    :param temp_c: the thermistor temperatures [°C], any array-like (flattened).
    :raises InputError: ``bad_voltage_length`` (checked first) or ``bad_temperature_length``.
    """
    v = _float_list(voltage_v)
    t = _float_list(temp_c)
    if len(v) != limits.n_cells:
        raise InputError(
            'bad_voltage_length', f'expected {limits.n_cells} cell voltages, got {len(v)}'
        )
    if len(t) != limits.n_cells:
        raise InputError(
            'bad_temperature_length', f'expected {limits.n_cells} cell temperatures, got {len(t)}'
        )
    return v, t


def _float_list(x: ArrayLike) -> list[float]:
    if isinstance(x, array.array) and x.typecode in 'fd':
        return x.tolist()
    return np.asarray(x, dtype=float).reshape(-1).tolist()


def screen_cells(limits: FrameLimits, voltage_v: ArrayLike, temp_c: ArrayLike) -> NDArray[np.int8]:
    """
    Per-channel codes into :data:`CELL_REASONS` (0 = usable), for one frame or ``(N, n)`` frames.

    Precedence when a channel has several problems: non-finite voltage, negative voltage,
    voltage out of range, non-finite temperature, temperature out of range. One frame is
    screened by :func:`screen_cells_one`.
    """
    v = np.asarray(voltage_v, dtype=float)
    t = np.asarray(temp_c, dtype=float)
    if v.ndim == 1 and t.shape == v.shape:
        return np.array(screen_cells_one(limits, v.tolist(), t.tolist()), dtype=np.int8)
    code = np.zeros(v.shape, dtype=np.int8)
    with np.errstate(invalid='ignore'):
        code[~((t >= limits.min_temp_c) & (t <= limits.max_temp_c))] = 5
        code[~np.isfinite(t)] = 4
        code[v > limits.max_voltage_v] = 3
        code[v < limits.min_voltage_v] = 2
        code[~np.isfinite(v)] = 1
    return code


def screen_cells_one(
    limits: FrameLimits, voltage_v: Sequence[float], temp_c: Sequence[float]
) -> list[int]:
    """
    :func:`screen_cells` for one frame of Python floats (the driver node's per-sample path).

    :param voltage_v: the sense voltages [V] (e.g. from :func:`check_lengths_one`).
    :param temp_c: the thermistor temperatures [°C], as many as ``voltage_v``.
    :returns: one code into :data:`CELL_REASONS` per channel, the same as :func:`screen_cells`.
    """
    isfinite = math.isfinite
    min_v, max_v = limits.min_voltage_v, limits.max_voltage_v
    min_t, max_t = limits.min_temp_c, limits.max_temp_c
    if (
        voltage_v
        and len(voltage_v) == len(temp_c)
        and isfinite(sum(voltage_v))
        and isfinite(sum(temp_c))
        and min_v <= min(voltage_v)
        and max(voltage_v) <= max_v
        and min_t <= min(temp_c)
        and max(temp_c) <= max_t
    ):
        # every reading finite (a NaN or an infinity makes the sum non-finite) and in range
        return [CELL_OK] * len(voltage_v)
    code = []
    for v, t in zip(voltage_v, temp_c, strict=True):
        if not isfinite(v):
            code.append(1)
        elif v < min_v:
            code.append(2)
        elif v > max_v:
            code.append(3)
        elif not isfinite(t):
            code.append(4)
        elif not min_t <= t <= max_t:
            code.append(5)
        else:
            code.append(CELL_OK)
    return code


class FrameAverager:
    """
    Moving average of the last ``window`` accepted frames (the paper averages 5 samples).

    A channel is usable in the average only if it was usable in every frame of the
    window (unusable entries are excluded from the mean, not zero-filled). The result
    belongs to the newest frame's stamp; the window lags by ``(window − 1) / 2`` samples.
    """

    def __init__(self, window: int) -> None:
        if window < 1:
            raise ConfigError('averaging_window', f'must be >= 1, got {window}')
        self.window = window
        self._frames: deque[tuple[FloatArray, FloatArray, NDArray[np.bool_]]] = deque(
            maxlen=window
        )

    def push(
        self, voltage_v: FloatArray, temp_c: FloatArray, usable: NDArray[np.bool_]
    ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Add a frame (copied); return the averaged (voltage, temperature, usable)."""
        self._frames.append(
            (
                np.array(voltage_v, dtype=float),
                np.array(temp_c, dtype=float),
                np.array(usable, dtype=bool),
            )
        )
        if self.window == 1:
            return voltage_v, temp_c, usable
        v = np.stack([f[0] for f in self._frames])
        t = np.stack([f[1] for f in self._frames])
        u = np.stack([f[2] for f in self._frames])
        return average_frames(v, t, u)

    def reset(self) -> None:
        """Forget the window (e.g. after a gap or a time jump)."""
        self._frames.clear()


def average_frames(
    voltage_v: FloatArray, temp_c: FloatArray, usable: NDArray[np.bool_]
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """
    Mean over axis 0 of a window of frames.

    A channel is usable only if usable in all of them.
    """
    ok = np.all(usable, axis=0)
    v = np.where(usable, voltage_v, 0.0).sum(axis=0) / voltage_v.shape[0]
    t = np.where(usable, temp_c, 0.0).sum(axis=0) / temp_c.shape[0]
    return np.where(ok, v, np.nan), np.where(ok, t, np.nan), ok


def moving_average_batch(
    voltage_v: FloatArray, temp_c: FloatArray, usable: NDArray[np.bool_], window: int
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Return the trailing moving average of ``(N, n)`` frames, as :class:`FrameAverager` does."""
    if window == 1:
        return voltage_v, temp_c, usable
    out_v = np.empty_like(voltage_v)
    out_t = np.empty_like(temp_c)
    out_u = np.empty_like(usable)
    for i in range(voltage_v.shape[0]):
        lo = max(0, i - window + 1)
        out_v[i], out_t[i], out_u[i] = average_frames(
            voltage_v[lo: i + 1], temp_c[lo: i + 1], usable[lo: i + 1]
        )
    return out_v, out_t, out_u
