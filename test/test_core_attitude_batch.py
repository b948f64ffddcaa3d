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
The offline attitude batch (ipss_ros.core.attitude.batch) and the filter's compiled steps.

(mekf_kernel).

Expectations are independent of the code under test:
* the filter's steps (:class:`Mekf`, compiled) against a small numpy oracle
  (``test/mekf_oracle.py``: scipy's Van Loan exponential, the simulator's RK4), step by step
  on the MEKF tests' truth scenario, with every optional state, gated outliers and the
  iterated update after a 20° initialisation;
* :func:`run_batch` against :class:`AttitudePipeline` fed the same inputs one stamp at a time
  (as the node and ``bag_process`` feed it): the batch tabulates a whole recording (orbit,
  pieces, references vectorised) where the pipeline tabulates one epoch from its buffers, and
  runs the same step; on the sample bag and on a version of it with GNSS gaps, off-grid and
  missing magnetorquer commands, a sun outage, bad readings and an outlier, so the hand-over
  paths run too.
"""

from __future__ import annotations

import math
from pathlib import Path
import sys
from typing import Any

from ipss_ros.bag import BagReader, stamp_ns_of
from ipss_ros.core.attitude import batch as attitude_batch
from ipss_ros.core.attitude import mekf
from ipss_ros.core.attitude import mekf_kernel as kern
from ipss_ros.core.attitude.pipeline import AttitudePipeline
from ipss_ros.core.attitude.references import reference_vectors_i, ReferenceCache
from ipss_ros.core.errors import InputError
from ipss_ros.core.frames import quat_to_dcm, rotvec_to_quat
from ipss_ros.core.world import magfield
from ipss_ros.params.files import DEFAULT_PARAMS, node_values
from ipss_ros.tools import bag_process
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mekf_oracle as oracle  # noqa: E402, I100 (the numpy oracle of the compiled filter)
import test_core_mekf as tm  # noqa: E402  (the MEKF tests' truth scenario)

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / 'bags' / 'changsha_pass_20210325'
_NS = 1_000_000_000


CONFIGS = {
    'attitude_rate': {'estimate_disturbance_torque': False},
    'disturbance': {},
    'all_states': {
        'estimate_residual_dipole': True,
        'observation_bias_sigma_rad': 0.0175,
        'observation_bias_time_constant_s': 1800.0,
    },
    'calibrated': {
        'estimate_residual_dipole': True,
        'residual_dipole_time_constant_s': 3000.0,
        'observation_bias_sigma_rad': 0.0175,
        'observation_bias_time_constant_s': 1800.0,
        'estimate_magnetometer_bias': True,
        'magnetometer_bias_noise_t_rt_s': 1e-10,
        'estimate_magnetometer_scale': True,
        'field_error_sigma_t': 2e-7,
        'field_error_time_constant_s': 300.0,
    },
}
#: The magnetometer errors of the 'calibrated' variant's truth [T, -]: the realistic scenarios'
#: magnitudes (bias 200–400 nT, scale 1–2 %, ~0.7° misalignment as the antisymmetric part).
MAG_BIAS_T = (3.0e-7, -2.0e-7, 4.0e-7)
MAG_SCALE = np.array([[0.015, 0.006, -0.01], [-0.006, -0.01, 0.008], [0.01, -0.008, 0.02]])


@pytest.mark.parametrize('variant', sorted(CONFIGS))
def test_filter_steps_follow_the_numpy_oracle(variant: str) -> None:
    """
    Check that the filter.

    (Mekf, i.e. the compiled steps) against the small numpy oracle of ``test/mekf_oracle.py``
    (scipy's Van Loan exponential, the simulator's RK4, numpy solves), step by step on the MEKF
    tests' truth scenario, with every optional state, gated outliers and the iterated update after
    a 20° initialisation (the 'calibrated' variant: the magnetometer's field update on a biased,
    scaled reading).
    """
    cfg = mekf.MekfConfig(inertia=tm.FILTER_INERTIA, **CONFIGS[variant])
    calibrated = cfg.field_update
    truth = tm.simulate(
        240,
        seed=11,
        mag_bias_t=MAG_BIAS_T if calibrated else (0.0, 0.0, 0.0),
        mag_scale=MAG_SCALE if calibrated else None,
    )
    f = mekf.Mekf(cfg)
    # 20° off: the first updates run the iterated (relinearised) update
    q0 = tm.quat_multiply(truth.q_ib[0], rotvec_to_quat(np.radians([12.0, -10.0, 11.0])))
    f.initialise(
        t_ns=0,
        q_ib=q0,
        p_theta_rad2=np.eye(3) * math.radians(20.0) ** 2,
        omega_b_rad_s=truth.omega_b[0],
        p_omega_rad2_s2=np.eye(3) * 1e-6,
    )
    x, p = f.to_arrays()
    qc = f.process_noise_density
    iterated = gated = 0
    for k in range(1, truth.t_s.size):
        r = truth.r_i[k]
        field = tm.dipole_field_i(r, float(k))
        dipole = np.array([0.1, -0.2, 0.05]) * math.sin(0.05 * k)
        f.predict(k * _NS, r_i_m=r, dipole_b_am2=dipole, mag_i_t=field)
        x, p = oracle.predict(cfg, x, p, qc, 1.0, r_i=r, dipole_cmd=dipole, field_i=field)
        sun = truth.sun_b[k]
        if k % 50 == 0:  # a 30° outlier: gated by both
            sun = quat_to_dcm(rotvec_to_quat(np.radians([0.0, 30.0, 0.0]))) @ sun
        if calibrated and k % 50 == 25:  # a 3 µT outlier on the reading: gated by both
            truth.mag_t[k] += 3e-6
        for label, b, ref, sigma in (
            ('mag', truth.mag_b[k], truth.mag_ref_i[k], truth.mag_sigma[k]),
            ('sun', sun, tm.SUN_I, tm.SUN_SIGMA_RAD),
        ):
            if calibrated and label == 'mag':
                res = f.update_field(
                    mag_b_t=truth.mag_t[k], ref_i_t=truth.mag_ref_t[k], sigma_t=tm.MAG_NOISE_T
                )
                x, p, nis, accepted = oracle.update_field(
                    cfg, x, p, truth.mag_t[k], truth.mag_ref_t[k], tm.MAG_NOISE_T
                )
                assert res.dof == 3
            else:
                res = f.update_vector(b_meas_b=b, r_ref_i=ref, sigma_rad=sigma, label=label)
                x, p, nis, accepted = oracle.update(
                    cfg,
                    x,
                    p,
                    np.asarray(b) / np.linalg.norm(b),
                    np.asarray(ref) / np.linalg.norm(ref),
                    float(sigma),
                    cfg.estimate_observation_bias and label == 'sun',
                )
            assert accepted == res.accepted
            assert nis == pytest.approx(res.nis, rel=1e-8)
            iterated += res.iterations > 1
            gated += not res.accepted
        xr, pr = f.to_arrays()
        # rounding only: the two compute the same expressions by different code (Taylor series vs
        # Padé exponential, agreeing to ~1e-15; a different operation order elsewhere); 1e-9 covers
        # the growth of 1e-16 differences over 240 steps through a covariance of condition ~1e12
        np.testing.assert_allclose(xr, x, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(pr, p, rtol=1e-9, atol=1e-12 * float(np.max(np.abs(p))))
    assert iterated >= 1 and gated >= (7 if calibrated else 3)


def test_jacobian_and_discretisation_equal_the_oracle_and_van_loan() -> None:
    """
    Check ``F``, Φ and Q_d against the oracle and Van Loan's method.

    ``F`` against the oracle's dense numpy blocks, and the Taylor series of Φ and Q_d against Van
    Loan's exponential by scipy (Padé), over random states with every optional state.
    """
    cfg = mekf.MekfConfig(inertia=tm.FILTER_INERTIA, **CONFIGS['calibrated'])
    qc = mekf.Mekf(cfg).process_noise_density
    rng = np.random.default_rng(3)
    n = cfg.n_error
    assert n == 30
    bias_col = int(cfg.state_columns[2])
    for _ in range(20):
        q = rotvec_to_quat(rng.normal(size=3))
        w = rng.normal(scale=0.02, size=3)
        r = rng.normal(size=3) * 7e6
        field = rng.normal(size=3) * 3e-5
        dip = rng.normal(size=3)
        x = np.zeros(kern.STATE_SIZE)
        x[kern.Q: kern.Q + 4], x[kern.W: kern.W + 3] = q, w
        f_np = oracle.jacobian(cfg, x, r, dip, field)
        f_k = mekf.error_state_jacobian(
            q,
            w,
            inertia=cfg.inertia,
            estimate_disturbance_torque=True,
            r_i_m=r,
            dipole_b_am2=dip,
            mag_i_t=field,
            estimate_residual_dipole=True,
            observation_bias_time_constant_s=1800.0,
            residual_dipole_time_constant_s=3000.0,
            estimate_magnetometer_bias=True,
            estimate_magnetometer_scale=True,
            field_error_time_constant_s=300.0,
        )
        np.testing.assert_allclose(f_k, f_np, rtol=1e-12, atol=1e-15)
        dt = float(rng.uniform(0.1, 1.0))
        phi_np, qd_np = oracle.van_loan(f_np, qc, dt)
        phi, qd = mekf.discretise(f_k, qc, dt_s=dt, dense_cols=bias_col)
        # a Taylor series and a Padé approximant of the same exponential: round-off apart
        np.testing.assert_allclose(phi, phi_np, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(
            qd, qd_np, rtol=1e-10, atol=1e-12 * float(np.max(np.abs(qd_np)))
        )
    # a non-finite Jacobian is a failed step, not NaN in the covariance
    f_k[3, 0] = np.nan
    phi, qd = np.empty((n, n)), np.empty((n, n))
    assert not kern.discretise(f_k, qc, 1.0, bias_col, phi, qd)
    with pytest.raises(mekf.FilterDiverged):
        mekf.discretise(f_k, qc, dt_s=1.0, dense_cols=bias_col)


# --- run_batch against the pipeline --------------------------------------------------------------


@pytest.fixture(scope='module')
def sample_inputs(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[attitude_batch.BatchInputs, Any]:
    """
    Return the sample bag's fixes, commands and fields (decoded by rosbags) and its sun vectors.

    (bag_process without the attitude step), as BatchInputs.
    """
    out = tmp_path_factory.mktemp('sun') / 'out'
    bag_process.process_bag(SAMPLE, out, attitude=False, progress=False)
    topics: dict[str, list[Any]] = {}
    with BagReader(out) as r:
        for m in r.messages():
            if m.topic in (
                '/gnss/odom',
                '/magnetorquer/dipole',
                '/magnetometer',
                '/ipss/sun_vector',
                '/ipss/sun_quality',
            ):
                topics.setdefault(m.topic, []).append(r.deserialize(m))
    st = stamp_ns_of

    def vec(v: Any) -> list[float]:
        return [v.x, v.y, v.z]

    g, c, mg, s, sq = (
        topics[t]
        for t in (
            '/gnss/odom',
            '/magnetorquer/dipole',
            '/magnetometer',
            '/ipss/sun_vector',
            '/ipss/sun_quality',
        )
    )
    inputs = attitude_batch.BatchInputs(
        fix_stamp_ns=np.array([st(m) for m in g]),
        fix_r_i_m=np.array([vec(m.pose.pose.position) for m in g]),
        fix_v_i_m_s=np.array([vec(m.twist.twist.linear) for m in g]),
        cmd_stamp_ns=np.array([st(m) for m in c]),
        cmd_dipole_b_am2=np.array([vec(m.vector) for m in c]),
        sun_stamp_ns=np.array([st(m) for m in s]),
        sun_b=np.array([vec(m.vector) for m in s]),
        sun_sigma_rad=np.array([m.vector.z for m in sq]),
        mag_stamp_ns=np.array([st(m) for m in mg]),
        mag_b_t=np.array([vec(m.magnetic_field) for m in mg]),
    )
    from ipss_ros.params.attitude import build_config

    return inputs, build_config(node_values(DEFAULT_PARAMS, 'sun_mag_attitude'))


def feed_pipeline(cfg: Any, inp: attitude_batch.BatchInputs) -> tuple[list[Any], Any]:
    """
    Return the pipeline fed one stamp at a time.

    Per stamp the commands, the fixes, the sun, the field, then a flush.
    """
    events = (
        [(int(t), -1, i) for i, t in enumerate(inp.cmd_stamp_ns)]
        + [(int(t), 0, i) for i, t in enumerate(inp.fix_stamp_ns)]
        + [(int(t), 1, i) for i, t in enumerate(inp.sun_stamp_ns)]
        + [(int(t), 2, i) for i, t in enumerate(inp.mag_stamp_ns)]
    )
    events.sort(key=lambda e: (e[0], e[1]))
    pipe = AttitudePipeline(cfg)
    outs = []
    for k, (stamp, kind, i) in enumerate(events):
        try:
            if kind == -1:
                pipe.submit_dipole(stamp_ns=stamp, dipole_b_am2=inp.cmd_dipole_b_am2[i])
            elif kind == 0:
                pipe.add_orbit_fix(
                    stamp_ns=stamp, r_i_m=inp.fix_r_i_m[i], v_i_m_s=inp.fix_v_i_m_s[i]
                )
            elif kind == 1:
                pipe.submit(
                    'sun',
                    stamp_ns=stamp,
                    vector_b=inp.sun_b[i],
                    sigma_rad=float(inp.sun_sigma_rad[i]),
                )
            else:
                pipe.submit('mag', stamp_ns=stamp, vector_b=inp.mag_b_t[i])
        except InputError as err:
            pipe.stats.drops[err.reason] += 1
        if k + 1 < len(events) and events[k + 1][0] == stamp:
            continue
        outs.extend(pipe.flush(stamp))
    return outs, pipe.stats


def _direct_references(monkeypatch: pytest.MonkeyPatch) -> None:
    """Both sides evaluate the Sun and IGRF at each point (no cache, no interpolation)."""
    monkeypatch.setattr(
        ReferenceCache, 'vectors_i', lambda self, stamp, r, v: reference_vectors_i(stamp, r)
    )


def _angle_rad(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """
    Rotation angle between unit quaternions, ``2 |qa ∓ qb|`` to first order.

    (``arccos`` of the dot product cannot resolve below ~4e-8 rad).
    """
    return 2.0 * np.minimum(np.linalg.norm(qa - qb, axis=-1), np.linalg.norm(qa + qb, axis=-1))


def _compare(
    batch: attitude_batch.BatchResult, outs: list[Any], stats: Any, atol_rad: float
) -> None:
    assert batch.stamp_ns.tolist() == [o.stamp_ns for o in outs]
    assert batch.updated == [o.updated for o in outs]
    q_ref = np.array([o.q_ib for o in outs])
    assert float(np.max(_angle_rad(batch.q_ib, q_ref))) < atol_rad
    np.testing.assert_allclose(
        batch.omega_b_rad_s, [o.omega_b_rad_s for o in outs], rtol=0, atol=atol_rad * 1e-2
    )
    cov = np.array([o.cov_att_i_rad2 for o in outs])
    np.testing.assert_allclose(
        batch.cov_att_i_rad2, cov, rtol=1e-6, atol=1e-6 * float(np.max(np.abs(cov)))
    )
    np.testing.assert_allclose(
        batch.euler_orbit_rad, [o.euler_orbit_rad for o in outs], rtol=0, atol=2 * atol_rad
    )
    for key in ('drops', 'accepted', 'rejected'):
        assert dict(getattr(batch.stats, key)) == dict(getattr(stats, key)), key
    assert (batch.stats.initialisations, batch.stats.divergences) == (
        stats.initialisations,
        stats.divergences,
    )


def test_batch_equals_the_pipeline_on_the_sample_bag(
    sample_inputs: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    inputs, cfg = sample_inputs
    _direct_references(monkeypatch)
    batch = attitude_batch.run_batch(cfg, inputs, field_stride=1)
    outs, stats = feed_pipeline(cfg, inputs)
    # the filter starts at the stamp of the init_epochs-th sun/field pair (30 QUEST solutions,
    # every stamp of the bag has a field reading); each stamp until then goes through the
    # pipeline's flush, and one output per stamp from it on
    n_init = cfg.init_epochs
    start = int(inputs.sun_stamp_ns[n_init - 1])
    first = int(np.searchsorted(inputs.mag_stamp_ns, start))
    assert len(outs) == len(inputs.mag_stamp_ns) - first
    assert batch.handed_over == first + 1
    assert outs[0].stamp_ns == start and outs[0].updated == ('init',)
    # same references, same steps: rounding, amplified along the weakly observed axis of this
    # pass (sun and field ~15° from anti-parallel) -- 1e-9 rad is 2e-7 deg
    _compare(batch, outs, stats, atol_rad=1e-9)


def _irregular(inp: attitude_batch.BatchInputs) -> attitude_batch.BatchInputs:
    """
    Return the sample inputs with the irregular cases and bad readings.

    The irregular cases are those the batch hands over to the pipeline.
    """
    t0 = int(inp.sun_stamp_ns[0])
    sec = lambda t: (np.asarray(t) - t0) // _NS  # noqa: E731
    fix = ~((sec(inp.fix_stamp_ns) >= 200) & (sec(inp.fix_stamp_ns) <= 260))  # 61 s without GNSS
    fix_t, fix_r, fix_v = (
        inp.fix_stamp_ns[fix],
        inp.fix_r_i_m[fix].copy(),
        inp.fix_v_i_m_s[fix].copy(),
    )
    fix_r[5] = np.nan  # a non-finite fix
    fix_t = np.insert(fix_t, 20, fix_t[20])  # a repeated one
    fix_r, fix_v = np.insert(fix_r, 20, fix_r[20], axis=0), np.insert(fix_v, 20, fix_v[20], axis=0)
    cs = sec(inp.cmd_stamp_ns)
    cmd_t = inp.cmd_stamp_ns + np.where(
        (cs >= 100) & (cs < 150), 300_000_000, 0
    )  # off-grid: split predictions
    keep = ~((cs >= 300) & (cs < 330))  # 30 s without commands: stale after 5 s
    cmd_t, cmd_m = cmd_t[keep], inp.cmd_dipole_b_am2[keep].copy()
    cmd_m[3] = 500.0  # beyond 100 A·m²
    ss = sec(inp.sun_stamp_ns)
    sun = ~((ss >= 400) & (ss < 450))  # a sun outage (eclipse-like)
    sun_t, sun_b, sun_s = (
        inp.sun_stamp_ns[sun],
        inp.sun_b[sun].copy(),
        inp.sun_sigma_rad[sun].copy(),
    )
    sun_b[60] *= 1.1  # not unit
    sun_s[70] = np.nan  # unknown quality: the configured sigma
    k = int(np.searchsorted(sun_t, t0 + 470 * _NS))
    sun_b[k] = (
        quat_to_dcm(rotvec_to_quat(np.radians([25.0, 0.0, 0.0]))) @ sun_b[k]
    )  # an outlier: gated
    mag = inp.mag_b_t.copy()
    mag[50] = np.nan
    return attitude_batch.BatchInputs(
        fix_t, fix_r, fix_v, cmd_t, cmd_m, sun_t, sun_b, sun_s, inp.mag_stamp_ns, mag
    )


def test_batch_equals_the_pipeline_with_gaps_and_bad_inputs(
    sample_inputs: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    inputs, cfg = sample_inputs
    _direct_references(monkeypatch)
    irregular = _irregular(inputs)
    batch = attitude_batch.run_batch(cfg, irregular, field_stride=1)
    outs, stats = feed_pipeline(cfg, irregular)
    drops = dict(stats.drops)
    # every irregular case happened (so the comparison below covers it)
    assert drops.get('missing_orbit', 0) > 0 and drops.get('stale_dipole_command', 0) > 0
    assert (
        drops.get('nonfinite_orbit') == 1
        and drops.get('out_of_order_orbit') == 1
        and drops.get('invalid_dipole') == 1
    )
    assert drops.get('invalid_vector') == 2 and stats.rejected['sun'] >= 1
    assert (
        30 < batch.handed_over < 100
    )  # the extrapolated stretch and the epoch after the missing orbit, not the rest
    _compare(batch, outs, stats, atol_rad=1e-9)


def test_batch_equals_the_pipeline_without_commands(
    sample_inputs: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    # telemetry without the command stream: every prediction piece has no known dipole and the
    # disturbance random walk of uncommanded_disturbance_noise_nm_rt_s
    inputs, cfg = sample_inputs
    _direct_references(monkeypatch)
    bare = attitude_batch.BatchInputs(
        **{
            **inputs.__dict__,
            'cmd_stamp_ns': inputs.cmd_stamp_ns[:0],
            'cmd_dipole_b_am2': inputs.cmd_dipole_b_am2[:0],
        }
    )
    batch = attitude_batch.run_batch(cfg, bare, field_stride=1)
    outs, stats = feed_pipeline(cfg, bare)
    # the start as in test_batch_equals_the_pipeline_on_the_sample_bag
    start = int(inputs.sun_stamp_ns[cfg.init_epochs - 1])
    first = int(np.searchsorted(inputs.mag_stamp_ns, start))
    assert len(outs) == len(inputs.mag_stamp_ns) - first and batch.handed_over == first + 1
    assert stats.dipole_commands == 0
    _compare(batch, outs, stats, atol_rad=1e-9)


def test_interpolated_field_and_its_effect_are_bounded(sample_inputs: Any) -> None:
    """
    Check that the shipped path interpolates IGRF linearly between every 10th epoch.

    The field to 5 nT (2 % of the 250 nT magnetometer noise; the chord of 10 s of orbit, measured
    3.8 nT here, the same scheme as the node's ReferenceCache) and the attitude to 1e-4 rad
    (0.006°, a tenth of the filter's error against truth; the pass's weak axis amplifies reference
    differences).
    """
    inputs, cfg = sample_inputs
    t, r = inputs.fix_stamp_ns, inputs.fix_r_i_m
    ok = np.ones(t.size, dtype=bool)
    direct = magfield.field_i_t(r, t)
    interp = attitude_batch._field_i_t(t, r, ok, attitude_batch.FIELD_STRIDE)
    assert float(np.max(np.linalg.norm(interp - direct, axis=1))) < 5e-9
    exact = attitude_batch.run_batch(cfg, inputs, field_stride=1)
    shipped = attitude_batch.run_batch(cfg, inputs)
    assert float(np.max(_angle_rad(exact.q_ib, shipped.q_ib))) < 1e-4


@pytest.mark.parametrize('block', [1, 37])
def test_blocks_concatenate_to_the_whole_run(sample_inputs: Any, block: int) -> None:
    # iter_batch re-enters the compiled loop at every block boundary: the same steps, so the same
    # numbers exactly; each block's counters are the running totals. The irregular inputs put
    # hand-overs (initialisation, GNSS gap, J2 stretch) inside and at the edges of blocks.
    inputs, cfg = sample_inputs
    irregular = _irregular(inputs)
    whole = attitude_batch.run_batch(cfg, irregular)
    handed, rows = [], 0
    parts = []
    for part in attitude_batch.iter_batch(cfg, irregular, block_epochs=block):
        parts.append(part)
        rows += part.stamp_ns.size
        handed.append(part.handed_over)
    assert (
        len(parts) > 10
        and rows == whole.stamp_ns.size
        and handed == sorted(handed)
        and handed[-1] == whole.handed_over
    )
    for f in (
        'stamp_ns',
        'q_ib',
        'cov_att_i_rad2',
        'omega_b_rad_s',
        'cov_rate_rad2_s2',
        'euler_orbit_rad',
        'r_i_m',
        'v_i_m_s',
    ):
        np.testing.assert_array_equal(
            np.concatenate([getattr(p, f) for p in parts]), getattr(whole, f), err_msg=f
        )
    assert [u for p in parts for u in p.updated] == whole.updated
    last = parts[-1].stats
    for key in ('drops', 'accepted', 'rejected', 'last_nis', 'last_stamp_ns'):
        assert dict(getattr(last, key)) == dict(getattr(whole.stats, key)), key
