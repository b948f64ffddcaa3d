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
Cell health across frames (ipss_ros.core.sun.health): detection, isolation, recovery.

Truth: the shared generator (``test/truth.py``: eq. 6 through the core cell model, 5 mV
Gaussian noise, random directions, −25…60 °C) with the simulator's own fault model
(``CellFaults``) applied to the true currents; the reference of every accuracy assertion is
the same frames estimated with the failed cells disabled by hand.
"""

from __future__ import annotations

from dataclasses import replace

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.sim.ipss_sensor import CellFaults
from ipss_ros.core.sun.cell_model import i_max_a, photocurrent_a
from ipss_ros.core.sun.estimator import estimate_batch, OK
from ipss_ros.core.sun.health import (
    CellHealth,
    estimate_sequence,
    FAILED,
    HealthConfig,
    HEALTHY,
)
from ipss_ros.core.sun.kernel import cell_direct_a, cell_imax_a, P_KELLY_TH
import numpy as np
import pytest
import truth

CELLS = truth.cell_params()
EST = truth.estimator_config()
NOISE_V = 0.005


def faulty_frames(
    modes: list[str], *, n: int, seed: int, onset_s: float = 0.0, end_s: float = np.inf
):
    """
    Return (truth, voltages) of ``n`` random-direction frames with ``modes`` applied.

    Frame i is at t = i s.
    """
    rng = np.random.default_rng(seed)
    tr = truth.make_truth(CELLS, n=n, seed=seed, noise_v=0.0)
    faults = CellFaults(list(modes), onset_s=onset_s, end_s=end_s)
    cur = np.array(
        [
            faults.apply(tr.current_a[i], i_max_a(CELLS, tr.temp_c[i]), rng, float(i))
            for i in range(n)
        ]
    )
    return tr, cur * CELLS.sense_resistance_ohm + NOISE_V * rng.normal(size=cur.shape)


def modes_with(mode: str, cells: list[int]) -> list[str]:
    m = ['nominal'] * CELLS.n_cells
    for j in cells:
        m[j] = mode
    return m


def test_compiled_model_is_eq6() -> None:
    """
    Check the kernel's one compiled eq. 5 / eq. 6 against the numpy cell model (the oracle).

    The ML fit and the cell health both evaluate these two functions; the slope is checked
    against a central difference of the numpy model (1e-7 in n.s, away from the Kelly kink
    and from the zero-current angle: 1e-6 relative covers the difference's truncation).
    """
    rng = np.random.default_rng(1)
    s = truth.random_unit_vectors(rng, 50)
    t = rng.uniform(-25.0, 60.0, size=(50, CELLS.n_cells))
    cos_inc = s @ CELLS.normals_b.T
    expected = photocurrent_a(CELLS, cos_incidence=cos_inc, temp_c=t)
    rows, par = EST._kernel_rows, EST._kernel_params
    th = float(par[P_KELLY_TH])
    imax = np.array(
        [[cell_imax_a(rows, par, j, t[i, j]) for j in range(CELLS.n_cells)] for i in range(50)]
    )
    np.testing.assert_allclose(imax, i_max_a(CELLS, t), rtol=0.0, atol=1e-15)
    got = np.array(
        [
            [
                cell_direct_a(imax[i, j], rows[j, 6], cos_inc[i, j], np.cos(th), th)
                for j in range(CELLS.n_cells)
            ]
            for i in range(50)
        ]
    )
    np.testing.assert_allclose(got[..., 0], expected, rtol=0.0, atol=1e-15)
    h = 1e-7
    slope = (
        photocurrent_a(CELLS, cos_incidence=cos_inc + h, temp_c=t)
        - photocurrent_a(CELLS, cos_incidence=cos_inc - h, temp_c=t)
    ) / (2 * h)
    clear = (np.abs(np.arccos(np.clip(cos_inc, -1, 1)) - th) > 1e-4) & (expected > 1e-4)
    np.testing.assert_allclose(got[..., 1][clear], slope[clear], rtol=1e-6)
    assert np.all(got[..., 1][expected == 0.0] == 0.0)


@pytest.mark.parametrize('mode', ['dead', 'stuck_max', 'stuck_random', 'random'])
def test_three_failed_cells_detected_and_lived_without(mode: str) -> None:
    """
    Three failed cells in any mode.

    All excluded within 60 frames (the issue's target for the stuck modes; random directions give
    every cell many informative frames), no healthy cell excluded, and afterwards the same accuracy
    as the same frames with those cells disabled by hand.
    """
    bad = [2, 9, 12]
    tr, v = faulty_frames(modes_with(mode, bad), n=600, seed=7)
    seq = estimate_sequence(EST, voltage_v=v, temp_c=tr.temp_c)
    declared = {c.cell: i for i, c in seq.changes if c.failed}
    assert set(declared) == set(bad), declared
    assert max(declared.values()) < 60
    assert not any(
        not c.failed for _, c in seq.changes
    )  # a failed cell never agrees for 100 frames
    after = slice(max(declared.values()) + 1, None)
    enabled = np.ones(CELLS.n_cells, dtype=bool)
    enabled[bad] = False
    hand = estimate_batch(replace(EST, enabled=enabled), voltage_v=v, temp_c=tr.temp_c)
    e = seq.estimates
    # once the cells are excluded, the published fit IS the fit without them: same frames, same
    # numbers
    np.testing.assert_array_equal(e.valid[after], hand.valid[after])
    ok = e.valid[after]
    np.testing.assert_allclose(e.sun_b[after][ok], hand.sun_b[after][ok], rtol=0.0, atol=1e-12)
    assert seq.excluded[-1].tolist() == enabled.__invert__().tolist()


def test_no_false_exclusion_fault_free() -> None:
    """
    3000 fault-free frames.

    No cell is ever excluded (spurious disagreements need 10 net frames beyond 8σ; a healthy cell's
    residual is within the χ² test's 1e-6 limit).
    """
    tr, v = faulty_frames(['nominal'] * CELLS.n_cells, n=3000, seed=11)
    seq = estimate_sequence(EST, voltage_v=v, temp_c=tr.temp_c)
    assert seq.changes == ()
    assert not seq.excluded.any()
    plain = estimate_batch(EST, voltage_v=v, temp_c=tr.temp_c)
    np.testing.assert_array_equal(
        seq.estimates.reason, plain.reason
    )  # no frame lost to the consensus check


def test_intermittent_fault_recovers() -> None:
    """
    Check that a cell stuck at I_max from frame 100 to 300 is excluded, then used again.

    It is used again once it has agreed for ``recover_frames`` frames over enough sun motion
    (random directions: at once).
    """
    cfg = HealthConfig(recover_frames=50)
    tr, v = faulty_frames(modes_with('stuck_max', [5]), n=700, seed=3, onset_s=100.0, end_s=300.0)
    seq = estimate_sequence(EST, voltage_v=v, temp_c=tr.temp_c, cfg=cfg)
    events = [(i, c.cell, c.failed) for i, c in seq.changes]
    assert [e[1:] for e in events] == [(5, True), (5, False)], events
    failed_at, recovered_at = events[0][0], events[1][0]
    assert 100 <= failed_at < 160
    # informative frames of cell 5 (lit or predicted lit) are about half of all: 50 of them in <
    # 200 frames
    assert 300 + cfg.recover_frames <= recovered_at < 300 + 4 * cfg.recover_frames
    assert not seq.excluded[recovered_at + 1:].any()


def test_per_frame_equals_batch() -> None:
    """Check that the node's per-frame path and the batch pass give the same results and states."""
    tr, v = faulty_frames(modes_with('random', [0, 4, 8, 15]), n=300, seed=5)
    seq = estimate_sequence(EST, voltage_v=v, temp_c=tr.temp_c)
    health = CellHealth(EST)
    changes = []
    for i in range(300):
        fh = health.step(voltage_v=v[i].tolist(), temp_c=tr.temp_c[i].tolist())
        r = fh.result
        assert r.reason == seq.estimates.reason[i]
        if r.reason == OK:
            np.testing.assert_array_equal(np.array(r.sun_b), seq.estimates.sun_b[i])
            assert r.sigma_post_rad == seq.estimates.sigma_post_rad[i]
        np.testing.assert_array_equal(health.evidence, seq.evidence[i])
        changes.extend((i, c.cell, c.failed) for c in fh.changes)
    assert changes == [(i, c.cell, c.failed) for i, c in seq.changes]
    state = health.state
    assert set(np.flatnonzero(state == FAILED)) == {0, 4, 8, 15}
    assert np.all(state[[1, 2, 3]] != FAILED) and HEALTHY == 0


def test_masked_reading_is_not_judged() -> None:
    """
    Check that a reading the screening masked.

    (``usable`` False) gives no evidence, whatever it reads.
    """
    tr, v = faulty_frames(modes_with('stuck_max', [3]), n=200, seed=9)
    usable = np.ones_like(v, dtype=bool)
    usable[:, 3] = False
    seq = estimate_sequence(EST, voltage_v=v, temp_c=tr.temp_c, usable=usable)
    assert seq.changes == () and np.all(seq.evidence[:, 3] == 0.0)


@pytest.mark.parametrize(
    ('field', 'value', 'key'),
    [
        ('gate_sigma', 0.0, 'fdi_gate_sigma'),
        ('fail_evidence', 0.5, 'fdi_fail_evidence'),
        ('max_evidence', 5.0, 'fdi_max_evidence'),
        ('recover_frames', 0, 'fdi_recover_frames'),
        ('search_depth', 3, 'fdi_search_depth'),
        ('impossible_current_ratio', 1.0, 'fdi_impossible_current_ratio'),
    ],
)
def test_bad_health_config_names_the_parameter(field: str, value: float, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        HealthConfig(**{field: value})
    assert err.value.key == key


def test_fault_onset_and_end() -> None:
    """Check that faults act only in [onset, end): nominal before, faulty inside, nominal after."""
    faults = CellFaults(modes_with('dead', [1]), onset_s=10.0, end_s=20.0)
    cur = np.full(CELLS.n_cells, 0.1)
    imax = np.full(CELLS.n_cells, 0.169)
    rng = np.random.default_rng(0)
    assert faults.apply(cur, imax, rng, 9.99)[1] == 0.1
    assert faults.apply(cur, imax, rng, 10.0)[1] == 0.0
    assert faults.apply(cur, imax, rng, 19.99)[1] == 0.0
    assert faults.apply(cur, imax, rng, 20.0)[1] == 0.1
    with pytest.raises(ConfigError, match='cell_fault_end_s'):
        CellFaults(modes_with('dead', [1]), onset_s=5.0, end_s=5.0)


# --- the sun track (issue 15, Earth-pointing orbit rows) -------------------------------------


def slow_path(rates_deg_s: np.ndarray, seed: int = 3) -> np.ndarray:
    """Return sun directions turning about a fixed axis at ``rates_deg_s`` (one per 1-s frame)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    s0 = truth.random_unit_vectors(rng, 1)[0]
    axis = np.cross(s0, truth.random_unit_vectors(rng, 1)[0])
    angle = np.radians(np.cumsum(rates_deg_s))
    return Rotation.from_rotvec(angle[:, None] * (axis / np.linalg.norm(axis))).apply(s0)


@pytest.fixture(scope='module')
def orbit():
    """
    Simulate 900 s of the Earth-pointing equinox dawn-dusk orbit at 1 Hz.

    Shipped TOMS albedo, Table-2 hardware errors. The driver runs with the opt-in fixed albedo
    culling of 70 deg around nadir, where only 5 of the 10 cells used are ever lit (the hard
    rows of bench/bench_fdi.py --cull-deg 70).
    """
    from ipss_ros.core.sim import simulator as sim
    from ipss_ros.params.driver import build_config

    drv = truth.driver_parameters()
    drv['albedo_cull_angle_deg'] = 70.0
    cfg = build_config(drv)
    scenarios = sim.load_scenarios(sim.default_scenarios_path())
    scenario = replace(scenarios['equinox_ltdn18'], duration_s=900.0)
    simulator = sim.Simulator(sim.SimConfig(scenario=scenario, cells=cfg.estimator.cells, seed=15))
    steps = [simulator.step(k) for k in range(len(simulator))]
    return {
        'cfg': cfg,
        'simulator': simulator,
        'current': np.array([s.current_true_a for s in steps]),
        'temp': np.array([s.temp_true_c for s in steps]),
        'sun_b': np.array([s.sun_b for s in steps]),
        'visible': np.array([s.sun_visible_fraction for s in steps]),
    }


def orbit_faults(orbit: dict, modes: list[str], onset_s: float, seed: int):
    """Return (voltages, thermistor readings, faulty currents) through the simulator's sensing."""
    from ipss_ros.core.sim.ipss_sensor import sense

    sim_ = orbit['simulator']
    faults = CellFaults(list(modes), onset_s=onset_s)
    rng = np.random.default_rng(seed)
    n = orbit['current'].shape[0]
    v, tm, faulty = (np.empty((n, CELLS.n_cells)) for _ in range(3))
    for i in range(n):
        v[i], tm[i], faulty[i] = sense(
            sim_.true_cells,
            sim_.cfg.adc,
            faults,
            current_a=orbit['current'][i],
            temp_c=orbit['temp'][i],
            rng=rng,
            time_s=float(i),
        )
    return v, tm, faulty


def two_lit_two_dark(orbit: dict) -> list[int]:
    """Return four used cells: two of the five lit ones and two never lit."""
    est = orbit['cfg'].estimator
    used = np.flatnonzero(est.enabled)
    lit_share = (orbit['current'][:, used] >= est.min_current_a).mean(axis=0)
    lit, dark = used[lit_share > 0.9], used[lit_share == 0.0]
    assert lit.size == 5 and dark.size >= 2, (lit, dark)  # the scenario: 5 of the 10 used lit
    return [int(lit[0]), int(lit[1]), int(dark[-2]), int(dark[-1])]


@pytest.mark.parametrize(('mode', 'seed'), [('stuck_max', 1), ('stuck_random', 2), ('random', 3)])
def test_orbit_four_failed_cells_two_of_them_lit(orbit: dict, mode: str, seed: int) -> None:
    """
    Check four failed cells, two of the five lit ones and two dark ones, from 300 s on.

    Every published vector stays within 3 of its own sigma (honest sigma: the chance of a 2-D
    Gaussian error beyond 3 sigma is exp(-9) = 1.2e-4 a frame, 0.07 expected in these 600
    frames); every failed cell whose fault moves its current beyond the gate is excluded
    within 60 frames of the onset (issue target); no healthy cell is excluded; and, where the
    three healthy lit cells see the Sun, at most 2 x fdi_fail_evidence frames go unanswered
    (the frames before the exclusion, which are refused).
    """
    est = orbit['cfg'].estimator
    health = orbit['cfg'].health
    bad = two_lit_two_dark(orbit)
    onset = 300
    v, tm, faulty = orbit_faults(orbit, modes_with(mode, bad), float(onset), seed)
    stamps = np.arange(v.shape[0], dtype=float)
    seq = estimate_sequence(est, voltage_v=v, temp_c=tm, stamp_s=stamps, cfg=health)
    e = seq.estimates
    err = truth.angular_error_rad(e.sun_b, orbit['sun_b'])
    with np.errstate(invalid='ignore'):
        over = e.valid & (err > 3.0 * e.sigma_post_rad)
    assert not over[onset:].any(), (np.flatnonzero(over), np.degrees(err[over]))
    sigma_a = np.sqrt(est.current_noise_a**2 + est.model_error_a**2)
    true = orbit['current']
    lit = (true >= est.min_current_a) | (faulty >= est.min_current_a)
    moved = (np.abs(faulty - true) > health.gate_sigma * sigma_a) & lit
    observable = [j for j in bad if moved[onset:, j].any()]
    declared = {c.cell: i for i, c in seq.changes if c.failed}
    assert set(declared) <= set(bad), declared  # no healthy cell excluded
    for j in observable:
        assert j in declared and declared[j] - onset < 60, (j, declared)
    healthy_lit = true * (orbit['visible'][:, None] > 0.999) >= est.min_current_a
    healthy_lit[:, bad] = False
    healthy_lit[:, ~est.enabled] = False
    seeable = healthy_lit.sum(axis=1) >= 3
    seeable[:onset] = False
    assert np.sum(seeable & ~e.valid) <= 2 * health.fail_evidence


def test_orbit_without_track_publishes_wrong_vectors(orbit: dict) -> None:
    """
    Show that the orbit case above is beyond the per-frame consensus alone.

    With the track off (fdi_track_confirm_frames 0), two lit and two dark cells stuck at I_max
    outvote the three healthy lit cells: vectors tens of sigma off are published.
    """
    est = orbit['cfg'].estimator
    v, tm, _ = orbit_faults(orbit, modes_with('stuck_max', two_lit_two_dark(orbit)), 300.0, 1)
    cfg = replace(orbit['cfg'].health, track_confirm_frames=0)
    stamps = np.arange(v.shape[0], dtype=float)
    e = estimate_sequence(est, voltage_v=v, temp_c=tm, stamp_s=stamps, cfg=cfg).estimates
    err = truth.angular_error_rad(e.sun_b, orbit['sun_b'])
    with np.errstate(invalid='ignore'):
        assert np.sum(e.valid[300:] & (err[300:] > 3.0 * e.sigma_post_rad[300:])) > 100


@pytest.mark.parametrize('slew_deg_s', [1.0, 8.0])
def test_slew_is_not_a_fault(slew_deg_s: float) -> None:
    """
    Slew at 1 or 8 deg/s after a confirmed track (its rate prior 0.1 deg/s, max rate 10 deg/s).

    No cell gains any evidence (every cell moves gradually: no step), no published vector is
    more than 3 sigma off, and fewer than 80 frames are lost while the track re-acquires (each
    time the fit leaves the track: until most cells have departed, fdi_track_reacquire_frames
    10, then the new track's confirmation; measured 45 and 11 frames of the 600 and 630, 48 and
    11 with the fixed process noise: an instantaneous rate step of 1 deg/s is beyond what the
    adapted process noise follows before the fits leave the gate).
    """
    slew_s = int(60 / slew_deg_s * 5) if slew_deg_s < 5 else 30
    rates = np.r_[np.full(300, 0.05), np.full(slew_s, slew_deg_s), np.full(300, 0.05)]
    s = slow_path(rates)
    tr = truth.make_truth(CELLS, n=len(s), seed=5, noise_v=NOISE_V, sun_b=s, temp_c=20.0)
    stamps = np.arange(len(s), dtype=float)
    seq = estimate_sequence(EST, voltage_v=tr.voltage_v, temp_c=tr.temp_c, stamp_s=stamps)
    e = seq.estimates
    assert seq.changes == () and seq.evidence.max() == 0.0
    err = truth.angular_error_rad(e.sun_b, s)
    with np.errstate(invalid='ignore'):
        assert not np.any(e.valid & (err > 3.0 * e.sigma_post_rad))
    lit3 = (tr.current_a >= EST.min_current_a).sum(axis=1) >= 3
    assert np.sum(lit3 & ~e.valid) < 80


@pytest.mark.parametrize(('gain', 'lost_max'), [(0.1, 0), (0.0, None)])
def test_tumble_loses_no_fit(gain: float, lost_max: int | None) -> None:
    """
    A body-frame Sun rate varying between 0 and 0.6 deg/s (the tumble of the sample pass' regime).

    Truth: the Sun turning about a fixed axis at 0.3 + 0.3 sin(2 pi t / 120 s) deg/s. With the
    process noise adapted from the innovations (fdi_track_adapt_gain 0.1, the default) the
    track stays confirmed (> 90 % of the frames) and refuses no fit the same frames give
    without a track (no stamps), and no cell gains evidence. With the fixed process noise
    (gain 0) the same frames lose more than 100 fits (measured 306 of 600): the test of what
    the adaptation fixes.
    """
    t = np.arange(600.0)
    s = slow_path(0.3 + 0.3 * np.sin(2.0 * np.pi * t / 120.0))
    tr = truth.make_truth(CELLS, n=len(s), seed=5, noise_v=NOISE_V, sun_b=s, temp_c=20.0)
    cfg = replace(HealthConfig(), track_adapt_gain=gain)
    health = CellHealth(EST, cfg)
    plain = estimate_sequence(EST, voltage_v=tr.voltage_v, temp_c=tr.temp_c, cfg=cfg).estimates
    active = 0
    valid = np.zeros(len(s), dtype=bool)
    for i in range(len(s)):
        r = health.step(voltage_v=tr.voltage_v[i], temp_c=tr.temp_c[i], stamp_s=float(i))
        valid[i] = r.result.reason == OK
        active += health.track_active
    lost = int(np.sum(plain.valid & ~valid))
    if lost_max is None:
        assert lost > 100, lost
        return
    assert lost <= lost_max and active > 0.9 * len(s), (lost, active)
    assert health.evidence.max() == 0.0 and not health.excluded.any()


def test_albedo_prediction_coming_and_going_is_no_step() -> None:
    """
    Check that the albedo prediction dropping out in some frames costs no fit.

    The driver's albedo aiding predicts the albedo only while the attitude is fresh: frames
    with and without the prediction alternate (the live replay of the sample pass). Truth: a
    slow path (0.05 deg/s) with an albedo current of 0.12 I_max(T) x cos(angle to a fixed
    nadir) on the cells facing it; 20 % of the frames (at random) lack the prediction. The
    track's per-cell residuals are to the direct current alone, so the prediction coming and
    going is no step: at most 3 of the fits the same frames give without a track (no stamps)
    are refused (the unaided fits carry the albedo bias, a real jump of the direction: a 3-sigma
    gate of a 2-D Gaussian refuses 1.1 % of consistent fits, 7 of 600; measured 1, 5 when the
    track's residuals held the predicted albedo), and no cell gains evidence.
    """
    s = slow_path(np.full(600, 0.05), seed=9)
    tr = truth.make_truth(CELLS, n=len(s), seed=9, noise_v=0.0, sun_b=s, temp_c=20.0)
    nadir = np.cross(s[0], [0.0, 0.0, 1.0])
    nadir /= np.linalg.norm(nadir)
    ratio = 0.12 * np.clip(CELLS.normals_b @ nadir, 0.0, None)[None, :].repeat(len(s), axis=0)
    cur = tr.current_a + ratio * i_max_a(CELLS, tr.temp_c)
    rng = np.random.default_rng(10)
    v = cur * CELLS.sense_resistance_ohm + NOISE_V * rng.normal(size=cur.shape)
    aided = ratio.copy()
    aided[rng.random(len(s)) < 0.2] = 0.0
    stamps = np.arange(len(s), dtype=float)
    seq = estimate_sequence(EST, voltage_v=v, temp_c=tr.temp_c, albedo_ratio=aided, stamp_s=stamps)
    plain = estimate_sequence(EST, voltage_v=v, temp_c=tr.temp_c, albedo_ratio=aided).estimates
    assert plain.valid.sum() > 550  # the frames are answerable
    assert np.sum(plain.valid & ~seq.estimates.valid) <= 3
    assert seq.changes == () and seq.evidence.max() == 0.0


@pytest.fixture(scope='module')
def noon_orbit():
    """
    Simulate 2400 s of the equinox noon orbit (LTDN 12:00) at 1 Hz, fault-free.

    Shipped TOMS albedo, Table-2 hardware errors; the shipped driver configuration, without
    attitude aiding (no albedo prediction: the threshold fallback).
    """
    from ipss_ros.core.sim import simulator as sim
    from ipss_ros.params.driver import build_config

    cfg = build_config(truth.driver_parameters())
    scenarios = sim.load_scenarios(sim.default_scenarios_path())
    scenario = replace(scenarios['equinox_ltdn12'], duration_s=2400.0)
    simulator = sim.Simulator(sim.SimConfig(scenario=scenario, cells=cfg.estimator.cells, seed=15))
    steps = [simulator.step(k) for k in range(len(simulator))]
    return {
        'cfg': cfg,
        'voltage': np.array([s.voltage_v for s in steps]),
        'temp': np.array([s.temp_meas_c for s in steps]),
        'albedo_ratio': np.array([s.albedo_cell_ratio for s in steps]),
    }


@pytest.mark.parametrize('tolerance', [0.1, 0.0])
def test_noon_albedo_is_no_failure(noon_orbit: dict, tolerance: float) -> None:
    """
    Check that the sunlit Earth on the Earth-facing cells of the noon orbit fails no cell.

    Truth: every cell is healthy; the simulator puts up to ~0.2 I_max of albedo on the
    Earth-facing cells. With the one-sided albedo tolerance (fdi_albedo_tolerance_ratio 0.1,
    the default) no cell gains more than a few evidence and none is declared failed; without
    it (0) some Earth-facing cell is declared failed (before the tolerance the fault-free day
    had 65 such declarations): the test of what the tolerance fixes.
    """
    est = noon_orbit['cfg'].estimator
    cfg = replace(noon_orbit['cfg'].health, albedo_tolerance_ratio=tolerance)
    v = noon_orbit['voltage']
    stamps = np.arange(v.shape[0], dtype=float)
    seq = estimate_sequence(est, voltage_v=v, temp_c=noon_orbit['temp'], stamp_s=stamps, cfg=cfg)
    failed = {c.cell for _, c in seq.changes if c.failed}
    if tolerance == 0.0:
        assert failed, 'the albedo excess fails no cell even without the tolerance'
        # the cells declared failed see the sunlit Earth
        assert all(noon_orbit['albedo_ratio'][:, j].max() > 0.03 for j in failed), failed
        return
    assert not failed and seq.evidence.max() < cfg.fail_evidence / 2, seq.evidence.max()


def test_track_stays_out_of_random_directions() -> None:
    """Check that random directions never confirm a track: the same numbers as without stamps."""
    tr, v = faulty_frames(modes_with('stuck_random', [1, 6, 11]), n=800, seed=21)
    plain = estimate_sequence(EST, voltage_v=v, temp_c=tr.temp_c)
    health = CellHealth(EST)
    stamped = estimate_sequence(
        EST, voltage_v=v, temp_c=tr.temp_c, stamp_s=np.arange(800.0), health=health
    )
    np.testing.assert_array_equal(stamped.estimates.reason, plain.estimates.reason)
    np.testing.assert_array_equal(stamped.estimates.sun_b, plain.estimates.sun_b)
    np.testing.assert_array_equal(stamped.evidence, plain.evidence)
    assert not health.track_active


def test_per_frame_equals_batch_with_track() -> None:
    """Check the per-frame path against the batch pass on a slow path with a stuck onset."""
    s = slow_path(np.full(400, 0.05), seed=8)
    rng = np.random.default_rng(4)
    tr = truth.make_truth(CELLS, n=400, seed=4, noise_v=0.0, sun_b=s, temp_c=10.0)
    lit = np.flatnonzero((tr.current_a >= EST.min_current_a).mean(axis=0) > 0.9)
    faults = CellFaults(modes_with('stuck_random', lit[:2].tolist()), onset_s=200.0)
    cur = np.array(
        [
            faults.apply(tr.current_a[i], i_max_a(CELLS, tr.temp_c[i]), rng, float(i))
            for i in range(400)
        ]
    )
    v = cur * CELLS.sense_resistance_ohm + NOISE_V * rng.normal(size=cur.shape)
    stamps = 1.7e9 + np.arange(400.0)
    seq = estimate_sequence(EST, voltage_v=v, temp_c=tr.temp_c, stamp_s=stamps)
    health = CellHealth(EST)
    active = 0
    for i in range(400):
        r = health.step(
            voltage_v=v[i].tolist(), temp_c=tr.temp_c[i].tolist(), stamp_s=float(stamps[i])
        ).result
        active += health.track_active
        assert r.reason == seq.estimates.reason[i]
        if r.reason == OK:
            np.testing.assert_array_equal(np.array(r.sun_b), seq.estimates.sun_b[i])
        np.testing.assert_array_equal(health.evidence, seq.evidence[i])
    assert active > 350


@pytest.mark.parametrize(
    ('field', 'value', 'key'),
    [
        ('track_confirm_frames', -1, 'fdi_track_confirm_frames'),
        ('track_rate_rad_s', 0.0, 'fdi_track_rate_deg_s'),
        ('track_accel_rad_s2', float('nan'), 'fdi_track_accel_deg_s2'),
        ('track_gate_sigma', 0.0, 'fdi_track_gate_sigma'),
        ('track_reacquire_frames', 0, 'fdi_track_reacquire_frames'),
        ('track_max_gap_s', float('inf'), 'fdi_track_max_gap_s'),
        ('max_rate_rad_s', -1.0, 'fdi_max_rate_deg_s'),
    ],
)
def test_bad_track_config_names_the_parameter(field: str, value: float, key: str) -> None:
    """Check that a bad track threshold names its driver parameter."""
    with pytest.raises(ConfigError) as err:
        HealthConfig(**{field: value})
    assert err.value.key == key
