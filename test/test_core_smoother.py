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
The offline Rauch–Tung–Striebel smoother (ipss_ros.core.attitude.smoother).

Expectations independent of the code under test:
* on a linear Gaussian system the RTS smoother is exact: its means and covariances equal the
  batch least-squares (information-form) solution over each segment, computed here with numpy
  from the model alone (prior, transitions, process noise, measurements), not from the filter;
* the multiplicative form on the sample bag's inputs (through the offline batch): the forward
  outputs are unchanged by the record, the smoothed attitude covariance is below the filtered
  one (a property of any smoother), and the smoothed attitude agrees with the filter at each
  segment's end. Against the bag's truth: test_bag_tools.
"""

from __future__ import annotations

from typing import Any

from ipss_ros.core.attitude import batch as attitude_batch
from ipss_ros.core.attitude import mekf_kernel as kern
from ipss_ros.core.attitude import smoother
import numpy as np
import pytest

# the sample bag's inputs (bag_process without the attitude step) and the shipped configuration
from test_core_attitude_batch import _irregular, sample_inputs  # noqa: F401


def _linear_system(
    rng: np.random.Generator, n: int, nd: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``Φ`` (dynamic corner ``nd``, identity beyond), ``Q`` (block diagonal), ``H``, ``R``."""
    phi_d = np.eye(nd) + 0.1 * rng.standard_normal((nd, nd))
    phi = np.eye(n)
    phi[:nd, :nd] = phi_d
    g = rng.standard_normal((n, n))
    q = 0.05 * (g @ g.T) / n + 1e-3 * np.eye(n)
    q[:nd, nd:] = 0.0  # the static blocks' noise is independent of the dynamic ones (as Q_c)
    q[nd:, :nd] = 0.0
    h = rng.standard_normal((3, n))
    r = np.diag([0.2, 0.5, 0.3])
    return phi, q, h, r


def _kalman_record(
    rng: np.random.Generator, n_ep: int, n: int, nd: int, breaks: tuple[int, ...]
) -> tuple[smoother.SmootherRecord, list[dict[str, Any]]]:
    """
    Simulate the linear system, filter it (numpy) and return the record and each segment's model.

    A new segment (fresh prior, not linked) starts at each epoch of ``breaks``.
    """
    phi, q, h, r = _linear_system(rng, n, nd)
    ntri = n * (n + 1) // 2
    rec = smoother.SmootherRecord(
        stamp_ns=np.arange(n_ep, dtype=np.int64),
        flag=np.zeros(n_ep, dtype=np.int8),
        x=np.zeros((n_ep, 2, n)),
        p=np.zeros((n_ep, 2, ntri)),
        phi=np.zeros((n_ep, nd, nd)),
        cols=np.zeros(0, dtype=np.int64),
        n_error=n,
    )
    x_true = rng.standard_normal(n)
    x, p = np.zeros(n), np.eye(n)  # the filter (set at the first epoch)
    segments: list[dict[str, Any]] = []
    for k in range(n_ep):
        x_true = phi @ x_true + rng.multivariate_normal(np.zeros(n), q)
        z = h @ x_true + rng.multivariate_normal(np.zeros(3), r)
        if k == 0 or k in breaks:
            xm = x_true + rng.standard_normal(n)  # a prior of covariance I
            pm = np.eye(n)
            segments.append({'first': k, 'x0': xm.copy(), 'p0': pm.copy(), 'z': []})
            linked = False
        else:
            xm = phi @ x
            pm = phi @ p @ phi.T + q
            linked = True
        segments[-1]['z'].append(z)
        s = h @ pm @ h.T + r
        gain = np.linalg.solve(s, h @ pm).T
        x = xm + gain @ (z - h @ xm)
        i_kh = np.eye(n) - gain @ h
        p = i_kh @ pm @ i_kh.T + gain @ r @ gain.T
        rec.x[k, 0], rec.x[k, 1] = xm, x
        kern.pack_lower(pm, rec.p[k, 0])
        kern.pack_lower(p, rec.p[k, 1])
        rec.phi[k] = phi[:nd, :nd]
        rec.flag[k] = kern.REC_OK | (kern.REC_LINKED if linked else 0)
    for seg in segments:
        seg.update(phi=phi, q=q, h=h, r=r)
    return rec, segments


def _batch_least_squares(seg: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the MAP states of a segment and their joint covariance (information form, numpy).

    Cost: ``|x₀ − x̂₀|²_{P₀} + Σ |x_{k+1} − Φ x_k|²_Q + Σ |z_k − H x_k|²_R``.
    """
    phi, q, h, r = seg['phi'], seg['q'], seg['h'], seg['r']
    n = phi.shape[0]
    m = len(seg['z'])
    big = np.zeros((m * n, m * n))
    vec = np.zeros(m * n)
    p0i, qi, ri = np.linalg.inv(seg['p0']), np.linalg.inv(q), np.linalg.inv(r)
    big[:n, :n] += p0i
    vec[:n] += p0i @ seg['x0']
    for k in range(m):
        s = slice(k * n, (k + 1) * n)
        big[s, s] += h.T @ ri @ h
        vec[s] += h.T @ ri @ seg['z'][k]
        if k + 1 < m:
            t = slice((k + 1) * n, (k + 2) * n)
            big[s, s] += phi.T @ qi @ phi
            big[t, t] += qi
            big[s, t] -= phi.T @ qi
            big[t, s] -= qi @ phi
    cov = np.linalg.inv(big)
    return (cov @ vec).reshape(m, n), cov


def _run_backward(rec: smoother.SmootherRecord, multiplicative: bool = False) -> tuple[Any, ...]:
    n_ep, n = rec.flag.size, rec.n_error
    xs = np.zeros((n_ep, rec.x.shape[2]))
    ps = np.zeros((n_ep, n * (n + 1) // 2))
    patt = np.zeros((n_ep, 3, 3))
    prate = np.zeros((n_ep, 3, 3))
    done = np.zeros(n_ep, dtype=bool)
    count = smoother.backward(
        rec.flag, rec.x, rec.p, rec.phi, rec.cols, n, multiplicative, xs, patt, prate, ps, done
    )
    return count, xs, ps, patt, prate, done


def test_linear_rts_equals_batch_least_squares() -> None:
    # RTS is the exact fixed-interval smoother of a linear Gaussian system, so it must equal the
    # batch solution to rounding. Segments broken at 25 and 40 (a re-initialisation); 7 states
    # of which 4 dynamic (the static ones have the identity transition, as the calibration).
    rng = np.random.default_rng(7)
    n_ep, n, nd = 60, 7, 4
    rec, segments = _kalman_record(rng, n_ep, n, nd, breaks=(25, 40))
    count, xs, ps, patt, prate, done = _run_backward(rec)
    assert count == n_ep - len(segments)  # every epoch but each segment's last
    ends = [s['first'] + len(s['z']) - 1 for s in segments]
    assert not done[ends].any() and done.sum() == count
    full = np.zeros((n, n))
    for seg in segments:
        mean, cov = _batch_least_squares(seg)
        for i in range(len(seg['z'])):
            k = seg['first'] + i
            kern.unpack_lower(ps[k], full)
            block = cov[i * n: (i + 1) * n, i * n: (i + 1) * n]
            # the two solutions differ only by rounding: the batch inverse of a ~420×420
            # information matrix of condition ~1e4 is good to ~1e-12; 1e-9 leaves margin and
            # is far below a wrong gain or covariance step (errors of 1e-2 or more)
            np.testing.assert_allclose(xs[k], mean[i], rtol=0, atol=1e-9)
            np.testing.assert_allclose(full, block, rtol=0, atol=1e-9)
            np.testing.assert_allclose(patt[k], block[:3, :3], rtol=0, atol=1e-9)
            np.testing.assert_allclose(prate[k], block[3:6, 3:6], rtol=0, atol=1e-9)


def test_linear_rts_without_links_keeps_the_filter() -> None:
    # an unlinked epoch is a segment end: the smoother must return the filtered state there
    rng = np.random.default_rng(3)
    rec, _ = _kalman_record(rng, 12, 6, 6, breaks=tuple(range(1, 12)))
    count, xs, ps, _, _, done = _run_backward(rec)
    assert count == 0 and not done.any()
    np.testing.assert_array_equal(xs, rec.x[:, 1])
    np.testing.assert_array_equal(ps, rec.p[:, 1])


@pytest.fixture(scope='module')
def smoothed_sample(sample_inputs: Any) -> tuple[Any, ...]:  # noqa: F811
    inputs, cfg = sample_inputs
    irregular = _irregular(inputs)  # hand-overs inside the run: several segments
    plain = attitude_batch.run_batch(cfg, irregular)
    record = smoother.SmootherRecord()
    parts = list(attitude_batch.iter_batch(cfg, irregular, block_epochs=97, record=record))
    return plain, parts, record, smoother.smooth(record)


def test_the_record_does_not_change_the_filter(smoothed_sample: Any) -> None:
    plain, parts, _, _ = smoothed_sample
    for f in ('stamp_ns', 'q_ib', 'cov_att_i_rad2', 'omega_b_rad_s', 'cov_rate_rad2_s2'):
        np.testing.assert_array_equal(
            np.concatenate([getattr(p, f) for p in parts]), getattr(plain, f), err_msg=f
        )


def test_smoothed_covariance_is_below_the_filtered_and_segments_end_on_the_filter(
    smoothed_sample: Any,
) -> None:
    plain, _, record, sm = smoothed_sample
    rows = np.flatnonzero(record.flag & kern.REC_OK)
    assert sm.stamp_ns.size == rows.size > 0.8 * plain.stamp_ns.size
    starts = np.count_nonzero((record.flag[rows] & kern.REC_LINKED) == 0)
    # the irregular inputs hand epochs to the pipeline: more than one segment, each ending on
    # the filter (not smoothed)
    assert starts >= 2 and np.count_nonzero(~sm.smoothed) == starts
    n = record.n_error
    full = np.zeros((n, n))
    k_of = {int(s): i for i, s in enumerate(plain.stamp_ns)}
    shrink = []
    for j, k in enumerate(rows):
        kern.unpack_lower(record.p[k, 1], full)
        diff = full[:3, :3] - sm.cov_att_b_rad2[j]
        # P⁺ − P^s = C (P⁻ − P^s') Cᵀ ≥ 0: eigenvalues ≥ 0 up to the rounding of the solve,
        # ~1e-10 of P's largest (a broken step makes it negative by much more)
        assert np.linalg.eigvalsh(diff).min() >= -1e-9 * np.linalg.eigvalsh(full[:3, :3]).max()
        shrink.append(np.trace(sm.cov_att_b_rad2[j]) / np.trace(full[:3, :3]))
        if not sm.smoothed[j]:
            i = k_of[int(sm.stamp_ns[j])]
            np.testing.assert_array_equal(sm.q_ib[j], plain.q_ib[i])
    # and the smoother actually uses the later measurements: the attitude variance drops
    # (by ~40 % on this pass; 10 % fails only if the backward pass does nothing)
    assert np.median(shrink) < 0.9
    # the smoothed attitude is a unit quaternion with w ≥ 0 (the package convention)
    np.testing.assert_allclose(np.linalg.norm(sm.q_ib, axis=1), 1.0, rtol=0, atol=1e-12)
    assert (sm.q_ib[:, 3] >= 0.0).all()


def test_the_record_is_the_filters_prediction(
    sample_inputs: Any, smoothed_sample: Any  # noqa: F811
) -> None:
    # what the backward pass relies on: P⁻_k = Φ_k P⁺_{k−1} Φ_kᵀ + Q_d with Φ_k the identity on the
    # static calibration blocks. So the dynamic–static block of the difference is zero, the
    # static–static block is span · Q_c (the random walks' density, from the configuration), and
    # the dynamic one is a process noise: positive semi-definite
    from ipss_ros.core.attitude.mekf import Mekf

    _, cfg = sample_inputs
    _, _, record, _ = smoothed_sample
    qc = Mekf(cfg.mekf).process_noise_density
    n = record.n_error
    nd = record.phi.shape[1]
    phi = np.eye(n)
    pp, pm = np.zeros((n, n)), np.zeros((n, n))
    linked = np.flatnonzero(record.flag & kern.REC_LINKED)
    assert linked.size > 100
    for k in linked[::7]:
        kern.unpack_lower(record.p[k - 1, 1], pp)
        kern.unpack_lower(record.p[k, 0], pm)
        phi[:nd, :nd] = record.phi[k]
        qd = pm - phi @ pp @ phi.T
        span_s = (record.stamp_ns[k] - record.stamp_ns[k - 1]) * 1e-9
        scale = np.sqrt(np.outer(np.diag(pm), np.diag(pm)))
        # rounding of the products and the per-substep symmetrisation: ~1e-15 of the entries'
        # scale; 1e-10 fails for a transition that is off by one substep (~1e-3 relative)
        np.testing.assert_allclose(qd[:nd, nd:] / scale[:nd, nd:], 0.0, rtol=0, atol=1e-10)
        np.testing.assert_allclose(
            qd[nd:, nd:] / scale[nd:, nd:], span_s * qc[nd:, nd:] / scale[nd:, nd:], atol=1e-10
        )
        d = 1.0 / np.sqrt(np.diag(pm)[:nd])
        assert np.linalg.eigvalsh(d[:, None] * qd[:nd, :nd] * d[None, :]).min() > -1e-10
