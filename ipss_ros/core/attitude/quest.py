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
Single-frame attitude from vector observations: TRIAD, Davenport's q-method, QUEST.

The paper (§4, Table 3 and ref. [19]) determines Q-SAT's attitude from the IPSS sun
vector and a COTS magnetometer (250 nT); it names TRIAD and a gyro-free MEKF but
prints no equations for them. This module holds the single-frame part, from the
standard references:

* TRIAD — Black (1964); Shuster & Oh, *J. Guidance and Control* 4(1):70–77 (1981).
* Davenport's q-method and Shuster's QUEST, the attitude error covariance — Shuster &
  Oh (1981); Markley & Mortari, *J. Astronaut. Sci.* 48(2–3):359–380 (2000).

Problem (Wahba). Observations ``b_k`` (body frame) of reference directions ``r_k``
(inertial frame), weights ``w_k``; find the attitude minimising
``L = ½ Σ w_k |b_k − dcm_bi r_k|²`` (all vectors normalised first). Results are the
quaternion ``q_ib`` (scalar last; ``v_i = R(q_ib) v_b``, ``dcm_bi = R(q_ib)ᵀ``, see
:mod:`ipss_ros.core.frames`), with canonical sign ``w ≥ 0``.

Davenport's matrix (scalar-last layout). ``B = Σ w_k b_k r_kᵀ``, ``S = B + Bᵀ``,
``σ = tr B``, ``z = Σ w_k b_k × r_k`` and ``K = [[S − σ I, z], [zᵀ, σ]]``. Its
eigenvector of the largest eigenvalue ``λ_max`` is ``q_ib`` and ``L = Σ w − λ_max``.
(The attitude matrix Markley writes as ``A(q)`` for a scalar-last ``q`` is
``R(q)ᵀ`` of the Hamilton convention used here, so his optimal ``q`` *is* ``q_ib``.)

QUEST. ``λ_max`` is the largest root of the characteristic equation
``f(λ) = [λ² − (σ² − κ)][λ² − (σ² + zᵀz)] − (λ − σ)(zᵀ S z + Δ) − zᵀ S² z = 0``
(``κ = tr adj S``, ``Δ = det S``), found by Newton–Raphson from ``λ₀ = Σ w`` (an upper
bound of ``λ_max``; Newton then converges monotonically from above). Then
``α = λ² − σ² + κ``, ``β = λ − σ``, ``γ = (λ + σ) α − Δ``, ``x = (α I + β S + S²) z`` and
``q ∝ [x, γ]``. ``[x, γ]`` is the last column of ``adj(λ I − K) = f'(λ) q qᵀ``, so its
norm is ``|f'(λ)| |q_w|``: it vanishes for a 180° rotation. Method of sequential
rotations: when ``|q_w| < 0.5`` the references are rotated by 180° about inertial
axis ``k`` (``r → T_k r``, i.e. ``B → B T_k``, ``T_k`` = diag with −1 off axis ``k``)
for each ``k``, and the frame giving the largest ``|q'_w|`` is used (at least one gives
``|q'_w| ≥ 0.5``, since a unit quaternion has a component of magnitude ≥ 0.5); then
``q_ib = [e_k, 0] ⊗ q'``.

Attitude error covariance (Shuster), convention for the MEKF:
the error is the small **body-frame** rotation vector ``δθ_b`` [rad] with

    ``q_ib,true = q_ib,est ⊗ δq(δθ_b)``,   ``δq(δθ) ≈ [δθ/2, 1]``,

i.e. ``dcm_ib,true = dcm_ib,est (I + [δθ_b ×])`` (a right, "local" perturbation of
the body w.r.t. inertial quaternion; the same ``δθ`` as Markley's
``A_true = (I − [δθ×]) A_est`` for ``A = dcm_bi``). Its covariance

    ``P_θθ = [Σ w_k (I − b_k b_kᵀ)]⁻¹``   [rad²], body frame,

with ``b_k`` evaluated at the estimate as ``dcm_bi r_k`` (the references are exact, so
this is less noisy than the measured ``b_k`` and equal to it to first order). It is the
Cramér–Rao bound for the QUEST measurement model: each unit observation is
``b_k = dcm_bi r_k + v_k`` with ``v_k ⊥ b_k`` of covariance ``σ_k² (I − b_k b_kᵀ)``,
and ``w_k = 1/σ_k²`` (:func:`weights_from_sigma`; for a magnetometer with per-axis
noise ``σ_B`` on a field of magnitude ``|B|``, ``σ = σ_B / |B|``,
:func:`mag_sigma_rad`). ``P_θθ`` is only a covariance when the weights are these
absolute ``1/σ²``; scaling all weights scales it inversely (the quaternion does not
change). The reported ``loss`` is ``L`` above; with these weights ``2 L`` follows a
χ² law with ``2 n − 3`` degrees of freedom for ``n`` vectors.

Validity (reason codes in :data:`REASONS`). A vector that is not finite or has zero
norm → ``invalid_vector``; a weight that is not finite and positive →
``invalid_weight``; all observations (or all references) within ``min_angle_rad``
(default 1°) of one line — one vector, parallel or anti-parallel pairs — →
``degenerate_geometry`` (rotation about that line is unobservable); a QUEST Newton
iteration that has not settled → ``not_converged``. Single-epoch functions raise
:class:`~ipss_ros.core.errors.InputError` for invalid input; :func:`triad` also for
degenerate geometry; :func:`davenport` and :func:`quest` return ``ok=False`` with
``q_ib=None`` (never NaN). The ``*_batch`` variants (N epochs, for offline bag
processing) never raise for data: they return ``ok`` and ``reason`` per epoch and fill
the results of the invalid epochs with NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import dcm_to_quat, quat_multiply, quat_normalize, quat_to_dcm
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

OK, DEGENERATE_GEOMETRY, INVALID_VECTOR, INVALID_WEIGHT, NOT_CONVERGED = range(5)
#: Reason names by code; ``reason == OK`` means a valid attitude.
REASONS = ('ok', 'degenerate_geometry', 'invalid_vector', 'invalid_weight', 'not_converged')

#: Default smallest angle between two observation lines (and two reference lines) [rad].
DEFAULT_MIN_ANGLE_RAD = math.radians(1.0)
#: QUEST: Newton–Raphson iteration limit and relative tolerance on ``λ`` (normalised weights).
QUEST_MAX_ITERATIONS = 50
QUEST_TOLERANCE = 1e-13
#: QUEST: rotate the reference frame when ``|q_w|`` of the direct solution is below this.
QUEST_MIN_SCALAR = 0.5

# 180° rotations about x, y, z as sign vectors (T_k = diag(signs)), and their quaternions.
_FLIP_SIGNS = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])
_FLIP_QUATS = np.array(
    [[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]
)


@dataclass(frozen=True)
class AttitudeSolution:
    """
    One single-frame attitude estimate.

    :param q_ib: body w.r.t. inertial, ``[x, y, z, w]``, unit, ``w ≥ 0``; ``None`` when not ok.
    :param cov_rad2: ``P_θθ`` (3×3) [rad²] of the body-frame error ``δθ_b`` with
        ``q_ib,true = q_ib ⊗ δq(δθ_b)``; ``None`` when not ok.
    :param loss: Wahba loss ``½ Σ w |b − dcm_bi r|²`` (units of the weights); ``None`` when not ok.
    :param ok: whether the estimate is valid.
    :param reason: one of :data:`REASONS`.
    """

    q_ib: FloatArray | None
    cov_rad2: FloatArray | None
    loss: float | None
    ok: bool
    reason: str


@dataclass(frozen=True)
class AttitudeBatch:
    """
    Single-frame estimates for N epochs (rows of invalid epochs are NaN).

    :param q_ib: ``(N, 4)`` body w.r.t. inertial, scalar last, ``w ≥ 0``.
    :param cov_rad2: ``(N, 3, 3)`` body-frame ``P_θθ`` [rad²] (convention of
        :class:`AttitudeSolution`).
    :param loss: ``(N,)`` Wahba loss.
    :param ok: ``(N,)`` validity.
    :param reason: ``(N,)`` codes into :data:`REASONS`.
    """

    q_ib: FloatArray
    cov_rad2: FloatArray
    loss: FloatArray
    ok: BoolArray
    reason: IntArray


@dataclass(frozen=True)
class TriadBatch:
    """
    TRIAD for N epochs (rows of invalid epochs are NaN).

    :param q_ib: ``(N, 4)`` body w.r.t. inertial, scalar last, ``w ≥ 0``.
    :param ok: ``(N,)`` validity.
    :param reason: ``(N,)`` codes into :data:`REASONS`.
    """

    q_ib: FloatArray
    ok: BoolArray
    reason: IntArray


def weights_from_sigma(*, sigma_rad: ArrayLike) -> FloatArray:
    """
    Wahba/QUEST weights ``w = 1/σ²`` [rad⁻²] from 1σ angular errors per axis.

    With these weights the QUEST covariance ``[Σ w (I − b bᵀ)]⁻¹`` is in rad²
    (Shuster & Oh 1981; module docstring).

    :param sigma_rad: 1σ error of each unit vector per tangent axis [rad], > 0.
    :return: weights of the same shape.
    :raises InputError: ``invalid_weight`` if a σ is not finite and positive.
    """
    s = np.asarray(sigma_rad, dtype=float)
    if not np.all(np.isfinite(s) & (s > 0.0)):
        raise InputError('invalid_weight', f'sigma_rad must be finite and > 0, got {s}')
    return 1.0 / s**2


def mag_sigma_rad(*, noise_t: ArrayLike, field_norm_t: ArrayLike) -> FloatArray:
    """
    Angular 1σ [rad] of a magnetometer direction: ``σ_B / |B|``.

    Per-axis noise ``σ_B`` on the field ``B`` moves its direction by ``σ_B/|B|`` per
    tangent axis (to first order; the component along ``B`` only changes ``|B|``).
    Table 3 of the paper: ``σ_B`` = 250 nT; at ``|B|`` = 30 µT this is 0.48°.

    :param noise_t: per-axis 1σ field noise [T], ≥ 0.
    :param field_norm_t: field magnitude [T] (reference or measured), > 0.
    :return: angular σ [rad], broadcast shape of the inputs.
    :raises InputError: ``invalid_vector`` for a non-positive or non-finite field magnitude;
        ``invalid_weight`` for a negative or non-finite noise.
    """
    n = np.asarray(noise_t, dtype=float)
    b = np.asarray(field_norm_t, dtype=float)
    if not np.all(np.isfinite(b) & (b > 0.0)):
        raise InputError('invalid_vector', f'field magnitude must be finite and > 0, got {b}')
    if not np.all(np.isfinite(n) & (n >= 0.0)):
        raise InputError('invalid_weight', f'magnetometer noise must be finite and >= 0, got {n}')
    return n / b


def _check_min_angle(min_angle_rad: float) -> float:
    a = float(min_angle_rad)
    if not 0.0 < a < math.pi / 2:
        raise ConfigError('min_angle_rad', f'must be in (0, π/2), got {min_angle_rad!r}')
    return a


def _unit_rows(v: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Normalise along the last axis; also return which vectors were usable (finite, non-zero)."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    good = (
        np.all(np.isfinite(v), axis=-1)
        & np.isfinite(norm[..., 0])
        & (norm[..., 0] > np.finfo(float).tiny)
    )
    safe = np.where(good[..., None], v / np.where(good[..., None], norm, 1.0), 0.0)
    return safe, good


def _max_pair_sine(u: FloatArray) -> FloatArray:
    """Largest ``|u_j × u_k|`` over pairs of unit vectors ``(..., n, 3)`` (0 for one vector)."""
    c = np.cross(u[..., :, None, :], u[..., None, :, :])
    return np.max(np.linalg.norm(c, axis=-1), axis=(-2, -1))


def _as_stack(name: str, v: ArrayLike, ndim: int) -> FloatArray:
    a = np.asarray(v, dtype=float)
    if a.ndim != ndim or a.shape[-1] != 3:
        raise ValueError(
            f"{name}: expected shape {'(N, n, 3)' if ndim == 3 else '(N, 3)'}, got {a.shape}"
        )
    return a


# --------------------------------------------------------------------------- TRIAD


def triad_batch(
    *,
    b1_b: ArrayLike,
    b2_b: ArrayLike,
    r1_i: ArrayLike,
    r2_i: ArrayLike,
    min_angle_rad: float = DEFAULT_MIN_ANGLE_RAD,
) -> TriadBatch:
    """
    TRIAD for N epochs (Black 1964; Shuster & Oh 1981), vectorised.

    ``dcm_bi = [t₁ t₂ t₃]_b [t₁ t₂ t₃]_iᵀ`` with ``t₁ = v₁``, ``t₂ = unit(v₁ × v₂)``,
    ``t₃ = t₁ × t₂`` in each frame: the first vector is matched exactly, the second
    only fixes the rotation about it — pass the more accurate one first (the sun).

    :param b1_b: ``(N, 3)`` first observation, body frame (any non-zero length).
    :param b2_b: ``(N, 3)`` second observation, body frame.
    :param r1_i: ``(N, 3)`` first reference, inertial frame.
    :param r2_i: ``(N, 3)`` second reference, inertial frame.
    :param min_angle_rad: smallest angle between the two lines in either frame.
    :return: :class:`TriadBatch`.
    :raises ConfigError: for ``min_angle_rad`` outside (0, π/2).
    :raises ValueError: for arrays that are not ``(N, 3)`` of one N.
    """
    min_angle = _check_min_angle(min_angle_rad)
    vs = [
        _as_stack(n, v, 2)
        for n, v in (('b1_b', b1_b), ('b2_b', b2_b), ('r1_i', r1_i), ('r2_i', r2_i))
    ]
    if len({v.shape for v in vs}) != 1:
        raise ValueError(f'TRIAD inputs must share one shape, got {[v.shape for v in vs]}')
    (b1, g1), (b2, g2), (r1, g3), (r2, g4) = (_unit_rows(v) for v in vs)
    valid = g1 & g2 & g3 & g4
    cb = np.cross(b1, b2)
    cr = np.cross(r1, r2)
    sb = np.linalg.norm(cb, axis=-1)
    sr = np.linalg.norm(cr, axis=-1)
    smin = math.sin(min_angle)
    geometric = (sb >= smin) & (sr >= smin)
    ok = valid & geometric
    reason = np.where(
        ~valid, INVALID_VECTOR, np.where(~geometric, DEGENERATE_GEOMETRY, OK)
    ).astype(np.int64)

    def frame(v1: FloatArray, c: FloatArray, s: FloatArray) -> FloatArray:
        t2 = c / np.where(ok, s, 1.0)[:, None]
        t3 = np.cross(v1, t2)
        return np.stack([v1, t2, t3], axis=-1)  # columns t1, t2, t3

    m_b = frame(b1, cb, sb)
    m_i = frame(r1, cr, sr)
    dcm_ib = m_i @ np.swapaxes(m_b, -1, -2)
    q = dcm_to_quat(dcm_ib)
    q[~ok] = np.nan
    return TriadBatch(q_ib=q, ok=ok, reason=reason)


def triad(
    *,
    b1_b: ArrayLike,
    b2_b: ArrayLike,
    r1_i: ArrayLike,
    r2_i: ArrayLike,
    min_angle_rad: float = DEFAULT_MIN_ANGLE_RAD,
) -> FloatArray:
    """
    TRIAD attitude ``q_ib`` from two vector pairs (Black 1964; Shuster & Oh 1981).

    The first pair is matched exactly (pass the more accurate vector first, e.g. the
    IPSS sun vector before the magnetic field); see :func:`triad_batch`.

    :param b1_b: first observation (body frame), shape ``(3,)``.
    :param b2_b: second observation (body frame).
    :param r1_i: first reference (inertial frame).
    :param r2_i: second reference (inertial frame).
    :param min_angle_rad: smallest angle between the two lines in either frame [rad].
    :return: ``q_ib`` ``[x, y, z, w]``, ``w ≥ 0``.
    :raises InputError: ``invalid_vector`` (NaN, inf or zero norm) or
        ``degenerate_geometry`` (the two lines closer than ``min_angle_rad`` in either frame).
    """
    args = [np.asarray(v, dtype=float) for v in (b1_b, b2_b, r1_i, r2_i)]
    for name, a in zip(('b1_b', 'b2_b', 'r1_i', 'r2_i'), args):
        if a.shape != (3,):
            raise ValueError(f'{name}: expected shape (3,), got {a.shape}')
    res = triad_batch(
        b1_b=args[0][None],
        b2_b=args[1][None],
        r1_i=args[2][None],
        r2_i=args[3][None],
        min_angle_rad=min_angle_rad,
    )
    code = int(res.reason[0])
    if code == INVALID_VECTOR:
        raise InputError('invalid_vector', 'TRIAD vectors must be finite and non-zero')
    if code == DEGENERATE_GEOMETRY:
        raise InputError(
            'degenerate_geometry',
            f'the two vectors are within {math.degrees(min_angle_rad):.3g}° of parallel '
            'in the body or the inertial frame',
        )
    return res.q_ib[0]


# ----------------------------------------------------------- Davenport / QUEST


@dataclass(frozen=True)
class _Prepared:
    b: FloatArray  # (N, n, 3) unit observations
    r: FloatArray  # (N, n, 3) unit references
    w: FloatArray  # (N, n) weights as given
    reason: IntArray  # (N,) OK / INVALID_* / DEGENERATE_GEOMETRY
    mat_b: FloatArray  # (N, 3, 3) B with weights normalised to Σ w = 1


def _prepare(
    obs_b: ArrayLike, ref_i: ArrayLike, weights: ArrayLike, min_angle_rad: float
) -> _Prepared:
    min_angle = _check_min_angle(min_angle_rad)
    b_raw = _as_stack('obs_b', obs_b, 3)
    r_raw = _as_stack('ref_i', ref_i, 3)
    w = np.asarray(weights, dtype=float)
    if b_raw.shape != r_raw.shape or w.shape != b_raw.shape[:2] or b_raw.shape[1] < 1:
        raise ValueError(
            f'obs_b {b_raw.shape}, ref_i {r_raw.shape} and weights {w.shape} must be '
            '(N, n, 3), (N, n, 3) and (N, n) with n >= 1'
        )
    b, gb = _unit_rows(b_raw)
    r, gr = _unit_rows(r_raw)
    vec_ok = np.all(gb & gr, axis=-1)
    w_ok = np.all(np.isfinite(w) & (w > 0.0), axis=-1)
    smin = math.sin(min_angle)
    geometric = (_max_pair_sine(b) >= smin) & (_max_pair_sine(r) >= smin)
    reason = np.where(
        ~vec_ok,
        INVALID_VECTOR,
        np.where(~w_ok, INVALID_WEIGHT, np.where(~geometric, DEGENERATE_GEOMETRY, OK)),
    ).astype(np.int64)
    good = reason == OK
    w_safe = np.where(good[:, None], w, 1.0)
    a = w_safe / np.sum(w_safe, axis=-1, keepdims=True)
    mat_b = np.einsum('nk,nki,nkj->nij', a, b, r)
    return _Prepared(b=b, r=r, w=w, reason=reason, mat_b=mat_b)


def _davenport_k(mat_b: FloatArray) -> FloatArray:
    """Davenport's K (N, 4, 4), scalar-last layout, from B (N, 3, 3)."""
    s = mat_b + np.swapaxes(mat_b, -1, -2)
    sigma = np.trace(mat_b, axis1=-2, axis2=-1)
    z = np.stack(
        [
            mat_b[:, 1, 2] - mat_b[:, 2, 1],
            mat_b[:, 2, 0] - mat_b[:, 0, 2],
            mat_b[:, 0, 1] - mat_b[:, 1, 0],
        ],
        axis=-1,
    )  # Σ a b × r
    k = np.zeros(mat_b.shape[:-2] + (4, 4))
    k[:, :3, :3] = s - sigma[:, None, None] * np.eye(3)
    k[:, :3, 3] = z
    k[:, 3, :3] = z
    k[:, 3, 3] = sigma
    return k


def _finish(p: _Prepared, q: FloatArray, reason: IntArray) -> AttitudeBatch:
    """Covariance, loss and NaN fill shared by Davenport and QUEST."""
    ok = reason == OK
    q = quat_normalize(np.where(ok[:, None], q, np.array([0.0, 0.0, 0.0, 1.0])))
    dcm_bi = np.swapaxes(quat_to_dcm(q), -1, -2)
    pred_b = np.einsum('nij,nkj->nki', dcm_bi, p.r)
    w = np.where(ok[:, None], p.w, 1.0)
    loss = 0.5 * np.sum(w * np.sum((p.b - pred_b) ** 2, axis=-1), axis=-1)
    # Fisher information at the estimate: b_k evaluated as dcm_bi r_k (the references are
    # noise-free)
    info = np.sum(w, axis=-1)[:, None, None] * np.eye(3) - np.einsum(
        'nk,nki,nkj->nij', w, pred_b, pred_b
    )
    info = np.where(ok[:, None, None], info, np.eye(3))
    cov = np.linalg.inv(info)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    q[~ok] = np.nan
    cov[~ok] = np.nan
    loss[~ok] = np.nan
    return AttitudeBatch(q_ib=q, cov_rad2=cov, loss=loss, ok=ok, reason=reason)


def davenport_batch(
    *,
    obs_b: ArrayLike,
    ref_i: ArrayLike,
    weights: ArrayLike,
    min_angle_rad: float = DEFAULT_MIN_ANGLE_RAD,
) -> AttitudeBatch:
    """
    Davenport's q-method for N epochs.

    ``q_ib`` = eigenvector of ``λ_max`` of K (``numpy.linalg.eigh``).

    Exact solution of Wahba's problem (module docstring; Markley & Mortari 2000), with
    Shuster's body-frame covariance ``[Σ w (I − b bᵀ)]⁻¹``.

    :param obs_b: ``(N, n, 3)`` observations, body frame (normalised internally).
    :param ref_i: ``(N, n, 3)`` reference directions, inertial frame.
    :param weights: ``(N, n)`` weights ``1/σ²`` [rad⁻²] (:func:`weights_from_sigma`).
    :param min_angle_rad: degenerate when all lines lie within this angle of one line.
    :return: :class:`AttitudeBatch`.
    :raises ConfigError: for ``min_angle_rad`` outside (0, π/2).
    :raises ValueError: for inconsistent shapes.
    """
    p = _prepare(obs_b, ref_i, weights, min_angle_rad)
    _, vecs = np.linalg.eigh(_davenport_k(p.mat_b))
    return _finish(p, vecs[..., -1], p.reason)


def quest_batch(
    *,
    obs_b: ArrayLike,
    ref_i: ArrayLike,
    weights: ArrayLike,
    min_angle_rad: float = DEFAULT_MIN_ANGLE_RAD,
) -> AttitudeBatch:
    """
    Shuster's QUEST for N epochs, with the method of sequential rotations.

    Newton–Raphson on the characteristic equation of K from ``λ₀ = Σ w``, then the
    quaternion from ``[x, γ]`` (module docstring; Shuster & Oh 1981), in the reference
    frame rotated by 180° about the inertial axis that makes ``|q_w| ≥ 0.5`` when the
    direct solution has ``|q_w| < 0.5``. Same outputs and covariance as
    :func:`davenport_batch`.

    :param obs_b: ``(N, n, 3)`` observations, body frame (normalised internally).
    :param ref_i: ``(N, n, 3)`` reference directions, inertial frame.
    :param weights: ``(N, n)`` weights ``1/σ²`` [rad⁻²].
    :param min_angle_rad: degenerate when all lines lie within this angle of one line.
    :return: :class:`AttitudeBatch` (``not_converged`` if Newton has not settled).
    :raises ConfigError: for ``min_angle_rad`` outside (0, π/2).
    :raises ValueError: for inconsistent shapes.
    """
    p = _prepare(obs_b, ref_i, weights, min_angle_rad)
    n_ep = p.mat_b.shape[0]
    # the four frames: B T_k (column j of B times the sign of axis j), k = none, x, y, z
    mats = p.mat_b[:, None, :, :] * _FLIP_SIGNS[None, :, None, :]
    s = mats + np.swapaxes(mats, -1, -2)
    sigma = np.trace(mats, axis1=-2, axis2=-1)
    z = np.stack(
        [
            mats[..., 1, 2] - mats[..., 2, 1],
            mats[..., 2, 0] - mats[..., 0, 2],
            mats[..., 0, 1] - mats[..., 1, 0],
        ],
        axis=-1,
    )
    kappa = 0.5 * (np.trace(s, axis1=-2, axis2=-1) ** 2 - np.trace(s @ s, axis1=-2, axis2=-1))
    delta = np.linalg.det(s)
    s_z = np.einsum('nfij,nfj->nfi', s, z)
    s2_z = np.einsum('nfij,nfj->nfi', s, s_z)
    # characteristic polynomial of the unrotated K (the rotated ones are similar matrices)
    sg, kp, dl = sigma[:, 0], kappa[:, 0], delta[:, 0]
    zz = np.einsum('ni,ni->n', z[:, 0], z[:, 0])
    zsz = np.einsum('ni,ni->n', z[:, 0], s_z[:, 0])
    zs2z = np.einsum('ni,ni->n', s_z[:, 0], s_z[:, 0])
    ca = sg**2 - kp
    cb = sg**2 + zz
    cc = dl + zsz
    c0 = cc * sg - zs2z

    def f_and_df(lam: FloatArray) -> tuple[FloatArray, FloatArray]:
        f = (lam**2 - ca) * (lam**2 - cb) - cc * lam + c0
        df = 4.0 * lam**3 - 2.0 * (ca + cb) * lam - cc
        return f, df

    lam = np.ones(n_ep)  # Σ a = 1 after normalisation: an upper bound of λ_max
    active = p.reason == OK
    converged = ~active
    for _ in range(QUEST_MAX_ITERATIONS):
        if not np.any(active):
            break
        f, df = f_and_df(lam)
        usable = active & (df > 0.0)
        step = np.where(usable, f / np.where(usable, df, 1.0), 0.0)
        lam = lam - step
        # From above, Newton never overshoots in exact arithmetic: f <= 0 means the root
        # was reached to rounding error.
        done = usable & ((np.abs(step) <= QUEST_TOLERANCE) | (f <= 0.0))
        converged |= done
        active &= ~done & usable
    reason = np.where((p.reason == OK) & ~converged, NOT_CONVERGED, p.reason).astype(np.int64)
    _, dfl = f_and_df(lam)

    lm = lam[:, None]
    alpha = lm**2 - sigma**2 + kappa
    beta = lm - sigma
    gamma = (lm + sigma) * alpha - delta
    x = alpha[..., None] * z + beta[..., None] * s_z + s2_z
    cand = np.concatenate([x, gamma[..., None]], axis=-1)  # (N, 4 frames, 4)
    scale = np.linalg.norm(cand, axis=-1)  # = |f'(λ)| |q'_w|
    qw_direct = scale[:, 0] / np.where(np.abs(dfl) > 0.0, np.abs(dfl), 1.0)
    best_rot = 1 + np.argmax(scale[:, 1:], axis=-1)
    pick = np.where(qw_direct >= QUEST_MIN_SCALAR, 0, best_rot)
    chosen = np.take_along_axis(cand, pick[:, None, None], axis=1)[:, 0, :]
    norm = np.linalg.norm(chosen, axis=-1)
    bad = ~(np.isfinite(norm) & (norm > 0.0))
    reason = np.where((reason == OK) & bad, NOT_CONVERGED, reason).astype(np.int64)
    q_rot = chosen / np.where(bad, 1.0, norm)[:, None]
    q = quat_multiply(_FLIP_QUATS[pick], q_rot)
    return _finish(p, q, reason)


def _single(batch: AttitudeBatch) -> AttitudeSolution:
    code = int(batch.reason[0])
    if code == INVALID_VECTOR:
        raise InputError(
            'invalid_vector', 'observations and references must be finite and non-zero'
        )
    if code == INVALID_WEIGHT:
        raise InputError('invalid_weight', 'weights must be finite and > 0')
    if code != OK:
        return AttitudeSolution(
            q_ib=None, cov_rad2=None, loss=None, ok=False, reason=REASONS[code]
        )
    q = batch.q_ib[0].copy()
    cov = batch.cov_rad2[0].copy()
    q.setflags(write=False)
    cov.setflags(write=False)
    return AttitudeSolution(q_ib=q, cov_rad2=cov, loss=float(batch.loss[0]), ok=True, reason='ok')


def _single_args(
    obs_b: ArrayLike, ref_i: ArrayLike, weights: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    b = np.asarray(obs_b, dtype=float)
    r = np.asarray(ref_i, dtype=float)
    w = np.asarray(weights, dtype=float)
    if b.ndim != 2 or b.shape[-1] != 3 or r.shape != b.shape or w.shape != b.shape[:1]:
        raise ValueError(
            f'obs_b {b.shape}, ref_i {r.shape}, weights {w.shape}: expected (n, 3), (n, 3), (n,)'
        )
    return b[None], r[None], w[None]


def davenport(
    *,
    obs_b: ArrayLike,
    ref_i: ArrayLike,
    weights: ArrayLike,
    min_angle_rad: float = DEFAULT_MIN_ANGLE_RAD,
) -> AttitudeSolution:
    """
    Davenport's q-method for one epoch (exact Wahba solution, ``eigh`` of K).

    :param obs_b: ``(n, 3)`` observations, body frame (e.g. IPSS sun vector, magnetometer).
    :param ref_i: ``(n, 3)`` the same directions in the inertial frame (ephemeris, IGRF).
    :param weights: ``(n,)`` ``1/σ²`` [rad⁻²] (:func:`weights_from_sigma`, :func:`mag_sigma_rad`).
    :param min_angle_rad: degenerate when all lines lie within this angle of one line.
    :return: :class:`AttitudeSolution`; ``ok=False`` for ``degenerate_geometry``.
    :raises InputError: ``invalid_vector`` / ``invalid_weight``.
    """
    b, r, w = _single_args(obs_b, ref_i, weights)
    return _single(davenport_batch(obs_b=b, ref_i=r, weights=w, min_angle_rad=min_angle_rad))


def quest(
    *,
    obs_b: ArrayLike,
    ref_i: ArrayLike,
    weights: ArrayLike,
    min_angle_rad: float = DEFAULT_MIN_ANGLE_RAD,
) -> AttitudeSolution:
    """
    Shuster's QUEST for one epoch (Newton on the characteristic equation, sequential rotations).

    :param obs_b: ``(n, 3)`` observations, body frame.
    :param ref_i: ``(n, 3)`` the same directions in the inertial frame.
    :param weights: ``(n,)`` ``1/σ²`` [rad⁻²].
    :param min_angle_rad: degenerate when all lines lie within this angle of one line.
    :return: :class:`AttitudeSolution`; ``ok=False`` for ``degenerate_geometry`` or
        ``not_converged``.
    :raises InputError: ``invalid_vector`` / ``invalid_weight``.
    """
    b, r, w = _single_args(obs_b, ref_i, weights)
    return _single(quest_batch(obs_b=b, ref_i=r, weights=w, min_angle_rad=min_angle_rad))
