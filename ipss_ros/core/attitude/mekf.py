"""Gyro-free multiplicative extended Kalman filter (MEKF) for Q-SAT's attitude (numpy only).

The paper (Section 4.2, Tables 3–4, ref. [19]) determines Q-SAT's attitude from the IPSS sun
vector and a 250 nT magnetometer with "a gyro-free MEKF" run with a 10 % inertia error, and
prints no equations for it. This module is that filter, from the standard references:
Lefferts, Markley & Shuster, *J. Guidance* 5(5):417–429 (1982); Markley, "Attitude error
representations for Kalman filtering", *J. Guid. Control Dyn.* 26(2):311–317 (2003);
Markley & Crassidis, *Fundamentals of Spacecraft Attitude Determination and Control*
(2014), Ch. 6 (the MEKF; here with the gyro replaced by Euler's equations).

State and error state
---------------------
Reference state: ``q_ib`` (body w.r.t. inertial, scalar last, ``v_i = R(q_ib) v_b``, see
:mod:`ipss_ros.core.frames`), the body rate ``ω_b`` [rad/s] w.r.t. the inertial frame in body
axes and, with ``estimate_disturbance_torque``, a constant-plus-random-walk body disturbance
torque ``τ_d`` [N·m]. Error state ``δx = [δθ_b, δω, (δτ), (δm_r), (δβ)]`` (6 to 15; the
optional parts below) with the body-frame multiplicative attitude error of
:mod:`ipss_ros.core.attitude.quest`::

    q_ib,true = q̂_ib ⊗ δq(δθ_b),   dcm_bi,true ≈ (I − [δθ×]) dcm_bi,est

so a QUEST covariance initialises ``P_θθ`` directly.

Propagation (:meth:`Mekf.predict`)
----------------------------------
Euler's equations of :mod:`ipss_ros.core.world.dynamics` with the *filter's* inertia (Table 3: it may
be 10 % off), the bias wheel's momentum, the gravity-gradient torque at the satellite's
position, an optional known control torque (constant in body axes, or the magnetorquer dipole
``m_b`` acting on the inertial field ``B_i``) and ``τ̂_d``, integrated by RK4 with substeps of
at most ``max_step_s``. The covariance follows the linearised error dynamics::

    δθ̇ = −[ω̂×] δθ + δω
    δω̇ = I⁻¹ ∂τ/∂δθ δθ + J_E(ω̂) δω + I⁻¹ δτ + I⁻¹ w_τ
    δτ̇ = w_d

with ``J_E`` the Euler Jacobian (:func:`~ipss_ros.core.world.dynamics.euler_jacobian`),
``∂τ/∂δθ = 3μ/r³ ([u×] I − [(I u)×]) [u×] + [m×][B_b×]`` (gravity gradient with the body
position direction ``u``, and the dipole torque) and white torque noise ``w_τ`` of power
spectral density ``q_τ²`` [N²·m²/Hz] that covers unmodelled torques and the inertia error,
plus the random-walk density ``q_d²`` [N²·m²/s] of the disturbance. Per substep, ``Φ`` and the
discrete process noise ``Q_d = ∫ Φ G Q_c Gᵀ Φᵀ`` are computed exactly for the frozen ``F``
with Van Loan's matrix exponential (Van Loan, *IEEE TAC* 23(3), 1978), and
``P ← Φ P Φᵀ + Q_d``.

Vector update (:meth:`Mekf.update_vector`)
------------------------------------------
A unit observation ``b`` (body frame) of a known unit reference ``r`` (inertial frame) with the
QUEST measurement model ``b = dcm_bi r + v``, ``v ⊥ b`` of covariance ``σ² (I − b bᵀ)``.
With ``ĥ = dcm_bi(q̂) r``, ``b ≈ ĥ + [ĥ×] δθ + v``, so the 3-D sensitivity is
``H₃ = [[ĥ×], 0, 0]``. Its rank is 2 (nothing is learnt along ĥ) and so is the noise
covariance: ``R₃ = σ² (I − ĥ ĥᵀ)`` is singular. The update therefore uses the 2-D
tangent-plane measurement ``z = Eᵀ (b − ĥ)`` with ``E = [e₁ e₂]`` an orthonormal basis of the
plane normal to ĥ: ``H = Eᵀ H₃``, ``R = σ² I₂`` — exactly the information of the 3-D model,
with a full-rank 2×2 innovation covariance and a 2-DOF NIS. (The alternative of adding
``σ² ĥ ĥᵀ`` to ``R₃``, Shuster's trick, gives the same gain but a NIS whose third degree of
freedom is always ≈ 0.) Innovation gating: the update is applied only when
``NIS = zᵀ S⁻¹ z`` is at most ``gate_nis`` (default: the 99.9 % quantile of χ²(2), 13.82);
rejected observations are counted and leave the state unchanged. The gate is suspended while
the prior attitude σ exceeds ``gate_max_sigma_rad`` (5°): after a coarse initialisation the
linearised NIS is not χ²-distributed. The covariance update is the Joseph form
``(I − K H) P (I − K H)ᵀ + K R Kᵀ``, then symmetrised. A correction larger than
``relinearise_above_rad`` (1°) is iterated (iterated EKF, Gauss–Newton on the MAP cost:
``δx_{j+1} = K_j (z_j + H_j δx_j)`` with ``h`` and ``H_j = Eᵀ[h×] J_r(δθ_j)`` re-evaluated at
``q̂ ⊗ δq(δθ_j)``), so a 30° initial error converges without the first updates leaving a
linearisation residual that the following ones would gate out.

Residual magnetic dipole (optional, ``estimate_residual_dipole``)
-----------------------------------------------------------------
A LEO satellite's largest unmodelled torque is its own residual dipole ``m_r`` (Q-SAT's
simulation: ~0.09 A·m², a torque of ~2e-6 N·m, 20× the gravity gradient) acting with the
commanded magnetorquer dipole ``m_cmd`` that the ADCS knows. With ``m_r`` in the state (a
slow random walk) and ``m_cmd`` and ``B_i`` given to :meth:`Mekf.predict`, the torque
``(m_cmd + m̂_r) × B_b`` is modelled; its error columns are ``I⁻¹ ∂(m × B_b)/∂m = −I⁻¹ [B_b×]``
(Psiaki, Martel & Pal, *J. Guid. Control Dyn.* 13(3), 1990, for magnetometer-based
estimation with dynamics). The component of ``m_r`` along ``B`` is unobservable at an instant;
the field turns twice per orbit, so the whole of ``m_r`` is observed over one.

Observation bias (optional, ``observation_bias_sigma_rad > 0``)
---------------------------------------------------------------
The IPSS sun vector's error is not white: albedo on the used cells and the uncalibrated
cell spread of Table 2 (I_max 167–171 mA, 0.5° installation, R_p, K) move it by ~0.5° in a
way that changes only as the Sun moves across the body, over minutes; the white part (the
ADC noise, the driver's a-posteriori σ) is ~1°. A white-noise filter either trusts the
correlated part (and follows it) or inflates σ until it discards the white information too.
Instead the sensor labelled ``observation_bias_label`` gets a body-frame bias ``β`` in the
state, a first-order Gauss–Markov process (Gelb, *Applied Optimal Estimation*, §4.5 —
colored measurement noise by state augmentation)::

    b = normalise(dcm_bi r + β) + v,    β̇ = −β / τ_β + w_β,   E[w_β w_βᵀ] = 2 σ_β² / τ_β I

so ``H = Eᵀ [[ĥ×], 0, (0), I]`` and ``z = Eᵀ (b − ĥ − β̂)``. Only the part of ``β`` normal to
the observed direction is seen; the part along it stays at its prior, as it should. ``β`` is
separable from the attitude because the other sensor (the magnetometer, white and
unbiased) and the dynamics fix the attitude over the orbit while the bias stays put.

Reset: ``q̂ ← q̂ ⊗ δq(δθ̂)`` with the exact quaternion of the rotation vector ``δθ̂``, and the
attitude block of ``P`` transformed by the reset Jacobian ``I − ½[δθ̂×]`` (the first-order
correction discussed by Markley 2003; it differs from ``I`` by ``½|δθ̂|``, so it matters only for
large corrections such as the first updates after initialisation).

Degenerate geometry: when the sun and the field are nearly parallel the rotation about their
common line is not observed; the filter needs no special case — ``P`` grows along that axis by
the propagation and the updates correct only the observed directions, so the estimate has no
jump (the test shows it), unlike the single-frame solutions.

Robustness: every step computes into temporaries and commits only a finite, unit-quaternion,
symmetric positive-definite result; otherwise :class:`FilterDiverged` is raised and the state
is left as it was (the node then re-initialises from QUEST). Invalid inputs raise
:class:`~ipss_ros.core.errors.InputError` with the state unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
import math
from types import MappingProxyType
from typing import Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipss_ros.core.world.dynamics import (
    MU_EARTH_M3_S2,
    AttitudeState,
    SpacecraftInertia,
    TorqueInput,
    attitude_error_jacobian,
    cross3,
    environment_torque_fn,
    propagate,
    rotate_to_body,
)
from ipss_ros.core.errors import ConfigError, InputError, IpssError
from ipss_ros.core.frames import quat_multiply, quat_normalize, quat_to_dcm, rotvec_to_quat

FloatArray = NDArray[np.float64]

#: Satellite position [m] in the inertial frame: one vector held over a prediction, or a
#: callable ``r_i_m(t_ns) -> (3,)`` evaluated at the middle of each RK4 substep.
PositionInput = Union[ArrayLike, Callable[[int], Union[ArrayLike, None]]]

#: 99.9 % quantile of χ²(2), ``−2 ln(1 − 0.999)`` (closed form for 2 DOF): the default gate
#: of the normalised innovation of a vector update.
DEFAULT_GATE_NIS = -2.0 * math.log(1.0 - 0.999)

#: Largest accepted deviation of the quaternion norm from 1 before renormalisation.
_QUAT_NORM_TOL = 1e-6

#: Iterated update: at most this many linearisations, stopped when the correction moves less than this [rad].
_MAX_ITERATIONS = 10
_ITERATION_TOL_RAD = 1e-9

#: Reason names of :class:`UpdateResult`.
ACCEPTED = "accepted"
GATED = "gated"


class FilterDiverged(IpssError):
    """A filter step produced a non-finite, non-unit or non-positive-definite state.

    The filter state is left as it was before the step; re-initialise (e.g. from QUEST).
    """

    def __init__(self, where: str, detail: str) -> None:
        super().__init__(f"{where}: {detail}")
        self.where = where
        self.detail = detail


@dataclass(frozen=True, eq=False)
class MekfConfig:
    """Tuning of :class:`Mekf`.

    :param inertia: the filter's mass properties (Section 4.2 runs the filter with a 10 %
        inertia error: ``qsat_inertia().scaled(1.1)``).
    :param torque_noise_nm_rt_hz: ``q_τ``, density of the white torque noise driving ``ω``
        [N·m/√Hz]; covers unmodelled torques and the inertia error.
    :param estimate_disturbance_torque: add the body disturbance torque ``τ_d`` to the state.
    :param disturbance_noise_nm_rt_s: ``q_d``, random-walk density of ``τ_d`` [N·m/√s]
        (``τ_d`` changes by ``q_d √t`` in ``t`` s).
    :param initial_disturbance_sigma_nm: 1σ of ``τ_d`` at initialisation [N·m].
    :param estimate_residual_dipole: add the spacecraft's residual magnetic dipole ``m_r``
        (body frame) to the state: the torque ``(m_cmd + m_r) × B_b`` with the commanded
        magnetorquer dipole ``m_cmd`` given to :meth:`Mekf.predict` (module docstring).
    :param residual_dipole_noise_am2_rt_s: random-walk density of ``m_r`` [A·m²/√s].
    :param initial_residual_dipole_sigma_am2: 1σ of ``m_r`` at initialisation [A·m²].
    :param gate_nis: largest accepted normalised innovation squared of a 2-DOF vector
        update (default χ²₂ 99.9 %).
    :param gate_max_sigma_rad: the gate applies only while the largest prior attitude 1σ is at
        most this [rad]: with a larger prior (a coarse initialisation) the linearised NIS is not
        χ²-distributed and would reject the very observations that make the filter converge.
    :param relinearise_above_rad: corrections larger than this [rad] are iterated (iterated
        EKF): the first updates after a coarse initialisation.
    :param max_consecutive_rejections: :meth:`Mekf.needs_reinit` after this many gated updates
        in a row (a filter that rejects everything has lost the attitude).
    :param observation_bias_label: the vector sensor (update label) whose slowly varying error
        is estimated as a state, default the IPSS sun vector (module docstring, "Observation bias").
    :param observation_bias_sigma_rad: steady-state 1σ of that bias per axis [rad]; 0 (default)
        leaves it out of the state.
    :param observation_bias_time_constant_s: correlation time of the bias (first-order
        Gauss–Markov) [s].
    :param max_step_s: longest RK4 / covariance substep [s].
    :param max_outage_s: :meth:`Mekf.needs_reinit` after this long without an accepted update [s].
    :param max_attitude_sigma_rad: :meth:`Mekf.needs_reinit` when the largest attitude 1σ
        exceeds this [rad] (the linearisation no longer holds).
    :param mu_m3_s2: gravitational parameter of the gravity-gradient torque [m³/s²].
    :raises ConfigError: for a value out of range.
    """

    inertia: SpacecraftInertia
    torque_noise_nm_rt_hz: float = 5.0e-6
    estimate_disturbance_torque: bool = True
    disturbance_noise_nm_rt_s: float = 3.0e-8
    initial_disturbance_sigma_nm: float = 5.0e-6
    estimate_residual_dipole: bool = False
    residual_dipole_noise_am2_rt_s: float = 1.0e-5
    initial_residual_dipole_sigma_am2: float = 0.1
    gate_nis: float = DEFAULT_GATE_NIS
    gate_max_sigma_rad: float = math.radians(5.0)
    relinearise_above_rad: float = math.radians(1.0)
    max_consecutive_rejections: int = 30
    observation_bias_label: str = "sun"
    observation_bias_sigma_rad: float = 0.0
    observation_bias_time_constant_s: float = 600.0
    max_step_s: float = 1.0
    max_outage_s: float = 3600.0
    max_attitude_sigma_rad: float = math.radians(20.0)
    mu_m3_s2: float = MU_EARTH_M3_S2

    def __post_init__(self) -> None:
        if not isinstance(self.inertia, SpacecraftInertia):
            raise ConfigError("inertia", f"expected a SpacecraftInertia, got {type(self.inertia).__name__}")
        positive = {
            "torque_noise_nm_rt_hz": self.torque_noise_nm_rt_hz,
            "gate_nis": self.gate_nis,
            "gate_max_sigma_rad": self.gate_max_sigma_rad,
            "relinearise_above_rad": self.relinearise_above_rad,
            "max_step_s": self.max_step_s,
            "max_outage_s": self.max_outage_s,
            "max_attitude_sigma_rad": self.max_attitude_sigma_rad,
            "mu_m3_s2": self.mu_m3_s2,
        }
        if self.estimate_disturbance_torque:
            positive["disturbance_noise_nm_rt_s"] = self.disturbance_noise_nm_rt_s
            positive["initial_disturbance_sigma_nm"] = self.initial_disturbance_sigma_nm
        object.__setattr__(self, "estimate_residual_dipole", bool(self.estimate_residual_dipole))
        if self.estimate_residual_dipole:
            positive["residual_dipole_noise_am2_rt_s"] = self.residual_dipole_noise_am2_rt_s
            positive["initial_residual_dipole_sigma_am2"] = self.initial_residual_dipole_sigma_am2
        bias_sigma = float(self.observation_bias_sigma_rad)
        if not (math.isfinite(bias_sigma) and 0.0 <= bias_sigma < 0.5):
            raise ConfigError("observation_bias_sigma_rad", f"must be finite, >= 0 and < 0.5 rad, got {self.observation_bias_sigma_rad!r}")
        object.__setattr__(self, "observation_bias_sigma_rad", bias_sigma)
        if bias_sigma > 0.0:
            positive["observation_bias_time_constant_s"] = self.observation_bias_time_constant_s
        for key, value in positive.items():
            v = float(value)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(key, f"must be finite and > 0, got {value!r}")
            object.__setattr__(self, key, v)
        object.__setattr__(self, "estimate_disturbance_torque", bool(self.estimate_disturbance_torque))
        if isinstance(self.max_consecutive_rejections, bool) or not isinstance(self.max_consecutive_rejections, (int, np.integer)) \
                or self.max_consecutive_rejections < 1:
            raise ConfigError("max_consecutive_rejections", f"must be an integer >= 1, got {self.max_consecutive_rejections!r}")
        object.__setattr__(self, "max_consecutive_rejections", int(self.max_consecutive_rejections))

    @property
    def estimate_observation_bias(self) -> bool:
        """Whether the observation bias of ``observation_bias_label`` is a state."""
        return self.observation_bias_sigma_rad > 0.0

    @property
    def n_error(self) -> int:
        """Dimension of the error state: 6, plus 3 for each of the disturbance torque, the
        residual dipole and the observation bias that are estimated."""
        return self.bias_slice.stop

    @property
    def state_columns(self) -> NDArray[np.int64]:
        """First error-state column of ``δτ_d``, ``δm_r`` and ``δβ`` (−1 where not estimated):
        the layout argument of :mod:`ipss_ros.core.attitude.mekf_kernel`."""
        return np.array([s.start if s.stop > s.start else -1 for s in (self.disturbance_slice, self.dipole_slice, self.bias_slice)],
                        dtype=np.int64)

    @property
    def disturbance_slice(self) -> slice:
        """Position of ``δτ_d`` in the error state (empty when not estimated)."""
        return slice(6, 6 + 3 * self.estimate_disturbance_torque)

    @property
    def dipole_slice(self) -> slice:
        """Position of ``δm_r`` in the error state (empty when not estimated)."""
        start = self.disturbance_slice.stop
        return slice(start, start + 3 * self.estimate_residual_dipole)

    @property
    def bias_slice(self) -> slice:
        """Position of the observation bias ``δβ`` in the error state (empty when not estimated)."""
        start = self.dipole_slice.stop
        return slice(start, start + 3 * self.estimate_observation_bias)


@dataclass(frozen=True, eq=False)
class FilterState:
    """Filter output at one stamp (arrays read-only).

    :param t_ns: stamp [ns].
    :param q_ib: body w.r.t. inertial, ``[x, y, z, w]``, unit, ``w ≥ 0``.
    :param omega_b_rad_s: body rate w.r.t. the inertial frame, body axes [rad/s].
    :param cov: ``n × n`` covariance of ``[δθ_b [rad], δω [rad/s], (δτ [N·m]), (δm_r [A·m²]), (δβ [rad])]``.
    :param disturbance_b_nm: estimated body disturbance torque [N·m]; ``None`` when not estimated.
    :param observation_bias_b: estimated bias of the biased vector sensor (body frame, the
        additive error of its unit vector [rad]); ``None`` when not estimated.
    :param residual_dipole_b_am2: estimated residual magnetic dipole [A·m²] (body frame);
        ``None`` when not estimated.
    """

    t_ns: int
    q_ib: FloatArray
    omega_b_rad_s: FloatArray
    cov: FloatArray
    disturbance_b_nm: FloatArray | None
    observation_bias_b: FloatArray | None = None
    residual_dipole_b_am2: FloatArray | None = None

    def attitude_cov_rad2(self) -> FloatArray:
        """3×3 covariance of the body-frame attitude error ``δθ_b`` [rad²] (the QUEST convention)."""
        return self.cov[:3, :3].copy()

    def attitude_cov_i_rad2(self) -> FloatArray:
        """The attitude covariance about inertial axes, ``R(q_ib) P_θθ R(q_ib)ᵀ`` [rad²].

        ``δθ_i = R(q_ib) δθ_b`` is the same error as a left perturbation
        ``q_true = δq(δθ_i) ⊗ q̂``: rotations about the axes of ``frame_id = eci``, how ROS
        consumers read the orientation block of a pose covariance.
        """
        r = quat_to_dcm(self.q_ib)
        return r @ self.cov[:3, :3] @ r.T

    def rate_cov_rad2_s2(self) -> FloatArray:
        """3×3 covariance of the body rate ``ω_b`` [rad²/s²], body axes."""
        return self.cov[3:6, 3:6].copy()


@dataclass(frozen=True, eq=False)
class UpdateResult:
    """Outcome of one vector update.

    :param accepted: whether the observation changed the state.
    :param reason: ``"accepted"`` or ``"gated"`` (NIS above the gate).
    :param label: the caller's sensor label (e.g. ``"sun"``, ``"mag"``).
    :param innovation_b: ``b − dcm_bi(q̂) r`` before the update, body frame (3,).
    :param innovation_angle_rad: angle between ``b`` and the predicted ``dcm_bi(q̂) r`` [rad].
    :param nis: normalised innovation squared ``zᵀ S⁻¹ z`` (χ²₂ for a consistent filter).
    :param dof: degrees of freedom of ``nis`` (2).
    :param gate_nis: the gate it was compared with.
    :param correction_rad: norm of the applied attitude correction ``|δθ̂|`` [rad] (0 when gated).
    :param iterations: linearisations used (1 for the EKF step, more when the iterated update ran,
        0 when gated).
    """

    accepted: bool
    reason: str
    label: str
    innovation_b: FloatArray
    innovation_angle_rad: float
    nis: float
    dof: int
    gate_nis: float
    correction_rad: float
    iterations: int


@dataclass(frozen=True)
class FilterStats:
    """Counters since the last :meth:`Mekf.initialise`.

    :param accepted: accepted updates per label.
    :param rejected: gated updates per label.
    :param predictions: calls of :meth:`Mekf.predict` that advanced the time.
    :param last_update_ns: stamp of the last accepted update (the initialisation counts), or ``None``.
    :param consecutive_rejections: gated updates (any label) since the last accepted one.
    """

    accepted: Mapping[str, int]
    rejected: Mapping[str, int]
    predictions: int
    last_update_ns: int | None
    consecutive_rejections: int


def _unit3(name: str, v: ArrayLike) -> FloatArray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise InputError("invalid_vector", f"{name}: expected shape (3,), got {a.shape}")
    norm = float(np.sqrt(a @ a)) if np.all(np.isfinite(a)) else math.nan
    if not (math.isfinite(norm) and norm > 1e-12):
        raise InputError("invalid_vector", f"{name}: expected a finite non-zero 3-vector, got {a.tolist()}")
    return a / norm


def _finite3(name: str, reason: str, v: ArrayLike) -> FloatArray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(reason, f"{name}: expected a finite 3-vector, got {np.asarray(v).tolist()}")
    return a


def _spd(name: str, m: ArrayLike, size: int) -> FloatArray:
    a = np.asarray(m, dtype=float)
    if a.shape != (size, size) or not np.all(np.isfinite(a)):
        raise InputError("invalid_covariance", f"{name}: expected a finite {size}x{size} matrix, got shape {a.shape}")
    if not np.allclose(a, a.T, rtol=1e-9, atol=1e-15 * max(1.0, float(np.max(np.abs(a))))):
        raise InputError("invalid_covariance", f"{name}: not symmetric")
    a = 0.5 * (a + a.T)
    if np.linalg.eigvalsh(a)[0] <= 0.0:
        raise InputError("invalid_covariance", f"{name}: not positive definite")
    return a


def _skew(v: FloatArray) -> FloatArray:
    """Cross-product matrix of one 3-vector (``frames.skew`` without its broadcasting overhead)."""
    x, y, z = (float(c) for c in v)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _tangent_basis(h: FloatArray) -> FloatArray:
    """3×2 orthonormal basis of the plane normal to the unit vector ``h``."""
    a = np.zeros(3)
    a[int(np.argmin(np.abs(h)))] = 1.0
    e1 = cross3(h, a)
    e1 /= np.sqrt(e1 @ e1)
    e2 = cross3(h, e1)
    return np.column_stack([e1, e2])


#: Taylor series of :func:`_expm` on ``A / 2^s`` with ``‖A / 2^s‖₁`` at most this.
_TAYLOR_MAX_NORM = 0.5
#: More squarings than this means ``‖F dt‖`` beyond any physical state: the filter diverged.
_MAX_SQUARINGS = 40


def _expm(a: FloatArray) -> FloatArray:
    """``exp(A)`` by scaling and squaring with a Taylor series summed to round-off.

    For the Van Loan matrix of one ≤ 1 s substep (18×18 at most) this is a few dozen small
    products, several times cheaper than ``scipy.linalg.expm`` (Padé with norm estimation)
    at the same accuracy (the test compares both). With ``‖A/2^s‖₁ ≤ 0.5`` the series is
    stopped when a term falls below ``1e-17`` of the sum.

    :raises FilterDiverged: for a non-finite matrix or a norm above ``0.5 · 2^40``.
    """
    norm = float(np.max(np.sum(np.abs(a), axis=0)))
    if not math.isfinite(norm):
        raise FilterDiverged("predict", "non-finite error-state dynamics")
    squarings = max(0, math.ceil(math.log2(norm / _TAYLOR_MAX_NORM))) if norm > _TAYLOR_MAX_NORM else 0
    if squarings > _MAX_SQUARINGS:
        raise FilterDiverged("predict", f"error-state dynamics norm {norm:.3g} is not physical")
    x = a / float(2**squarings)
    out = np.eye(a.shape[0]) + x
    term = x
    for k in range(2, 30):
        term = term @ x / k
        out += term
        if float(np.max(np.abs(term))) <= 1e-17 * float(np.max(np.abs(out))):
            break
    for _ in range(squarings):
        out = out @ out
    return out


def error_state_jacobian(
    q_ib: ArrayLike,
    omega_b_rad_s: ArrayLike,
    *,
    inertia: SpacecraftInertia,
    estimate_disturbance_torque: bool,
    r_i_m: ArrayLike | None = None,
    dipole_b_am2: ArrayLike | None = None,
    mag_i_t: ArrayLike | None = None,
    mu_m3_s2: float = MU_EARTH_M3_S2,
    estimate_residual_dipole: bool = False,
    observation_bias_time_constant_s: float | None = None,
) -> FloatArray:
    """Continuous-time Jacobian ``F`` of the error state ``[δθ_b, δω, (δτ), (δm_r), (δβ)]`` (module docstring).

    The ``[δθ, δω]`` block is :func:`~ipss_ros.core.world.dynamics.attitude_error_jacobian`; this adds
    the attitude dependence of the external torque, ``I⁻¹ ∂τ/∂δθ`` with
    ``∂τ_gg/∂δθ = 3μ/r³ ([u×] I − [(I u)×]) [u×]`` (``u = dcm_bi r̂``; the derivative of
    :func:`~ipss_ros.core.world.dynamics.gravity_gradient_torque_b` with ``∂u/∂δθ = [u×]``) and
    ``∂(m × B_b)/∂δθ = [m×][B_b×]``, and the disturbance column ``I⁻¹``.

    :param q_ib: attitude estimate.
    :param omega_b_rad_s: rate estimate [rad/s].
    :param inertia: the filter's mass properties.
    :param estimate_disturbance_torque: 9×9 with the disturbance state, else 6×6.
    :param r_i_m: position [m] (inertial) for the gravity-gradient term, or ``None``.
    :param dipole_b_am2: magnetorquer dipole [A·m²] (body), with ``mag_i_t`` [T] (inertial).
    :param mu_m3_s2: gravitational parameter [m³/s²].
    :param estimate_residual_dipole: with the residual dipole in the state: its columns
        ``I⁻¹ ∂(m × B_b)/∂m = −I⁻¹ [B_b×]`` (needs ``mag_i_t``; ``dipole_b_am2`` is then the
        total dipole, command plus the estimated residual).
    :param observation_bias_time_constant_s: with the observation bias in the state, its
        Gauss–Markov time constant [s] (block ``−I/τ_β``); ``None`` without it.
    :returns: ``F`` (n × n, n = 6 … 15).
    """
    q = np.asarray(q_ib, dtype=float)
    w = np.asarray(omega_b_rad_s, dtype=float)
    n = 6 + 3 * (bool(estimate_disturbance_torque) + bool(estimate_residual_dipole) + (observation_bias_time_constant_s is not None))
    f = np.zeros((n, n))
    f[:6, :6] = attitude_error_jacobian(w, inertia=inertia)
    dtau_dtheta = np.zeros((3, 3))
    if r_i_m is not None:
        r = np.asarray(r_i_m, dtype=float)
        radius = float(np.sqrt(r @ r))
        u = rotate_to_body(q, r / radius)
        i_mat = inertia.inertia_b_kg_m2
        su = _skew(u)
        dtau_dtheta += 3.0 * mu_m3_s2 / radius**3 * (su @ i_mat - _skew(i_mat @ u)) @ su
    field_b = None if mag_i_t is None else rotate_to_body(q, np.asarray(mag_i_t, dtype=float))
    if dipole_b_am2 is not None and field_b is not None:
        dtau_dtheta += _skew(np.asarray(dipole_b_am2, dtype=float)) @ _skew(field_b)
    f[3:6, :3] = inertia.inverse_b @ dtau_dtheta
    col = 6
    if estimate_disturbance_torque:
        f[3:6, 6:9] = inertia.inverse_b
        col = 9
    if estimate_residual_dipole:
        if field_b is None:
            raise InputError("invalid_field", "the residual dipole torque needs mag_i_t")
        f[3:6, col:col + 3] = -inertia.inverse_b @ _skew(field_b)
    if observation_bias_time_constant_s is not None:
        f[n - 3:, n - 3:] = -np.eye(3) / float(observation_bias_time_constant_s)
    return f


def discretise(f: ArrayLike, qc: ArrayLike, *, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Transition matrix and discrete process noise of ``ẋ = F x + w``, ``E[w wᵀ] = Q_c δ(t)``.

    Van Loan (*IEEE TAC* 23(3):395–404, 1978): ``exp([[−F, Q_c], [0, Fᵀ]] dt) =
    [[·, Φ⁻¹ Q_d], [0, Φᵀ]]``, so ``Φ = exp(F dt)`` and ``Q_d = ∫₀^dt Φ(s) Q_c Φ(s)ᵀ ds``
    exactly for a frozen ``F``.

    :param f: ``n × n`` continuous-time Jacobian.
    :param qc: ``n × n`` continuous process-noise density.
    :param dt_s: interval [s] (> 0).
    :returns: ``(Φ, Q_d)``.
    :raises FilterDiverged: for a non-finite or absurdly large ``F dt``.
    """
    fm = np.asarray(f, dtype=float)
    n = fm.shape[0]
    vl = np.zeros((2 * n, 2 * n))
    vl[:n, :n] = -fm
    vl[:n, n:] = np.asarray(qc, dtype=float)
    vl[n:, n:] = fm.T
    e = _expm(vl * float(dt_s))
    phi = e[n:, n:].T.copy()
    qd = phi @ e[:n, n:]
    return phi, 0.5 * (qd + qd.T)


def vector_measurement_jacobian(q_ib: ArrayLike, r_ref_i: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Predicted observation and its attitude sensitivity for a unit reference vector.

    ``h = dcm_bi(q̂) r``; with ``q_true = q̂ ⊗ δq(δθ)``, ``dcm_bi,true = (I − [δθ×]) dcm_bi`` and
    ``h_true = h − δθ × h = h + [h×] δθ``, so ``∂h/∂δθ = [h×]`` (the rate and disturbance
    columns are zero).

    :param q_ib: attitude estimate.
    :param r_ref_i: unit reference direction, inertial frame.
    :returns: ``(h_b (3,), H_θ (3×3))``.
    """
    r = np.asarray(r_ref_i, dtype=float)
    h = rotate_to_body(np.asarray(q_ib, dtype=float), r)
    h = h / np.sqrt(h @ h)
    return h, _skew(h)


def reset_jacobian(dtheta_rad: ArrayLike) -> FloatArray:
    """``∂δθ⁺/∂δθ = I − ½[δθ̂×]`` of the reset ``q̂ ← q̂ ⊗ δq(δθ̂)`` (Markley 2003).

    After the reset the error is ``δq(δθ⁺) = δq(δθ̂)⁻¹ ⊗ δq(δθ)``; by the Baker–Campbell–Hausdorff
    formula ``δθ⁺ ≈ δθ − δθ̂ − ½ δθ̂ × δθ``, whose derivative at ``δθ = δθ̂`` is this matrix.
    """
    return np.eye(3) - 0.5 * _skew(np.asarray(dtheta_rad, dtype=float))


def _right_jacobian(phi: FloatArray) -> FloatArray:
    """Right Jacobian of SO(3): ``exp(φ + ε) ≈ exp(φ) exp(J_r(φ) ε)``."""
    th = float(np.sqrt(phi @ phi))
    k = _skew(phi)
    if th < 1e-6:
        return np.eye(3) - 0.5 * k + k @ k / 6.0
    return np.eye(3) - (1.0 - math.cos(th)) / th**2 * k + (th - math.sin(th)) / th**3 * (k @ k)


def _is_spd(p: FloatArray) -> bool:
    if not np.all(np.isfinite(p)):
        return False
    try:
        np.linalg.cholesky(p)
    except np.linalg.LinAlgError:
        return False
    return True


class Mekf:
    """Gyro-free MEKF: attitude and body rate (and a disturbance torque) from vector observations.

    Usage: :meth:`initialise` (e.g. from :func:`~ipss_ros.core.attitude.quest.quest`), then for each
    measurement stamp :meth:`predict` to the stamp and one :meth:`update_vector` per vector
    (the IPSS sun vector with the driver's 1σ, the magnetometer direction with
    ``σ_B / |B|`` from :func:`~ipss_ros.core.attitude.quest.mag_sigma_rad`). :attr:`state` is the
    output. See the module docstring for the equations.

    :param config: the filter's tuning and inertia.
    """

    def __init__(self, config: MekfConfig) -> None:
        if not isinstance(config, MekfConfig):
            raise ConfigError("config", f"expected a MekfConfig, got {type(config).__name__}")
        self._cfg = config
        self._n = config.n_error
        self._t_ns: int | None = None
        self._q = np.array([0.0, 0.0, 0.0, 1.0])
        self._w = np.zeros(3)
        self._tau = np.zeros(3)
        self._beta = np.zeros(3)
        self._m = np.zeros(3)
        self._dist = config.disturbance_slice
        self._dip = config.dipole_slice
        self._bias = config.bias_slice
        self._p = np.eye(self._n)
        self._accepted: dict[str, int] = {}
        self._rejected: dict[str, int] = {}
        self._predictions = 0
        self._consecutive_rejections = 0
        self._last_update_ns: int | None = None
        i_inv = config.inertia.inverse_b
        # continuous process noise Q_c = G diag(q_τ² I, q_d² I) Gᵀ in error-state coordinates
        qc = np.zeros((self._n, self._n))
        qc[3:6, 3:6] = config.torque_noise_nm_rt_hz**2 * (i_inv @ i_inv.T)
        if config.estimate_disturbance_torque:
            qc[self._dist, self._dist] = config.disturbance_noise_nm_rt_s**2 * np.eye(3)
        if config.estimate_residual_dipole:
            qc[self._dip, self._dip] = config.residual_dipole_noise_am2_rt_s**2 * np.eye(3)
        if config.estimate_observation_bias:
            qc[self._bias, self._bias] = 2.0 * config.observation_bias_sigma_rad**2 / config.observation_bias_time_constant_s * np.eye(3)
        self._qc = qc

    # ------------------------------------------------------------------ state access

    @property
    def config(self) -> MekfConfig:
        """The filter's configuration."""
        return self._cfg

    @property
    def initialised(self) -> bool:
        """Whether :meth:`initialise` has been called."""
        return self._t_ns is not None

    @property
    def t_ns(self) -> int | None:
        """Current filter time [ns] (``None`` before initialisation)."""
        return self._t_ns

    @property
    def state(self) -> FilterState:
        """The current estimate (copies; raises ``InputError('not_initialised')`` before :meth:`initialise`)."""
        t = self._require_init()
        q = quat_normalize(self._q)
        w = self._w.copy()
        p = self._p.copy()
        tau = self._tau.copy() if self._cfg.estimate_disturbance_torque else None
        beta = self._beta.copy() if self._cfg.estimate_observation_bias else None
        m_r = self._m.copy() if self._cfg.estimate_residual_dipole else None
        for a in (q, w, p, tau, beta, m_r):
            if a is not None:
                a.setflags(write=False)
        return FilterState(t_ns=t, q_ib=q, omega_b_rad_s=w, cov=p, disturbance_b_nm=tau, observation_bias_b=beta,
                           residual_dipole_b_am2=m_r)

    @property
    def stats(self) -> FilterStats:
        """Update counters (accepted / gated per label) and the last update stamp."""
        return FilterStats(
            accepted=MappingProxyType(dict(self._accepted)),
            rejected=MappingProxyType(dict(self._rejected)),
            predictions=self._predictions,
            last_update_ns=self._last_update_ns,
            consecutive_rejections=self._consecutive_rejections,
        )

    @property
    def process_noise_density(self) -> FloatArray:
        """``Q_c`` (n×n): ``q_τ² I⁻¹ I⁻ᵀ`` on the rate block, ``q_d² I`` on the disturbance block."""
        return self._qc.copy()

    def covariances(self) -> tuple[FloatArray, FloatArray]:
        """``(P_θθ [rad²] body frame, P_ωω [rad²/s²] body axes)``, the 3×3 blocks of the covariance."""
        self._require_init()
        return self._p[:3, :3].copy(), self._p[3:6, 3:6].copy()

    def to_arrays(self) -> tuple[FloatArray, FloatArray]:
        """The state as the compiled steps of :mod:`ipss_ros.core.attitude.mekf_kernel` hold it: ``x`` (16:
        ``q_ib``, ``ω``, ``τ_d``, ``m_r``, ``β``; zeros where not estimated) and a copy of ``P``."""
        self._require_init()
        return np.concatenate([self._q, self._w, self._tau, self._m, self._beta]), self._p.copy()

    def load_arrays(self, x: FloatArray, p: FloatArray, *, t_ns: int, last_update_ns: int | None, consecutive_rejections: int,
                    predictions: int) -> None:
        """Take over a state advanced by :mod:`ipss_ros.core.attitude.mekf_kernel` (the inverse of :meth:`to_arrays`).

        The kernel commits only finite, unit, positive-definite states, so nothing is re-checked here.
        """
        self._t_ns = int(t_ns)
        self._q, self._w, self._tau, self._m, self._beta = (np.array(x[a:b], dtype=float) for a, b in ((0, 4), (4, 7), (7, 10), (10, 13), (13, 16)))
        self._p = np.array(p, dtype=float)
        self._last_update_ns = last_update_ns
        self._consecutive_rejections = int(consecutive_rejections)
        self._predictions = int(predictions)

    def _require_init(self) -> int:
        if self._t_ns is None:
            raise InputError("not_initialised", "call Mekf.initialise first")
        return self._t_ns

    # ------------------------------------------------------------------ initialisation

    def initialise(
        self,
        *,
        t_ns: int,
        q_ib: ArrayLike,
        p_theta_rad2: ArrayLike,
        omega_b_rad_s: ArrayLike,
        p_omega_rad2_s2: ArrayLike,
        disturbance_b_nm: ArrayLike | None = None,
        p_disturbance_nm2: ArrayLike | None = None,
    ) -> FilterState:
        """(Re-)start the filter, e.g. from a QUEST solution and its Shuster covariance.

        :param t_ns: stamp of the initial state [ns].
        :param q_ib: initial attitude (normalised here).
        :param p_theta_rad2: 3×3 covariance of the body-frame attitude error [rad²]
            (:attr:`~ipss_ros.core.attitude.quest.AttitudeSolution.cov_rad2`).
        :param omega_b_rad_s: initial body rate [rad/s] (e.g. the orbit rate ``(0, −n, 0)`` of the
            Earth-pointing attitude, or zero).
        :param p_omega_rad2_s2: 3×3 covariance of the rate [rad²/s²].
        :param disturbance_b_nm: initial disturbance torque [N·m] (default zero; ignored when not estimated).
        :param p_disturbance_nm2: its 3×3 covariance [N²·m²] (default
            ``initial_disturbance_sigma_nm² I``).

        The observation bias (when estimated) starts at zero with its steady-state covariance
        ``observation_bias_sigma_rad² I``, the residual dipole at zero with
        ``initial_residual_dipole_sigma_am2² I``.
        :returns: the initial :class:`FilterState`.
        :raises InputError: ``invalid_stamp``, ``invalid_quaternion``, ``invalid_rate``,
            ``invalid_torque`` or ``invalid_covariance``; the previous state is kept.
        """
        t = self._check_stamp(t_ns)
        q = np.asarray(q_ib, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or not float(np.sqrt(q @ q)) > 1e-9:
            raise InputError("invalid_quaternion", f"q_ib: expected a finite non-zero 4-vector, got {np.asarray(q_ib).tolist()}")
        w = _finite3("omega_b_rad_s", "invalid_rate", omega_b_rad_s)
        p = np.zeros((self._n, self._n))
        p[:3, :3] = _spd("p_theta_rad2", p_theta_rad2, 3)
        p[3:6, 3:6] = _spd("p_omega_rad2_s2", p_omega_rad2_s2, 3)
        tau = np.zeros(3)
        if self._cfg.estimate_disturbance_torque:
            if disturbance_b_nm is not None:
                tau = _finite3("disturbance_b_nm", "invalid_torque", disturbance_b_nm)
            if p_disturbance_nm2 is None:
                p[6:9, 6:9] = self._cfg.initial_disturbance_sigma_nm**2 * np.eye(3)
            else:
                p[6:9, 6:9] = _spd("p_disturbance_nm2", p_disturbance_nm2, 3)
        if self._cfg.estimate_residual_dipole:
            p[self._dip, self._dip] = self._cfg.initial_residual_dipole_sigma_am2**2 * np.eye(3)
        if self._cfg.estimate_observation_bias:
            p[self._bias, self._bias] = self._cfg.observation_bias_sigma_rad**2 * np.eye(3)
        self._t_ns = t
        self._beta = np.zeros(3)
        self._m = np.zeros(3)
        self._q = quat_normalize(q)
        self._w = w.copy()
        self._tau = tau
        self._p = p
        self._accepted = {}
        self._rejected = {}
        self._predictions = 0
        self._consecutive_rejections = 0
        self._last_update_ns = t
        return self.state

    def needs_reinit(self, t_ns: int) -> bool:
        """Re-initialisation policy: true before :meth:`initialise`, after more than
        ``max_outage_s`` without an accepted update, after ``max_consecutive_rejections`` gated
        updates in a row, or when the largest attitude 1σ exceeds ``max_attitude_sigma_rad``.

        :param t_ns: the current time [ns] (e.g. the stamp of a new measurement).
        """
        if self._t_ns is None or self._last_update_ns is None:
            return True
        if (int(t_ns) - self._last_update_ns) * 1e-9 > self._cfg.max_outage_s:
            return True
        if self._consecutive_rejections >= self._cfg.max_consecutive_rejections:
            return True
        return self._attitude_sigma_max() > self._cfg.max_attitude_sigma_rad

    def _attitude_sigma_max(self) -> float:
        """The largest attitude 1σ [rad] (square root of the top eigenvalue of ``P_θθ``)."""
        return math.sqrt(max(float(np.linalg.eigvalsh(self._p[:3, :3])[-1]), 0.0))

    @staticmethod
    def _check_stamp(t_ns: int) -> int:
        if isinstance(t_ns, bool) or not isinstance(t_ns, (int, np.integer)):
            raise InputError("invalid_stamp", f"t_ns must be an integer number of nanoseconds, got {t_ns!r}")
        return int(t_ns)

    # ------------------------------------------------------------------ propagation

    def predict(
        self,
        t_ns: int,
        *,
        r_i_m: PositionInput | None = None,
        control_torque_b_nm: ArrayLike | None = None,
        dipole_b_am2: ArrayLike | None = None,
        mag_i_t: ArrayLike | None = None,
        disturbance_noise_nm_rt_s: float | None = None,
    ) -> FilterState:
        """Propagate the state and covariance forward to ``t_ns`` (module docstring).

        :param t_ns: target stamp [ns], not before the filter time (equal: no change).
        :param r_i_m: satellite position in the inertial frame [m] for the gravity-gradient
            torque: a vector held over the interval, or a callable ``r_i_m(t_ns)`` evaluated
            at the middle of each substep; it may return ``None`` where the position is not
            known (that substep then has no gravity-gradient torque). ``None``: no
            gravity-gradient torque.
        :param control_torque_b_nm: known control torque [N·m], constant in body axes over the interval.
        :param dipole_b_am2: commanded magnetorquer dipole [A·m²] held in body axes over the
            interval (zero-order hold of the 1 Hz command, Table 3); needs ``mag_i_t``. The
            estimated residual dipole (when in the state) is added to it.
        :param mag_i_t: geomagnetic field in the inertial frame [T], held over the interval;
            required when the residual dipole is estimated.
        :param disturbance_noise_nm_rt_s: random-walk density of the disturbance torque for
            this interval instead of the configured one [N·m/√s] (e.g. larger while the
            magnetorquer command is not known).
        :returns: the predicted :class:`FilterState`.
        :raises InputError: ``not_initialised``, ``invalid_stamp``, ``stale_measurement``
            (``t_ns`` before the filter time), ``invalid_orbit``, ``invalid_torque``,
            ``invalid_field``; the state is unchanged.
        :raises FilterDiverged: the propagated state is not finite / unit / positive definite;
            the state is unchanged.
        """
        t0 = self._require_init()
        t1 = self._check_stamp(t_ns)
        if t1 < t0:
            raise InputError("stale_measurement", f"stamp {t1} ns is {(t0 - t1) * 1e-9:.3f} s before the filter time {t0} ns")
        tau_c = np.zeros(3) if control_torque_b_nm is None else _finite3("control_torque_b_nm", "invalid_torque", control_torque_b_nm)
        if dipole_b_am2 is not None and mag_i_t is None:
            raise InputError("invalid_torque", "dipole_b_am2 needs mag_i_t")
        if self._cfg.estimate_residual_dipole and mag_i_t is None:
            raise InputError("invalid_field", "the residual dipole torque needs mag_i_t")
        field_i = None if mag_i_t is None else _finite3("mag_i_t", "invalid_field", mag_i_t)
        dipole = None if field_i is None else np.zeros(3) if dipole_b_am2 is None else _finite3("dipole_b_am2", "invalid_torque", dipole_b_am2)
        position_fn = self._position_fn(r_i_m)
        qc = self._qc
        if disturbance_noise_nm_rt_s is not None and self._cfg.estimate_disturbance_torque:
            dn = float(disturbance_noise_nm_rt_s)
            if not (math.isfinite(dn) and dn > 0.0):
                raise InputError("invalid_noise", f"disturbance_noise_nm_rt_s must be finite and > 0, got {disturbance_noise_nm_rt_s!r}")
            qc = qc.copy()
            qc[self._dist, self._dist] = dn**2 * np.eye(3)
        if t1 == t0:
            return self.state
        span_ns = t1 - t0
        n_sub = max(1, math.ceil(span_ns * 1e-9 / self._cfg.max_step_s - 1e-9))
        q, w, p = self._q.copy(), self._w.copy(), self._p.copy()
        t_prev = t0
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for k in range(1, n_sub + 1):
                t_next = t0 + (span_ns * k) // n_sub
                dt = (t_next - t_prev) * 1e-9
                r_mid = None if position_fn is None else position_fn(t_prev + (t_next - t_prev) // 2)
                q, w, p = self._substep(q, w, p, dt, r_mid, tau_c, dipole, field_i, qc)
                t_prev = t_next
        beta = self._beta * math.exp(-span_ns * 1e-9 / self._cfg.observation_bias_time_constant_s)
        self._commit(q, w, self._tau, self._m, beta, p, where="predict")
        self._t_ns = t1
        self._predictions += 1
        return self.state

    def _position_fn(self, r_i_m: PositionInput | None) -> Callable[[int], FloatArray | None] | None:
        if r_i_m is None:
            return None
        if callable(r_i_m):
            fn = r_i_m

            def checked(t: int) -> FloatArray | None:
                value = fn(t)
                if value is None:  # position unknown there: no gravity-gradient torque in that substep
                    return None
                r = np.asarray(value, dtype=float)
                if r.shape != (3,) or not np.all(np.isfinite(r)) or not float(r @ r) > 0.0:
                    raise InputError("invalid_orbit", f"r_i_m({t}) must be a finite non-zero 3-vector, got {r.tolist()}")
                return r

            return checked
        r0 = np.asarray(r_i_m, dtype=float)
        if r0.shape != (3,) or not np.all(np.isfinite(r0)) or not float(r0 @ r0) > 0.0:
            raise InputError("invalid_orbit", f"r_i_m must be a finite non-zero 3-vector, got {r0.tolist()}")
        return lambda t: r0

    def _substep(
        self,
        q: FloatArray,
        w: FloatArray,
        p: FloatArray,
        dt: float,
        r_i: FloatArray | None,
        tau_c: FloatArray,
        dipole: FloatArray | None,
        field_i: FloatArray | None,
        qc: FloatArray,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """One RK4 step of the reference state and one Van Loan step of the covariance."""
        cfg = self._cfg
        inertia = cfg.inertia
        extra = tau_c + self._tau
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(w)) and np.all(np.isfinite(extra))):
            raise FilterDiverged("predict", f"non-finite state in propagation: q {q.tolist()}, ω {w.tolist()}")
        if cfg.estimate_residual_dipole and dipole is not None:
            dipole = dipole + self._m
        f = error_state_jacobian(
            q, w, inertia=inertia, estimate_disturbance_torque=cfg.estimate_disturbance_torque,
            r_i_m=r_i, dipole_b_am2=dipole, mag_i_t=field_i, mu_m3_s2=cfg.mu_m3_s2,
            estimate_residual_dipole=cfg.estimate_residual_dipole,
            observation_bias_time_constant_s=cfg.observation_bias_time_constant_s if cfg.estimate_observation_bias else None,
        )
        phi, qd = discretise(f, qc, dt_s=dt)
        torque: TorqueInput
        if r_i is not None:
            torque = environment_torque_fn(
                inertia=inertia, r_i_m=r_i, mag_i_t=field_i, dipole_b_am2=dipole, extra_torque_b_nm=extra, mu_m3_s2=cfg.mu_m3_s2,
            )
        elif dipole is not None and field_i is not None:
            m_b, b_i = dipole, field_i

            def torque(t_s: float, q_ib: FloatArray, omega_b: FloatArray) -> FloatArray:
                return extra + cross3(m_b, rotate_to_body(q_ib, b_i))
        else:
            torque = extra
        try:
            state = propagate(AttitudeState(q_ib=q, omega_b_rad_s=w), torque, dt_s=dt, inertia=inertia, substeps=1)
        except ConfigError as err:
            # the inputs were checked above: only a non-finite RK4 result gets here
            raise FilterDiverged("predict", f"propagation failed: {err}") from None
        p_new = phi @ p @ phi.T + qd
        return np.array(state.q_ib), np.array(state.omega_b_rad_s), 0.5 * (p_new + p_new.T)

    # ------------------------------------------------------------------ update

    def update_vector(
        self,
        *,
        b_meas_b: ArrayLike,
        r_ref_i: ArrayLike,
        sigma_rad: float,
        label: str = "vector",
    ) -> UpdateResult:
        """Update with one unit-vector observation at the filter time (module docstring).

        Call :meth:`predict` to the observation's stamp first.

        :param b_meas_b: observed direction, body frame (normalised here): the IPSS sun vector
            or the magnetometer field.
        :param r_ref_i: the same direction in the inertial frame (sun ephemeris, IGRF).
        :param sigma_rad: 1σ angular error per tangent axis [rad]: the driver's quality value
            for the sun, ``σ_B/|B|`` for the magnetometer (Table 3: 250 nT).
        :param label: counter key for :attr:`stats` (e.g. ``"sun"``, ``"mag"``).
        :returns: :class:`UpdateResult` (gated observations leave the state unchanged).
        :raises InputError: ``not_initialised``, ``invalid_vector`` (NaN, inf, zero norm),
            ``invalid_weight`` (σ not finite and > 0); the state is unchanged.
        :raises FilterDiverged: the updated state is not finite / positive definite; unchanged.
        """
        t = self._require_init()
        b = _unit3("b_meas_b", b_meas_b)
        r = _unit3("r_ref_i", r_ref_i)
        sigma = float(sigma_rad)
        if not (math.isfinite(sigma) and sigma > 0.0):
            raise InputError("invalid_weight", f"sigma_rad must be finite and > 0, got {sigma_rad!r}")
        n = self._n
        cfg = self._cfg
        biased = cfg.estimate_observation_bias and label == cfg.observation_bias_label
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            r_cov = sigma**2 * np.eye(2)
            z, hm, h = self._linearise(b, r, np.zeros(n), biased)
            innovation = b - h
            ph = self._p @ hm.T
            s = hm @ ph + r_cov
            try:
                s_inv_z = np.linalg.solve(s, z)
            except np.linalg.LinAlgError:
                raise FilterDiverged("update_vector", "singular innovation covariance") from None
            nis = float(z @ s_inv_z)
            angle = float(np.arctan2(np.linalg.norm(cross3(b, h)), b @ h))
            if not math.isfinite(nis):
                raise FilterDiverged("update_vector", f"non-finite NIS {nis}")
            innovation.setflags(write=False)
            if nis > cfg.gate_nis and self._attitude_sigma_max() <= cfg.gate_max_sigma_rad:
                self._rejected[label] = self._rejected.get(label, 0) + 1
                self._consecutive_rejections += 1
                return UpdateResult(
                    accepted=False, reason=GATED, label=label, innovation_b=innovation, innovation_angle_rad=angle,
                    nis=nis, dof=2, gate_nis=cfg.gate_nis, correction_rad=0.0, iterations=0,
                )
            gain = np.linalg.solve(s, ph.T).T
            dx = gain @ z
            iterations = 1
            # iterated EKF (Gauss–Newton on the MAP cost) for large corrections: relinearise h at
            # q̄ ⊗ δq(δθ_j) until the correction settles; small corrections keep the one-step EKF
            if float(np.linalg.norm(dx[:3])) > cfg.relinearise_above_rad:
                for _ in range(_MAX_ITERATIONS - 1):
                    z_j, hm, _h = self._linearise(b, r, dx, biased)
                    ph = self._p @ hm.T
                    s = hm @ ph + r_cov
                    gain = np.linalg.solve(s, ph.T).T
                    dx_new = gain @ (z_j + hm @ dx)
                    iterations += 1
                    step = float(np.max(np.abs(dx_new[:3] - dx[:3])))
                    dx = dx_new
                    if step < _ITERATION_TOL_RAD:
                        break
            a = np.eye(n) - gain @ hm
            p = a @ self._p @ a.T + gain @ r_cov @ gain.T
            dtheta = dx[:3]
            # reset: q ← q ⊗ δq(δθ̂), attitude block through the reset Jacobian I − ½[δθ̂×]
            g = np.eye(n)
            g[:3, :3] = reset_jacobian(dtheta)
            p = g @ p @ g.T
            p = 0.5 * (p + p.T)
            q = quat_multiply(self._q, rotvec_to_quat(dtheta))
            w = self._w + dx[3:6]
            tau = self._tau + dx[self._dist] if cfg.estimate_disturbance_torque else self._tau
            m_r = self._m + dx[self._dip] if cfg.estimate_residual_dipole else self._m
            beta = self._beta + dx[self._bias] if cfg.estimate_observation_bias else self._beta
        self._commit(q, w, tau, m_r, beta, p, where="update_vector")
        self._accepted[label] = self._accepted.get(label, 0) + 1
        self._consecutive_rejections = 0
        self._last_update_ns = t
        return UpdateResult(
            accepted=True, reason=ACCEPTED, label=label, innovation_b=innovation, innovation_angle_rad=angle,
            nis=nis, dof=2, gate_nis=cfg.gate_nis, correction_rad=float(np.linalg.norm(dtheta)), iterations=iterations,
        )

    def _linearise(self, b: FloatArray, r: FloatArray, dx: FloatArray, biased: bool) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Tangent-plane residual and 2×n sensitivity at the state ``x̄ ⊞ δx`` w.r.t. the error about ``x̄``.

        ``q̄ ⊗ δq(δθ + ε) = q̄ ⊗ δq(δθ) ⊗ δq(J_r(δθ) ε)`` (right Jacobian of SO(3)), so the
        attitude sensitivity is ``Eᵀ [h×] J_r(δθ)``; ``J_r = I`` at ``δθ = 0``. A biased
        observation adds ``Eᵀ`` on the bias columns and ``β̄ + δβ`` to the prediction.
        """
        dtheta = dx[:3]
        q = self._q if not np.any(dtheta) else quat_multiply(self._q, rotvec_to_quat(dtheta))
        h, h_theta = vector_measurement_jacobian(q, r)
        e = _tangent_basis(h)
        hm = np.zeros((2, self._n))
        hm[:, :3] = e.T @ h_theta if not np.any(dtheta) else e.T @ h_theta @ _right_jacobian(dtheta)
        if not biased:
            return e.T @ (b - h), hm, h
        hm[:, self._bias] = e.T
        return e.T @ (b - h - self._beta - dx[self._bias]), hm, h

    # ------------------------------------------------------------------ checks

    def _commit(self, q: FloatArray, w: FloatArray, tau: FloatArray, m_r: FloatArray, beta: FloatArray, p: FloatArray, *,
                where: str) -> None:
        """Validate a candidate state and make it current (or raise FilterDiverged, state unchanged)."""
        if not all(np.all(np.isfinite(a)) for a in (q, w, tau, m_r, beta)):
            raise FilterDiverged(where, "non-finite state")
        norm = float(np.sqrt(q @ q))
        if abs(norm - 1.0) > _QUAT_NORM_TOL:
            raise FilterDiverged(where, f"quaternion norm {norm} is not 1")
        if not _is_spd(p):
            raise FilterDiverged(where, "covariance is not finite and positive definite")
        self._q = quat_normalize(q / norm)
        self._w = np.array(w, dtype=float)
        self._tau = np.array(tau, dtype=float)
        self._beta = np.array(beta, dtype=float)
        self._m = np.array(m_r, dtype=float)
        self._p = np.array(p, dtype=float)
