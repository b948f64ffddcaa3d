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
Monte-Carlo campaigns of the simulated stack (truth + driver + filter, in-process, no DDS).

Usage::

    python -m ipss_ros.tools.campaign CONFIG.yaml [--workers N | --scheduler tcp://HOST:PORT]
    [--output DIR]

``CONFIG.yaml`` (example: ``config/campaign_example.yaml``) has two blocks:

``campaign``
    ``runs``, ``seed`` (the campaign seed), ``scenarios`` (names in the scenarios file, one drawn
    per run), ``duration_s`` (0: the scenario's), ``settle_s``, ``converged_deg``, ``commands``
    (give the filter the magnetorquer commands), ``albedo_map_file`` (empty: the built-in zonal
    model), ``params_file`` / ``scenarios_file`` (empty: the package's), ``output``. Relative
    paths are relative to the YAML file.
``perturbations``
    ``TARGET: {dist: ..., ...}``, drawn for every run in the order written. ``TARGET`` is a dotted
    path of dataclass fields from one of two roots: ``sim`` — the simulator's
    :class:`~ipss_ros.core.sim.simulator.SimConfig` (the truth), built from ``truth_sim``'s
    parameters in the params file — or ``filter`` — the attitude filter's
    :class:`~ipss_ros.core.attitude.pipeline.PipelineConfig` (what the estimator believes).
    Any field of those dataclasses (or of the dataclasses inside them) is a target, so a new
    truth perturbation added to ``SimConfig`` needs only a YAML entry. Distributions:

    * ``{dist: fixed, value: V}``
    * ``{dist: uniform, low: A, high: B}``
    * ``{dist: normal, mean: M, sigma: S}``
    * ``{dist: choice, values: [...]}``

    optional ``size: n`` (a vector of n independent draws, for vector fields) and ``apply``:
    ``set`` (default: the draw is the value), ``scale`` (the nominal value times the draw) or
    ``add`` (the nominal value plus the draw). The drawn value is converted to the type of the
    nominal (tuple, float, int, array); the dataclass's own checks then reject impossible values
    (the run is recorded as failed with the message, the campaign goes on).

Run ``i`` draws from ``numpy.random.default_rng([seed, i])``: its scenario, then the
perturbations, then the simulator seed (``sim.seed``, unless a perturbation sets it). A run's
result therefore does not depend on which worker ran it or in which order (serial and
distributed campaigns give identical records, apart from the measured ``compute_s``).

Output directory: ``campaign.json`` (the configuration, to refuse resuming a different
campaign), ``runs.jsonl`` (one JSON line per finished run, appended and flushed as it finishes:
an interrupted campaign resumes with the runs not in it; a last line cut by a kill is ignored),
then ``runs.csv``, ``report.md`` (percentiles over the runs, the worst runs with their seeds and
draws) and ``hist_*.png``.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
import csv
import dataclasses
from dataclasses import dataclass
import functools
import hashlib
import json
import os
from pathlib import Path
import sys
from typing import Any

from ipss_ros.core.errors import ConfigError, IpssError
import numpy as np
import yaml

#: Metrics of :class:`ipss_ros.tools.inprocess.RunResult` summarised over the runs (key, label,
#: unit; ``a.b``: field ``b`` of the nested record ``a``).
SUMMARY_METRICS = (
    ('sun_mean_deg', 'sun error, mean', 'deg'),
    ('sun_p95_deg', 'sun error, p95', 'deg'),
    ('att_mean_deg', 'attitude error, mean', 'deg'),
    ('att_p95_deg', 'attitude error, p95', 'deg'),
    ('att_max_deg', 'attitude error, max', 'deg'),
    ('rate_mean_deg_s', 'rate error, mean', 'deg/s'),
    ('rate_p95_deg_s', 'rate error, p95', 'deg/s'),
    ('rate_max_deg_s', 'rate error, max', 'deg/s'),
    ('nees.mean', 'attitude NEES, mean (3 DOF)', '-'),
    ('convergence_s', 'convergence time', 's'),
    ('sun_availability', 'sun availability', '-'),
)
PERCENTILES = (5, 50, 90, 95, 99)
HISTOGRAMS = (
    'sun_mean_deg',
    'att_mean_deg',
    'att_p95_deg',
    'rate_mean_deg_s',
    'nees.mean',
    'convergence_s',
)
DISTRIBUTIONS = ('fixed', 'uniform', 'normal', 'choice')
APPLY = ('set', 'scale', 'add')
ROOTS = ('sim', 'filter')


@dataclass(frozen=True)
class Perturbation:
    """One ``perturbations`` entry (module docstring)."""

    target: str
    dist: str
    params: tuple[tuple[str, Any], ...]
    size: int | None = None
    apply: str = 'set'

    @classmethod
    def parse(cls, target: str, spec: Any) -> 'Perturbation':
        """Check one YAML entry; :class:`ConfigError` names ``perturbations.TARGET``."""
        key = f'perturbations.{target}'
        root = target.split('.', 1)[0]
        if root not in ROOTS or '.' not in target:
            raise ConfigError(
                key, f"target must start with one of {', '.join(r + '.' for r in ROOTS)}"
            )
        if not isinstance(spec, Mapping) or 'dist' not in spec:
            raise ConfigError(key, "expected a mapping with 'dist'")
        spec = dict(spec)
        dist = spec.pop('dist')
        size = spec.pop('size', None)
        apply = spec.pop('apply', 'set')
        need = {
            'fixed': {'value'},
            'uniform': {'low', 'high'},
            'normal': {'mean', 'sigma'},
            'choice': {'values'},
        }
        if dist not in need:
            raise ConfigError(key, f'dist must be one of {DISTRIBUTIONS}, got {dist!r}')
        if set(spec) != need[dist]:
            raise ConfigError(
                key, f'dist {dist} takes exactly {sorted(need[dist])}, got {sorted(spec)}'
            )
        if apply not in APPLY:
            raise ConfigError(key, f'apply must be one of {APPLY}, got {apply!r}')
        if size is not None and (not isinstance(size, int) or size < 1):
            raise ConfigError(key, f'size must be a positive integer, got {size!r}')
        if dist == 'uniform' and not float(spec['low']) <= float(spec['high']):
            raise ConfigError(key, 'uniform needs low <= high')
        if dist == 'normal' and not float(spec['sigma']) >= 0.0:
            raise ConfigError(key, 'normal needs sigma >= 0')
        if dist == 'choice' and (not isinstance(spec['values'], list) or not spec['values']):
            raise ConfigError(key, 'choice needs a non-empty list of values')
        return cls(target, dist, tuple(sorted(spec.items())), size, apply)

    def draw(self, rng: np.random.Generator) -> Any:
        """One value (a list when ``size`` is set), JSON-ready."""
        p = dict(self.params)
        shape = None if self.size is None else (self.size,)
        if self.dist == 'fixed':
            out: Any = (  # type: ignore[operator]
                p['value'] if shape is None else [p['value']] * self.size
            )
        elif self.dist == 'uniform':
            out = rng.uniform(float(p['low']), float(p['high']), size=shape)
        elif self.dist == 'normal':
            out = rng.normal(float(p['mean']), float(p['sigma']), size=shape)
        else:
            idx = rng.integers(len(p['values']), size=shape)
            out = p['values'][int(idx)] if shape is None else [p['values'][int(i)] for i in idx]
        return (
            out.tolist()
            if isinstance(out, np.ndarray)
            else (float(out) if isinstance(out, np.floating) else out)
        )


def _convert(nominal: Any, value: Any, key: str) -> Any:
    """``value`` in the type of ``nominal``."""
    if isinstance(nominal, np.ndarray):
        arr = np.asarray(value, dtype=float)
        return (
            np.broadcast_to(arr, nominal.shape).copy()
            if arr.size == 1 or arr.shape == nominal.shape
            else arr
        )
    if isinstance(nominal, tuple):
        seq = np.atleast_1d(np.asarray(value)).tolist()
        if len(seq) == 1 and len(nominal) > 1:
            seq = seq * len(nominal)
        if len(seq) != len(nominal):
            raise ConfigError(key, f'expected {len(nominal)} values, got {len(seq)}')
        return tuple(
            type(n)(v) if isinstance(n, (int, float, str)) and not isinstance(n, bool) else v
            for n, v in zip(nominal, seq)
        )
    if isinstance(nominal, bool):
        return bool(value)
    if isinstance(nominal, int):
        return int(round(float(value)))
    if isinstance(nominal, float):
        return float(value)
    return value


def _combine(nominal: Any, drawn: Any, apply: str, key: str) -> Any:
    if apply == 'set':
        return _convert(nominal, drawn, key)
    if isinstance(nominal, (bool, str)) or nominal is None:
        raise ConfigError(
            key, f'apply: {apply} needs a numeric nominal value, the field holds {nominal!r}'
        )
    base = np.asarray(nominal, dtype=float)
    d = np.asarray(drawn, dtype=float)
    return _convert(nominal, base * d if apply == 'scale' else base + d, key)


def apply_path(obj: Any, path: Sequence[str], fn: Any, key: str) -> Any:
    """
    Return a copy of the dataclass ``obj`` with the field at ``path`` replaced.

    The new value is ``fn(current value)``.

    Nested frozen dataclasses are rebuilt with :func:`dataclasses.replace`, so their own
    validation runs on the new value.

    :raises ConfigError: ``key`` names the perturbation when a field does not exist.
    """
    if not dataclasses.is_dataclass(obj):
        raise ConfigError(key, f'{type(obj).__name__} has no field {path[0]!r} (not a dataclass)')
    names = {f.name for f in dataclasses.fields(obj) if f.init}
    head = path[0]
    if head not in names:
        raise ConfigError(
            key, f"{type(obj).__name__} has no field {head!r}; fields: {', '.join(sorted(names))}"
        )
    current = getattr(obj, head)
    new = fn(current) if len(path) == 1 else apply_path(current, path[1:], fn, key)
    return dataclasses.replace(obj, **{head: new})


@dataclass(frozen=True)
class CampaignConfig:
    """A parsed campaign YAML (module docstring)."""

    runs: int
    seed: int
    scenarios: tuple[str, ...]
    duration_s: float
    settle_s: float
    converged_deg: float
    commands: bool
    params_file: str
    scenarios_file: str
    albedo_map_file: str
    output: str
    perturbations: tuple[Perturbation, ...]
    text: str  #: the YAML as read (its hash identifies the campaign in the output directory)

    @property
    def digest(self) -> str:
        """
        SHA-256 of the YAML text with ``runs`` and ``output`` left out.

        (more runs resume a campaign).
        """
        doc = yaml.safe_load(self.text)
        doc.get('campaign', {}).pop('runs', None)
        doc.get('campaign', {}).pop('output', None)
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


_CAMPAIGN_KEYS = {
    'runs': 10,
    'seed': 1,
    'scenarios': ['equinox_ltdn18'],
    'duration_s': 0.0,
    'settle_s': 600.0,
    'converged_deg': 1.0,
    'commands': True,
    'params_file': '',
    'scenarios_file': '',
    'albedo_map_file': '',
    'output': 'out/campaign',
}


def load_campaign(path: str | Path) -> CampaignConfig:
    """
    Read and check a campaign YAML; relative paths become relative to its directory.

    :raises ConfigError: naming the key (``campaign.KEY`` or ``perturbations.TARGET``).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding='utf-8')
        doc = yaml.safe_load(text)
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError('campaign', f'cannot read {p}: {err}') from None
    if not isinstance(doc, dict) or not isinstance(doc.get('campaign'), dict):
        raise ConfigError('campaign', f"{p}: expected a 'campaign' mapping")
    unknown = set(doc) - {'campaign', 'perturbations'}
    if unknown:
        raise ConfigError(
            sorted(unknown)[0], f'{p}: unknown top-level block (expected campaign, perturbations)'
        )
    c = doc['campaign']
    bad = set(c) - set(_CAMPAIGN_KEYS)
    if bad:
        raise ConfigError(
            f'campaign.{sorted(bad)[0]}',
            f"unknown key; known: {', '.join(sorted(_CAMPAIGN_KEYS))}",
        )
    v = {**_CAMPAIGN_KEYS, **c}
    if not isinstance(v['runs'], int) or v['runs'] < 1:
        raise ConfigError('campaign.runs', f"must be a positive integer, got {v['runs']!r}")
    if not isinstance(v['seed'], int) or v['seed'] < 0:
        raise ConfigError('campaign.seed', f"must be a non-negative integer, got {v['seed']!r}")
    scen = v['scenarios']
    scen = [scen] if isinstance(scen, str) else scen
    if not isinstance(scen, list) or not scen or not all(isinstance(s, str) for s in scen):
        raise ConfigError(
            'campaign.scenarios', 'expected a scenario name or a non-empty list of names'
        )
    for key in ('duration_s', 'settle_s', 'converged_deg'):
        if not isinstance(v[key], (int, float)) or not v[key] >= 0.0:
            raise ConfigError(f'campaign.{key}', f'must be a number >= 0, got {v[key]!r}')
    here = p.resolve().parent

    def rel(value: str) -> str:
        return (
            str((here / value).resolve())
            if value and not Path(value).is_absolute()
            else str(value)
        )

    perts = doc.get('perturbations') or {}
    if not isinstance(perts, dict):
        raise ConfigError('perturbations', 'expected a mapping TARGET: {dist: ...}')
    return CampaignConfig(
        runs=v['runs'],
        seed=v['seed'],
        scenarios=tuple(scen),
        duration_s=float(v['duration_s']),
        settle_s=float(v['settle_s']),
        converged_deg=float(v['converged_deg']),
        commands=bool(v['commands']),
        params_file=rel(v['params_file']),
        scenarios_file=rel(v['scenarios_file']),
        albedo_map_file=rel(v['albedo_map_file']),
        output=rel(v['output']),
        perturbations=tuple(Perturbation.parse(str(t), s) for t, s in perts.items()),
        text=text,
    )


@functools.lru_cache(maxsize=4)
def _nominal(params_file: str, scenarios_file: str, albedo_map_file: str) -> tuple[Any, Any, Any]:
    """
    Return (driver config, nominal SimConfig, filter config) from the params file.

    The SimConfig has no scenario override.
    """
    from ipss_ros.params.attitude import build_config as attitude_config
    from ipss_ros.params.driver import build_config as driver_config
    from ipss_ros.params.files import DEFAULT_PARAMS, node_values
    from ipss_ros.params.truth_sim import build_sim_config

    pf = params_file or str(DEFAULT_PARAMS)
    driver = driver_config(node_values(pf, 'ipss_driver'))
    sim_values = {**node_values(pf, 'truth_sim'), 'scenarios_file': scenarios_file}
    sim = build_sim_config(sim_values)
    sim = dataclasses.replace(sim, albedo_map_file=albedo_map_file)
    return driver, sim, attitude_config(node_values(pf, 'sun_mag_attitude'))


def draw_run(cfg: CampaignConfig, index: int) -> tuple[str, dict[str, Any], int]:
    """
    (scenario, draws by target, simulator seed) of run ``index``.

    (module docstring: the draw order).
    """
    rng = np.random.default_rng([cfg.seed, index])
    scenario = cfg.scenarios[int(rng.integers(len(cfg.scenarios)))]
    draws = {p.target: p.draw(rng) for p in cfg.perturbations}
    sim_seed = int(rng.integers(2**62))
    return scenario, draws, sim_seed


def run_configs(cfg: CampaignConfig, index: int) -> tuple[Any, Any, Any, dict[str, Any]]:
    """
    (driver config, SimConfig, filter config, record header) of run ``index``.

    :raises ConfigError: a perturbation names a missing field or gives an impossible value.
    """
    from ipss_ros.core.sim.simulator import load_scenarios

    driver, sim, filt = _nominal(cfg.params_file, cfg.scenarios_file, cfg.albedo_map_file)
    scenario, draws, sim_seed = draw_run(cfg, index)
    from ipss_ros.core.sim.simulator import default_scenarios_path

    scenarios = load_scenarios(cfg.scenarios_file or default_scenarios_path())
    if scenario not in scenarios:
        raise ConfigError(
            'campaign.scenarios',
            f"unknown scenario {scenario!r}; defined: {', '.join(sorted(scenarios))}",
        )
    sc = scenarios[scenario]
    if cfg.duration_s > 0.0:
        sc = dataclasses.replace(sc, duration_s=cfg.duration_s)
    sim = dataclasses.replace(sim, scenario=sc, seed=sim_seed)
    roots = {'sim': sim, 'filter': filt}
    for p in cfg.perturbations:
        root, *path = p.target.split('.')
        key = f'perturbations.{p.target}'
        value = draws[p.target]
        roots[root] = apply_path(
            roots[root],
            path,
            lambda nominal, v=value, p=p, key=key: _combine(nominal, v, p.apply, key),
            key,
        )
    header = {
        'run': index,
        'seed': [cfg.seed, index],
        'scenario': scenario,
        'sim_seed': int(roots['sim'].seed),
        'draws': draws,
    }
    return driver, roots['sim'], roots['filter'], header


def run_one(cfg: CampaignConfig, index: int) -> dict[str, Any]:
    """Run ``index`` of the campaign: its record (``status`` ok, or error with the message)."""
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    from ipss_ros.tools.inprocess import run_stack

    try:
        driver, sim, filt, header = run_configs(cfg, index)
    except IpssError as err:
        scenario, draws, _ = draw_run(cfg, index)
        return {
            'run': index,
            'seed': [cfg.seed, index],
            'scenario': scenario,
            'draws': draws,
            'status': 'error',
            'error': str(err),
        }
    try:
        metrics = run_stack(
            sim,
            driver,
            filt,
            settle_s=cfg.settle_s,
            commands=cfg.commands,
            converged_deg=cfg.converged_deg,
        )
    except IpssError as err:  # an input the stack rejects (a drawn value its checks refuse)
        return {**header, 'status': 'error', 'error': str(err)}
    return {**header, 'status': 'ok', 'metrics': metrics.as_dict()}


# --- the store ---------------------------------------------------------------------------------


def read_runs(path: Path) -> dict[int, dict[str, Any]]:
    """
    Return the finished runs of ``runs.jsonl`` by index.

    (a line cut short by a kill is ignored).
    """
    out: dict[int, dict[str, Any]] = {}
    if not path.is_file():
        return out
    for line in path.read_text(encoding='utf-8').splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and isinstance(rec.get('run'), int):
            out[rec['run']] = rec
    return out


def _open_store(cfg: CampaignConfig, out: Path) -> dict[int, dict[str, Any]]:
    out.mkdir(parents=True, exist_ok=True)
    meta = out / 'campaign.json'
    if meta.is_file():
        stored = json.loads(meta.read_text(encoding='utf-8'))
        if stored.get('digest') != cfg.digest:
            raise ConfigError(
                'campaign.output',
                f'{out} holds another campaign (different configuration); choose another output',
            )
    else:
        meta.write_text(
            json.dumps({'digest': cfg.digest, 'config': cfg.text}, indent=1) + '\n',
            encoding='utf-8',
        )
    runs_path = out / 'runs.jsonl'
    done = read_runs(runs_path)
    if runs_path.is_file():  # drop a partial last line before appending
        text = runs_path.read_text(encoding='utf-8')
        if text and not text.endswith('\n'):
            runs_path.write_text(text[: text.rfind('\n') + 1], encoding='utf-8')
    return done


def run_campaign(
    cfg: CampaignConfig,
    *,
    out: Path,
    scheduler: str | None = None,
    workers: int = 2,
    progress: bool = True,
    log: Any = print,
) -> dict[int, dict[str, Any]]:
    """Run the campaign's missing runs into ``out`` (module docstring); all records by index."""
    from ipss_ros.tools.dask_pool import task_pool

    done = _open_store(cfg, out)
    todo = [i for i in range(cfg.runs) if i not in done]
    log(
        f"campaign: {cfg.runs} runs, {len(done)} already in {out / 'runs.jsonl'}, {len(todo)} to "
        'run'
    )
    if todo:
        with (
            task_pool(scheduler=scheduler, workers=workers) as pool,
            open(out / 'runs.jsonl', 'a', encoding='utf-8') as store,
        ):
            log(f'campaign: running on {pool.description}')
            for index, rec in pool.run(
                run_one,
                [(i, (cfg, i)) for i in todo],
                progress=progress,
                label='campaign',
                done_before=len(done),
            ):
                line = json.dumps(rec, sort_keys=True)
                store.write(line + '\n')
                store.flush()
                os.fsync(store.fileno())
                done[index] = json.loads(line)  # what a resumed campaign reads back
    return {i: done[i] for i in sorted(done) if i < cfg.runs}


# --- the report ---------------------------------------------------------------------------------


def metric(metrics: Mapping[str, Any], key: str) -> Any:
    """
    Return the value of a :data:`SUMMARY_METRICS` key.

    (``a.b``: field ``b`` of the nested record ``a``) in a run's metrics.
    """
    value: Any = metrics
    for part in key.split('.'):
        value = value[part]
    return value


def _flat_metrics(row: dict[str, Any], prefix: str, metrics: Mapping[str, Any]) -> None:
    for k, v in metrics.items():
        if isinstance(v, Mapping):
            if k != 'rejected':
                _flat_metrics(row, f'{prefix}{k}.', v)
        elif isinstance(v, (list, tuple)):
            for j, x in enumerate(v):
                row[f'{prefix}{k}_{j}'] = x
        else:
            row[f'{prefix}{k}'] = v


def _flat(rec: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {
        'run': rec['run'],
        'seed': f"{rec['seed'][0]}:{rec['seed'][1]}",
        'scenario': rec['scenario'],
        'sim_seed': rec.get('sim_seed', ''),
        'status': rec['status'],
    }
    _flat_metrics(row, '', rec.get('metrics') or {})
    for k, v in rec.get('draws', {}).items():
        row[f'draw:{k}'] = json.dumps(v)
    if rec['status'] != 'ok':
        row['error'] = rec.get('error', '')
    return row


def write_report(
    cfg: CampaignConfig, records: dict[int, dict[str, Any]], out: Path, *, worst: int = 5
) -> Path:
    """
    ``runs.csv``, ``report.md`` and ``hist_*.png`` from the records.

    Returns the report's path.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    rows = [_flat(r) for r in records.values()]
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    with open(out / 'runs.csv', 'w', newline='', encoding='utf-8') as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    ok = [r for r in records.values() if r['status'] == 'ok']
    failed = [r for r in records.values() if r['status'] != 'ok']
    lines = [
        f'# Campaign report ({len(records)} of {cfg.runs} runs: {len(ok)} ok, {len(failed)} '
        'failed)',
        '',
        f"Campaign seed {cfg.seed}; scenarios {', '.join(cfg.scenarios)}; "
        f"{'the scenario duration' if cfg.duration_s == 0 else f'{cfg.duration_s:g} s'} per run, "
        f'statistics after {cfg.settle_s:g} s; '
        f'convergence: attitude error below {cfg.converged_deg:g} deg to the end of the run; '
        f"filter {'given' if cfg.commands else 'NOT given'} the magnetorquer commands; "
        'albedo: '
        f"{Path(cfg.albedo_map_file).name if cfg.albedo_map_file else 'built-in zonal model'}.",
        '',
        'Perturbations: '
        + (
            '; '.join(
                f'`{p.target}` {p.dist} {dict(p.params)}'
                + (f' x{p.size}' if p.size else '')
                + (f' ({p.apply})' if p.apply != 'set' else '')
                for p in cfg.perturbations
            )
            or 'none'
        ),
        '',
        '## Percentiles over the runs',
        '',
        '| metric | unit | ' + ' | '.join(f'p{q}' for q in PERCENTILES) + ' | max | runs |',
        '|---|---|' + '---|' * (len(PERCENTILES) + 2),
    ]
    values = {
        key: np.array([float(metric(r['metrics'], key)) for r in ok], dtype=float)
        for key, _, _ in SUMMARY_METRICS
    }
    for key, label, unit in SUMMARY_METRICS:
        x = values[key][np.isfinite(values[key])]
        cells = (
            [f'{np.percentile(x, q):.4g}' for q in PERCENTILES] + [f'{x.max():.4g}']
            if x.size
            else ['-'] * (len(PERCENTILES) + 1)
        )
        lines.append(f'| {label} | {unit} | ' + ' | '.join(cells) + f' | {x.size} |')
    never = int(np.sum(~np.isfinite(values['convergence_s']))) if ok else 0
    lines += [
        '',
        f'Runs that never converged (attitude error not below {cfg.converged_deg:g} deg at the '
        f'end): {never}.',
        '',
        f'## The {min(worst, len(ok))} worst runs (by attitude error p95)',
        '',
        '| run | seed [campaign, run] | sim seed | scenario | att p95 deg | att max deg | sun '
        'mean deg | rate mean deg/s | NEES | draws |',
        '|---|---|---|---|---|---|---|---|---|---|',
    ]
    order = sorted(ok, key=lambda r: -np.nan_to_num(r['metrics']['att_p95_deg'], nan=np.inf))
    for r in order[:worst]:
        m = r['metrics']
        draws = ', '.join(f'{k}={json.dumps(v)}' for k, v in r['draws'].items())
        lines.append(
            f"| {r['run']} | {r['seed']} | {r['sim_seed']} | {r['scenario']} | "
            f"{m['att_p95_deg']:.4f} | {m['att_max_deg']:.4f} | "
            f"{m['sun_mean_deg']:.3f} | {m['rate_mean_deg_s']:.5f} | {m['nees']['mean']:.2f} | "
            f'{draws} |'
        )
    if failed:
        lines += ['', '## Failed runs', ''] + [
            f"* run {r['run']} (seed {r['seed']}): {r.get('error', '')}" for r in failed
        ]
    lines += [
        '',
        'Histograms: '
        + ', '.join(f'`hist_{k}.png`' for k in HISTOGRAMS)
        + '; every run: `runs.csv`.',
        '',
    ]
    for key in HISTOGRAMS:
        x = values[key][np.isfinite(values[key])] if ok else np.zeros(0)
        fig, ax = plt.subplots(figsize=(5, 3.2))
        label = next(lbl for k, lbl, _ in SUMMARY_METRICS if k == key)
        unit = next(u for k, _, u in SUMMARY_METRICS if k == key)
        if x.size:
            ax.hist(x, bins=max(5, min(40, int(np.sqrt(x.size)) * 2)), color='tab:blue', alpha=0.8)
        ax.set_xlabel(f'{label} [{unit}]')
        ax.set_ylabel('runs')
        ax.set_title(f'{x.size} runs')
        fig.tight_layout()
        fig.savefig(out / f'hist_{key}.png', dpi=110)
        plt.close(fig)
    report = out / 'report.md'
    report.write_text('\n'.join(lines), encoding='utf-8')
    return report


def main(argv: Sequence[str] | None = None) -> int:
    """Command line (module docstring); exit 2 on a configuration error."""
    ap = argparse.ArgumentParser(prog='campaign', description=__doc__.split('\n\n')[0])
    ap.add_argument('config', help='campaign YAML (e.g. config/campaign_example.yaml)')
    ap.add_argument('--output', help="output directory (default: the YAML's campaign.output)")
    ap.add_argument('--runs', type=int, help="number of runs (default: the YAML's campaign.runs)")
    ap.add_argument(
        '--workers',
        type=int,
        default=os.cpu_count() or 1,
        help='local Dask worker processes (default: the CPU count); 0 = serial, in this process',
    )
    ap.add_argument(
        '--scheduler',
        help='tcp://HOST:PORT of a running Dask scheduler (its workers run the campaign)',
    )
    ap.add_argument('--no-progress', action='store_true', help='no progress bar')
    ap.add_argument(
        '--report-only', action='store_true', help='only (re)write the report from the stored runs'
    )
    args = ap.parse_args(argv)
    try:
        cfg = load_campaign(args.config)
        if args.runs is not None:
            if args.runs < 1:
                raise ConfigError('runs', f'must be >= 1, got {args.runs}')
            cfg = dataclasses.replace(cfg, runs=args.runs)
        out = Path(args.output) if args.output else Path(cfg.output)
        if args.report_only:
            if not (out / 'runs.jsonl').is_file():
                raise ConfigError('output', f'no runs.jsonl in {out}: nothing to report')
            records = {i: r for i, r in read_runs(out / 'runs.jsonl').items() if i < cfg.runs}
        else:
            records = run_campaign(
                cfg,
                out=out,
                scheduler=args.scheduler,
                workers=args.workers,
                progress=not args.no_progress,
            )
    except ConfigError as err:
        print(f'campaign: error: {err}', file=sys.stderr)
        return 2
    report = write_report(cfg, records, out)
    ok = sum(r['status'] == 'ok' for r in records.values())
    att = [r['metrics']['att_mean_deg'] for r in records.values() if r['status'] == 'ok']
    print(
        f'campaign: {len(records)} runs stored ({ok} ok); report {report}'
        + (
            f'; attitude error mean over runs {np.nanmean(att):.4f} deg, worst run mean '
            f'{np.nanmax(att):.4f} deg'
            if att
            else ''
        )
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
