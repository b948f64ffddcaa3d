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
``ipss_ros.tools.campaign``.

The YAML → SimConfig / PipelineConfig mapping, and campaigns run serially, on a Dask LocalCluster
and on a scheduler + worker started as separate processes, with resume.

The simulated runs are tiny (one minute of the dawn-dusk orbit, always sunlit) so that each test
takes seconds; the identity tests compare every stored field except the measured ``compute_s``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import os
from pathlib import Path
import signal
import socket
import subprocess
import sys
import time

from ipss_ros.core.errors import ConfigError
from ipss_ros.tools import campaign as cp
from ipss_ros.tools.dask_pool import task_pool
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

TINY = """
campaign:
  runs: 3
  seed: 11
  scenarios: [equinox_ltdn18]
  duration_s: 60.0
  settle_s: 10.0
  converged_deg: 5.0
  output: out
perturbations:
  sim.hardware_errors.installation_error_rad: {dist: uniform, low: 0.0, high: 0.00873}
  sim.inertia.inertia_b_kg_m2: {dist: normal, mean: 1.0, sigma: 0.05, apply: scale}
  sim.magnetometer.bias_t: {dist: normal, mean: 0.0, sigma: 5.0e-8, size: 3}
  sim.residual_dipole_am2: {dist: uniform, low: -0.1, high: 0.1, size: 3}
  sim.adc.thermistor_noise_c: {dist: choice, values: [0.5, 1.0, 3.0]}
  filter.mekf.inertia.inertia_b_kg_m2: {dist: fixed, value: 1.1, apply: scale}
"""


def _write(tmp: Path, text: str = TINY) -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    path = tmp / 'campaign.yaml'
    path.write_text(text, encoding='utf-8')
    return path


def _comparable(records: dict[int, dict]) -> dict[int, str]:
    """
    Each record as its JSON text.

    (NaN compares equal as text) without the measured wall and CPU times, the only fields that may
    differ between executions.
    """
    out = copy.deepcopy(records)
    for rec in out.values():
        rec.get('metrics', {}).pop('compute_s', None)
        rec.get('metrics', {}).pop('cpu_s', None)
    return {i: json.dumps(rec, sort_keys=True) for i, rec in out.items()}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope='module')
def serial(tmp_path_factory: pytest.TempPathFactory) -> tuple[cp.CampaignConfig, dict[int, dict]]:
    """
    Return the tiny campaign run serially in this process.

    The reference of the identity tests.
    """
    cfg = cp.load_campaign(_write(tmp_path_factory.mktemp('serial')))
    records = cp.run_campaign(
        cfg, out=Path(cfg.output), workers=0, progress=False, log=lambda *_: None
    )
    return cfg, records


def test_mapping_applies_each_draw_to_its_field(tmp_path: Path) -> None:
    cfg = cp.load_campaign(_write(tmp_path))
    driver, sim, filt, header = cp.run_configs(cfg, 1)
    _, nominal_sim, nominal_filter = cp._nominal(
        cfg.params_file, cfg.scenarios_file, cfg.albedo_map_file
    )
    d = header['draws']
    assert 0.0 <= d['sim.hardware_errors.installation_error_rad'] <= 0.00873
    assert (
        sim.hardware_errors.installation_error_rad
        == d['sim.hardware_errors.installation_error_rad']
    )
    # scale: the whole nominal matrix times the draw (exact: one float multiplication per entry)
    np.testing.assert_array_equal(
        sim.inertia.inertia_b_kg_m2,
        nominal_sim.inertia.inertia_b_kg_m2 * d['sim.inertia.inertia_b_kg_m2'],
    )
    np.testing.assert_array_equal(
        filt.mekf.inertia.inertia_b_kg_m2, nominal_filter.mekf.inertia.inertia_b_kg_m2 * 1.1
    )
    assert (
        sim.magnetometer.bias_t == tuple(d['sim.magnetometer.bias_t'])
        and len(d['sim.magnetometer.bias_t']) == 3
    )
    assert sim.residual_dipole_am2 == tuple(d['sim.residual_dipole_am2'])
    assert all(-0.1 <= x <= 0.1 for x in d['sim.residual_dipole_am2'])
    assert sim.adc.thermistor_noise_c in (0.5, 1.0, 3.0)
    # fields nobody perturbed keep their nominal values; the scenario is shortened as asked
    assert sim.adc.frame_noise_v == nominal_sim.adc.frame_noise_v
    assert sim.scenario.duration_s == 60.0 and sim.scenario.name == 'equinox_ltdn18'
    assert sim.seed == header['sim_seed']
    # a run's draws depend on (campaign seed, run index) only
    assert cp.draw_run(cfg, 1) == cp.draw_run(cfg, 1)
    assert cp.draw_run(cfg, 1) != cp.draw_run(cfg, 2)
    assert cp.draw_run(dataclasses.replace(cfg, runs=1000), 1) == cp.draw_run(cfg, 1)


def test_distributions_follow_their_parameters() -> None:
    rng = np.random.default_rng(3)
    n = 20_000
    u = np.array(
        [
            cp.Perturbation.parse('sim.x.y', {'dist': 'uniform', 'low': -2.0, 'high': 1.0}).draw(
                rng
            )
            for _ in range(n)
        ]
    )
    g = np.array(
        cp.Perturbation.parse(
            'sim.x.y', {'dist': 'normal', 'mean': 5.0, 'sigma': 0.5, 'size': n}
        ).draw(rng)
    )
    assert u.min() >= -2.0 and u.max() <= 1.0
    # 20 000 draws: the standard error of a mean is sigma/141, of a std about sigma/200; 5 sigma
    # margins
    assert abs(u.mean() + 0.5) < 5 * (3 / np.sqrt(12)) / np.sqrt(n)
    assert abs(g.mean() - 5.0) < 5 * 0.5 / np.sqrt(n) and abs(g.std() / 0.5 - 1.0) < 5 / np.sqrt(
        2 * n
    )


@pytest.mark.parametrize(
    ('target', 'spec', 'key'),
    [
        (
            'sim.hardware_errors.no_such_field',
            {'dist': 'fixed', 'value': 1.0},
            'perturbations.sim.hardware_errors.no_such_field',
        ),
        ('truth.adc.bits', {'dist': 'fixed', 'value': 10}, 'perturbations.truth.adc.bits'),
        ('sim.adc.bits', {'dist': 'poisson', 'lam': 3}, 'perturbations.sim.adc.bits'),
        ('sim.adc.bits', {'dist': 'uniform', 'low': 3}, 'perturbations.sim.adc.bits'),
    ],
)
def test_bad_perturbations_name_their_key(
    tmp_path: Path, target: str, spec: dict, key: str
) -> None:
    text = (
        TINY.split('perturbations:')[0]
        + 'perturbations:\n  '
        + target
        + ': '
        + json.dumps(spec)
        + '\n'
    )
    with pytest.raises(ConfigError) as err:
        cfg = cp.load_campaign(_write(tmp_path, text))
        cp.run_configs(cfg, 0)
    assert err.value.key == key


def test_impossible_draw_is_a_failed_run_not_a_crash(tmp_path: Path) -> None:
    text = (
        TINY.split('perturbations:')[0]
        + 'perturbations:\n'
        + '  sim.inertia.inertia_b_kg_m2: {dist: fixed, value: -1.0, apply: scale}\n'
    )
    cfg = cp.load_campaign(_write(tmp_path, text))
    rec = cp.run_one(cfg, 0)
    assert (
        rec['status'] == 'error' and 'inertia_b_kg_m2' in rec['error'] and rec['seed'] == [11, 0]
    )


def test_cli_bad_config_exits_2(tmp_path: Path) -> None:
    path = _write(tmp_path, TINY.replace('runs: 3', 'runs: -1'))
    assert cp.main([str(path), '--workers', '0', '--no-progress']) == 2


def test_serial_campaign_metrics_and_report(
    serial: tuple[cp.CampaignConfig, dict[int, dict]],
) -> None:
    cfg, records = serial
    assert sorted(records) == [0, 1, 2]
    for rec in records.values():
        assert rec['status'] == 'ok', rec.get('error')
        m = rec['metrics']
        assert m['epochs'] == 61 and m['sim_s'] == 60.0
        # a sunlit minute of the dawn-dusk orbit: the filter initialises and reports every epoch
        # after the settling time
        assert m['initialisations'] >= 1
        for key in ('sun_mean_deg', 'att_mean_deg', 'rate_mean_deg_s', 'nees.mean'):
            assert np.isfinite(cp.metric(m, key)) and cp.metric(m, key) >= 0.0, key
        assert m['sun_mean_deg'] <= m['sun_p95_deg'] <= m['sun_max_deg']
        assert m['att_mean_deg'] <= m['att_p95_deg'] <= m['att_max_deg']
    report = cp.write_report(cfg, records, Path(cfg.output))
    text = report.read_text(encoding='utf-8')
    assert '3 of 3 runs: 3 ok' in text and '| [11, ' in text
    for key in cp.HISTOGRAMS:
        assert (Path(cfg.output) / f'hist_{key}.png').stat().st_size > 1000


def test_local_cluster_gives_the_serial_records(
    tmp_path: Path, serial: tuple[cp.CampaignConfig, dict[int, dict]]
) -> None:
    cfg, reference = serial
    records = cp.run_campaign(
        cfg, out=tmp_path / 'local', workers=2, progress=False, log=lambda *_: None
    )
    assert _comparable(records) == _comparable(reference)


def test_local_cluster_workers_run_without_the_malloc_trim_setting() -> None:
    # Dask's nanny sets MALLOC_TRIM_THRESHOLD_ in every worker; it costs ~1.5x CPU on a run
    # (dask_pool.WORKER_ENVIRON), so the local cluster's workers must not have it, and keep
    # one BLAS thread each.
    with task_pool(workers=1) as pool:
        seen = dict(
            pool.run(
                os.environ.get,
                [(name, (name,)) for name in ('MALLOC_TRIM_THRESHOLD_', 'OPENBLAS_NUM_THREADS')],
                progress=False,
            )
        )
    assert seen == {'MALLOC_TRIM_THRESHOLD_': None, 'OPENBLAS_NUM_THREADS': '1'}


def test_scheduler_and_worker_processes_give_the_serial_records(
    tmp_path: Path,
    serial: tuple[cp.CampaignConfig, dict[int, dict]],
    caplog: pytest.LogCaptureFixture,
) -> None:
    cfg, reference = serial
    port = _free_port()
    address = f'tcp://127.0.0.1:{port}'
    bindir = Path(sys.executable).parent
    env = {**os.environ, 'PYTHONPATH': str(REPO)}
    sched = subprocess.Popen(
        [
            str(bindir / 'dask'),
            'scheduler',
            '--host',
            '127.0.0.1',
            '--port',
            str(port),
            '--no-dashboard',
            '--dashboard-address',
            '127.0.0.1:0',
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    worker = None
    try:
        worker = subprocess.Popen(
            [
                str(bindir / 'dask'),
                'worker',
                address,
                '--host',
                '127.0.0.1',
                '--nworkers',
                '1',
                '--nthreads',
                '1',
                '--no-dashboard',
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=env,
        )
        from distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(1, timeout=60)
        with caplog.at_level(logging.WARNING, logger='ipss_ros.tools.dask_pool'):
            records = cp.run_campaign(
                cfg,
                out=tmp_path / 'remote',
                scheduler=address,
                progress=False,
                log=lambda *_: None,
            )
        assert _comparable(records) == _comparable(reference)
        # a worker started with Dask's defaults is slow here: the tool says so and how to fix it
        assert any(
            'MALLOC_TRIM_THRESHOLD_' in r.getMessage() and '1 of the workers' in r.getMessage()
            for r in caplog.records
        )
    finally:
        for p in (worker, sched):
            if p is not None:
                p.send_signal(signal.SIGINT)
        for p in (worker, sched):
            if p is not None:
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def test_killed_campaign_resumes_where_it_stopped(
    tmp_path: Path, serial: tuple[cp.CampaignConfig, dict[int, dict]]
) -> None:
    cfg, reference = serial
    path = _write(tmp_path)
    out = tmp_path / 'out'
    store = out / 'runs.jsonl'
    proc = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'ipss_ros.tools.campaign',
            str(path),
            '--workers',
            '0',
            '--no-progress',
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=tmp_path,
    )
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and proc.poll() is None:
            if store.is_file() and store.read_text(encoding='utf-8').count('\n') >= 1:
                break
            time.sleep(0.05)
        proc.kill()  # SIGKILL mid-campaign: no clean-up runs
    finally:
        proc.wait()
    finished = cp.read_runs(store)
    assert (
        1 <= len(finished) < 3
    ), 'the kill came after the campaign had finished; nothing left to resume'
    with open(store, 'a', encoding='utf-8') as f:
        f.write('{"run": 2, "status": "ok", "metr')  # a line cut short by the kill
    lines: list[str] = []
    records = cp.run_campaign(
        cp.load_campaign(path),
        out=out,
        workers=0,
        progress=False,
        log=lambda *a: lines.append(' '.join(map(str, a))),
    )
    assert f'{len(finished)} already in' in lines[0] and f'{3 - len(finished)} to run' in lines[0]
    assert _comparable(records) == _comparable(reference)
    # every run stored exactly once, no partial line left
    rows = [json.loads(line) for line in store.read_text(encoding='utf-8').splitlines()]
    assert sorted(r['run'] for r in rows) == [0, 1, 2]
    # a finished run is not run again
    lines.clear()
    cp.run_campaign(
        cp.load_campaign(path),
        out=out,
        workers=0,
        progress=False,
        log=lambda *a: lines.append(' '.join(map(str, a))),
    )
    assert '0 to run' in lines[0]


def test_other_campaign_in_the_same_output_is_refused(
    tmp_path: Path, serial: tuple[cp.CampaignConfig, dict[int, dict]]
) -> None:
    cfg, _ = serial
    other = cp.load_campaign(_write(tmp_path, TINY.replace('seed: 11', 'seed: 12')))
    with pytest.raises(ConfigError) as err:
        cp.run_campaign(
            other, out=Path(cfg.output), workers=0, progress=False, log=lambda *_: None
        )
    assert err.value.key == 'campaign.output'


def test_convergence_time_is_the_start_of_the_final_stretch_below_the_threshold() -> None:
    from ipss_ros.tools.inprocess import time_stay_below as convergence_time_s

    t = np.arange(8.0) * 10.0
    assert (
        convergence_time_s(t, np.array([5.0, 5.0, 0.5, 2.0, 0.5, 0.5, 0.2, 0.1]), 1.0) == 40.0
    )  # after the last excursion
    assert convergence_time_s(t, np.full(8, 0.5), 1.0) == 0.0  # below from the start
    assert np.isnan(
        convergence_time_s(t, np.array([0.5] * 7 + [1.0]), 1.0)
    )  # above at the end: never converged
    assert (
        convergence_time_s(t, np.array([0.5] * 3 + [np.nan] + [0.5] * 4), 1.0) == 40.0
    )  # a NaN error is not below
