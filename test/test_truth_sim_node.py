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
Integration tests of the ``truth_sim`` node (the launch_testing pattern without launch_testing).

The node runs as a subprocess with ``config/qsat.yaml`` and node-qualified overrides (``-p
truth_sim:key:=value``, which match the node ``/truth_sim`` only; the namespaced runs get their
overrides in their own params file). A test-side rclpy node on a private ``Context`` subscribes to
every topic the node's module docstring lists (the list is parsed from the docstring, and must
equal what the running node advertises) *before* the node starts, waits for matching, and asserts
on what arrives after it: the node publishes from its first timer tick, so the first epochs may go
out before discovery completes (up to about 3 s on this platform).

Runs (each finishes inside its fixture, so no two groups share the graph):

* ``main_run``: the Changsha pass, 150 s at ``real_time_factor`` 20 with every topic
  watched; it must end by itself (``exit_when_done``) with exit code 0.
* ``group_run``: five runs in parallel, each in its own namespace with its own params file
  (a block ``/<ns>/truth_sim``): seeds 1, 1 and 2 at
  factor 10 (determinism, then SIGINT mid-run; the default albedo is the TOMS map shipped with
  the package), seed 1 with the built-in zonal model (``albedo_map_file: zonal``) and,
  unobserved, 600 s as fast as possible (factor 0).
* bad configurations, started in parallel: exit code 2 and the key in the log.

Independent expectations: the Sun's direction and distance from the Astronomical Almanac's
low-precision solar formulae (not skyfield), the orbit speed from vis-viva, the Earth's
field range from the IGRF's known extremes, and noise statistics from the parameters.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
import importlib
import math
from pathlib import Path
import re
import signal
import subprocess
import sys
import time
from typing import Any

from conftest import node_env, NodeProcess, REPO_ROOT, spin_until
from ipss_ros.core.frames import angle_between_rad, quat_to_dcm
from ipss_ros.nodes import truth_sim
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
import yaml

CONFIG = REPO_ROOT / 'config' / 'qsat.yaml'
SCENARIOS = REPO_ROOT / 'config' / 'scenarios.yaml'
PARAMS = yaml.safe_load(CONFIG.read_text(encoding='utf-8'))
SIM_PARAMS = PARAMS['/**/truth_sim']['ros__parameters']

#: 2021-03-25T03:04:45Z, the start of the Changsha pass (`date -u -d 2021-03-25T03:04:45Z +%s`).
EPOCH_NS = 1_616_641_485 * 1_000_000_000
NS = 1_000_000_000
MAIN_RTF = 20.0
MAIN_DURATION_S = 150.0
GROUP_RTF = 10.0
FAST_DURATION_S = 600.0
N_CELLS = 16
ADC_NOISE_V = SIM_PARAMS['adc_frame_noise_v']  # 5 mV (Table 2)
THERMISTOR_NOISE_C = SIM_PARAMS['thermistor_noise_c']
MAG_NOISE_T = SIM_PARAMS['magnetometer_noise_t']  # 250 nT (Table 3)
GNSS_POS_NOISE_M = SIM_PARAMS['gnss_position_noise_m']
GNSS_VEL_NOISE_M_S = SIM_PARAMS['gnss_velocity_noise_m_s']
LSB_V = SIM_PARAMS['adc_reference_voltage_v'] / 2 ** SIM_PARAMS['adc_bits']
MU_M3_S2 = 3.986004418e14  # IERS / WGS-84 value, independent of the sgp4 constants
A_M = 6871e3  # Table 1
SOLAR_LX = 128_000.0  # illuminance of the Sun at 1 au
MATCH_TIMEOUT_S = 15.0
EXIT_TIMEOUT_S = 20.0
QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE
)
#: ``topic`` (``package/Type``) entries of the node's module docstring.
DOC_TOPIC = re.compile(r'``(/?[a-z0-9_]+(?:/[a-z0-9_]+)*)`` \(``([a-z0-9_]+)/([A-Za-z0-9]+)``\)')
LOG_STAMP = re.compile(r'\[INFO\] \[(\d+\.\d+)\] \[[^]]*truth_sim\]: (scenario .*)')


def documented_topics() -> dict[str, type]:
    """Topic → message class, from the ``truth_sim`` module docstring."""
    out = {}
    for topic, pkg, name in DOC_TOPIC.findall(truth_sim.__doc__ or ''):
        out[topic] = getattr(importlib.import_module(f'{pkg}.msg'), name)
    return out


TOPICS = documented_topics()


def stamp_ns(msg: Any) -> int:
    s = msg.clock if hasattr(msg, 'clock') else msg.header.stamp
    return s.sec * NS + s.nanosec


# --- the Sun from the Astronomical Almanac's low-precision formulae (±0.01°, ±1e-4 au) ----


def almanac_sun(t_ns: int) -> tuple[np.ndarray, float]:
    """
    Return the unit Earth→Sun vector in J2000 (≈ GCRS) axes and the Sun's distance [au].

    The almanac's longitude is of the mean equinox of date; subtracting the general precession
    in longitude (5029.0966″ per Julian century) and using the J2000 obliquity refers it to
    J2000 to within ~0.005° over two decades (the ecliptic itself moves by 47″ per century).
    """
    n = (
        (t_ns / NS + 37.0 + 32.184) / 86400.0 + 2440587.5 - 2451545.0
    )  # TT days from J2000 (TAI−UTC = 37 s)
    g = math.radians((357.528 + 0.9856003 * n) % 360.0)
    lam_deg = (280.460 + 0.9856474 * n) % 360.0 + 1.915 * math.sin(g) + 0.020 * math.sin(2 * g)
    lam = math.radians(lam_deg - 5029.0966 / 3600.0 * n / 36525.0)
    eps = math.radians(23.4392911)
    r_au = 1.00014 - 0.01671 * math.cos(g) - 0.00014 * math.cos(2 * g)
    return (
        np.array([math.cos(lam), math.cos(eps) * math.sin(lam), math.sin(eps) * math.sin(lam)]),
        r_au,
    )


# --- test-side plumbing ------------------------------------------------------------------


@dataclass
class Probe:
    """A test node on a private context that stores every message by stamp, per topic."""

    name: str
    context: Any = None
    node: Any = None
    executor: Any = None
    msgs: dict[str, dict[int, Any]] = field(default_factory=dict)
    arrival: dict[str, dict[int, float]] = field(default_factory=dict)
    subs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(self.name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def watch(self, topic: str, msg_type: type) -> None:
        store, when = self.msgs.setdefault(topic, {}), self.arrival.setdefault(topic, {})

        def on_msg(msg: Any) -> None:
            k = stamp_ns(msg)
            assert k not in store, f'{topic}: stamp {k} twice'
            store[k] = msg
            when[k] = time.monotonic()

        self.subs[topic] = self.node.create_subscription(msg_type, topic, on_msg, QOS)

    def matched(self) -> bool:
        return all(s.get_publisher_count() > 0 for s in self.subs.values())

    def spin_until(self, cond: Callable[[], object], timeout: float) -> bool:
        return spin_until(self.executor, cond, timeout)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def start_sim(
    log_path: Path, *overrides: str, params_file: Path = CONFIG, ns: str = ''
) -> NodeProcess:
    """
    ``python -m ipss_ros.nodes.truth_sim`` with node-qualified ``-p`` overrides.

    (``key:=value``).
    """
    argv = [
        sys.executable,
        '-m',
        'ipss_ros.nodes.truth_sim',
        '--ros-args',
        '--params-file',
        str(params_file),
    ]
    for o in overrides:
        argv += ['-p', f'truth_sim:{o}']
    if ns:
        argv += ['-r', f'__ns:=/{ns}', '-r', f'/clock:=/{ns}/clock']
    return NodeProcess(argv, env=node_env(), cwd=REPO_ROOT, log_path=log_path)


def namespaced_params(path: Path, ns: str, **overrides: Any) -> Path:
    """
    Return a params file for ``/<ns>/truth_sim``.

    Qsat.yaml's shared block and its ``truth_sim`` block.
    """
    path.write_text(
        yaml.safe_dump(
            {
                '/**': PARAMS['/**'],
                f'/{ns}/truth_sim': {'ros__parameters': {**SIM_PARAMS, **overrides}},
            }
        ),
        encoding='utf-8',
    )
    return path


def log_span_s(text: str) -> tuple[float, str]:
    """Return the seconds from the start-up line to the 'scenario complete' line, and that line."""
    lines = LOG_STAMP.findall(text)
    start = [float(t) for t, m in lines if not m.startswith('scenario complete')]
    end = [(float(t), m) for t, m in lines if m.startswith('scenario complete')]
    assert start and end, text
    return end[0][0] - start[0], end[0][1]


def vec3(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def quat(q: Any) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w])


# --- the main run: every topic -----------------------------------------------------------


@dataclass
class MainRun:
    probe: Probe
    proc: NodeProcess
    exit_code: int
    advertised: dict[str, list[str]]
    last_ns: int

    def common(self) -> list[int]:
        """Stamps received on every topic (after each topic matched)."""
        sets = [set(m) for m in self.probe.msgs.values()]
        return sorted(set.intersection(*sets))

    def series(self, topic: str) -> list[Any]:
        return [self.probe.msgs[topic][k] for k in self.common()]


@pytest.fixture(scope='module')
def main_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[MainRun]:
    probe = Probe('test_truth_sim_probe')
    for topic, msg_type in TOPICS.items():
        probe.watch(topic, msg_type)
    last_ns = EPOCH_NS + int(MAIN_DURATION_S) * NS
    proc = start_sim(
        tmp_path_factory.mktemp('main') / 'truth_sim.log',
        f'real_time_factor:={MAIN_RTF}',
        f'duration_s:={MAIN_DURATION_S}',
    )
    try:
        assert probe.spin_until(probe.matched, MATCH_TIMEOUT_S), f'no match:\n{proc.log_text()}'
        advertised: dict[str, list[str]] = {}

        def graph() -> bool:
            names = probe.node.get_node_names_and_namespaces()
            if ('truth_sim', '/') in names:
                advertised.update(
                    probe.node.get_publisher_names_and_types_by_node('truth_sim', '/')
                )
            return bool(advertised)

        assert probe.spin_until(graph, MATCH_TIMEOUT_S)
        budget = MAIN_DURATION_S / MAIN_RTF + EXIT_TIMEOUT_S
        assert probe.spin_until(lambda: all(last_ns in m for m in probe.msgs.values()), budget), (
            {t: len(m) for t, m in probe.msgs.items()},
            proc.log_text(),
        )
        # exit_when_done: the process goes away by itself once the last epoch is delivered
        deadline = time.monotonic() + EXIT_TIMEOUT_S
        while proc.proc.poll() is None and time.monotonic() < deadline:
            probe.executor.spin_once(timeout_sec=0.05)
        code = proc.proc.poll()
        assert code is not None, 'the node did not exit after its last epoch'
        yield MainRun(
            probe=probe, proc=proc, exit_code=code, advertised=advertised, last_ns=last_ns
        )
    finally:
        proc.close()
        probe.close()


def test_docstring_lists_every_advertised_topic(main_run: MainRun) -> None:
    assert len(TOPICS) >= 10 and '/clock' in TOPICS
    own = {
        ('/' + t if not t.startswith('/') else t): f'{c.__module__.split(".")[0]}/msg/{c.__name__}'
        for t, c in TOPICS.items()
    }
    advertised = {
        t: types[0]
        for t, types in main_run.advertised.items()
        if t not in ('/rosout', '/parameter_events')
    }
    assert advertised == own


def test_every_topic_publishes_the_same_epochs_up_to_the_last(main_run: MainRun) -> None:
    common = main_run.common()
    # discovery takes ~3 s of the 7.5 s run (measured: 2.7-2.9 s); at least 60 epochs must remain
    assert len(common) >= 60, {t: len(m) for t, m in main_run.probe.msgs.items()}
    assert common[-1] == main_run.last_ns
    for topic, store in main_run.probe.msgs.items():
        stamps = sorted(store)
        # once matched, a topic loses nothing (reliable, deep queues): contiguous up to the end
        assert stamps == list(range(stamps[0], main_run.last_ns + 1, NS)), topic
        assert stamps[0] >= EPOCH_NS and (stamps[0] - EPOCH_NS) % NS == 0, topic


def test_clock_is_the_stamp_strictly_increasing_at_1hz(main_run: MainRun) -> None:
    clock = main_run.probe.msgs['/clock']
    arrival = main_run.probe.arrival['/clock']
    stamps = sorted(clock, key=lambda k: arrival[k])  # in order of arrival
    assert np.all(np.diff(stamps) == NS)  # strictly increasing, 1 s of simulated time apart
    # every message of an epoch carries the /clock time of that epoch
    common = main_run.common()
    window = set(range(common[0], main_run.last_ns + 1, NS))
    for topic, store in main_run.probe.msgs.items():
        assert set(store) & window == set(clock) & window == window, topic


def test_real_time_factor_is_honoured(main_run: MainRun) -> None:
    arrival = main_run.probe.arrival['/clock']
    first, last = min(arrival), max(arrival)
    sim_s = (last - first) / NS
    assert sim_s >= 59.0
    rtf = sim_s / (arrival[last] - arrival[first])
    assert 0.75 * MAIN_RTF <= rtf <= 1.25 * MAIN_RTF, rtf
    span, _ = log_span_s(main_run.proc.log_text())
    # the node's own start-to-end time never runs ahead of the factor (7.5 s for 150 s at 20); its
    # end includes the wait for the last acknowledgements (up to a heartbeat period, ~3 s)
    assert 0.75 * MAIN_DURATION_S / MAIN_RTF <= span, span


def test_exit_when_done_exits_zero_after_the_last_epoch(main_run: MainRun) -> None:
    text = main_run.proc.log_text()
    assert main_run.exit_code == 0, text
    _, line = log_span_s(text)
    n = int(MAIN_DURATION_S) + 1
    assert line == f'scenario complete: {n} epochs published', line  # all acknowledged
    assert 'Traceback' not in text and 'WARN' not in text and 'ERROR' not in text


def test_raw_frames_are_plausible_and_match_the_truth_within_adc_noise(main_run: MainRun) -> None:
    raw, true = main_run.series('ipss/raw'), main_run.series('truth/cell_voltage')
    for m in raw + true:
        assert len(m.cell_voltage) == N_CELLS and len(m.cell_temperature) == N_CELLS
        assert m.header.frame_id == SIM_PARAMS['body_frame_id']
        assert math.isnan(m.voltage) and math.isnan(m.current) and m.present
    v = np.array([m.cell_voltage for m in raw], dtype=float)
    v_true = np.array([m.cell_voltage for m in true], dtype=float)
    t = np.array([m.cell_temperature for m in raw], dtype=float)
    t_true = np.array([m.cell_temperature for m in true], dtype=float)
    # ADC range 0 … V_ref; a lit cell gives at most ~0.34 V direct + albedo (Fig. 18a), well below
    # the 0.45 V knee of Fig. 4. The best-lit of 16 cells is within ~35° of the Sun: > 0.25 V.
    assert v.min() >= 0.0 and v.max() < 0.45
    assert np.all(v.max(axis=1) > 0.25)
    # Fig. 18b: -25…25 °C on orbit; the pass starts from the thermal model's initial state
    assert -40.0 < t.min() and t.max() < 60.0
    # measured − true: 5 mV 1σ frame noise (Table 2); away from the ADC's zero clip
    lit = v_true > 0.02
    resid = (v - v_true)[lit]
    n = resid.size
    assert n >= 200
    assert np.abs(resid).max() < 7.0 * ADC_NOISE_V + LSB_V  # P(|z| > 7) ≈ 3e-12 per sample
    # mean: 4 standard errors plus half an LSB of averaged quantisation bias
    assert abs(resid.mean()) < 4.0 * ADC_NOISE_V / math.sqrt(n) + LSB_V / 2
    # std: standard error 1/√(2n) ≤ 5 % for n ≥ 200, so ±20 % is a 4σ bound
    assert 0.8 * ADC_NOISE_V < resid.std() < 1.2 * ADC_NOISE_V, resid.std()
    dt = (t - t_true).ravel()
    assert 0.8 * THERMISTOR_NOISE_C < dt.std() < 1.2 * THERMISTOR_NOISE_C, dt.std()
    # the albedo part of each true voltage is a non-negative part of it, and the day-side
    # pass lights some Earth-facing cells with albedo in every epoch
    alb = np.array([m.cell_voltage for m in main_run.series('truth/albedo_voltage')], dtype=float)
    assert np.all(alb >= 0.0) and np.all(alb <= v_true + 1e-6)
    assert np.all(alb.max(axis=1) > 0.005)


def test_magnetometer_tesla_body_frame_with_table3_noise(main_run: MainRun) -> None:
    meas, true = main_run.series('magnetometer'), main_run.series('truth/magnetic_field')
    b = np.array([vec3(m.magnetic_field) for m in meas])
    b_true = np.array([vec3(m.magnetic_field) for m in true])
    # |B| at 500 km: ~18 µT (South Atlantic Anomaly) … ~55 µT (magnetic poles): tesla, not nT/G
    assert np.all(
        (18e-6 < np.linalg.norm(b_true, axis=1)) & (np.linalg.norm(b_true, axis=1) < 60e-6)
    )
    for m in meas:
        assert m.header.frame_id == SIM_PARAMS['body_frame_id']
        np.testing.assert_allclose(
            np.reshape(m.magnetic_field_covariance, (3, 3)), np.eye(3) * MAG_NOISE_T**2, rtol=1e-12
        )
    d = b - b_true
    assert np.abs(d).max() < 6.0 * MAG_NOISE_T  # P(|z| > 6) ≈ 2e-9 per sample
    # ≥ 180 samples (60 epochs × 3 axes): standard error of the std 1/√360 ≈ 5 %, ±25 % ≈ 4.7σ
    assert 0.75 * MAG_NOISE_T < d.std() < 1.25 * MAG_NOISE_T


def test_truth_attitude_sun_vector_and_gnss_are_consistent(main_run: MainRun) -> None:
    body, inertial = SIM_PARAMS['body_frame_id'], SIM_PARAMS['inertial_frame_id']
    n_rad_s = math.sqrt(MU_M3_S2 / A_M**3)
    for k, att, sun, gnss in zip(
        main_run.common(),
        main_run.series('truth/attitude'),
        main_run.series('truth/sun_vector'),
        main_run.series('gnss/odom'),
    ):
        assert (att.header.frame_id, att.child_frame_id) == (inertial, body)
        assert (gnss.header.frame_id, sun.header.frame_id) == (inertial, body)
        # Odometry: the twist is expressed in child_frame_id, so gnss/odom's child is the fix frame
        # whose axes are the inertial ones (orientation identity), not the body frame
        assert gnss.child_frame_id == SIM_PARAMS['gnss_frame_id'] != body
        assert quat(gnss.pose.pose.orientation).tolist() == [0.0, 0.0, 0.0, 1.0]
        q = quat(att.pose.pose.orientation)
        assert abs(np.linalg.norm(q) - 1.0) < 1e-9
        s_b = vec3(sun.vector)
        assert abs(np.linalg.norm(s_b) - 1.0) < 1e-9
        r_i = vec3(gnss.pose.pose.position)
        v_i = vec3(gnss.twist.twist.linear)
        r_true = vec3(att.pose.pose.position)
        rot = quat_to_dcm(q)  # v_i = R(q_ib) v_b
        # GNSS = truth + N(0, 5 m) / N(0, 0.05 m/s) per axis: |d|²/σ² ~ χ²(3) < 36 (P ≈ 1e-7)
        assert np.linalg.norm(r_i - r_true) < 6.0 * GNSS_POS_NOISE_M
        assert np.linalg.norm(v_i - rot @ vec3(att.twist.twist.linear)) < 6.0 * GNSS_VEL_NOISE_M_S
        # orbit radius: a = 6871 km, e = 0.0019 (Table 1) → 6858…6884 km, plus the J2 short-period
        # terms of a few km between mean (sgp4) and osculating elements
        r = np.linalg.norm(r_true)
        assert 6371e3 + 480e3 < r < 6371e3 + 520e3, r
        # vis-viva with a = 6871 km; J2 moves the osculating a by ≤ ~10 km, i.e. |v| by ≤ ~6 m/s
        assert abs(np.linalg.norm(v_i) - math.sqrt(MU_M3_S2 * (2.0 / r - 1.0 / A_M))) < 15.0
        # controlled Earth pointing (Z_b to nadir) from a 3° initial error: within 6°
        assert math.degrees(angle_between_rad(rot @ np.array([0.0, 0.0, 1.0]), -r_true)) < 6.0
        # body rate ≈ the orbit rate (the body turns once per orbit), not a tumble
        assert 0.5 * n_rad_s < np.linalg.norm(vec3(att.twist.twist.angular)) < 1.5 * n_rad_s
        # truth/sun_vector = R(q_ib)^T ŝ_i. Budget: almanac formula 0.01°, its reduction to J2000
        # 0.005°, annual aberration 0.006° (apparent vs geometric), the satellite's parallax
        # 0.003°: 0.05° bound (a frame or sign error would be tens of degrees)
        s_i, _ = almanac_sun(k)
        assert math.degrees(angle_between_rad(rot @ s_b, s_i)) < 0.05
        np.testing.assert_allclose(gnss.pose.covariance[0], GNSS_POS_NOISE_M**2)
        np.testing.assert_allclose(gnss.twist.covariance[0], GNSS_VEL_NOISE_M_S**2)
        assert quat(gnss.pose.pose.orientation).tolist() == [0.0, 0.0, 0.0, 1.0]


def test_illuminance_follows_the_sun_distance_in_sunlight(main_run: MainRun) -> None:
    for k, lux in zip(main_run.common(), main_run.series('truth/illuminance')):
        _, r_au = almanac_sun(k)
        # the Changsha pass is on the day side (no eclipse): 128 klx × (1 au / r)²; the almanac
        # distance is good to ~1e-4 au, i.e. 2e-4 relative in 1/r²: 1e-3 bound
        assert lux.illuminance == pytest.approx(SOLAR_LX / r_au**2, rel=1e-3)
        assert lux.header.frame_id == SIM_PARAMS['body_frame_id']


# --- a group of runs in parallel: determinism, SIGINT, the TOMS map, factor 0 ---------------


@dataclass
class GroupRun:
    raw: dict[str, dict[int, Any]]
    albedo: dict[str, dict[int, Any]]
    sigint_codes: dict[str, int]
    logs: dict[str, str]
    fast_code: int
    fast_log: str


DET_RUNS = {'det_a': {'seed': 1}, 'det_b': {'seed': 1}, 'det_c': {'seed': 2}}


@pytest.fixture(scope='module')
def group_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GroupRun]:
    tmp = tmp_path_factory.mktemp('group')
    runs = dict(DET_RUNS)
    runs['det_zonal'] = {'seed': 1, 'albedo_map_file': 'zonal'}
    probe = Probe('test_truth_sim_group_probe')
    for ns in runs:
        probe.watch(f'/{ns}/ipss/raw', TOPICS['ipss/raw'])
        probe.watch(f'/{ns}/truth/albedo_voltage', TOPICS['truth/albedo_voltage'])
    procs = {
        ns: start_sim(
            tmp / f'{ns}.log',
            ns=ns,
            params_file=namespaced_params(
                tmp / f'{ns}.yaml', ns, real_time_factor=GROUP_RTF, duration_s=300.0, **extra
            ),
        )
        for ns, extra in runs.items()
    }
    fast = start_sim(
        tmp / 'fast.log',
        ns='fast',
        params_file=namespaced_params(
            tmp / 'fast.yaml', 'fast', real_time_factor=0.0, duration_s=FAST_DURATION_S
        ),
    )
    try:
        assert probe.spin_until(probe.matched, 2 * MATCH_TIMEOUT_S), {
            ns: p.log_text() for ns, p in procs.items()
        }

        def enough() -> bool:
            common = set.intersection(*(set(m) for m in probe.msgs.values()))
            return len(common) >= 25

        assert probe.spin_until(enough, MATCH_TIMEOUT_S), {
            t: len(m) for t, m in probe.msgs.items()
        }
        assert all(p.proc.poll() is None for p in procs.values()), 'a run ended before the SIGINT'
        codes = {ns: p.stop(signal.SIGINT, timeout=EXIT_TIMEOUT_S) for ns, p in procs.items()}
        fast_code = fast.proc.wait(timeout=60.0)
        yield GroupRun(
            raw={ns: probe.msgs[f'/{ns}/ipss/raw'] for ns in runs},
            albedo={ns: probe.msgs[f'/{ns}/truth/albedo_voltage'] for ns in runs},
            sigint_codes=codes,
            logs={ns: p.log_text() for ns, p in procs.items()},
            fast_code=fast_code,
            fast_log=fast.log_text(),
        )
    finally:
        for p in (*procs.values(), fast):
            p.close()
        probe.close()


def _volts(store: dict[int, Any], stamps: list[int]) -> np.ndarray:
    return np.array([store[k].cell_voltage for k in stamps], dtype=float)


def test_same_seed_gives_identical_frames_other_seed_does_not(group_run: GroupRun) -> None:
    a, b, c = (group_run.raw[ns] for ns in DET_RUNS)
    common = sorted(set(a) & set(b) & set(c))[:20]
    assert len(common) == 20
    np.testing.assert_array_equal(_volts(a, common), _volts(b, common))
    np.testing.assert_array_equal(
        np.array([a[k].cell_temperature for k in common]),
        np.array([b[k].cell_temperature for k in common]),
    )
    np.testing.assert_array_equal(
        _volts(group_run.albedo['det_a'], common), _volts(group_run.albedo['det_b'], common)
    )
    # another seed: other hardware errors and other noise in every frame
    assert all(not np.array_equal(_volts(a, [k]), _volts(c, [k])) for k in common)


def test_sigint_mid_run_exits_zero(group_run: GroupRun) -> None:
    for ns, code in group_run.sigint_codes.items():
        text = group_run.logs[ns]
        assert code == 0, (ns, text)
        assert 'Traceback' not in text and 'scenario complete' not in text, (ns, text)


def test_as_fast_as_possible_beats_factor_20_and_exits_zero(group_run: GroupRun) -> None:
    assert group_run.fast_code == 0, group_run.fast_log
    span, line = log_span_s(group_run.fast_log)
    assert line == f'scenario complete: {int(FAST_DURATION_S) + 1} epochs published'
    # 600 s at factor 20 take 30 s; factor 0 must be faster, even while the four other runs
    # start up on the same two cores (measured: 1-2 s alone, about 7 s in this group)
    assert span < FAST_DURATION_S / MAIN_RTF, span


def test_default_albedo_is_the_shipped_toms_map(group_run: GroupRun) -> None:
    assert group_run.sigint_codes['det_zonal'] == 0, group_run.logs['det_zonal']
    common = sorted(set(group_run.albedo['det_a']) & set(group_run.albedo['det_zonal']))
    assert len(common) >= 20
    toms, zonal = _volts(group_run.albedo['det_a'], common), _volts(
        group_run.albedo['det_zonal'], common
    )
    # a measured map is not the zonal fallback: the albedo differs ...
    assert not np.allclose(zonal, toms, rtol=1e-3, atol=1e-6)
    # ... but the fallback is the zonal mean of that very map, so over a few hundred km of
    # track the totals agree within a factor of two (regional reflectivity 0.15…0.6 vs zonal ~0.3)
    assert 0.5 < toms.sum() / zonal.sum() < 2.0, toms.sum() / zonal.sum()


# --- bad configuration -------------------------------------------------------------------


def test_bad_configuration_stops_at_start_up(tmp_path: Path) -> None:
    scen = yaml.safe_load(SCENARIOS.read_text(encoding='utf-8'))
    low = tmp_path / 'low_orbit.yaml'
    low.write_text(
        yaml.safe_dump(
            {'low_orbit': {**scen['changsha_pass_20210325'], 'semi_major_axis_m': 6500000.0}}
        ),
        encoding='utf-8',
    )
    faults = ['nominal'] * (N_CELLS - 1) + ['melted']
    cases = {  # overrides → the key the log must name
        ('scenario:=nowhere',): 'scenario',
        ('albedo_map_file:=/nonexistent.dat',): 'albedo_map_file',
        (f'scenarios_file:={low}', 'scenario:=low_orbit'): 'semi_major_axis_m',  # perigee 122 km
        ('seed:=-1',): 'seed',  # rclpy's own range check
        ('cell_faults:=[stuck_max, stuck_max, stuck_max]',): 'cell_faults',  # 3 of 16
        ('cell_faults:=[' + ', '.join(faults) + ']',): 'cell_faults',  # unknown mode
        ('magnetometer_bias_t:=[1.0e-6, 0.0]',): 'magnetometer_bias_t',  # 2 values
        (
            'magnetometer_misalignment_rad:=[4.0, 0.0, 0.0]',
        ): 'magnetometer_misalignment_rad',  # |rotation| >= pi
    }
    procs = [
        (
            overrides,
            key,
            start_sim(
                tmp_path / f'bad{i}.log', *overrides, 'real_time_factor:=0.0', 'duration_s:=5.0'
            ),
        )
        for i, (overrides, key) in enumerate(cases.items())
    ]
    try:
        deadline = time.monotonic() + 30.0
        for overrides, key, proc in procs:
            try:
                code = proc.proc.wait(timeout=max(deadline - time.monotonic(), 1.0))
            except subprocess.TimeoutExpired:
                pytest.fail(f'{overrides}: still running after 30 s; log:\n{proc.log_text()}')
            text = proc.log_text()
            assert code == 2, (overrides, code, text)
            assert 'FATAL' in text and key in text and 'Traceback' not in text, (overrides, text)
            assert 'scenario complete' not in text
    finally:
        for _, _, proc in procs:
            proc.close()


def test_magnetometer_bias_and_misalignment_reach_the_model() -> None:
    # the parameter → model mapping (the model itself is tested in test_core_magfield.py)
    from truth import node_parameters

    values = {k: (None if v == [] else v) for k, v in node_parameters('truth_sim', CONFIG).items()}
    assert values['magnetometer_bias_t'] == [0.0, 0.0, 0.0] and values[
        'magnetometer_misalignment_rad'
    ] == [0.0, 0.0, 0.0]
    values.update(
        magnetometer_bias_t=[1e-6, -2e-6, 3e-7], magnetometer_misalignment_rad=[0.01, 0.0, -0.02]
    )
    mag = truth_sim.build_sim_config(values).magnetometer
    assert mag.bias_t == (1e-6, -2e-6, 3e-7) and mag.misalignment_rad == (0.01, 0.0, -0.02)
    assert mag.noise_t == values['magnetometer_noise_t']
