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
    _model_current_a,
    CellHealth,
    estimate_sequence,
    FAILED,
    HealthConfig,
    HEALTHY,
)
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
    Check that the compiled per-cell model equals the numpy cell model.

    (the oracle) to rounding.
    """
    rng = np.random.default_rng(1)
    s = truth.random_unit_vectors(rng, 50)
    t = rng.uniform(-25.0, 60.0, size=(50, CELLS.n_cells))
    expected = photocurrent_a(CELLS, cos_incidence=s @ CELLS.normals_b.T, temp_c=t)
    rows, par = EST._kernel_rows, EST._kernel_params
    got = np.array(
        [
            [_model_current_a(rows, par, j, *s[i], t[i, j]) for j in range(CELLS.n_cells)]
            for i in range(50)
        ]
    )
    np.testing.assert_allclose(got, expected, rtol=0.0, atol=1e-15)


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
