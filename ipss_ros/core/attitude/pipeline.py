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
Sun + magnetometer attitude determination as one ROS-free pipeline.

Shared by the ``sun_mag_attitude`` node, the offline batch (:mod:`.batch`, ``bag_process
--attitude``) and the benchmarks, so all run the same code. Its step per epoch is an
:class:`~ipss_ros.core.attitude.mekf.EpochTable` of one epoch — the observations with their σ
(:func:`observation_sigmas`), the prediction pieces split at the magnetorquer commands
(:func:`prediction_pieces`) with their fields and substep positions — run through the filter's
compiled loop (:meth:`Mekf.run_epochs`); the batch builds the same table for a whole recording and
runs the same loop, handing the epochs it cannot tabulate back to :meth:`AttitudePipeline.flush`.
Inputs are stamped: GNSS fixes (orbit), IPSS sun vectors (with the driver's 1σ) and magnetometer
readings. Outputs are :class:`AttitudeOutput` records.

Synchronisation policy
    Measurements are queued by stamp and processed in stamp order by :meth:`flush`: all
    measurements of one stamp form a group — the sun vector and the magnetometer reading of
    one epoch are fused together even when they arrive on different topics in any order.
    The filter is propagated (Euler's equations) to each group's stamp, then updated with
    the magnetometer and the sun; one output is produced per group. A measurement older
    than the filter time is dropped as ``stale_measurement``. The orbit at a stamp comes
    from :class:`~ipss_ros.core.attitude.references.OrbitBuffer` (interpolated between GNSS fixes,
    J2-extrapolated for a short while); the reference vectors are the DE421 sun and
    IGRF at that position (:class:`~ipss_ros.core.attitude.references.ReferenceCache`). A stamp
    without an orbit is dropped (``missing_orbit``); the prediction across a GNSS gap runs
    without the gravity-gradient torque where the orbit is unknown, so the filter resumes at
    the first stamp after the gap instead of waiting for its outage re-initialisation.

Magnetorquer commands
    The ADCS knows what it commands: :meth:`submit_dipole` gives the magnetorquer dipole
    commanded from a stamp on (zero-order hold until the next command). The filter's
    prediction then models the magnetic torque ``(m_cmd + m_r) × B_b`` (IGRF field at the
    orbit position, the residual dipole ``m_r`` estimated when
    ``MekfConfig.estimate_residual_dipole``), split at every command stamp inside the
    interval. A command older than ``dipole_command_timeout_s`` at the start of a piece is
    no longer trusted (counted as ``stale_dipole_command``). Without a known command — none
    received, or stale — a piece is propagated with the residual dipole only and the
    disturbance torque's random walk raised to ``uncommanded_disturbance_noise_nm_rt_s``:
    the control torque is then part of the disturbance the filter follows.

Initialisation and re-initialisation
    The MEKF starts from QUEST (sun + field, Shuster covariance), computed at every stamp with
    a sun vector and a magnetometer reading no further apart than ``pair_window_s``. With
    ``init_epochs`` 1 it starts from the first such solution, with the body rate of the orbit
    frame as the rate prior (the attitude nominally Earth pointing). With ``init_epochs`` > 1 it
    waits for that many solutions within ``init_window_s`` and starts from their weighted
    least-squares fit of an attitude and a constant body rate (:func:`fit_quest_sequence`): the
    rate then comes from the measurements, not from an assumed pointing (a tumbling or
    off-pointed satellite starts with its own rate). Where the fitted rate agrees with the
    orbit-frame rate (NIS of the difference within ``RATE_PRIOR_GATE``, χ²(3) 99.9 %), that rate
    joins the fit as a prior of 1σ ``initial_rate_sigma_rad_s``: a rate about an axis the
    sequence observes poorly (sun and field nearly parallel) then keeps the nominal pointing's
    value instead of the noise of a short fit. The white part of the single-frame errors
    is averaged out of the attitude, and the covariances are the fit's (the rate's) and the
    last solution's (the attitude's: the errors the solutions share, such as an uncalibrated
    magnetometer, do not average out), both scaled up by the fit's χ² per degree of freedom
    when it exceeds 1. The stamps of the sequence produce no output (counted as the drop
    ``initialising``). It is re-initialised the same way when :meth:`Mekf.needs_reinit` says
    so (long outage, persistent rejections, covariance blown up) or after a numerical failure.
    During eclipse only the magnetometer updates the filter; no QUEST is possible then. The
    offline batch (:mod:`.batch`) hands every epoch before the start to :meth:`flush`, so it
    follows the same rule.

Sensor noise
    Magnetometer: ``σ = σ_B / |B|`` per tangent axis (Table 3: 250 nT). Sun: the driver's
    a-posteriori 1σ (``ipss/sun_quality``) combined with ``sun_model_error_rad``:
    ``σ² = σ_driver² + σ_model²`` for the white part. The slowly varying part (albedo on the
    used cells, the uncalibrated cell spread) is not white and is not inflated into σ: with
    ``MekfConfig.observation_bias_sigma_rad > 0`` the filter estimates it as a Gauss–Markov
    bias of the ``sun`` observations (:mod:`ipss_ros.core.attitude.mekf`, "Observation bias").
    With a magnetometer calibration state (``MekfConfig.field_update``) the reading itself [T]
    updates the filter, with ``σ² = σ_B² + σ_field²`` per axis: ``field_model_error_t`` is the
    white part of the reference field's own error (crustal and external fields IGRF lacks);
    its correlated part is the filter's Gauss–Markov state ``e_f`` when
    ``MekfConfig.field_error_sigma_t > 0``. A re-initialisation keeps the calibration the
    filter had (the QUEST of the re-initialisation uses the raw field direction).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
import math
from typing import TYPE_CHECKING

from ipss_ros.core.attitude import mekf_kernel as kern
from ipss_ros.core.attitude.mekf import EpochOutputs, EpochTable, Mekf, MekfConfig, substep_bounds
from ipss_ros.core.attitude.quest import AttitudeSolution, mag_sigma_rad, quest
from ipss_ros.core.attitude.references import OrbitBuffer, OrbitFix, ReferenceCache
from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import (
    euler321_from_dcm,
    orbit_frame_dcm,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_dcm,
    quat_to_rotvec,
    rotvec_to_quat,
)
import numpy as np
from numpy.typing import NDArray
from scipy.special import gammaincinv

if TYPE_CHECKING:
    from ipss_ros.core.attitude.smoother import SmootherRecord

FloatArray = NDArray[np.float64]
ESTIMATORS = ('mekf', 'quest')
#: The input checks of :meth:`AttitudePipeline.submit` / ``submit_dipole``: a sun vector's norm
#: must be within SUN_NORM_TOLERANCE of 1 (and above MIN_SUN_NORM), a field reading above
#: MIN_FIELD_NORM_T [T], a commanded dipole at most MAX_DIPOLE_AM2 [A·m²] per axis.
MIN_SUN_NORM = 0.5
SUN_NORM_TOLERANCE = 1e-3
MIN_FIELD_NORM_T = 1e-9
MAX_DIPOLE_AM2 = 100.0


@dataclass(frozen=True)
class PipelineConfig:
    """
    Settings of :class:`AttitudePipeline` (validated on construction).

    :param mekf: the filter's tuning (its inertia may be deliberately wrong, Section 4.2).
    :param estimator: ``mekf`` (filter, default) or ``quest`` (single-frame, no rates).
    :param magnetometer_noise_t: 1σ magnetometer noise per axis [T].
    :param sun_sigma_rad: sun 1σ when the driver's quality is unknown [rad].
    :param sun_model_error_rad: added in quadrature to the driver's noise-only 1σ [rad].
    :param pair_window_s: largest stamp difference of the sun/field pair used by QUEST [s].
    :param initial_rate_sigma_rad_s: 1σ of the orbit-frame rate prior at (re-)initialisation
        [rad/s] (with ``init_epochs`` > 1 combined with the fitted rate where they agree,
        :func:`combine_rate_prior`).
    :param init_epochs: QUEST solutions the (re-)initialisation fits (module docstring,
        "Initialisation"): 1 starts the filter from one QUEST with the orbit-frame rate as the
        rate prior; more fit the attitude and a constant body rate to their sequence
        (:func:`fit_quest_sequence`) [-].
    :param init_window_s: those solutions must lie within this span ending at the stamp of the
        initialisation [s]; older ones are dropped.
    :param orbit_max_gap_s: GNSS fixes further apart are not interpolated between [s].
    :param orbit_max_extrapolation_s: J2 extrapolation limit beyond the fixes [s].
    :param dipole_command_timeout_s: a magnetorquer command is held at most this long [s].
    :param uncommanded_disturbance_noise_nm_rt_s: random-walk density of the disturbance
        torque while no fresh magnetorquer command is known [N·m/√s]: the control torque
        (~2e-6 N·m, changing by ~2e-9 N·m/s) is then part of the disturbance.
    :param field_model_error_t: 1σ per axis of the reference field's own error [T] (crustal and
        external fields IGRF lacks), added in quadrature to ``magnetometer_noise_t`` in the
        field update (``MekfConfig.field_update``; module docstring, "Sensor noise").
    """

    mekf: MekfConfig
    estimator: str = 'mekf'
    magnetometer_noise_t: float = 250e-9
    sun_sigma_rad: float = math.radians(3.0)
    sun_model_error_rad: float = math.radians(3.0)
    pair_window_s: float = 0.5
    initial_rate_sigma_rad_s: float = 0.002
    init_epochs: int = 1
    init_window_s: float = 60.0
    orbit_max_gap_s: float = 30.0
    orbit_max_extrapolation_s: float = 30.0
    dipole_command_timeout_s: float = 5.0
    uncommanded_disturbance_noise_nm_rt_s: float = 3e-8
    field_model_error_t: float = 0.0

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATORS:
            raise ConfigError('estimator', f'must be one of {ESTIMATORS}, got {self.estimator!r}')
        for key in (
            'magnetometer_noise_t',
            'sun_sigma_rad',
            'pair_window_s',
            'initial_rate_sigma_rad_s',
            'init_window_s',
            'dipole_command_timeout_s',
            'uncommanded_disturbance_noise_nm_rt_s',
        ):
            if not (math.isfinite(getattr(self, key)) and getattr(self, key) > 0.0):
                raise ConfigError(key, 'must be finite and > 0')
        if (
            isinstance(self.init_epochs, bool)
            or not isinstance(self.init_epochs, (int, np.integer))
            or self.init_epochs < 1
        ):
            raise ConfigError('init_epochs', f'must be an integer >= 1, got {self.init_epochs!r}')
        for key in ('sun_model_error_rad', 'field_model_error_t'):
            if not (math.isfinite(getattr(self, key)) and getattr(self, key) >= 0.0):
                raise ConfigError(key, 'must be finite and >= 0')

    @property
    def field_sigma_t(self) -> float:
        """
        1σ per axis of the field update [T].

        The magnetometer noise and the field model's error in quadrature.
        """
        return math.hypot(self.magnetometer_noise_t, self.field_model_error_t)

    @property
    def nis_dof(self) -> dict[str, int]:
        """Degrees of freedom of the NIS of each update label (the field update has 3)."""
        return {'sun': 2, 'mag': 3 if self.mekf.field_update else 2}


@dataclass(frozen=True)
class AttitudeOutput:
    """
    The attitude at one stamp.

    :ivar q_ib: body w.r.t. inertial ``[x, y, z, w]``.
    :ivar cov_att_i_rad2: attitude covariance about the inertial axes (ROS pose convention) [rad²].
    :ivar omega_b_rad_s: body rate w.r.t. inertial, body axes [rad/s]; NaN-free, zero with
        ``rate_known=False`` for QUEST.
    :ivar cov_rate_rad2_s2: its covariance [rad²/s²].
    :ivar euler_orbit_rad: (roll, pitch, yaw) 3-2-1 of the body w.r.t. the orbit frame [rad].
    :ivar r_i_m, v_i_m_s: the orbit state used [m, m/s].
    :ivar updated: labels of the measurements applied at this stamp.
    """

    stamp_ns: int
    q_ib: FloatArray
    cov_att_i_rad2: FloatArray
    omega_b_rad_s: FloatArray
    cov_rate_rad2_s2: FloatArray
    rate_known: bool
    euler_orbit_rad: FloatArray
    r_i_m: FloatArray
    v_i_m_s: FloatArray
    updated: tuple[str, ...]


@dataclass
class _Measurement:
    kind: str  # "sun" or "mag"
    vector_b: FloatArray
    sigma_rad: float | None


@dataclass
class PipelineStats:
    """Counters for diagnostics."""

    drops: Counter[str] = field(default_factory=Counter)
    accepted: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    initialisations: int = 0
    divergences: int = 0
    last_nis: dict[str, float] = field(default_factory=dict)
    last_stamp_ns: dict[str, int] = field(default_factory=dict)
    dipole_commands: int = 0


def sun_sigma_rad(
    cfg: PipelineConfig, driver_sigma_rad: NDArray[np.float64] | float
) -> FloatArray:
    """
    1σ of sun updates [rad].

    The driver's a-posteriori 1σ (``sun_sigma_rad`` where it is not known: not finite or not > 0)
    and ``sun_model_error_rad`` in quadrature (module docstring).
    """
    raw = np.asarray(driver_sigma_rad, dtype=float)
    with np.errstate(invalid='ignore'):
        base = np.where(np.isfinite(raw) & (raw > 0.0), raw, cfg.sun_sigma_rad)
    return np.hypot(base, cfg.sun_model_error_rad)


def mag_observation(
    cfg: PipelineConfig, mag_b_t: NDArray[np.float64]
) -> tuple[FloatArray, FloatArray]:
    """
    Return the unit field directions.

    (body) and their 1σ ``σ_B / |B|`` [rad] of magnetometer readings (n, 3) [T].
    """
    m = np.asarray(mag_b_t, dtype=float).reshape(-1, 3)
    norm = np.linalg.norm(m, axis=1)
    return m / norm[:, None], np.asarray(
        mag_sigma_rad(noise_t=cfg.magnetometer_noise_t, field_norm_t=norm), dtype=float
    ).reshape(-1)


#: χ²(3) 99.9 % quantile: the initialisation's fitted rate and the orbit-frame rate prior agree
#: when the NIS of their difference is at most this (then the prior joins the fit).
RATE_PRIOR_GATE = float(2.0 * gammaincinv(1.5, 0.999))
#: Gauss–Newton iterations of :func:`fit_quest_sequence` (from the sequence's mean rate, exact
#: for a constant rate about a fixed axis, the residuals are small after the first).
SEQUENCE_FIT_ITERATIONS = 4


@dataclass(frozen=True)
class SequenceFit:
    """
    The attitude and body rate fitted to a sequence of single-frame solutions.

    :ivar q_ib: attitude at the last solution's time, body w.r.t. inertial ``[x, y, z, w]``.
    :ivar p_theta_rad2: covariance of its body-frame error [rad²]: the last solution's own
        (the fit averages the white part of the errors, not the part the solutions share, such
        as a magnetometer calibration error), times ``scale``.
    :ivar omega_b_rad_s: constant body rate w.r.t. inertial, body axes [rad/s].
    :ivar p_omega_rad2_s2: its covariance [rad²/s²]: the fit's for white errors times ``scale``,
        plus ``(P_1 + P_n) / T²`` for the errors the solutions share (the two end solutions'
        covariances over the span squared).
    :ivar scale: ``max(1, χ² / (3 n − 6))`` of the fit's residuals (1 when the solutions agree
        with a constant rate to within their covariances).
    """

    q_ib: FloatArray
    p_theta_rad2: FloatArray
    omega_b_rad_s: FloatArray
    p_omega_rad2_s2: FloatArray
    scale: float


def fit_quest_sequence(
    t_s: NDArray[np.float64],
    q_ib: FloatArray,
    cov_rad2: FloatArray,
) -> SequenceFit:
    """
    Fit an attitude and a constant body rate to single-frame solutions (weighted least squares).

    The model of solution ``k`` at ``τ_k = t_k − t_n`` (the last at ``τ = 0``) is
    ``q_k = q ⊗ exp(ω τ_k) ⊗ δq(v_k)`` with the body-frame error ``v_k`` of covariance
    ``cov_rad2[k]`` (QUEST's); Gauss–Newton on ``Σ v_kᵀ cov_k⁻¹ v_k`` over the correction ``δθ``
    of ``q`` and ``δω``, with ``∂v_k / ∂δθ = −R(exp(ω τ_k))ᵀ`` and ``∂v_k / ∂δω ≈ −τ_k I``,
    starting from the last solution and the mean rate of the sequence (the turns between
    consecutive solutions summed over its span: each must be under 180°).

    :param t_s: solution times [s], increasing, at least two distinct.
    :param q_ib: ``(n, 4)`` the solutions; ``cov_rad2``: ``(n, 3, 3)`` their covariances [rad²].
    """
    t = np.asarray(t_s, dtype=float)
    q = np.asarray(q_ib, dtype=float).reshape(-1, 4)
    n = t.size
    if n < 2 or not t[-1] > t[0]:
        raise InputError('degenerate_sequence', 'the fit needs two solutions at distinct times')
    tau = t - t[-1]
    weights = np.linalg.inv(np.asarray(cov_rad2, dtype=float).reshape(n, 3, 3))
    q_end = q[-1].copy()
    # the turns between consecutive solutions (each under 180°) summed: the mean rate
    steps = quat_to_rotvec(quat_multiply(quat_conjugate(q[:-1]), q[1:]))
    omega = steps.sum(axis=0) / (t[-1] - t[0])
    normal = np.eye(6)
    for _ in range(SEQUENCE_FIT_ITERATIONS):
        model = quat_multiply(q_end, rotvec_to_quat(omega[None, :] * tau[:, None]))
        resid = quat_to_rotvec(quat_multiply(quat_conjugate(model), q))
        rot_t = np.swapaxes(quat_to_dcm(rotvec_to_quat(omega[None, :] * tau[:, None])), 1, 2)
        jac = np.concatenate([rot_t, tau[:, None, None] * np.eye(3)[None]], axis=2)
        jtw = np.swapaxes(jac, 1, 2) @ weights
        normal = np.einsum('kij,kjl->il', jtw, jac)
        step = np.linalg.solve(normal, np.einsum('kij,kj->i', jtw, resid))
        q_end = quat_normalize(quat_multiply(q_end, rotvec_to_quat(step[:3])))
        omega = omega + step[3:]
    model = quat_multiply(q_end, rotvec_to_quat(omega[None, :] * tau[:, None]))
    resid = quat_to_rotvec(quat_multiply(quat_conjugate(model), q))
    chi2 = float(np.einsum('ki,kij,kj->', resid, weights, resid))
    scale = max(1.0, chi2 / (3 * n - 6)) if n > 2 else 1.0
    cov = np.linalg.inv(normal)
    p_omega = 0.5 * (cov[3:, 3:] + cov[3:, 3:].T) * scale
    # errors the solutions share over the window (the sun sensor's albedo, the field's
    # calibration) do not average like white ones: the slope is known no better than the two
    # end solutions give it, (P_1 + P_n) / T², added to the white-noise covariance
    cov_in = np.asarray(cov_rad2, dtype=float).reshape(n, 3, 3)
    p_omega = p_omega + (cov_in[0] + cov_in[-1]) / (t[-1] - t[0]) ** 2
    return SequenceFit(
        q_ib=q_end,
        p_theta_rad2=np.asarray(cov_rad2, dtype=float).reshape(n, 3, 3)[-1] * scale,
        omega_b_rad_s=omega,
        p_omega_rad2_s2=p_omega,
        scale=scale,
    )


def combine_rate_prior(
    omega_b_rad_s: FloatArray,
    p_omega_rad2_s2: FloatArray,
    prior_b_rad_s: FloatArray,
    p_prior_rad2_s2: FloatArray,
) -> tuple[FloatArray, FloatArray, bool]:
    """
    Combine a fitted body rate with a prior where the two agree.

    Agreement: the NIS of their difference, ``dᵀ (P + P₀)⁻¹ d``, at most
    :data:`RATE_PRIOR_GATE`; then the information-weighted mean
    ``(P⁻¹ + P₀⁻¹)⁻¹ (P⁻¹ ω + P₀⁻¹ ω₀)`` and its covariance, else the fit unchanged.

    :returns: ``(ω [rad/s], its covariance [rad²/s²], whether the prior joined)``.
    """
    w = np.asarray(omega_b_rad_s, dtype=float)
    p = np.asarray(p_omega_rad2_s2, dtype=float)
    w0 = np.asarray(prior_b_rad_s, dtype=float)
    p0 = np.asarray(p_prior_rad2_s2, dtype=float)
    d = w - w0
    if float(d @ np.linalg.solve(p + p0, d)) > RATE_PRIOR_GATE:
        return w, p, False
    info, info0 = np.linalg.inv(p), np.linalg.inv(p0)
    cov = np.linalg.inv(info + info0)
    cov = 0.5 * (cov + cov.T)
    return cov @ (info @ w + info0 @ w0), cov, True


@dataclass(frozen=True, eq=False)
class PredictionPieces:
    """
    The predictions between epochs, split at the magnetorquer command stamps (module docstring).

    Per piece ``start_ns``, ``end_ns``, the ``epoch`` it leads to, ``stale`` (the command in force
    at its start is older than ``dipole_command_timeout_s``), ``known`` and ``dipole_b_am2`` (the
    command, zero-order hold), ``need_field``; per epoch ``first_piece``, ``stop_piece`` and
    ``start_ns`` (the filter time its first piece starts from); per RK4 substep (at most
    ``MekfConfig.max_step_s``) ``sub_piece``, ``sub_mid_ns``, ``sub_dt_s``; per piece
    ``sub_first``, ``n_sub``.
    """

    start_ns: NDArray[np.int64]
    end_ns: NDArray[np.int64]
    epoch: NDArray[np.int64]
    stale: NDArray[np.bool_]
    known: NDArray[np.bool_]
    dipole_b_am2: FloatArray
    need_field: NDArray[np.bool_]
    first_piece: NDArray[np.int64]
    stop_piece: NDArray[np.int64]
    ep_start_ns: NDArray[np.int64]
    n_sub: NDArray[np.int64]
    sub_first: NDArray[np.int64]
    sub_piece: NDArray[np.int64]
    sub_mid_ns: NDArray[np.int64]
    sub_dt_s: FloatArray


def prediction_pieces(
    cfg: PipelineConfig,
    *,
    t_start_ns: int,
    stamp_ns: NDArray[np.int64],
    cmd_stamp_ns: NDArray[np.int64],
    cmd_dipole_b_am2: FloatArray,
) -> PredictionPieces:
    """
    Return the predictions from ``t_start_ns`` through the epochs ``stamp_ns``.

    (sorted, unique, not before ``t_start_ns``), each interval split at the command stamps inside
    it.

    :param cmd_stamp_ns: the accepted commands' stamps (increasing), with ``cmd_dipole_b_am2`` (n,
        3) [A·m²].
    """
    stamps = np.asarray(stamp_ns, dtype=np.int64)
    ct = np.asarray(cmd_stamp_ns, dtype=np.int64)
    cm = np.asarray(cmd_dipole_b_am2, dtype=float).reshape(-1, 3)
    n_ep = stamps.size
    last = stamps[-1] if n_ep else t_start_ns
    nodes = np.union1d(np.r_[np.int64(t_start_ns), stamps], ct[(ct > t_start_ns) & (ct < last)])
    p_start, p_end = nodes[:-1], nodes[1:]
    p_epoch = np.searchsorted(stamps, p_end, side='left').astype(np.int64)
    ci = np.searchsorted(ct, p_start, side='right') - 1
    has_cmd = ci >= 0
    stale = (
        has_cmd & ((p_start - ct[np.maximum(ci, 0)]) * 1e-9 > cfg.dipole_command_timeout_s)
        if ct.size
        else has_cmd
    )
    known = has_cmd & ~stale
    dipole = (
        np.where(known[:, None], cm[np.maximum(ci, 0)], 0.0)
        if ct.size
        else np.zeros((p_start.size, 3))
    )
    need_field = known | cfg.mekf.estimate_residual_dipole
    first = np.searchsorted(p_epoch, np.arange(n_ep), side='left').astype(np.int64)
    stop = np.searchsorted(p_epoch, np.arange(n_ep), side='right').astype(np.int64)
    ep_start = np.where(
        stop > first,
        p_start[np.minimum(first, max(p_start.size - 1, 0))] if p_start.size else stamps,
        stamps,
    )
    n_sub, sub_piece, t_prev, t_next = substep_bounds(p_start, p_end, cfg.mekf.max_step_s)
    if p_start.size == 0:
        n_sub, sub_piece, t_prev, t_next = (np.zeros(0, dtype=np.int64),) * 4
    return PredictionPieces(
        start_ns=p_start,
        end_ns=p_end,
        epoch=p_epoch,
        stale=np.ascontiguousarray(stale, dtype=bool),
        known=np.ascontiguousarray(known, dtype=bool),
        dipole_b_am2=np.ascontiguousarray(dipole, dtype=float).reshape(-1, 3),
        need_field=np.ascontiguousarray(need_field, dtype=bool),
        first_piece=first,
        stop_piece=stop,
        ep_start_ns=np.ascontiguousarray(ep_start, dtype=np.int64),
        n_sub=n_sub.astype(np.int64),
        sub_first=(np.cumsum(n_sub) - n_sub).astype(np.int64),
        sub_piece=sub_piece.astype(np.int64),
        sub_mid_ns=(t_prev + (t_next - t_prev) // 2).astype(np.int64),
        sub_dt_s=((t_next - t_prev) * 1e-9).astype(float),
    )


def epoch_table(
    pieces: PredictionPieces,
    *,
    stamp_ns: NDArray[np.int64],
    regular: NDArray[np.bool_],
    has_mag: NDArray[np.bool_],
    mag_b: FloatArray,
    mag_ref_i: FloatArray,
    mag_sigma_rad: FloatArray,
    has_sun: NDArray[np.bool_],
    sun_b: FloatArray,
    sun_ref_i: FloatArray,
    sun_sigma_rad: FloatArray,
    field_i_t: FloatArray,
    sub_r_i_m: FloatArray,
    sub_has_r: NDArray[np.bool_],
    mag_t: FloatArray | None = None,
    mag_ref_t: FloatArray | None = None,
    mag_sigma_t: FloatArray | None = None,
) -> EpochTable:
    """
    Return the :class:`~ipss_ros.core.attitude.mekf.EpochTable` of the epochs and their ``pieces``.

    (per piece the field ``field_i_t`` [T] where needed, per substep the position or not; the
    readings in tesla ``mag_t``, the reference ``mag_ref_t`` [T] and ``mag_sigma_t`` [T] for the
    field update, zero when not given).
    """
    c = np.ascontiguousarray
    n = np.asarray(stamp_ns).size
    return EpochTable(
        stamp_ns=c(stamp_ns, dtype=np.int64),
        start_ns=pieces.ep_start_ns,
        regular=c(regular, dtype=bool),
        has_mag=c(has_mag, dtype=bool),
        mag_b=c(mag_b, dtype=float),
        mag_ref_i=c(mag_ref_i, dtype=float),
        mag_sigma_rad=c(mag_sigma_rad, dtype=float),
        mag_t=c(np.zeros((n, 3)) if mag_t is None else mag_t, dtype=float).reshape(-1, 3),
        mag_ref_t=c(np.zeros((n, 3)) if mag_ref_t is None else mag_ref_t, dtype=float).reshape(
            -1, 3
        ),
        mag_sigma_t=c(np.zeros(n) if mag_sigma_t is None else mag_sigma_t, dtype=float).reshape(
            -1
        ),
        has_sun=c(has_sun, dtype=bool),
        sun_b=c(sun_b, dtype=float),
        sun_ref_i=c(sun_ref_i, dtype=float),
        sun_sigma_rad=c(sun_sigma_rad, dtype=float),
        first_piece=pieces.first_piece,
        stop_piece=pieces.stop_piece,
        span_ns=c(pieces.end_ns - pieces.start_ns, dtype=np.int64),
        stale=pieces.stale,
        known=pieces.known,
        dipole_b_am2=pieces.dipole_b_am2,
        need_field=pieces.need_field,
        field_i_t=c(field_i_t, dtype=float).reshape(-1, 3),
        sub_first=pieces.sub_first,
        n_sub=pieces.n_sub,
        sub_dt_s=pieces.sub_dt_s,
        sub_r_i_m=c(sub_r_i_m, dtype=float).reshape(-1, 3),
        sub_has_r=c(sub_has_r, dtype=bool),
    )


class AttitudePipeline:
    """Queue, synchronise and fuse sun / magnetometer measurements (module docstring)."""

    def __init__(self, cfg: PipelineConfig) -> None:
        self.cfg = cfg
        self.orbit = OrbitBuffer(
            max_gap_s=cfg.orbit_max_gap_s, max_extrapolation_s=cfg.orbit_max_extrapolation_s
        )
        self.filter = Mekf(cfg.mekf)
        self.references = ReferenceCache()
        self.stats = PipelineStats()
        self._pending: dict[int, list[_Measurement]] = {}
        self._last: dict[str, tuple[int, FloatArray, FloatArray, float]] = (
            {}
        )  # kind -> (stamp, b, ref, sigma)
        self._commands: list[tuple[int, FloatArray]] = []  # (stamp, dipole [A·m²]) in stamp order
        self._calibration: tuple[FloatArray, FloatArray] | None = (
            None  # kept across re-initialisations
        )
        # (stamp, q_ib, cov) of the QUEST solutions an initialisation with init_epochs > 1 fits
        self._init_sequence: list[tuple[int, FloatArray, FloatArray]] = []

    # --- input ------------------------------------------------------------------------------

    def add_orbit_fix(self, *, stamp_ns: int, r_i_m: FloatArray, v_i_m_s: FloatArray) -> None:
        """Return a GNSS fix; bad fixes raise :class:`InputError` (counted by the caller)."""
        self.orbit.add(stamp_ns=stamp_ns, r_i_m=r_i_m, v_i_m_s=v_i_m_s)

    def submit(
        self, kind: str, *, stamp_ns: int, vector_b: FloatArray, sigma_rad: float | None = None
    ) -> None:
        """
        Queue a ``sun`` (unit vector, optional driver 1σ) or ``mag`` (field [T]) measurement.

        :raises InputError: ``zero_stamp``, ``invalid_vector``, ``stale_measurement``.
        """
        if stamp_ns <= 0:
            raise InputError('zero_stamp', f'{kind}: header.stamp is zero')
        v = np.asarray(vector_b, dtype=float).reshape(3)
        norm = float(np.linalg.norm(v)) if np.all(np.isfinite(v)) else math.nan
        if not (
            math.isfinite(norm) and norm > (MIN_FIELD_NORM_T if kind == 'mag' else MIN_SUN_NORM)
        ):
            raise InputError('invalid_vector', f'{kind}: {v.tolist()} is not a usable direction')
        if kind == 'sun' and abs(norm - 1.0) > SUN_NORM_TOLERANCE:
            raise InputError('invalid_vector', f'sun: norm {norm:.6f} is not 1')
        if sigma_rad is not None and not (math.isfinite(sigma_rad) and sigma_rad > 0.0):
            sigma_rad = None
        t = self.filter.t_ns
        if t is not None and stamp_ns < t:
            raise InputError(
                'stale_measurement',
                f'{kind}: stamp {(t - stamp_ns) / 1e9:.3f} s before the filter time',
            )
        self._pending.setdefault(stamp_ns, []).append(_Measurement(kind, v, sigma_rad))

    def submit_dipole(self, *, stamp_ns: int, dipole_b_am2: FloatArray) -> None:
        """
        Take the magnetorquer dipole [A·m², body] commanded from ``stamp_ns`` on.

        It holds until the next command.

        :raises InputError: ``zero_stamp``, ``invalid_dipole`` (not finite, or beyond 100 A·m²),
            ``out_of_order_dipole`` (not after the previous command).
        """
        if stamp_ns <= 0:
            raise InputError('zero_stamp', 'dipole command: header.stamp is zero')
        m = np.asarray(dipole_b_am2, dtype=float).reshape(3)
        if not (np.all(np.isfinite(m)) and float(np.max(np.abs(m))) <= MAX_DIPOLE_AM2):
            raise InputError(
                'invalid_dipole',
                f'dipole command {m.tolist()} A*m^2 is not finite or beyond 100 A*m^2',
            )
        if self._commands and stamp_ns <= self._commands[-1][0]:
            raise InputError(
                'out_of_order_dipole',
                f'dipole command stamp {stamp_ns} ns is not after the previous one',
            )
        self._commands.append((stamp_ns, m))
        t = self.filter.t_ns
        # keep the command in force at the filter time and everything after it
        keep = 0
        while (
            t is not None and keep + 1 < len(self._commands) and self._commands[keep + 1][0] <= t
        ):
            keep += 1
        del self._commands[:keep]
        self.stats.dipole_commands += 1

    def _orbit_or_none(self, t_ns: int) -> tuple[FloatArray, FloatArray] | None:
        try:
            return self.orbit.state_at(t_ns)
        except InputError:
            return None

    def _position_or_none(self, t_ns: int) -> FloatArray | None:
        """
        Return the position for the gravity-gradient torque.

        None inside a GNSS gap (that substep is propagated without it: ~1e-7 N·m, against the
        filter's torque noise) so that a gap does not stop the filter until its outage
        re-initialisation.
        """
        state = self._orbit_or_none(t_ns)
        return None if state is None else state[0]

    def _epoch_table(
        self,
        stamp: int,
        obs: dict[str, tuple[FloatArray, FloatArray, float]],
        raw: tuple[FloatArray, FloatArray] | None = None,
    ) -> EpochTable:
        """
        Return the one-epoch table of ``stamp``.

        The filter's prediction from its time, split at the command stamps, with this pipeline's
        orbit and references, and the observations (``raw``: the magnetometer reading and the
        reference field [T]).
        """
        t0 = self.filter.t_ns
        assert t0 is not None
        ct = np.array([c for c, _ in self._commands], dtype=np.int64)
        cm = np.array([m for _, m in self._commands], dtype=float).reshape(-1, 3)
        stamps = np.array([stamp], dtype=np.int64)
        pieces = prediction_pieces(
            self.cfg, t_start_ns=t0, stamp_ns=stamps, cmd_stamp_ns=ct, cmd_dipole_b_am2=cm
        )
        field = np.zeros((pieces.end_ns.size, 3))
        for j in np.flatnonzero(pieces.need_field).tolist():
            end = int(pieces.end_ns[j])
            # at a command stamp inside a GNSS gap: the field where the orbit is next known
            r, v = self._orbit_or_none(end) or self.orbit.state_at(stamp)
            field[j] = self.references.vectors_i(end, r, v)[1]
        sub_r = np.zeros((pieces.sub_mid_ns.size, 3))
        sub_has_r = np.zeros(pieces.sub_mid_ns.size, dtype=bool)
        for i, t_mid in enumerate(pieces.sub_mid_ns.tolist()):
            r_mid = self._position_or_none(t_mid)
            if r_mid is not None:
                sub_r[i], sub_has_r[i] = r_mid, True
        zero = np.zeros((1, 3))
        mag = obs.get('mag')
        sun = obs.get('sun')
        return epoch_table(
            pieces,
            stamp_ns=stamps,
            regular=np.ones(1, dtype=bool),
            has_mag=np.array([mag is not None]),
            mag_b=zero if mag is None else mag[0][None, :],
            mag_ref_i=zero if mag is None else mag[1][None, :],
            mag_sigma_rad=np.array([0.0 if mag is None else mag[2]]),
            has_sun=np.array([sun is not None]),
            sun_b=zero if sun is None else sun[0][None, :],
            sun_ref_i=zero if sun is None else sun[1][None, :],
            sun_sigma_rad=np.array([0.0 if sun is None else sun[2]]),
            field_i_t=field,
            sub_r_i_m=sub_r,
            sub_has_r=sub_has_r,
            mag_t=zero if raw is None else raw[0][None, :],
            mag_ref_t=zero if raw is None else raw[1][None, :],
            mag_sigma_t=np.array([self.cfg.field_sigma_t]),
        )

    def run_epochs(
        self,
        table: EpochTable,
        k: int,
        k_stop: int,
        out: EpochOutputs,
        record: SmootherRecord | None = None,
    ) -> int:
        """
        Return the filter step over the epochs ``k`` … ``k_stop − 1`` of ``table``.

        (:meth:`Mekf.run_epochs`, compiled), its outcome counted in :attr:`stats` as :meth:`flush`
        counts it: accepted and gated updates, stale commands, divergences (the filter is then
        re-initialised at the next epoch), the latest NIS, and the latest measurement of each kind
        (QUEST's pair).

        :param record: the offline smoother's record (:meth:`Mekf.run_epochs`; None: the node).
        :returns: the first epoch not run (:meth:`Mekf.run_epochs`).
        """
        k_next, delta, last_nis, latest = self.filter.run_epochs(
            table,
            k,
            k_stop,
            out,
            uncommanded_noise_nm_rt_s=self.cfg.uncommanded_disturbance_noise_nm_rt_s,
            record=record,
        )
        st = self.stats
        for counter, key, i in (
            (st.accepted, 'mag', kern.ACC_MAG),
            (st.accepted, 'sun', kern.ACC_SUN),
            (st.rejected, 'mag', kern.REJ_MAG),
            (st.rejected, 'sun', kern.REJ_SUN),
            (st.drops, 'stale_dipole_command', kern.STALE),
        ):
            if delta[i]:  # a counter lists only what happened
                counter[key] += int(delta[i])
        st.divergences += int(delta[kern.DIVERGENCES])
        for m, kind in enumerate(('mag', 'sun')):
            if math.isfinite(last_nis[m]):
                st.last_nis[kind] = float(last_nis[m])
            i = int(latest[m])
            if i >= 0:
                stamp = int(table.stamp_ns[i])
                st.last_stamp_ns[kind] = stamp
                self._last[kind] = (
                    (stamp, table.mag_b[i], table.mag_ref_i[i], float(table.mag_sigma_rad[i]))
                    if kind == 'mag'
                    else (stamp, table.sun_b[i], table.sun_ref_i[i], float(table.sun_sigma_rad[i]))
                )
        if (
            not self.filter.initialised
        ):  # diverged: a fresh filter, initialised from QUEST at the next epoch
            self._calibration = self.filter.calibration()
            self.filter = Mekf(self.cfg.mekf)
        return k_next

    def load_inputs(
        self,
        *,
        fixes: list[OrbitFix],
        commands: list[tuple[int, FloatArray]],
        last: dict[str, tuple[int, FloatArray, FloatArray, float]] | None = None,
    ) -> None:
        """
        Take the inputs received elsewhere up to now.

        (the offline batch, :mod:`.batch`, before it hands an epoch to :meth:`flush`): the orbit
        fixes, the commands in force from the filter time on and (optionally) the latest
        measurement of each kind ``(stamp, b, ref, σ)``; the queue is emptied. The filter is kept.
        """
        self.orbit.replace(fixes)
        self._commands = list(commands)
        if last is not None:
            self._last.update(last)
        self._pending.clear()

    @property
    def last_measurements(self) -> dict[str, tuple[int, FloatArray, FloatArray, float]]:
        """
        Return the latest processed measurement of each kind.

        ``(stamp, b, ref, σ)`` (QUEST's pair).
        """
        return dict(self._last)

    def pending_stamps(self) -> list[int]:
        """Stamps waiting in the queue, oldest first."""
        return sorted(self._pending)

    # --- processing -------------------------------------------------------------------------

    def flush(self, up_to_ns: int) -> list[AttitudeOutput]:
        """Process every queued stamp ``<= up_to_ns`` in order; one output per processed stamp."""
        out = []
        for stamp in sorted(s for s in self._pending if s <= up_to_ns):
            group = self._pending.pop(stamp)
            result = self._process(stamp, group)
            if result is not None:
                out.append(result)
        return out

    def _process(self, stamp: int, group: list[_Measurement]) -> AttitudeOutput | None:
        try:
            r, v = self.orbit.state_at(stamp)
        except InputError as err:
            self.stats.drops[err.reason] += len(group)
            return None
        sun_i, mag_i = self.references.vectors_i(stamp, r, v)
        obs: dict[str, tuple[FloatArray, FloatArray, float]] = {}
        raw = None
        for m in group:
            if m.kind == 'mag':
                unit, sigma = mag_observation(self.cfg, m.vector_b)
                obs['mag'] = (unit[0], mag_i / float(np.linalg.norm(mag_i)), float(sigma[0]))
                raw = (m.vector_b, mag_i)
            else:
                obs['sun'] = (
                    m.vector_b,
                    sun_i,
                    float(
                        sun_sigma_rad(self.cfg, math.nan if m.sigma_rad is None else m.sigma_rad)
                    ),
                )
            self._last[m.kind] = (stamp, *obs[m.kind])
            self.stats.last_stamp_ns[m.kind] = stamp
        if self.cfg.estimator == 'quest':
            return self._quest_output(stamp, r, v)
        if self.filter.needs_reinit(stamp):
            # the measurements of this stamp went into QUEST; the filter starts here
            return (
                self._filter_output(stamp, r, v, ('init',))
                if self._initialise(stamp, r, v)
                else None
            )
        out = EpochOutputs.empty(1)
        self.run_epochs(self._epoch_table(stamp, obs, raw), 0, 1, out)
        if not out.emitted[0]:  # diverged (counted)
            return None
        rot = quat_to_dcm(out.q_ib[0])
        updated = tuple(
            label
            for label, bit in (('mag', kern.UPDATED_MAG), ('sun', kern.UPDATED_SUN))
            if out.updated[0] & bit
        )
        return self._output(
            stamp,
            out.q_ib[0],
            rot @ out.cov_att_b_rad2[0] @ rot.T,
            out.omega_b_rad_s[0],
            out.cov_rate_rad2_s2[0],
            True,
            r,
            v,
            updated,
        )

    def _pair(self, stamp: int) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """(obs_b, ref_i, weights) of the latest sun and field no further apart than the window."""
        if 'sun' not in self._last or 'mag' not in self._last:
            return None
        (ts, bs, rs, ss), (tm, bm, rm, sm) = self._last['sun'], self._last['mag']
        window = int(self.cfg.pair_window_s * 1e9)
        if abs(ts - tm) > window or stamp - max(ts, tm) > window:
            return None
        return np.stack([bs, bm]), np.stack([rs, rm]), np.array([1.0 / ss**2, 1.0 / sm**2])

    def _quest(self, stamp: int) -> AttitudeSolution | None:
        """QUEST on the latest sun/field pair, or None (the reason counted as a drop)."""
        pair = self._pair(stamp)
        if pair is None:
            self.stats.drops['waiting_for_sun_and_field'] += 1
            return None
        sol = quest(obs_b=pair[0], ref_i=pair[1], weights=pair[2])
        if not sol.ok:
            self.stats.drops[sol.reason] += 1
            return None
        return sol

    def _initialise(self, stamp: int, r: FloatArray, v: FloatArray) -> bool:
        """
        Start the filter at ``stamp`` when the initialisation rule allows (module docstring).

        With ``init_epochs`` 1 from this stamp's QUEST and the orbit-frame rate; otherwise this
        stamp's QUEST joins the sequence, and once ``init_epochs`` solutions lie within
        ``init_window_s`` the filter starts from their fit (:func:`fit_quest_sequence`).
        """
        sol = self._quest(stamp)
        if sol is None:
            return False
        assert sol.q_ib is not None and sol.cov_rad2 is not None
        cfg = self.cfg
        if cfg.init_epochs > 1:
            oldest = stamp - int(cfg.init_window_s * 1e9)
            seq = [s for s in self._init_sequence if oldest <= s[0] < stamp]
            seq.append((stamp, sol.q_ib, sol.cov_rad2))
            self._init_sequence = seq
            if len(seq) < cfg.init_epochs:
                self.stats.drops['initialising'] += 1
                return False
            args = (
                np.array([(s[0] - stamp) * 1e-9 for s in seq]),
                np.array([s[1] for s in seq]),
                np.array([s[2] for s in seq]),
            )
            fit = fit_quest_sequence(*args)
            q_ib, p_theta = fit.q_ib, fit.p_theta_rad2
            # the orbit-frame rate joins as a prior where the fit agrees with it
            omega, p_omega, _ = combine_rate_prior(
                fit.omega_b_rad_s,
                fit.p_omega_rad2_s2,
                quat_to_dcm(q_ib).T @ (np.cross(r, v) / float(r @ r)),
                cfg.initial_rate_sigma_rad_s**2 * np.eye(3),
            )
            self._init_sequence = []
        else:
            q_ib, p_theta = sol.q_ib, sol.cov_rad2
            omega = quat_to_dcm(sol.q_ib).T @ (np.cross(r, v) / float(r @ r))
            p_omega = cfg.initial_rate_sigma_rad_s**2 * np.eye(3)
        calibration = self.filter.calibration() or self._calibration
        self.filter = Mekf(cfg.mekf)
        self.filter.initialise(
            calibration=calibration,
            t_ns=stamp,
            q_ib=q_ib,
            p_theta_rad2=p_theta,
            omega_b_rad_s=omega,
            p_omega_rad2_s2=p_omega,
        )
        self.stats.initialisations += 1
        return True

    def _quest_output(self, stamp: int, r: FloatArray, v: FloatArray) -> AttitudeOutput | None:
        sol = self._quest(stamp)
        if sol is None:
            return None
        assert sol.q_ib is not None and sol.cov_rad2 is not None
        rot = quat_to_dcm(sol.q_ib)
        return self._output(
            stamp,
            sol.q_ib,
            rot @ sol.cov_rad2 @ rot.T,
            np.zeros(3),
            np.eye(3) * 1e9,
            False,
            r,
            v,
            ('quest',),
        )

    def _filter_output(
        self, stamp: int, r: FloatArray, v: FloatArray, updated: tuple[str, ...]
    ) -> AttitudeOutput:
        st = self.filter.state
        return self._output(
            stamp,
            st.q_ib,
            st.attitude_cov_i_rad2(),
            st.omega_b_rad_s,
            st.rate_cov_rad2_s2(),
            True,
            r,
            v,
            updated,
        )

    @staticmethod
    def _output(
        stamp: int,
        q: FloatArray,
        cov_i: FloatArray,
        w: FloatArray,
        cov_w: FloatArray,
        known: bool,
        r: FloatArray,
        v: FloatArray,
        updated: tuple[str, ...],
    ) -> AttitudeOutput:
        dcm_bo = quat_to_dcm(q).T @ orbit_frame_dcm(r, v).T
        return AttitudeOutput(
            stamp_ns=stamp,
            q_ib=np.asarray(q, dtype=float),
            cov_att_i_rad2=cov_i,
            omega_b_rad_s=np.asarray(w, dtype=float),
            cov_rate_rad2_s2=cov_w,
            rate_known=known,
            euler_orbit_rad=euler321_from_dcm(dcm_bo),
            r_i_m=r,
            v_i_m_s=v,
            updated=updated,
        )


def warm_up(cfg: PipelineConfig) -> None:
    """
    Run the filter's step once on a synthetic epoch, so that its compiled code is loaded.

    (or, the first time on a machine, compiled: it is cached beside :mod:`.mekf_kernel`) before
    real measurements arrive.
    """
    f = Mekf(cfg.mekf)
    f.initialise(
        t_ns=1,
        q_ib=[0.0, 0.0, 0.0, 1.0],
        p_theta_rad2=np.eye(3) * 1e-4,
        omega_b_rad_s=[0.0, -1e-3, 0.0],
        p_omega_rad2_s2=np.eye(3) * 1e-8,
    )
    stamps = np.array([1_000_000_001], dtype=np.int64)
    pieces = prediction_pieces(
        cfg,
        t_start_ns=1,
        stamp_ns=stamps,
        cmd_stamp_ns=np.array([1], dtype=np.int64),
        cmd_dipole_b_am2=np.zeros((1, 3)),
    )
    one = np.ones(1, dtype=bool)
    table = epoch_table(
        pieces,
        stamp_ns=stamps,
        regular=one,
        has_mag=one,
        mag_b=np.array([[0.0, 0.0, 1.0]]),
        mag_ref_i=np.array([[0.0, 0.0, 1.0]]),
        mag_sigma_rad=np.array([0.01]),
        has_sun=one,
        sun_b=np.array([[1.0, 0.0, 0.0]]),
        sun_ref_i=np.array([[1.0, 0.0, 0.0]]),
        sun_sigma_rad=np.array([0.02]),
        field_i_t=np.tile([0.0, 0.0, 3e-5], (pieces.end_ns.size, 1)),
        sub_r_i_m=np.tile([7e6, 0.0, 0.0], (pieces.sub_mid_ns.size, 1)),
        sub_has_r=np.ones(pieces.sub_mid_ns.size, dtype=bool),
    )
    f.run_epochs(
        table,
        0,
        1,
        EpochOutputs.empty(1),
        uncommanded_noise_nm_rt_s=cfg.uncommanded_disturbance_noise_nm_rt_s,
    )
    f.needs_reinit(int(stamps[0]))
