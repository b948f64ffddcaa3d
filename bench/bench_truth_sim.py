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
Benchmark of the truth simulator.

(``ipss_ros.core.sim.simulator`` and the ``truth_sim`` node), a program, not a test.

Prints three tables:

(a) core only: :class:`~ipss_ros.core.sim.simulator.Simulator` at 1 Hz with the full albedo
    integration, for one orbit of each scenario, with the time split into the geometry
    block precompute (orbit, Sun ephemeris + eclipse, IGRF; vectorised per
    ``BLOCK_STEPS`` epochs) and the per-step parts (albedo, attitude dynamics + control,
    thermal, sensor model), against the same loop with albedo off measured in the same run.
    Target: real-time factor ≥ 100×. One orbit of Table 1's a = 6871 km lasts 94.5 min
    (the paper's "84.5 min" is a misprint), so the target is one orbit in ≤ 56.7 s; the
    period printed is the propagator's own.
(b) albedo cost per step vs grid resolution: the albedo calls of (a) are recorded and
    replayed on the map coarsened × 2 and × 4 (:func:`ipss_ros.core.world.albedo.coarsen`),
    every ``--stride``-th step; the total-albedo difference is against the full grid.
(c) node level: ``truth_sim`` with ``real_time_factor`` 0 (as fast as possible) for the
    Changsha pass and for one orbit; a subscriber on every topic counts the epochs that
    arrive complete (all topics) and their rate. The node starts publishing at once, so the
    epochs before discovery completes would be lost: the node is started at a factor of 1e-6
    and switched to 0 through its parameter service once every topic has matched. Baseline
    in the same run: the same node run with no subscriber (its start-up and completion log
    lines). The albedo map is the one of (a).

The timers wrap calls with ``time.perf_counter`` (a subclass of ``Simulator`` plus
attribute patches made in this process only); their own overhead (~1 µs per call) is
part of the figures. The albedo map is the TOMS map shipped with the package
(``--builtin-map``: the built-in zonal fallback).

Run from the repository root::

    .venv/bin/python bench/bench_truth_sim.py            # all three parts
    .venv/bin/python bench/bench_truth_sim.py --skip-node
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import platform
import re
import shlex
import sys
import tempfile
import time
from typing import Any

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))

from ipss_ros.core.sim import simulator as simulation  # noqa: E402, I100
from ipss_ros.core.sim.ipss_sensor import ThermalModel  # noqa: E402
from ipss_ros.core.sim.simulator import SimConfig, Simulator  # noqa: E402
from ipss_ros.core.sun.cell_model import relative_response  # noqa: E402
from ipss_ros.core.world import ephemeris  # noqa: E402
from ipss_ros.core.world.albedo import (  # noqa: E402
    AlbedoModel,
    coarsen,
    fallback_map,
    load_packaged_toms_map,
)  # noqa: E402
from ipss_ros.core.world.magfield import MagnetometerModel  # noqa: E402

CONFIG = REPO / 'config' / 'qsat.yaml'
TARGET_RTF = 100.0
PAPER_PERIOD_S = 84.5 * 60.0


# --- machine and configuration --------------------------------------------------------------


def header() -> None:
    print('command:', ' '.join(shlex.quote(a) for a in [sys.executable, *sys.argv]))
    load = os.getloadavg()
    print(
        f'machine: {platform.machine()}, {os.cpu_count()} CPUs, load average {load[0]:.2f} '
        f'{load[1]:.2f} {load[2]:.2f} '
        '(1/5/15 min; other processes share these cores and inflate the figures)'
    )
    print(
        f'python {platform.python_version()}, numpy {np.__version__}; OPENBLAS_NUM_THREADS='
        f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}; "
        f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}"
    )
    print()


def node_values(**overrides: Any) -> dict[str, Any]:
    """
    Return the ``truth_sim`` parameter values of config/qsat.yaml.

    (shared block + node block).
    """
    doc = yaml.safe_load(CONFIG.read_text(encoding='utf-8'))
    return {
        **doc['/**']['ros__parameters'],
        **doc['/**/truth_sim']['ros__parameters'],
        **overrides,
    }


def sim_config(scenario: str, *, duration_s: float, albedo: bool, map_file: str) -> SimConfig:
    """Return the node's own configuration (``truth_sim.build_sim_config``) for one scenario."""
    from ipss_ros.params.truth_sim import build_sim_config

    return build_sim_config(
        node_values(
            scenario=scenario, duration_s=duration_s, albedo=albedo, albedo_map_file=map_file
        )
    )


# --- (a) core timing ------------------------------------------------------------------------


@dataclass
class Timers:
    """Accumulated seconds and call counts by part."""

    s: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    n: dict[str, int] = field(default_factory=lambda: defaultdict(int))

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*a: Any, **kw: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                self.s[name] += time.perf_counter() - t0
                self.n[name] += 1

        return timed


@contextmanager
def patched(obj: Any, name: str, value: Any) -> Iterator[None]:
    old = getattr(obj, name)
    setattr(obj, name, value)
    try:
        yield
    finally:
        setattr(obj, name, old)


class TimedSimulator(Simulator):
    """``Simulator`` with timers around its parts; records the albedo calls for replay."""

    def __init__(self, cfg: SimConfig, timers: Timers) -> None:
        self.timers = timers
        t0 = time.perf_counter()
        super().__init__(cfg)
        timers.s['set-up'] += time.perf_counter() - t0
        self.orbit.propagate = timers.wrap(  # type: ignore[method-assign]
            'geometry: orbit (sgp4, Earth rotation)', self.orbit.propagate
        )
        self.albedo_calls: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]] = []
        self._temp_before: np.ndarray | None = None
        if self.albedo_model is not None:
            inner = self.albedo_model.irradiance

            def irradiance(**kw: Any) -> Any:
                temp = (
                    self._temp_before
                    if self._temp_before is not None
                    else self.cfg.thermal.initial_c(self.true_cells.n_cells)
                )
                self.albedo_calls.append(
                    (
                        kw['r_sat_e_m'],
                        kw['sun_dir_e'],
                        kw['normals_e'],
                        temp,
                        kw['sun_distance_ratio_sq'],
                    )
                )
                return inner(**kw)

            self.albedo_model.irradiance = timers.wrap(  # type: ignore[method-assign]
                'step: albedo', irradiance
            )

    def _geometry(self, k: int) -> dict[str, np.ndarray]:
        before = self._block_start
        t0 = time.perf_counter()
        g = super()._geometry(k)
        dt = time.perf_counter() - t0
        self.timers.s[
            'geometry block (total)' if self._block_start != before else 'step: geometry lookup'
        ] += dt
        return g

    def _advance_attitude(self, g: dict[str, np.ndarray], dt_s: float) -> np.ndarray:
        t0 = time.perf_counter()
        try:
            return super()._advance_attitude(g, dt_s)
        finally:
            self.timers.s['step: attitude dynamics + control'] += time.perf_counter() - t0

    def step(self, k: int) -> simulation.SimStep:
        self._temp_before = None if self._temp_c is None else self._temp_c.copy()
        t0 = time.perf_counter()
        try:
            return super().step(k)
        finally:
            self.timers.s['step (total)'] += time.perf_counter() - t0


@contextmanager
def core_timers(timers: Timers) -> Iterator[None]:
    """Patch the geometry and sensor functions the simulation module calls (this process only)."""
    sun = 'geometry: Sun (skyfield ephemeris, eclipse, distance)'
    with (
        patched(ephemeris, 'ephemeris_table', timers.wrap(sun, ephemeris.ephemeris_table)),
        patched(
            ephemeris,
            'sun_direction_from_sat_i',
            timers.wrap(sun, ephemeris.sun_direction_from_sat_i),
        ),
        patched(ephemeris, 'eclipse_fraction', timers.wrap(sun, ephemeris.eclipse_fraction)),
        patched(
            ephemeris, 'solar_irradiance_ratio', timers.wrap(sun, ephemeris.solar_irradiance_ratio)
        ),
        patched(
            simulation, 'field_i_t', timers.wrap('geometry: IGRF (ppigrf)', simulation.field_i_t)
        ),
        patched(
            simulation,
            'cell_currents_a',
            timers.wrap('step: sensor model', simulation.cell_currents_a),
        ),
        patched(simulation, 'sense', timers.wrap('step: sensor model', simulation.sense)),
        patched(
            MagnetometerModel,
            'measure',
            timers.wrap('step: sensor model', MagnetometerModel.measure),
        ),
        patched(ThermalModel, 'step', timers.wrap('step: thermal', ThermalModel.step)),
    ):
        yield


@dataclass
class CoreResult:
    scenario: str
    albedo: bool
    epochs: int
    sim_s: float
    wall_s: float
    timers: Timers
    sim: TimedSimulator
    total_ratio: np.ndarray

    @property
    def rtf(self) -> float:
        return self.sim_s / self.wall_s


def core_run(scenario: str, *, epochs: int, albedo: bool, map_file: str) -> CoreResult:
    cfg = sim_config(scenario, duration_s=float(epochs - 1), albedo=albedo, map_file=map_file)
    timers = Timers()
    with core_timers(timers):
        t0 = time.perf_counter()
        sim = TimedSimulator(cfg, timers)
        total = np.empty(len(sim))
        t1 = time.perf_counter()
        for k in range(len(sim)):
            total[k] = sim.step(k).albedo_total_ratio
        wall = time.perf_counter() - t1
        timers.s['set-up'] = t1 - t0
    return CoreResult(
        scenario, albedo, len(sim), len(sim) * cfg.scenario.step_s, wall, timers, sim, total
    )


def print_core(results: list[CoreResult], map_label: str) -> None:
    print(f"(a) core Simulator at 1 Hz, attitude 'controlled', albedo map: {map_label}")
    orbit_s = results[0].sim.orbit.period_s
    print(
        f'    one orbit = {orbit_s:.1f} s = {orbit_s / 60:.2f} min (sgp4 mean motion of a = 6871 '
        "km; the paper's "
        f'{PAPER_PERIOD_S / 60:.1f} min is a misprint) → {results[0].epochs} epochs'
    )
    print(
        f'    target RTF ≥ {TARGET_RTF:.0f}×: one orbit in ≤ {orbit_s / TARGET_RTF:.1f} s of '
        'wall time'
    )
    head = (
        f"    {'scenario':<16}{'albedo':>7}{'epochs':>8}{'wall s':>9}{'epochs/s':>10}"
        f"{'RTF':>9}{'orbit s':>9}{'vs no-albedo':>14}  target"
    )
    print(head)
    print('    ' + '-' * (len(head) - 4))
    base = {r.scenario: r for r in results if not r.albedo}
    for r in results:
        ratio = (
            f'{r.wall_s / base[r.scenario].wall_s:.2f}× slower'
            if r.albedo and r.scenario in base
            else 'baseline'
        )
        verdict = ('PASS' if r.rtf >= TARGET_RTF else 'FAIL') if r.albedo else ''
        print(
            f"    {r.scenario:<16}{'on' if r.albedo else 'off':>7}{r.epochs:>8}{r.wall_s:>9.2f}"
            f'{r.epochs / r.wall_s:>10.0f}'
            f'{r.rtf:>8.0f}×{r.wall_s * orbit_s / r.sim_s:>9.1f}{ratio:>14}  {verdict}'
        )
    print()
    print('    time split, µs per epoch (block parts: their total over the run / epochs)')
    parts = sorted({p for r in results for p in r.timers.s if p != 'set-up'}, key=_part_order)
    cols = [f"{r.scenario[-6:]} {'alb' if r.albedo else 'off'}" for r in results]
    print(f"    {'part':<56}" + ''.join(f'{c:>14}' for c in cols))
    for p in parts:
        row = ''.join(f'{r.timers.s.get(p, 0.0) / r.epochs * 1e6:>14.1f}' for r in results)
        print(f'    {p:<56}{row}')
    other = []
    for r in results:
        known = sum(v for k, v in r.timers.s.items() if k.startswith('step: '))
        other.append(
            (r.timers.s['step (total)'] - r.timers.s['geometry block (total)'] - known)
            / r.epochs
            * 1e6
        )
    print(
        f"    {'step: rest (rotations, frames, noise draws, SimStep)':<56}"
        + ''.join(f'{o:>14.1f}' for o in other)
    )
    print(
        f"    {'set-up, once (cells, orbit phasing, map load) [ms]':<56}"
        + ''.join(f"{r.timers.s['set-up'] * 1e3:>14.0f}" for r in results)
    )
    n_blocks = results[0].timers.n.get('geometry: IGRF (ppigrf)', 0)
    print(
        f"    geometry blocks of {simulation.BLOCK_STEPS} epochs: {n_blocks} per run; 'step "
        "(total)' includes the blocks"
    )
    print()


def _part_order(p: str) -> tuple[int, str]:
    order = (
        'geometry block (total)',
        'geometry: orbit',
        'geometry: Sun',
        'geometry: IGRF',
        'step (total)',
        'step: albedo',
        'step: attitude',
        'step: thermal',
        'step: sensor',
        'step: geometry lookup',
    )
    return next((i for i, o in enumerate(order) if p.startswith(o)), len(order)), p


# --- (b) albedo vs resolution -------------------------------------------------------------


def print_resolution(results: list[CoreResult], refl_map: Any, stride: int) -> None:
    print(
        '(b) albedo integration per step vs grid resolution (the recorded calls of (a), every '
        f'{stride}th step; '
        "Δtot = total albedo ratio minus the full grid's, sunlit steps, in % of the solar "
        'constant)'
    )
    head = (
        f"    {'scenario':<16}{'grid':<18}{'cells':>7}{'µs/step':>9}{'p99 µs':>9}"
        f"{'×faster':>9}{'max|Δtot| %':>13}{'rms Δtot %':>12}{'max|Δcell| %':>14}"
    )
    print(head)
    print('    ' + '-' * (len(head) - 4))
    for r in (r for r in results if r.albedo):
        calls = r.sim.albedo_calls[::stride]
        cells = r.sim.true_cells
        ref_total: np.ndarray | None = None
        ref_cell: np.ndarray | None = None
        base_us = 0.0
        for factor in (1, 2, 4):
            m = coarsen(refl_map, factor)
            model = AlbedoModel(m)
            times, totals, cellr = [], [], []
            for r_e, sun_e, normals_e, temp, irr in calls:
                t0 = time.perf_counter()
                res = model.irradiance(
                    r_sat_e_m=r_e,
                    sun_dir_e=sun_e,
                    normals_e=normals_e,
                    response=lambda c, temp=temp: relative_response(cells, c.T, temp).T,
                    sun_distance_ratio_sq=irr,
                )
                times.append(time.perf_counter() - t0)
                totals.append(float(res.total_ratio[0]))
                cellr.append(res.cell_ratio[0])
            tot, cel = np.array(totals), np.array(cellr)
            us = float(np.mean(times)) * 1e6
            if factor == 1:
                ref_total, ref_cell, base_us = tot, cel, us
            assert ref_total is not None and ref_cell is not None
            lit = ref_total > 0.0
            d = (tot - ref_total)[lit] * 100.0
            dc = np.abs(cel - ref_cell)[lit] * 100.0
            label = 'full 1.25° × 1°' if factor == 1 else f'coarsened × {factor}'
            diffs = (
                f'{np.abs(d).max():>13.3f}{math.sqrt(float(np.mean(d**2))):>12.3f}'
                f'{dc.max():>14.3f}'
                if d.size
                else f"{'n/a':>13}{'n/a':>12}{'n/a':>14}"
            )
            print(
                f'    {r.scenario:<16}{label:<18}{m.n_lat * m.n_lon:>7}'
                f'{us:>9.0f}{np.percentile(times, 99) * 1e6:>9.0f}'
                f'{base_us / us:>9.1f}{diffs}'
            )
        print(
            f"    {'':<16}sunlit steps {int(lit.sum())} of {len(calls)}; peak total albedo "
            f'{ref_total.max() * 100:.1f} % of the solar constant'
        )
    print()


# --- (c) node level ------------------------------------------------------------------------


LOG_LINE = re.compile(r'\[INFO\] \[(\d+\.\d+)\] \[truth_sim\]: (scenario .*)')


def node_alone(scenario: str, duration_s: float, log_dir: Path, map_file: str) -> float:
    """Seconds between the start-up and completion log lines of a factor-0 run nobody watches."""
    from ipss_ros.tools.stack import Stack

    stack = Stack(log_dir)
    try:
        handle = stack.start(
            'truth_sim',
            'real_time_factor:=0.0',
            f'scenario:={scenario}',
            f'duration_s:={duration_s:.1f}',
            f'albedo_map_file:={map_file}',
        )
        code = handle.proc.wait(timeout=600.0)
    finally:
        stack.stop()
    t_log = [float(t) for t, _ in LOG_LINE.findall(handle.log_text())]
    if code != 0 or len(t_log) < 2:
        raise RuntimeError(f'truth_sim failed (exit {code}):\n{handle.log_text()}')
    return t_log[-1] - t_log[0]


def node_run(scenario: str, duration_s: float, log_dir: Path, map_file: str) -> dict[str, Any]:
    """
    One ``truth_sim`` run as fast as possible, watched on every topic of its docstring.

    The node publishes from its first tick, before discovery has matched any subscriber, so
    it is started with a real-time factor of 1e-6 (it publishes epoch 0 and then waits), and
    switched to 0 through its parameter service once every topic has matched.
    """
    from ipss_ros.nodes import truth_sim
    from ipss_ros.tools.stack import Stack
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    topics = {}
    for topic, pkg, name in re.findall(
        r'``(/?[a-z0-9_/]+)`` \(``([a-z0-9_]+)/([A-Za-z0-9]+)``\)', truth_sim.__doc__ or ''
    ):
        topics[topic] = getattr(__import__(f'{pkg}.msg', fromlist=[name]), name)
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bench_truth_sim_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    qos = QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE
    )
    seen: dict[int, int] = defaultdict(int)
    done_at: dict[int, float] = {}
    n_msgs = [0]

    def on_msg(msg: Any) -> None:
        s = msg.clock if hasattr(msg, 'clock') else msg.header.stamp
        k = s.sec * 1_000_000_000 + s.nanosec
        seen[k] += 1
        n_msgs[0] += 1
        if seen[k] == len(topics):
            done_at[k] = time.monotonic()

    subs = [node.create_subscription(t, name, on_msg, qos) for name, t in topics.items()]
    setter = node.create_client(SetParameters, '/truth_sim/set_parameters')
    stack = Stack(log_dir)
    try:
        handle = stack.start(
            'truth_sim',
            'real_time_factor:=0.000001',
            f'scenario:={scenario}',
            f'duration_s:={duration_s:.1f}',
            f'albedo_map_file:={map_file}',
        )
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not (
            setter.service_is_ready() and all(s.get_publisher_count() for s in subs)
        ):
            executor.spin_once(timeout_sec=0.05)
        if not setter.service_is_ready():
            raise RuntimeError(f'truth_sim did not come up:\n{handle.log_text()}')
        go = ParameterMsg(
            name='real_time_factor',
            value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=0.0),
        )
        t_go, t_go_mono = time.time(), time.monotonic()
        fut = setter.call_async(SetParameters.Request(parameters=[go]))
        while handle.proc.poll() is None and time.monotonic() < deadline + 600.0:
            executor.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 1.0  # drain
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        ok = fut.done() and fut.result().results[0].successful
        code = handle.proc.wait(timeout=30.0)
        log = handle.log_text()
    finally:
        stack.stop()
        for s in subs:
            node.destroy_subscription(s)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    lines = LOG_LINE.findall(log)
    t_end = [float(t) for t, m in lines if m.startswith('scenario complete')]
    complete = sorted(done_at.values())
    return {
        'scenario': scenario,
        'epochs': int(round(duration_s)) + 1,
        'exit': code if ok else f'{code}!',
        'topics': len(topics),
        'complete': len(complete),
        'messages': n_msgs[0],
        'rx_rate': (
            (len(complete) - 1) / (complete[-1] - complete[0]) if len(complete) > 1 else math.nan
        ),
        'node_span_s': t_end[0] - t_go if t_end else math.nan,
        'go_to_last_s': complete[-1] - t_go_mono if complete else math.nan,
        'end_line': lines[-1][1] if lines else '',
        'alone_s': node_alone(scenario, duration_s, log_dir / 'alone', map_file),
    }


def print_node(runs: list[dict[str, Any]], map_label: str) -> None:
    print(
        '(c) truth_sim node, real_time_factor 0, one subscriber on every topic (RELIABLE, depth '
        f'10000); albedo map: {map_label}'
    )
    head = (
        f"    {'scenario':<24}{'epochs':>7}{'topics':>7}{'complete rx':>12}"
        f"{'msgs rx':>9}{'rx epochs/s':>12}{'rx RTF':>8}"
        f"{'go→last s':>10}{'RTF':>7}{'node s':>8}{'exit':>5}"
    )
    print(head)
    print('    ' + '-' * (len(head) - 4))
    for r in runs:
        print(
            f"    {r['scenario']:<24}{r['epochs']:>7}{r['topics']:>7}{r['complete']:>12}"
            f"{r['messages']:>9}{r['rx_rate']:>12.0f}"
            f"{r['rx_rate']:>7.0f}×{r['go_to_last_s']:>10.2f}"
            f"{r['epochs'] / r['go_to_last_s']:>6.0f}×{r['node_span_s']:>8.2f}{r['exit']:>5}"
        )
        print(
            f"    {'':<24}node: {r['end_line']}; baseline, the same run with no subscriber: "
            f"{r['alone_s']:.2f} s, "
            f"{r['epochs'] / r['alone_s']:.0f} epochs/s = {r['epochs'] / r['alone_s']:.0f}×"
        )
    print(
        '    started at factor 1e-6 (epoch 0 goes out before discovery) and set to 0 once every '
        'topic matched;'
    )
    print(
        '    complete rx: epochs that arrived on every topic; rx epochs/s over their arrival '
        'span (1 epoch = 1 s simulated);'
    )
    print(
        '    go→last s: from the switch to factor 0 to the last complete epoch received, RTF = '
        'epochs / that;'
    )
    print(
        "    node s: from the switch to the node's 'scenario complete' log line (includes its "
        'wait for the last acks)'
    )
    print()


# --- main ----------------------------------------------------------------------------------


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument(
        '--scenarios',
        nargs='+',
        default=['equinox_ltdn12', 'equinox_ltdn18'],
        help='scenarios of part (a)/(b)',
    )
    ap.add_argument(
        '--epochs', type=int, default=0, help='epochs per core run; 0 = one orbit (default)'
    )
    ap.add_argument(
        '--stride', type=int, default=5, help='replay every N-th albedo call in part (b)'
    )
    ap.add_argument('--skip-node', action='store_true', help='skip part (c)')
    ap.add_argument(
        '--builtin-map',
        action='store_true',
        help='use the built-in zonal map instead of the shipped TOMS map',
    )
    args = ap.parse_args()
    header()
    if not args.builtin_map:
        map_file, map_label = '', 'TOMS-EP mean map shipped with the package'
        refl_map = load_packaged_toms_map()
    else:
        map_file, map_label = simulation.ZONAL_MAP, 'built-in zonal fallback (--builtin-map)'
        refl_map = fallback_map()
    epochs = args.epochs
    if epochs <= 0:
        probe = Simulator(sim_config(args.scenarios[0], duration_s=1.0, albedo=False, map_file=''))
        epochs = int(round(probe.orbit.period_s))
    core_run(
        args.scenarios[0], epochs=50, albedo=True, map_file=map_file
    )  # warm-up: library caches, first-call costs
    results = []
    for sc in args.scenarios:
        for albedo in (True, False):
            results.append(core_run(sc, epochs=epochs, albedo=albedo, map_file=map_file))
    print_core(results, map_label)
    print_resolution(results, refl_map, args.stride)
    if not args.skip_node:
        with tempfile.TemporaryDirectory() as tmp:
            runs = [
                node_run('changsha_pass_20210325', 517.0, Path(tmp) / 'pass', map_file),
                node_run('equinox_ltdn12', float(epochs - 1), Path(tmp) / 'orbit', map_file),
            ]
        print_node(runs, map_label)
    load = os.getloadavg()
    print(f'load average at the end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
