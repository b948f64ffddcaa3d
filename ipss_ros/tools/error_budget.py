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
The paper's error budget (Table 2) row by row, and its Figs. 6–8 as sweeps, for eq10, eq8 and ml.

Usage::

    python -m ipss_ros.tools.error_budget [--out DIR] [--units 100] [--directions 200] [--workers N
    | --scheduler tcp://HOST:PORT]

What is simulated (Section 3.1 of the paper, one error source at a time, then all together):

* **Truth**: ``--units`` simulated IPSS units, each seen from ``--directions`` sun directions
  uniform on the sphere (no albedo, the calibration irradiance unless the seasonal row says
  otherwise); per-cell temperatures uniform in −25…60 °C, independently per cell and sample (the
  on-orbit range of Fig. 18 widened to the ground test's, as ``bench_sun_accuracy``); currents from
  the shared cell model (eq. 6, :mod:`ipss_ros.core.sun.cell_model`) of the unit's *true* cells,
  read through its true R_p.
* **Error sources** (Table 2 magnitudes = the ``bound``): a hardware error (installation,
  R_p, K, I_max,T0) is drawn once per unit and cell, a sampling error (voltage, temperature)
  per sample and cell, the seasonal irradiance per sample. Each under the distribution
  assumptions the paper leaves open (:data:`ASSUMPTIONS`):

  - ``uniform``: uniform within ±bound (installation: tilt angle uniform in [0, bound]);
  - ``gauss``: Gaussian with σ = bound (installation: a 2-D Gaussian tilt, σ = bound per axis);
  - ``fixed`` (installation only): every normal tilted by exactly the bound about a random axis
    perpendicular to it (what ``truth_sim``'s :func:`~ipss_ros.core.sim.ipss_sensor.realise_cells`
    does).

* **Estimators**: ``ipss_driver``'s configuration from ``config/qsat.yaml`` (nominal cells, θ_d =
  75°, binary weights, ``min_current_a``), method eq10, eq8 or ml, through the public
  :func:`~ipss_ros.core.sun.estimator.estimate_batch`; albedo culling off (there is no nadir in
  a sensor-level analysis; every direction of the sphere is used). The ML noise model is the
  driver's 5 mV, or the row's voltage σ when that is the source.
* **Figure of merit**: the mean angular error over the valid estimates (the paper's "average
  sun vector inversion accuracy"), with RMS, p95 and the share of valid estimates. The ``none``
  row is each method's floor without any error (eq10 ignores the Kelly deviation, so its floor
  is not zero).

Tasks (one per row, assumption and magnitude) run on Dask (:mod:`ipss_ros.tools.dask_pool`);
each draws from ``SeedSequence([seed, crc32(task name)])`` and all methods see the same samples,
so the output does not depend on where or in which order the tasks ran.

Outputs in ``--out``: ``budget.md`` (the table beside the paper's values, with an explanation for
every row no method/assumption reproduces within ±25 %), ``budget.csv`` (every row, assumption and
method), ``fig6_voltage.{csv,png}``, ``fig7_installation.{csv,png}``, ``fig8_current.{csv,png}``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import csv
import dataclasses
from dataclasses import dataclass
import functools
import math
import os
from pathlib import Path
import sys
from typing import Any
import zlib

from ipss_ros.core.errors import ConfigError
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

METHODS = ('eq10', 'eq8', 'ml')
#: Cell models of truth and estimator: ours (eq. 4 with the fitted Kelly slope) and a plain cosine
#: law.
MODELS = {
    'kelly': (
        'eq. 4 with the Kelly slope a of config/qsat.yaml (0.014 A/rad beyond 55 deg), '
        'truth and estimators'
    ),
    'cosine': (
        'a plain cosine law (a = 0) in the truth and the estimators '
        '(eq10 = eq8 then, and eq10 has no model error)'
    ),
}
#: A method/model whose floor (no error at all) is above this is not a candidate for "reproduced":
#: its figure would be its own model error, not the source's [deg].
FLOOR_LIMIT_DEG = 0.05
ASSUMPTIONS = {
    'uniform': 'uniform within +-bound (installation: tilt uniform in [0, bound])',
    'gauss': 'Gaussian, sigma = bound (installation: 2-D Gaussian tilt, sigma = bound per axis)',
    'fixed': "every cell tilted by exactly the bound, random axis (truth_sim's model)",
}
#: Per-cell temperature range of the truth [°C].
TEMP_RANGE_C = (-25.0, 60.0)
#: Relative tolerance of "reproduced" (the issue: ±25 %).
TOLERANCE = 0.25


@dataclass(frozen=True)
class Source:
    """One Table-2 row: ``bound`` in the unit of :attr:`unit` (SI)."""

    key: str
    label: str
    bound: float
    unit: str
    paper_deg: float | None  #: the paper's introduced error [deg] (None: not quantified)
    paper_note: str
    assumptions: tuple[str, ...] = ('uniform', 'gauss')
    display_scale: float = 1.0  #: bound × this = the value in :attr:`display_unit`
    display_unit: str = ''


SOURCES = (
    Source(
        'voltage',
        'voltage sampling error',
        0.005,
        'V',
        1.04,
        '1.04 deg (Fig. 6)',
        display_scale=1e3,
        display_unit='mV',
    ),
    Source(
        'temperature',
        'temperature sampling error',
        3.0,
        'degC',
        0.64,
        '< 0.64 deg',
        display_unit='degC',
    ),
    Source(
        'installation',
        'installation error of the normals',
        math.radians(0.5),
        'rad',
        0.16,
        '0.16 deg (Fig. 7)',
        ('fixed', 'uniform', 'gauss'),
        display_scale=180 / math.pi,
        display_unit='deg',
    ),
    Source(
        'sense_resistance',
        'R_p error',
        0.005,
        'relative',
        0.14,
        'up to 0.14 deg',
        display_scale=100,
        display_unit='%',
    ),
    Source(
        'temp_coeff',
        'K error',
        0.10,
        'relative',
        0.50,
        '< 0.50 deg',
        display_scale=100,
        display_unit='%',
    ),
    Source(
        'i_max',
        'I_max,T0 error',
        0.002,
        'A',
        0.48,
        '0.48 deg (Table 2; 0.52 deg in the text, Fig. 8)',
        display_scale=1e3,
        display_unit='mA',
    ),
    Source(
        'seasonal',
        'seasonal irradiance variation',
        0.034,
        'relative',
        None,
        'negligible',
        display_scale=100,
        display_unit='%',
    ),
)
SOURCE_BY_KEY = {s.key: s for s in SOURCES}
#: The rows "all together" combines (the quantified Table-2 rows; albedo is the campaign's
#: business).
TOGETHER = ('voltage', 'temperature', 'installation', 'sense_resistance', 'temp_coeff', 'i_max')

#: Sweeps: figure, source, magnitudes (SI), the paper's points (magnitude SI, deg).
SWEEPS = {
    'fig6_voltage': ('voltage', tuple(np.arange(0, 11) * 1e-3), ((0.005, 1.04),)),
    'fig7_installation': (
        'installation',
        tuple(np.radians(np.arange(0, 11) * 0.1)),
        ((math.radians(0.5), 0.16),),
    ),
    'fig8_current': ('i_max', tuple(np.arange(0, 9) * 0.5e-3), ((0.002, 0.52), (0.004, 1.07))),
}

# --- truth and one task --------------------------------------------------------------------------


@functools.lru_cache(maxsize=4)
def _estimator(params_file: str, model: str) -> Any:
    """
    ``ipss_driver``'s estimator configuration with albedo culling off (module docstring).

    For ``model='cosine'`` the Kelly slope is 0 (in the truth and in the estimator: a plain cosine
    law).
    """
    from ipss_ros.params.driver import build_config
    from ipss_ros.params.files import DEFAULT_PARAMS, node_values

    if model not in MODELS:
        raise ConfigError('model', f'must be one of {tuple(MODELS)}, got {model!r}')
    values = {
        **node_values(params_file or DEFAULT_PARAMS, 'ipss_driver'),
        'albedo_cull_angle_deg': 0.0,
    }
    if model == 'cosine':
        values['kelly_a_a_per_rad'] = 0.0
    return build_config(values).estimator


def draw_error(
    rng: np.random.Generator, assumption: str, bound: float, shape: tuple[int, ...]
) -> FloatArray:
    """
    Signed errors of magnitude ``bound`` under ``assumption``.

    (``uniform`` ±bound or ``gauss`` σ = bound).
    """
    if assumption == 'uniform':
        return rng.uniform(-bound, bound, size=shape)
    if assumption == 'gauss':
        return rng.normal(0.0, bound, size=shape) if bound > 0.0 else np.zeros(shape)
    raise ConfigError(
        'assumption', f'{assumption!r} is not a distribution of a signed error (uniform, gauss)'
    )


def tilt_angles_rad(
    rng: np.random.Generator, assumption: str, bound_rad: float, shape: tuple[int, ...]
) -> FloatArray:
    """
    Installation tilt angles [rad]: ``fixed`` = bound, ``uniform`` in [0, bound], ``gauss``.

    The magnitude of a 2-D Gaussian with σ = bound per tangent axis (Rayleigh).
    """
    if assumption == 'fixed':
        return np.full(shape, bound_rad)
    if assumption == 'uniform':
        return rng.uniform(0.0, bound_rad, size=shape)
    if assumption == 'gauss':
        return bound_rad * np.sqrt(-2.0 * np.log1p(-rng.uniform(size=shape)))
    raise ConfigError('assumption', f'unknown installation assumption {assumption!r}')


def tilted_normals(
    normals_b: FloatArray, angle_rad: FloatArray, rng: np.random.Generator
) -> FloatArray:
    """Each normal turned by its angle about a random axis perpendicular to it."""
    from ipss_ros.core.frames import normalize

    axis = normalize(np.cross(normals_b, rng.normal(size=normals_b.shape)))
    a = np.asarray(angle_rad, dtype=float)[:, None]
    return normals_b * np.cos(a) + np.cross(axis, normals_b) * np.sin(a)


@dataclass(frozen=True)
class Task:
    """One row of the budget: ``errors`` maps source key → (assumption, magnitude SI)."""

    name: str
    errors: tuple[tuple[str, str, float], ...]
    units: int
    directions: int
    seed: int
    model: str = 'kelly'
    params_file: str = ''


def simulate(task: Task) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """
    Simulate the measurements of ``task``.

    Returns (true sun vectors, measured voltages, measured temperatures, ML voltage noise model).
    """
    from ipss_ros.core.sun.cell_model import CellParams, photocurrent_a

    est = _estimator(task.params_file, task.model)
    nominal = est.cells
    n = nominal.n_cells
    rng = np.random.default_rng(
        np.random.SeedSequence([task.seed, zlib.crc32(task.name.encode())])
    )
    err = {key: (assumption, magnitude) for key, assumption, magnitude in task.errors}
    u, d = task.units, task.directions
    sun = rng.normal(size=(u * d, 3))
    sun /= np.linalg.norm(sun, axis=1, keepdims=True)
    temp = rng.uniform(*TEMP_RANGE_C, size=(u * d, n))
    irradiance = np.ones((u * d, 1))
    if 'seasonal' in err:
        irradiance += draw_error(rng, *err['seasonal'], (u * d, 1))
    voltage = np.empty((u * d, n))
    for k in range(u):  # hardware errors: once per unit and cell
        normals = nominal.normals_b
        if 'installation' in err:
            normals = tilted_normals(
                normals, tilt_angles_rad(rng, *err['installation'], (n,)), rng
            )
        r_p = nominal.sense_resistance_ohm * (
            1.0
            + (
                draw_error(rng, *err['sense_resistance'], (n,))
                if 'sense_resistance' in err
                else 0.0
            )
        )
        k_c = nominal.temp_coeff_a_per_c * (
            1.0 + (draw_error(rng, *err['temp_coeff'], (n,)) if 'temp_coeff' in err else 0.0)
        )
        i_max = nominal.i_max_t0_a + (
            draw_error(rng, *err['i_max'], (n,)) if 'i_max' in err else 0.0
        )
        true = CellParams.create(
            normals_b=normals,
            i_max_t0_a=i_max,
            temp_coeff_a_per_c=k_c,
            t0_c=nominal.t0_c,
            kelly_a_a_per_rad=nominal.kelly_a_a_per_rad,
            kelly_threshold_rad=nominal.kelly_threshold_rad,
            sense_resistance_ohm=r_p,
        )
        rows = slice(k * d, (k + 1) * d)
        current = photocurrent_a(
            true,
            cos_incidence=sun[rows] @ true.normals_b.T,
            temp_c=temp[rows],
            irradiance_ratio=irradiance[rows],
        )
        voltage[rows] = current * true.sense_resistance_ohm
    noise_model = est.voltage_noise_v
    if 'voltage' in err:
        assumption, bound = err['voltage']
        voltage += draw_error(rng, assumption, bound, voltage.shape)
        if bound > 0.0:  # the ML is told the noise it gets (1σ of the uniform: bound/√3)
            noise_model = bound if assumption == 'gauss' else bound / math.sqrt(3.0)
    temp_meas = temp + (
        draw_error(rng, *err['temperature'], temp.shape) if 'temperature' in err else 0.0
    )
    return sun, voltage, temp_meas, noise_model


def run_task(task: Task) -> dict[str, dict[str, float]]:
    """
    Per method: ``mean_deg``, ``rms_deg``, ``p95_deg``, ``valid``.

    (share) over the task's samples.
    """
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    from ipss_ros.core.frames import angle_between_rad
    from ipss_ros.core.sun.estimator import estimate_batch

    sun, voltage, temp_meas, noise_model = simulate(task)
    base = _estimator(task.params_file, task.model)
    out: dict[str, dict[str, float]] = {}
    for method in METHODS:
        cfg = dataclasses.replace(base, method=method, voltage_noise_v=noise_model)
        res = estimate_batch(cfg, voltage_v=voltage, temp_c=temp_meas, workers=1)
        e = np.degrees(angle_between_rad(res.sun_b[res.valid], sun[res.valid]))
        out[method] = {
            'mean_deg': float(np.mean(e)) if e.size else math.nan,
            'rms_deg': float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
            'p95_deg': float(np.percentile(e, 95)) if e.size else math.nan,
            'valid': float(np.mean(res.valid)),
        }
    return out


# --- the budget ----------------------------------------------------------------------------------


def budget_tasks(*, units: int, directions: int, seed: int, params_file: str = '') -> list[Task]:
    """
    Return the Table-2 rows.

    (each source alone under each assumption, all together, the floor) and the sweeps.
    """
    tasks = []
    for model in MODELS:
        kw = {
            'units': units,
            'directions': directions,
            'seed': seed,
            'model': model,
            'params_file': params_file,
        }
        tasks.append(Task(f'table/{model}/none', (), **kw))
        for s in SOURCES:
            for a in s.assumptions:
                tasks.append(Task(f'table/{model}/{s.key}/{a}', ((s.key, a, s.bound),), **kw))
        for a in ('uniform', 'gauss'):
            tasks.append(
                Task(
                    f'table/{model}/all/{a}',
                    tuple((k, a, SOURCE_BY_KEY[k].bound) for k in TOGETHER),
                    **kw,
                )
            )
        for fig, (key, mags, _) in SWEEPS.items():
            for a in SOURCE_BY_KEY[key].assumptions:
                for m in mags:
                    tasks.append(Task(f'{fig}/{model}/{a}/{m:.6g}', ((key, a, float(m)),), **kw))
    return tasks


Results = dict[str, dict[str, dict[str, float]]]


def candidates(results: Results, key: str) -> list[tuple[str, str, str, float]]:
    """Return (model, method, assumption, mean) of a row whose method has no floor there."""
    out = []
    for model in MODELS:
        floor = results[f'table/{model}/none']
        for m in METHODS:
            if not floor[m]['mean_deg'] < FLOOR_LIMIT_DEG:
                continue
            for a in SOURCE_BY_KEY[key].assumptions:
                out.append((model, m, a, results[f'table/{model}/{key}/{a}'][m]['mean_deg']))
    return out


def closest(results: Results, key: str, paper: float) -> tuple[str, str, str, float]:
    """Return the candidate (:func:`candidates`) closest to the paper's figure in ratio."""
    return min(
        candidates(results, key),
        key=lambda c: abs(math.log(c[3] / paper)) if c[3] > 0 else math.inf,
    )


def explain(results: Results, s: Source) -> str:
    """One line: why no method/model/assumption gives the paper's figure within the tolerance."""
    vals = [c[3] for c in candidates(results, s.key)]
    lo, hi = min(vals), max(vals)
    span = f'ours {lo:.2f}-{hi:.2f} deg over the zero-floor methods and assumptions'
    if s.key == 'voltage':
        eq10 = results['table/kelly/voltage/gauss']['eq10']['mean_deg']
        return (
            f'{span}; eq10 on the Kelly cells, which carries its own '
            f"{results['table/kelly/none']['eq10']['mean_deg']:.2f} deg "
            f"model error, gives {eq10:.2f} deg: the paper's Fig. 6 figure includes the "
            'cosine-law model error of eq. 10'
        )
    if s.key == 'temperature':
        t_row = results['table/kelly/temperature/gauss']['eq8']['mean_deg']
        i_row = results['table/kelly/i_max/gauss']['eq8']['mean_deg']
        return (
            f"{span}; the paper's '< 0.64' is a bound: a 3 degC thermistor error moves I_max(T) "
            'by K * 3 degC = 1.6 mA, '
            f"less than the 2 mA I_max row's spread (eq8 gauss: {t_row:.2f} vs {i_row:.2f} deg), "
            'and we stay below the bound'
        )
    if s.key == 'installation':
        return (
            f'{span}; 0.16 deg needs tilts well below the 0.5 deg bound (uniform in [0, 0.5 deg] '
            'comes closest); '
            'a tilt of exactly 0.5 deg gives '
            f"{results['table/kelly/installation/fixed']['ml']['mean_deg']:.2f} deg (ml)"
        )
    if s.key == 'temp_coeff':
        return (
            f"{span}; the paper's '< 0.50' is a bound and the K error acts only through |T - T0| "
            f'(mean 21 degC for cells uniform in -25...60 degC): it stays below the bound'
        )
    if s.key == 'sense_resistance':
        return (
            f"{span}; 'up to 0.14' reads as a maximum, the figures here are means (p95 in "
            'budget.csv)'
        )
    if s.key == 'i_max':
        return (
            f"{span}; a per-cell I_max,T0 spread is a per-cell gain error; the paper's figure "
            'needs a Gaussian sigma of about the bound'
        )
    return span


def _cell(results: Results, name: str, method: str) -> str:
    return ' / '.join(
        f"{results[name.format(model=model)][method]['mean_deg']:.3f}" for model in MODELS
    )


def write_outputs(results: Results, out: Path, *, units: int, directions: int, seed: int) -> Path:
    """``budget.md``, ``budget.csv`` and the sweep CSV/PNG files; returns the Markdown path."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    with open(out / 'budget.csv', 'w', newline='', encoding='utf-8') as f:
        w = csv.writer(f)
        w.writerow(
            [
                'row',
                'model',
                'assumption',
                'magnitude',
                'unit',
                'method',
                'mean_deg',
                'rms_deg',
                'p95_deg',
                'valid',
                'paper_deg',
            ]
        )
        rows = [('none', '-', 0.0, '-', None)] + [
            (s.key, a, s.bound, s.unit, s.paper_deg) for s in SOURCES for a in s.assumptions
        ]
        rows += [('all', a, math.nan, 'Table-2 bounds', None) for a in ('uniform', 'gauss')]
        for model in MODELS:
            for key, a, mag, unit, paper in rows:
                name = f'table/{model}/none' if key == 'none' else f'table/{model}/{key}/{a}'
                for m in METHODS:
                    r = results[name][m]
                    w.writerow(
                        [
                            key,
                            model,
                            a,
                            f'{mag:.6g}',
                            unit,
                            m,
                            f"{r['mean_deg']:.5f}",
                            f"{r['rms_deg']:.5f}",
                            f"{r['p95_deg']:.5f}",
                            f"{r['valid']:.5f}",
                            '' if paper is None else paper,
                        ]
                    )

    floors = {model: results[f'table/{model}/none'] for model in MODELS}
    head = (
        '| row | bound | paper | '
        + ' | '.join(f'{m} {a}' for m in METHODS for a in ('uniform', 'gauss'))
        + ' | closest (ratio) | verdict |'
    )
    lines = [
        '# Table 2 of the paper, row by row',
        '',
        f'Mean angular error [deg] over the valid estimates of {units} simulated units x '
        f'{directions} sun directions '
        '(uniform on the sphere, no albedo), per-cell temperatures uniform in '
        f'{TEMP_RANGE_C[0]:g}...{TEMP_RANGE_C[1]:g} degC; '
        f'seed {seed}. Each error source alone at its Table-2 bound, then the six quantified '
        'sources together. Assumptions:',
        '',
        f"* distribution **uniform**: {ASSUMPTIONS['uniform']}; **gauss**: "
        f"{ASSUMPTIONS['gauss']}; installation also "
        f"**fixed**: {ASSUMPTIONS['fixed']};",
        '* cell model, each cell of the table as **kelly / cosine**: '
        + '; '.join(f'**{k}**: {v}' for k, v in MODELS.items())
        + ';',
        '* hardware errors (installation, R_p, K, I_max) drawn once per unit and cell, sampling '
        'errors (voltage, temperature) '
        "per sample and cell; estimators in ipss_driver's configuration (theta_d 75 deg, binary "
        'weights, min_current 12.5 mA), '
        'albedo culling off.',
        '',
        'Floors without any error (kelly / cosine): '
        + ', '.join(
            f"{m} {floors['kelly'][m]['mean_deg']:.3f} / {floors['cosine'][m]['mean_deg']:.3f} deg"
            for m in METHODS
        )
        + f'. A method whose floor exceeds {FLOOR_LIMIT_DEG} deg (eq10 on the Kelly cells: '
        'its cosine law is a model error) is '
        "not a candidate for 'closest': its figure is mostly its own model error. 'reproduced' "
        '= the closest candidate within '
        f'+-{100 * TOLERANCE:.0f} % of the paper.',
        '',
        head,
        '|---|---|---|' + '---|' * (2 * len(METHODS)) + '---|---|',
    ]
    for s in SOURCES:
        cells = [
            _cell(results, f'table/{{model}}/{s.key}/{a}', m)
            for m in METHODS
            for a in ('uniform', 'gauss')
        ]
        bound = f'{s.bound * s.display_scale:g} {s.display_unit}'
        if s.paper_deg is None:
            best = max(
                results[f'table/{model}/{s.key}/{a}'][m]['mean_deg'] - floors[model][m]['mean_deg']
                for model in MODELS
                for a in s.assumptions
                for m in METHODS
            )
            closest_txt, verdict = (
                '-',
                f'consistent: the largest increase over a floor is {best:.3f} deg',
            )
        else:
            model, m, a, v = closest(results, s.key, s.paper_deg)
            ratio = v / s.paper_deg
            closest_txt = f'{m} {a} {model}: {v:.3f} ({ratio:.2f}x)'
            verdict = (
                'reproduced'
                if abs(ratio - 1.0) <= TOLERANCE
                else 'NOT reproduced: ' + explain(results, s)
            )
        if s.key == 'installation':
            verdict += '; fixed tilt: ' + ', '.join(
                f"{m} {_cell(results, 'table/{model}/installation/fixed', m)}" for m in METHODS
            )
        lines.append(
            f'| {s.label} | {bound} | {s.paper_note} | '
            + ' | '.join(cells)
            + f' | {closest_txt} | {verdict} |'
        )
    cells = [
        _cell(results, f'table/{{model}}/all/{a}', m)
        for m in METHODS
        for a in ('uniform', 'gauss')
    ]
    lines.append(
        '| all six together | Table-2 bounds | - | '
        + ' | '.join(cells)
        + ' | - | the paper gives no combined figure |'
    )
    invalid = [
        (name, m, r['valid'])
        for name, res in results.items()
        for m, r in res.items()
        if r['valid'] < 1.0
    ]
    worst = min(invalid, key=lambda x: x[2]) if invalid else None
    lines += [
        '',
        'Valid estimates: '
        + (
            '100 % in every row.'
            if worst is None
            else f'{len(invalid)} task/method pairs below 100 %, lowest {100 * worst[2]:.2f} % '
            f'({worst[0]}, {worst[1]}); '
            'see budget.csv / the sweep CSVs (column valid).'
        ),
        '',
    ]
    lines += [
        '## Figs. 6-8 as sweeps',
        '',
        'Each PNG: mean error vs magnitude, per method (colour), assumption (line style) and '
        "cell model (kelly: circles, cosine: crosses); the paper's points as stars.",
        '',
    ]
    for fig, (key, mags, paper_pts) in SWEEPS.items():
        s = SOURCE_BY_KEY[key]
        with open(out / f'{fig}.csv', 'w', newline='', encoding='utf-8') as f:
            w = csv.writer(f)
            w.writerow(
                [
                    'magnitude_' + s.display_unit.replace('%', 'percent'),
                    'model',
                    'assumption',
                    'method',
                    'mean_deg',
                    'rms_deg',
                    'p95_deg',
                    'valid',
                ]
            )
            for model in MODELS:
                for a in s.assumptions:
                    for mag in mags:
                        for m in METHODS:
                            r = results[f'{fig}/{model}/{a}/{mag:.6g}'][m]
                            w.writerow(
                                [
                                    f'{mag * s.display_scale:.4g}',
                                    model,
                                    a,
                                    m,
                                    f"{r['mean_deg']:.5f}",
                                    f"{r['rms_deg']:.5f}",
                                    f"{r['p95_deg']:.5f}",
                                    f"{r['valid']:.5f}",
                                ]
                            )
        fig_, ax = plt.subplots(figsize=(7, 4.5))
        styles = {'uniform': '-', 'gauss': '--', 'fixed': ':'}
        for model, marker in zip(MODELS, ('o', 'x')):
            for a in s.assumptions:
                for m, color in zip(METHODS, ('tab:blue', 'tab:orange', 'tab:green')):
                    if model == 'cosine' and m == 'eq8':
                        continue  # identical to eq10 under the cosine law
                    y = [results[f'{fig}/{model}/{a}/{mag:.6g}'][m]['mean_deg'] for mag in mags]
                    ax.plot(
                        np.asarray(mags) * s.display_scale,
                        y,
                        styles[a],
                        color=color,
                        marker=marker,
                        markersize=4,
                        label=f'{m} {a} {model}'
                        + (' (= eq8)' if model == 'cosine' and m == 'eq10' else ''),
                    )
        for i, (mag, deg) in enumerate(paper_pts):
            ax.plot(
                [mag * s.display_scale],
                [deg],
                'k*',
                markersize=13,
                label='paper' if i == 0 else None,
            )
        ax.set_xlabel(f'{s.label} [{s.display_unit}]')
        ax.set_ylabel('mean sun-vector error [deg]')
        ax.set_title(f"{fig.split('_')[0].replace('fig', 'Fig. ')} as a sweep: {s.label}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=3)
        fig_.tight_layout()
        fig_.savefig(out / f'{fig}.png', dpi=110)
        plt.close(fig_)
        for mag, deg in paper_pts:
            ours = ', '.join(
                f"{m} {a} {_cell(results, f'{fig}/{{model}}/{a}/{mag:.6g}', m)}"
                for a in s.assumptions
                for m in METHODS
            )
            lines.append(
                f'* `{fig}`: paper {mag * s.display_scale:g} {s.display_unit} -> {deg} deg; ours '
                f'(kelly / cosine) {ours}.'
            )
    md = out / 'budget.md'
    md.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return md


def run_budget(
    *,
    units: int,
    directions: int,
    seed: int,
    out: Path,
    scheduler: str | None,
    workers: int,
    progress: bool = True,
    params_file: str = '',
) -> tuple[dict[str, dict[str, dict[str, float]]], Path]:
    """
    Every task of :func:`budget_tasks` on the pool.

    (results by task name, the Markdown path).
    """
    from ipss_ros.tools.dask_pool import task_pool

    tasks = budget_tasks(units=units, directions=directions, seed=seed, params_file=params_file)
    results: dict[str, dict[str, dict[str, float]]] = {}
    with task_pool(scheduler=scheduler, workers=workers) as pool:
        print(
            f'error_budget: {len(tasks)} tasks of {units} x {directions} samples on '
            f'{pool.description}'
        )
        for name, r in pool.run(
            run_task, [(t.name, (t,)) for t in tasks], progress=progress, label='error_budget'
        ):
            results[name] = r
    return results, write_outputs(results, out, units=units, directions=directions, seed=seed)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line (module docstring); exit 2 on a configuration error."""
    ap = argparse.ArgumentParser(prog='error_budget', description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', default='out/error_budget', help='output directory')
    ap.add_argument(
        '--units',
        type=int,
        default=100,
        help='simulated units per row (hardware errors drawn per unit)',
    )
    ap.add_argument('--directions', type=int, default=200, help='sun directions per unit')
    ap.add_argument('--seed', type=int, default=2022)
    ap.add_argument(
        '--params-file',
        default='',
        help="params file (ipss_driver block); default: the package's config/qsat.yaml",
    )
    ap.add_argument(
        '--workers',
        type=int,
        default=os.cpu_count() or 1,
        help='local Dask worker processes; 0 = serial, in this process',
    )
    ap.add_argument('--scheduler', help='tcp://HOST:PORT of a running Dask scheduler')
    ap.add_argument('--no-progress', action='store_true')
    args = ap.parse_args(argv)
    try:
        if args.units < 1 or args.directions < 1:
            raise ConfigError('units' if args.units < 1 else 'directions', 'must be >= 1')
        _, md = run_budget(
            units=args.units,
            directions=args.directions,
            seed=args.seed,
            out=Path(args.out),
            scheduler=args.scheduler,
            workers=args.workers,
            progress=not args.no_progress,
            params_file=args.params_file,
        )
    except ConfigError as err:
        print(f'error_budget: error: {err}', file=sys.stderr)
        return 2
    print(md.read_text(encoding='utf-8'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
