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
Gyro-free multiplicative extended Kalman filter (MEKF) for Q-SAT's attitude.

The paper (Section 4.2, Tables 3–4, ref. [19]) determines Q-SAT's attitude from the IPSS sun
vector and a 250 nT magnetometer with "a gyro-free MEKF" run with a 10 % inertia error, and
prints no equations for it. This module is that filter, from the standard references:
Lefferts, Markley & Shuster, *J. Guidance* 5(5):417–429 (1982); Markley, "Attitude error
representations for Kalman filtering", *J. Guid. Control Dyn.* 26(2):311–317 (2003);
Markley & Crassidis, *Fundamentals of Spacecraft Attitude Determination and Control*
(2014), Ch. 6 (the MEKF; here with the gyro replaced by Euler's equations).

One implementation: the steps are compiled in :mod:`ipss_ros.core.attitude.mekf_kernel`, which
every caller runs — :class:`Mekf` (this module: configuration, input checks, state access,
exceptions; its :meth:`Mekf.run_epochs` is the pipeline's step), the ``sun_mag_attitude``
node through :class:`~ipss_ros.core.attitude.pipeline.AttitudePipeline`, and the offline batch.
``test/mekf_oracle.py`` is the small numpy oracle the tests hold the compiled steps to.

State and error state
---------------------
Reference state: ``q_ib`` (body w.r.t. inertial, scalar last, ``v_i = R(q_ib) v_b``, see
:mod:`ipss_ros.core.frames`), the body rate ``ω_b`` [rad/s] w.r.t. the inertial frame in body
axes and, with ``estimate_disturbance_torque``, a constant-plus-random-walk body disturbance
torque ``τ_d`` [N·m]. Error state ``δx = [δθ_b, δω, (δτ), (δm_r), (δβ), (δe_f), (δb_m), (δD)]``
(6 to 30; the optional parts below) with the body-frame multiplicative attitude error of
:mod:`ipss_ros.core.attitude.quest`::

    q_ib,true = q̂_ib ⊗ δq(δθ_b),   dcm_bi,true ≈ (I − [δθ×]) dcm_bi,est

so a QUEST covariance initialises ``P_θθ`` directly.

Propagation (:meth:`Mekf.predict`)
----------------------------------
Euler's equations of :mod:`ipss_ros.core.world.dynamics` with the *filter's* inertia (Table 3: it
may be 10 % off), the bias wheel's momentum, the gravity-gradient torque at the satellite's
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
as the blocks of Van Loan's matrix exponential (Van Loan, *IEEE TAC* 23(3), 1978; summed as
Taylor series, :func:`discretise`), and ``P ← Φ P Φᵀ + Q_d``.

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
the field turns twice per orbit, so the whole of ``m_r`` is observed over one. With
``residual_dipole_time_constant_s = τ_m > 0`` the dipole is a first-order Gauss–Markov process
``ṁ_r = −m_r/τ_m + w`` (block ``−I/τ_m`` of ``F``, the estimate decaying by ``exp(−Δt/τ_m)``
over a prediction) instead of a random walk: a dipole that varies around the orbit and with
the illumination (the thermal state of the harness and the batteries) around a mean that the
updates keep re-estimating.

Magnetometer calibration (optional)
----------------------------------------------------------------------------------------------------
Enabled by ``estimate_magnetometer_bias`` and ``estimate_magnetometer_scale``.
A COTS magnetometer on a small satellite reads ``m = (I + D) B_b + b_m + v`` with a bias ``b_m``
of hundreds of nT, and in ``D`` scale-factor errors of 1–2 % (300–1000 nT of a 20–50 µT field),
non-orthogonality and a mounting misalignment of 0.5–1° (the antisymmetric part of ``D``):
errors of the size of the field's angular information itself (250 nT noise). Both are states
(random walks of small density: they change with temperature and ageing, not epoch to epoch),
so the magnetometer updates with the reading in tesla instead of its direction::

    h = (I + D̂) dcm_bi(q̂) B_i + ê_f + b̂_m,   z = m − h,   R = (σ_B² + σ_f²) I₃
    H = [(I + D̂)[B_b×], 0, (0), (0), (0), (I), I, B_bᵀ ⊗ rows]   (∂h_i/∂D_ij = B_b,j)

with a 3-DOF NIS (gate: the χ²(3) quantile at the probability of ``gate_nis``) and the same
iterated update, Joseph form and reset as the vector update. The magnitude of the reading makes
``b_m`` and the symmetric part of ``D`` observable without the attitude (what TWOSTEP-type
attitude-independent calibrations use, Alonso & Shuster, *J. Astronaut. Sci.* 50(4), 2002);
the direction, with the sun vector and the dynamics, the misalignment, which no
attitude-independent method can see. Estimating them in the filter keeps one estimator (no
separate calibration pass whose errors the filter would not know) and lets their covariance
enter the attitude's. The reference field's own error — the crustal and external fields IGRF
lacks, 100–300 nT — cannot be separated from ``b_m`` at one epoch, and it is correlated along
the track (~130 s for the crustal part, ~30 min for the external one): taken as white noise
the calibration states follow it. Its correlated part is therefore a first-order Gauss–Markov
state ``e_f`` (``field_error_sigma_t``, ``field_error_time_constant_s``; body axes, the reading
``(I + D) B_b + e_f + b_m``, ``∂h/∂δe_f = I``), separated from the constant ``b_m`` by its
time scale, and ``σ_f`` (``PipelineConfig.field_model_error_t``) covers the white rest. The
calibration blocks neither
enter nor have dynamics: their ``Φ`` block is the identity and the covariance prediction
updates only their cross-covariance with the dynamic states (``mekf_kernel._sandwich_static``).
A re-initialisation (:meth:`Mekf.initialise` with ``calibration``) keeps what was learnt.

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

Adding a state
--------------
The layout is defined once, in :mod:`~ipss_ros.core.attitude.mekf_kernel` (``x`` indices,
``OPTIONAL_BLOCKS``, ``BLOCK_SIZES``, ``error_columns``; a static block — no dynamics, not in
the dynamics — goes after ``FIRST_STATIC_BLOCK``). A new 3-vector state (a magnetometer bias, a
Gauss–Markov residual dipole, a field-model error): its ``x`` index and an entry in
``OPTIONAL_BLOCKS`` (``STATE_SIZE`` grows), a ``MekfConfig`` switch and tuning passed to
``error_columns`` (``state_columns``, the slices and ``n_error`` follow), its ``F`` block in
``mekf_kernel.jacobian`` (and, if not a pure random walk, the row pattern ``_f_times``
skips; a Gauss–Markov block sets its rate in ``MekfConfig.decay_rates``), its ``Q_c`` block in
:class:`Mekf` and its prior in :meth:`Mekf.initialise`, its measurement columns in
``mekf_kernel._linearise`` / ``_linearise_field`` (the correction of every block is applied in
``mekf_kernel._finish_update``); the oracle (``test/mekf_oracle.py``) gets the same lines.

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
from typing import TYPE_CHECKING, Union

from ipss_ros.core.attitude import mekf_kernel as kern
from ipss_ros.core.errors import ConfigError, InputError, IpssError
from ipss_ros.core.frames import quat_normalize, quat_to_dcm
from ipss_ros.core.world.dynamics import cross3, MU_EARTH_M3_S2, SpacecraftInertia
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import gammaincinv

if TYPE_CHECKING:
    from ipss_ros.core.attitude.smoother import SmootherRecord

FloatArray = NDArray[np.float64]
#: The kernel's empty arguments for "no smoother record" (:meth:`Mekf.run_epochs`).
_NO_PHI = np.empty((0, 0))
_NO_RECORD = (
    np.empty(0, dtype=np.int8),
    np.empty((0, 2, kern.STATE_SIZE)),
    np.empty((0, 2, 0)),
    np.empty((0, 0, 0)),
)

#: Satellite position [m] in the inertial frame: one vector held over a prediction, or a
#: callable ``r_i_m(t_ns) -> (3,)`` evaluated at the middle of each RK4 substep.
PositionInput = Union[ArrayLike, Callable[[int], Union[ArrayLike, None]]]

#: 99.9 % quantile of χ²(2), ``−2 ln(1 − 0.999)`` (closed form for 2 DOF): the default gate
#: of the normalised innovation of a vector update.
DEFAULT_GATE_NIS = -2.0 * math.log(1.0 - 0.999)


def gate_for_dof(gate_nis_2dof: float, dof: int) -> float:
    """
    Return the χ²(``dof``) quantile at the probability that ``gate_nis_2dof`` has for χ²(2).

    :param gate_nis_2dof: a 2-DOF gate (> 0).
    :param dof: degrees of freedom of the other test.
    """
    probability = -math.expm1(-0.5 * float(gate_nis_2dof))
    return float(2.0 * gammaincinv(0.5 * dof, probability))


#: Reason names of :class:`UpdateResult`.
ACCEPTED = 'accepted'
GATED = 'gated'


class FilterDiverged(IpssError):
    """
    A filter step produced a non-finite, non-unit or non-positive-definite state.

    The filter state is left as it was before the step; re-initialise (e.g. from QUEST).
    """

    def __init__(self, where: str, detail: str) -> None:
        super().__init__(f'{where}: {detail}')
        self.where = where
        self.detail = detail


@dataclass(frozen=True, eq=False)
class MekfConfig:
    """
    Tuning of :class:`Mekf`.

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
    :param residual_dipole_noise_am2_rt_s: driving-noise density of ``m_r`` [A·m²/√s] (a
        random walk, or with ``residual_dipole_time_constant_s`` a Gauss–Markov process of
        steady-state 1σ ``q √(τ/2)``).
    :param initial_residual_dipole_sigma_am2: 1σ of ``m_r`` at initialisation [A·m²].
    :param residual_dipole_time_constant_s: correlation time of ``m_r`` [s] (first-order
        Gauss–Markov, ``ṁ_r = −m_r/τ + w``); 0 (default): a random walk.
    :param estimate_magnetometer_bias: add the magnetometer bias ``b_m`` [T] (body axes) to the
        state; the magnetometer then updates the filter with its reading in tesla, not its
        direction (module docstring, "Magnetometer calibration").
    :param initial_magnetometer_bias_sigma_t: 1σ of ``b_m`` per axis at initialisation [T].
    :param magnetometer_bias_noise_t_rt_s: random-walk density of ``b_m`` [T/√s].
    :param estimate_magnetometer_scale: add the magnetometer's scale, non-orthogonality and
        misalignment matrix ``D`` (9) to the state (reading ``(I + D) B_b + b_m``).
    :param initial_magnetometer_scale_sigma: 1σ of the symmetric part of ``D`` (scale factors on
        the diagonal; non-orthogonality off it, ``(D_ij + D_ji)/2`` having ``σ/√2``) at
        initialisation [-].
    :param initial_magnetometer_misalignment_sigma_rad: 1σ per axis of the antisymmetric part of
        ``D``, the mounting misalignment ``δ`` (``D_anti = −[δ×]``), at initialisation [rad]. It
        is observable only against the sun vector and the dynamics, not at all about a sun line
        that stays fixed in the body (a dawn–dusk orbit), so its prior is what bounds it there.
    :param magnetometer_scale_noise_rt_s: random-walk density of ``D`` [1/√s], shaped like its
        prior (the misalignment part scaled by the ratio of the two priors).
    :param field_error_sigma_t: steady-state 1σ per axis of the reference field's error ``e_f``
        estimated as a first-order Gauss–Markov state (body axes) in the field update [T]; 0
        (default) leaves it out (needs a magnetometer calibration state).
    :param field_error_time_constant_s: its correlation time [s].
    :param gate_nis: largest accepted normalised innovation squared of a 2-DOF vector
        update (default χ²₂ 99.9 %).
    :param gate_max_sigma_rad: the gate applies only while the largest prior attitude 1σ is at
        most this [rad]: with a larger prior (a coarse initialisation) the linearised NIS is not
        χ²-distributed and would reject the very observations that make the filter converge.
    :param relinearise_above_rad: corrections larger than this [rad] are iterated (iterated
        EKF): the first updates after a coarse initialisation.
    :param max_consecutive_rejections: :meth:`Mekf.needs_reinit` after this many gated updates
        in a row (a filter that rejects everything has lost the attitude).
    :param observation_bias_label: the vector sensor (update label) whose slowly varying error is
        estimated as a state, default the IPSS sun vector (module docstring, "Observation bias").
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
    residual_dipole_time_constant_s: float = 0.0
    estimate_magnetometer_bias: bool = False
    initial_magnetometer_bias_sigma_t: float = 5.0e-7
    magnetometer_bias_noise_t_rt_s: float = 1.0e-11
    estimate_magnetometer_scale: bool = False
    initial_magnetometer_scale_sigma: float = 0.02
    initial_magnetometer_misalignment_sigma_rad: float = 0.0087
    magnetometer_scale_noise_rt_s: float = 1.0e-8
    field_error_sigma_t: float = 0.0
    field_error_time_constant_s: float = 600.0
    gate_nis: float = DEFAULT_GATE_NIS
    gate_max_sigma_rad: float = math.radians(5.0)
    relinearise_above_rad: float = math.radians(1.0)
    max_consecutive_rejections: int = 30
    observation_bias_label: str = 'sun'
    observation_bias_sigma_rad: float = 0.0
    observation_bias_time_constant_s: float = 600.0
    max_step_s: float = 1.0
    max_outage_s: float = 3600.0
    max_attitude_sigma_rad: float = math.radians(20.0)
    mu_m3_s2: float = MU_EARTH_M3_S2

    def __post_init__(self) -> None:
        if not isinstance(self.inertia, SpacecraftInertia):
            raise ConfigError(
                'inertia', f'expected a SpacecraftInertia, got {type(self.inertia).__name__}'
            )
        positive = {
            'torque_noise_nm_rt_hz': self.torque_noise_nm_rt_hz,
            'gate_nis': self.gate_nis,
            'gate_max_sigma_rad': self.gate_max_sigma_rad,
            'relinearise_above_rad': self.relinearise_above_rad,
            'max_step_s': self.max_step_s,
            'max_outage_s': self.max_outage_s,
            'max_attitude_sigma_rad': self.max_attitude_sigma_rad,
            'mu_m3_s2': self.mu_m3_s2,
        }
        if self.estimate_disturbance_torque:
            positive['disturbance_noise_nm_rt_s'] = self.disturbance_noise_nm_rt_s
            positive['initial_disturbance_sigma_nm'] = self.initial_disturbance_sigma_nm
        object.__setattr__(self, 'estimate_residual_dipole', bool(self.estimate_residual_dipole))
        if self.estimate_residual_dipole:
            positive['residual_dipole_noise_am2_rt_s'] = self.residual_dipole_noise_am2_rt_s
            positive['initial_residual_dipole_sigma_am2'] = self.initial_residual_dipole_sigma_am2
        tau_m = float(self.residual_dipole_time_constant_s)
        if not (math.isfinite(tau_m) and tau_m >= 0.0):
            raise ConfigError(
                'residual_dipole_time_constant_s',
                f'must be finite and >= 0 (0: a random walk), got '
                f'{self.residual_dipole_time_constant_s!r}',
            )
        object.__setattr__(self, 'residual_dipole_time_constant_s', tau_m)
        for key in ('estimate_magnetometer_bias', 'estimate_magnetometer_scale'):
            object.__setattr__(self, key, bool(getattr(self, key)))
        if self.estimate_magnetometer_bias:
            positive['initial_magnetometer_bias_sigma_t'] = self.initial_magnetometer_bias_sigma_t
            positive['magnetometer_bias_noise_t_rt_s'] = self.magnetometer_bias_noise_t_rt_s
        if self.estimate_magnetometer_scale:
            positive['initial_magnetometer_scale_sigma'] = self.initial_magnetometer_scale_sigma
            positive['initial_magnetometer_misalignment_sigma_rad'] = (
                self.initial_magnetometer_misalignment_sigma_rad
            )
            positive['magnetometer_scale_noise_rt_s'] = self.magnetometer_scale_noise_rt_s
        fe = float(self.field_error_sigma_t)
        if not (math.isfinite(fe) and 0.0 <= fe < 1e-4):
            raise ConfigError(
                'field_error_sigma_t',
                f'must be finite, >= 0 and < 1e-4 T, got {self.field_error_sigma_t!r}',
            )
        if fe > 0.0 and not (self.estimate_magnetometer_bias or self.estimate_magnetometer_scale):
            raise ConfigError(
                'field_error_sigma_t',
                'the field error state needs estimate_magnetometer_bias or '
                'estimate_magnetometer_scale (the field update)',
            )
        object.__setattr__(self, 'field_error_sigma_t', fe)
        if fe > 0.0:
            positive['field_error_time_constant_s'] = self.field_error_time_constant_s
        bias_sigma = float(self.observation_bias_sigma_rad)
        if not (math.isfinite(bias_sigma) and 0.0 <= bias_sigma < 0.5):
            raise ConfigError(
                'observation_bias_sigma_rad',
                f'must be finite, >= 0 and < 0.5 rad, got {self.observation_bias_sigma_rad!r}',
            )
        object.__setattr__(self, 'observation_bias_sigma_rad', bias_sigma)
        if bias_sigma > 0.0:
            positive['observation_bias_time_constant_s'] = self.observation_bias_time_constant_s
        for key, value in positive.items():
            v = float(value)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(key, f'must be finite and > 0, got {value!r}')
            object.__setattr__(self, key, v)
        object.__setattr__(
            self, 'estimate_disturbance_torque', bool(self.estimate_disturbance_torque)
        )
        if (
            isinstance(self.max_consecutive_rejections, bool)
            or not isinstance(self.max_consecutive_rejections, (int, np.integer))
            or self.max_consecutive_rejections < 1
        ):
            raise ConfigError(
                'max_consecutive_rejections',
                f'must be an integer >= 1, got {self.max_consecutive_rejections!r}',
            )
        object.__setattr__(
            self, 'max_consecutive_rejections', int(self.max_consecutive_rejections)
        )

    @property
    def estimate_observation_bias(self) -> bool:
        """Whether the observation bias of ``observation_bias_label`` is a state."""
        return self.observation_bias_sigma_rad > 0.0

    @property
    def field_update(self) -> bool:
        """
        Whether the magnetometer updates with its reading in tesla.

        (a calibration state is estimated).
        """
        return self.estimate_magnetometer_bias or self.estimate_magnetometer_scale

    @property
    def gate_nis_field(self) -> float:
        """
        Return the gate of the 3-DOF field update.

        The χ²(3) quantile at the probability ``gate_nis`` has for χ²(2) (``1 − exp(−gate/2)``).
        """
        return gate_for_dof(self.gate_nis, 3)

    @property
    def decay_rates(self) -> FloatArray:
        """
        ``1/τ`` per optional block.

        (:data:`~ipss_ros.core.attitude.mekf_kernel.OPTIONAL_BLOCKS` order; 0 for a random walk or
        a block not estimated): the kernel's ``inv_tau``.
        """
        rates = np.zeros(len(kern.OPTIONAL_BLOCKS))
        if self.estimate_residual_dipole and self.residual_dipole_time_constant_s > 0.0:
            rates[1] = 1.0 / self.residual_dipole_time_constant_s
        if self.estimate_observation_bias:
            rates[2] = 1.0 / self.observation_bias_time_constant_s
        if self.estimate_field_error:
            rates[3] = 1.0 / self.field_error_time_constant_s
        return rates

    @property
    def estimate_field_error(self) -> bool:
        """Whether the reference field's error is a (Gauss–Markov) state."""
        return self.field_error_sigma_t > 0.0

    @property
    def n_error(self) -> int:
        """
        Dimension of the error state.

        6, plus 3 for each of the disturbance torque, the residual dipole, the observation bias,
        the field error and the magnetometer bias, and 9 for the magnetometer scale matrix, where
        estimated.
        """
        return (
            6
            + 3
            * (
                self.estimate_disturbance_torque
                + self.estimate_residual_dipole
                + self.estimate_observation_bias
                + self.estimate_field_error
                + self.estimate_magnetometer_bias
            )
            + 9 * self.estimate_magnetometer_scale
        )

    @property
    def state_columns(self) -> NDArray[np.int64]:
        """
        First error-state column of ``δτ_d``, ``δm_r``, ``δβ``, ``δe_f``, ``δb_m`` and ``δD``.

        (−1 where not estimated): the layout argument of the compiled steps
        (:func:`~ipss_ros.core.attitude.mekf_kernel.error_columns`, where the layout is defined).
        """
        return kern.error_columns(
            self.estimate_disturbance_torque,
            self.estimate_residual_dipole,
            self.estimate_observation_bias,
            self.estimate_field_error,
            self.estimate_magnetometer_bias,
            self.estimate_magnetometer_scale,
        )

    def _block(self, i: int) -> slice:
        start = int(self.state_columns[i])
        return slice(start, start + kern.BLOCK_SIZES[i]) if start >= 0 else slice(0, 0)

    def magnetometer_scale_shape(self) -> FloatArray:
        """
        Return the 9×9 covariance shape of ``vec(D)``.

        ``σ_s² Π_sym + 2 σ_δ² Π_anti`` (the projectors on symmetric and antisymmetric matrices;
        ``δ_z = (D_10 − D_01)/2`` then has variance ``σ_δ²``).
        """
        swap = np.zeros((9, 9))
        for i in range(3):
            for j in range(3):
                swap[3 * i + j, 3 * j + i] = 1.0
        sym, anti = 0.5 * (np.eye(9) + swap), 0.5 * (np.eye(9) - swap)
        return (
            self.initial_magnetometer_scale_sigma**2 * sym
            + 2.0 * self.initial_magnetometer_misalignment_sigma_rad**2 * anti
        )

    @property
    def magnetometer_bias_slice(self) -> slice:
        """Position of ``δb_m`` in the error state (empty when not estimated)."""
        return self._block(4)

    @property
    def magnetometer_scale_slice(self) -> slice:
        """Position of ``δD`` (row-major) in the error state (empty when not estimated)."""
        return self._block(5)

    @property
    def field_error_slice(self) -> slice:
        """Position of ``δe_f`` in the error state (empty when not estimated)."""
        return self._block(3)

    @property
    def calibration_slice(self) -> slice:
        """
        Return the magnetometer calibration blocks together.

        (``δb_m`` then ``δD``; empty when neither is estimated).
        """
        b, d = self.magnetometer_bias_slice, self.magnetometer_scale_slice
        parts = [x for x in (b, d) if x.stop > x.start]
        return (
            slice(parts[0].start, parts[-1].stop) if parts else slice(self.n_error, self.n_error)
        )

    @property
    def disturbance_slice(self) -> slice:
        """Position of ``δτ_d`` in the error state (empty when not estimated)."""
        return self._block(0) if self.estimate_disturbance_torque else slice(6, 6)

    @property
    def dipole_slice(self) -> slice:
        """Position of ``δm_r`` in the error state (empty when not estimated)."""
        return (
            self._block(1)
            if self.estimate_residual_dipole
            else slice(self.disturbance_slice.stop, self.disturbance_slice.stop)
        )

    @property
    def bias_slice(self) -> slice:
        """
        Position of the observation bias ``δβ`` in the error state.

        (empty when not estimated).
        """
        return (
            self._block(2)
            if self.estimate_observation_bias
            else slice(self.dipole_slice.stop, self.dipole_slice.stop)
        )


@dataclass(frozen=True, eq=False)
class FilterState:
    """
    Filter output at one stamp (arrays read-only).

    :param t_ns: stamp [ns].
    :param q_ib: body w.r.t. inertial, ``[x, y, z, w]``, unit, ``w ≥ 0``.
    :param omega_b_rad_s: body rate w.r.t. the inertial frame, body axes [rad/s].
    :param cov: ``n × n`` covariance of ``[δθ_b [rad], δω [rad/s], (δτ [N·m]), (δm_r [A·m²]), (δβ
        [rad]), (δe_f [T]), (δb_m [T]), (δD [-], 9)]``.
    :param disturbance_b_nm: estimated body disturbance torque [N·m]; ``None`` when not estimated.
    :param observation_bias_b: estimated bias of the biased vector sensor (body frame, the
        additive error of its unit vector [rad]); ``None`` when not estimated.
    :param residual_dipole_b_am2: estimated residual magnetic dipole [A·m²] (body frame);
        ``None`` when not estimated.
    :param magnetometer_bias_t: estimated magnetometer bias [T] (body axes); ``None`` when not
        estimated.
    :param magnetometer_scale: estimated magnetometer matrix ``D`` (3×3, reading ``(I + D) B_b +
        b_m``); ``None`` when not estimated.
    """

    t_ns: int
    q_ib: FloatArray
    omega_b_rad_s: FloatArray
    cov: FloatArray
    disturbance_b_nm: FloatArray | None
    observation_bias_b: FloatArray | None = None
    residual_dipole_b_am2: FloatArray | None = None
    magnetometer_bias_t: FloatArray | None = None
    magnetometer_scale: FloatArray | None = None

    def attitude_cov_rad2(self) -> FloatArray:
        """
        3×3 covariance of the body-frame attitude error ``δθ_b`` [rad²].

        (the QUEST convention).
        """
        return self.cov[:3, :3].copy()

    def attitude_cov_i_rad2(self) -> FloatArray:
        """
        Return the attitude covariance about inertial axes, ``R(q_ib) P_θθ R(q_ib)ᵀ`` [rad²].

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
    """
    Outcome of one vector update.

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
    """
    Counters since the last :meth:`Mekf.initialise`.

    :param accepted: accepted updates per label.
    :param rejected: gated updates per label.
    :param predictions: calls of :meth:`Mekf.predict` that advanced the time.
    :param last_update_ns: stamp of the last accepted update (the initialisation counts), or
        ``None``.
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
        raise InputError('invalid_vector', f'{name}: expected shape (3,), got {a.shape}')
    norm = float(np.sqrt(a @ a)) if np.all(np.isfinite(a)) else math.nan
    if not (math.isfinite(norm) and norm > 1e-12):
        raise InputError(
            'invalid_vector', f'{name}: expected a finite non-zero 3-vector, got {a.tolist()}'
        )
    return a / norm


def _finite3(name: str, reason: str, v: ArrayLike) -> FloatArray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(
            reason, f'{name}: expected a finite 3-vector, got {np.asarray(v).tolist()}'
        )
    return a


def _spd(name: str, m: ArrayLike, size: int) -> FloatArray:
    a = np.asarray(m, dtype=float)
    if a.shape != (size, size) or not np.all(np.isfinite(a)):
        raise InputError(
            'invalid_covariance',
            f'{name}: expected a finite {size}x{size} matrix, got shape {a.shape}',
        )
    if not np.allclose(a, a.T, rtol=1e-9, atol=1e-15 * max(1.0, float(np.max(np.abs(a))))):
        raise InputError('invalid_covariance', f'{name}: not symmetric')
    a = 0.5 * (a + a.T)
    if np.linalg.eigvalsh(a)[0] <= 0.0:
        raise InputError('invalid_covariance', f'{name}: not positive definite')
    return a


@dataclass(frozen=True, eq=False)
class EpochTable:
    """
    The inputs of :meth:`Mekf.run_epochs` for a run of epochs, as the compiled loop takes them.

    (contiguous arrays; built by :func:`ipss_ros.core.attitude.pipeline.epoch_table`).

    Per epoch (``n``): ``stamp_ns``; ``start_ns``, the filter time it follows on (the start of its
    first prediction piece); ``regular`` (False: the caller handles the epoch itself);
    ``has_mag``, ``mag_b`` (unit, body), ``mag_ref_i`` (unit, IGRF), ``mag_sigma_rad``; for the
    field update (``MekfConfig.field_update``) ``mag_t`` (the reading [T], body), ``mag_ref_t``
    (IGRF [T], inertial) and ``mag_sigma_t`` (1σ per axis [T]);
    ``has_sun``, ``sun_b`` (unit, body), ``sun_ref_i``, ``sun_sigma_rad``; ``first_piece``,
    ``stop_piece``: its prediction pieces.
    Per piece: ``span_ns``, ``stale`` (the command had timed out), ``known`` (a command is known:
    ``dipole_b_am2``), ``need_field`` and ``field_i_t`` [T] (the field held over the piece),
    ``sub_first``, ``n_sub``: its RK4 substeps.
    Per substep: ``sub_dt_s``, ``sub_r_i_m`` (mid-substep position) and ``sub_has_r``.
    """

    stamp_ns: NDArray[np.int64]
    start_ns: NDArray[np.int64]
    regular: NDArray[np.bool_]
    has_mag: NDArray[np.bool_]
    mag_b: FloatArray
    mag_ref_i: FloatArray
    mag_sigma_rad: FloatArray
    mag_t: FloatArray
    mag_ref_t: FloatArray
    mag_sigma_t: FloatArray
    has_sun: NDArray[np.bool_]
    sun_b: FloatArray
    sun_ref_i: FloatArray
    sun_sigma_rad: FloatArray
    first_piece: NDArray[np.int64]
    stop_piece: NDArray[np.int64]
    span_ns: NDArray[np.int64]
    stale: NDArray[np.bool_]
    known: NDArray[np.bool_]
    dipole_b_am2: FloatArray
    need_field: NDArray[np.bool_]
    field_i_t: FloatArray
    sub_first: NDArray[np.int64]
    n_sub: NDArray[np.int64]
    sub_dt_s: FloatArray
    sub_r_i_m: FloatArray
    sub_has_r: NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class EpochOutputs:
    """
    The output rows :meth:`Mekf.run_epochs` fills (one per table epoch; ``emitted``: filled).

    ``q_ib`` (n, 4), ``omega_b_rad_s`` (n, 3), ``cov_att_b_rad2`` (n, 3, 3: ``P_θθ``, body axes),
    ``cov_rate_rad2_s2`` (n, 3, 3), ``updated`` (n: bits ``mekf_kernel.UPDATED_MAG |
    UPDATED_SUN``).
    """

    q_ib: FloatArray
    omega_b_rad_s: FloatArray
    cov_att_b_rad2: FloatArray
    cov_rate_rad2_s2: FloatArray
    updated: NDArray[np.int64]
    emitted: NDArray[np.bool_]

    @classmethod
    def empty(cls, n: int) -> EpochOutputs:
        """Rows for ``n`` epochs, none emitted."""
        return cls(
            np.zeros((n, 4)),
            np.zeros((n, 3)),
            np.zeros((n, 3, 3)),
            np.zeros((n, 3, 3)),
            np.zeros(n, dtype=np.int64),
            np.zeros(n, dtype=bool),
        )


def _layout_args(cfg: MekfConfig) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.int64]]:
    """Return the kernel's inertia, inverse inertia, wheel momentum and error-state columns."""
    inertia = cfg.inertia
    return (
        np.ascontiguousarray(inertia.inertia_b_kg_m2, dtype=float),
        np.ascontiguousarray(inertia.inverse_b, dtype=float),
        np.ascontiguousarray(inertia.wheel_momentum_b_nms, dtype=float),
        cfg.state_columns,
    )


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
    residual_dipole_time_constant_s: float = 0.0,
    estimate_magnetometer_bias: bool = False,
    estimate_magnetometer_scale: bool = False,
    field_error_time_constant_s: float | None = None,
) -> FloatArray:
    """
    Continuous-time Jacobian ``F`` of the error state ``[δθ_b, δω, (δτ), (δm_r), (δβ)]``.

    (module docstring), as the prediction uses it
    (:func:`~ipss_ros.core.attitude.mekf_kernel.jacobian`).

    The ``[δθ, δω]`` block is the linearised Euler and kinematic equations
    (:func:`~ipss_ros.core.world.dynamics.attitude_error_jacobian`); ``I⁻¹ ∂τ/∂δθ`` adds the
    attitude dependence of the external torque, ``∂τ_gg/∂δθ = 3μ/r³ ([u×] I − [(I u)×]) [u×]``
    (``u = dcm_bi r̂``) and ``∂(m × B_b)/∂δθ = [m×][B_b×]``; the disturbance column is ``I⁻¹``.

    :param q_ib: attitude estimate.
    :param omega_b_rad_s: rate estimate [rad/s].
    :param inertia: the filter's mass properties.
    :param estimate_disturbance_torque: with the disturbance state (9×9 …), else without (6×6 …).
    :param r_i_m: position [m] (inertial) for the gravity-gradient term, or ``None``.
    :param dipole_b_am2: magnetorquer dipole [A·m²] (body), with ``mag_i_t`` [T] (inertial).
    :param mu_m3_s2: gravitational parameter [m³/s²].
    :param estimate_residual_dipole: with the residual dipole in the state: its columns
        ``I⁻¹ ∂(m × B_b)/∂m = −I⁻¹ [B_b×]`` (needs ``mag_i_t``; ``dipole_b_am2`` is then the
        total dipole, command plus the estimated residual).
    :param observation_bias_time_constant_s: with the observation bias in the state, its
        Gauss–Markov time constant [s] (block ``−I/τ_β``); ``None`` without it.
    :param residual_dipole_time_constant_s: Gauss–Markov time constant of the residual dipole
        (block ``−I/τ_m``) [s]; 0: a random walk.
    :param estimate_magnetometer_bias: with the magnetometer bias (3 zero columns and rows).
    :param estimate_magnetometer_scale: with the magnetometer scale matrix (9 zero columns and
        rows).
    :param field_error_time_constant_s: with the field-error state, its time constant [s] (block
        ``−I/τ_f``); ``None`` without it.
    :returns: ``F`` (n × n, n = 6 … 27).
    :raises InputError: ``invalid_field`` for the residual dipole without ``mag_i_t``.
    """
    if estimate_residual_dipole and mag_i_t is None:
        raise InputError('invalid_field', 'the residual dipole torque needs mag_i_t')
    biased = observation_bias_time_constant_s is not None
    fe = field_error_time_constant_s is not None
    n = (
        6
        + 3
        * (
            bool(estimate_disturbance_torque)
            + bool(estimate_residual_dipole)
            + biased
            + fe
            + bool(estimate_magnetometer_bias)
        )
        + 9 * bool(estimate_magnetometer_scale)
    )
    cols = kern.error_columns(
        bool(estimate_disturbance_torque),
        bool(estimate_residual_dipole),
        biased,
        fe,
        bool(estimate_magnetometer_bias),
        bool(estimate_magnetometer_scale),
    )
    inv_tau = np.zeros(len(kern.OPTIONAL_BLOCKS))
    if fe:
        inv_tau[3] = 1.0 / float(field_error_time_constant_s)
    if biased:
        inv_tau[2] = 1.0 / float(observation_bias_time_constant_s)
    if estimate_residual_dipole and residual_dipole_time_constant_s > 0.0:
        inv_tau[1] = 1.0 / float(residual_dipole_time_constant_s)
    q = np.ascontiguousarray(q_ib, dtype=float)
    w = np.ascontiguousarray(omega_b_rad_s, dtype=float)
    rh = np.zeros(3)
    gg = 0.0
    if r_i_m is not None:
        r = np.asarray(r_i_m, dtype=float)
        radius = float(np.sqrt(r @ r))
        rh = r / radius
        gg = 3.0 * mu_m3_s2 / radius**3
    field = np.zeros(3) if mag_i_t is None else np.ascontiguousarray(mag_i_t, dtype=float)
    dip = np.zeros(3) if dipole_b_am2 is None else np.ascontiguousarray(dipole_b_am2, dtype=float)
    f = np.empty((n, n))
    kern.jacobian(
        q,
        w,
        np.ascontiguousarray(inertia.inertia_b_kg_m2, dtype=float),
        np.ascontiguousarray(inertia.inverse_b, dtype=float),
        np.ascontiguousarray(inertia.wheel_momentum_b_nms, dtype=float),
        gg,
        rh,
        r_i_m is not None,
        dip,
        field,
        mag_i_t is not None,
        dipole_b_am2 is not None and mag_i_t is not None,
        cols,
        inv_tau,
        f,
    )
    return f


def discretise(
    f: ArrayLike, qc: ArrayLike, *, dt_s: float, dense_cols: int | None = None
) -> tuple[FloatArray, FloatArray]:
    """
    Return the transition matrix and discrete process noise of ``ẋ = F x + w``.

    With ``E[w wᵀ] = Q_c δ(t)``, as the prediction forms them
    (:func:`~ipss_ros.core.attitude.mekf_kernel.discretise`).

    :param f: ``n × n`` error-state Jacobian of this filter's structure
        (:func:`error_state_jacobian`: rows 0–5 with entries in the first ``dense_cols`` columns
        only, the rows from 6 on zero but for their diagonal).
    :param qc: ``n × n`` continuous process-noise density.
    :param dt_s: interval [s] (> 0).
    :param dense_cols: columns rows 0–5 may couple to (default all).
    :returns: ``(Φ, Q_d)``.
    :raises FilterDiverged: when a series does not settle (a non-finite or unphysical ``F dt``).
    """
    fm = np.ascontiguousarray(f, dtype=float)
    n = fm.shape[0]
    dense = n if dense_cols is None else int(dense_cols)
    rest = fm[6:].copy()
    rest[:, 6:] -= np.diag(np.diag(fm[6:, 6:]))
    if np.any(rest != 0.0) or np.any(fm[:6, dense:] != 0.0):
        raise ValueError(
            "F has entries outside the structure of the filter's error-state Jacobian"
        )
    phi, qd = np.empty((n, n)), np.empty((n, n))
    if not kern.discretise(fm, np.ascontiguousarray(qc, dtype=float), float(dt_s), dense, phi, qd):
        raise FilterDiverged(
            'predict', 'the transition series does not settle (non-finite or unphysical F dt)'
        )
    return phi, qd


def vector_measurement_jacobian(
    q_ib: ArrayLike, r_ref_i: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """
    Predicted observation ``h = dcm_bi(q̂) r`` and its attitude sensitivity ``∂h/∂δθ = [h×]``.

    (:func:`~ipss_ros.core.attitude.mekf_kernel.measurement_prediction`).

    :param q_ib: attitude estimate.
    :param r_ref_i: unit reference direction, inertial frame.
    :returns: ``(h_b (3,), H_θ (3×3))``.
    """
    h, h_theta = np.empty(3), np.empty((3, 3))
    kern.measurement_prediction(
        np.ascontiguousarray(q_ib, dtype=float),
        np.ascontiguousarray(r_ref_i, dtype=float),
        h,
        h_theta,
    )
    return h, h_theta


def reset_jacobian(dtheta_rad: ArrayLike) -> FloatArray:
    """
    ``∂δθ⁺/∂δθ = I − ½[δθ̂×]`` of the reset ``q̂ ← q̂ ⊗ δq(δθ̂)``.

    (Markley 2003; :func:`~ipss_ros.core.attitude.mekf_kernel.reset_jacobian`).

    After the reset the error is ``δq(δθ⁺) = δq(δθ̂)⁻¹ ⊗ δq(δθ)``; by the Baker–Campbell–Hausdorff
    formula ``δθ⁺ ≈ δθ − δθ̂ − ½ δθ̂ × δθ``, whose derivative at ``δθ = δθ̂`` is this matrix.
    """
    g = np.empty((3, 3))
    kern.reset_jacobian(np.ascontiguousarray(dtheta_rad, dtype=float), g)
    return g


def substep_bounds(
    t0_ns: int | NDArray[np.int64], t1_ns: int | NDArray[np.int64], max_step_s: float
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """
    Return the substeps of predictions ``t0 → t1`` (one or many).

    At most ``max_step_s`` each, the span split in integer nanoseconds (``t0 + span·k // n``).

    :returns: ``(n_sub per prediction, index of each substep's prediction, substep start, substep
        end)`` [ns].
    """
    a = np.atleast_1d(np.asarray(t0_ns, dtype=np.int64))
    b = np.atleast_1d(np.asarray(t1_ns, dtype=np.int64))
    span = b - a
    n_sub = np.maximum(1, np.ceil(span * 1e-9 / max_step_s - 1e-9)).astype(np.int64)
    piece = np.repeat(np.arange(a.size), n_sub)
    first = np.cumsum(n_sub) - n_sub
    kk = np.arange(piece.size) - first[piece] + 1
    t_next = a[piece] + (span[piece] * kk) // n_sub[piece]
    t_prev = a[piece] + (span[piece] * (kk - 1)) // n_sub[piece]
    return n_sub, piece, t_prev, t_next


class Mekf:
    """
    Gyro-free MEKF: attitude and body rate (and the optional states) from vector observations.

    Usage: :meth:`initialise` (e.g. from :func:`~ipss_ros.core.attitude.quest.quest`), then for
    each measurement stamp :meth:`predict` to the stamp and one :meth:`update_vector` per vector
    (the IPSS sun vector with the driver's 1σ, the magnetometer direction with ``σ_B / |B|`` from
    :func:`~ipss_ros.core.attitude.quest.mag_sigma_rad`); or :meth:`run_epochs` over a table of
    epochs (the pipeline's step). :attr:`state` is the output. The steps are compiled
    (:mod:`~ipss_ros.core.attitude.mekf_kernel`); this class checks the inputs, holds the state in
    the kernel's arrays and turns the kernel's status codes into exceptions. See the module
    docstring for the equations.

    :param config: the filter's tuning and inertia.
    """

    def __init__(self, config: MekfConfig) -> None:
        if not isinstance(config, MekfConfig):
            raise ConfigError('config', f'expected a MekfConfig, got {type(config).__name__}')
        self._cfg = config
        self._n = config.n_error
        self._x = np.zeros(kern.STATE_SIZE)
        self._x[kern.Q + 3] = 1.0
        self._p = np.eye(self._n)
        self._ist = np.zeros(kern.INT_STATE, dtype=np.int64)
        self._ist[[kern.LAST_MAG, kern.LAST_SUN]] = -1
        self._cnt = np.zeros(kern.COUNTERS, dtype=np.int64)
        self._accepted: dict[str, int] = {}
        self._rejected: dict[str, int] = {}
        self._inertia, self._inv, self._hw, self._cols = _layout_args(config)
        # continuous process noise Q_c = G diag(q_τ² I, q_d² I, …) Gᵀ in error-state coordinates
        i_inv = config.inertia.inverse_b
        qc = np.zeros((self._n, self._n))
        qc[3:6, 3:6] = config.torque_noise_nm_rt_hz**2 * (i_inv @ i_inv.T)
        if config.estimate_disturbance_torque:
            qc[config.disturbance_slice, config.disturbance_slice] = (
                config.disturbance_noise_nm_rt_s**2 * np.eye(3)
            )
        if config.estimate_residual_dipole:
            qc[config.dipole_slice, config.dipole_slice] = (
                config.residual_dipole_noise_am2_rt_s**2 * np.eye(3)
            )
        if config.estimate_observation_bias:
            qc[config.bias_slice, config.bias_slice] = (
                2.0
                * config.observation_bias_sigma_rad**2
                / config.observation_bias_time_constant_s
                * np.eye(3)
            )
        if config.estimate_field_error:
            s = config.field_error_slice
            qc[s, s] = (
                2.0
                * config.field_error_sigma_t**2
                / config.field_error_time_constant_s
                * np.eye(3)
            )
        if config.estimate_magnetometer_bias:
            s = config.magnetometer_bias_slice
            qc[s, s] = config.magnetometer_bias_noise_t_rt_s**2 * np.eye(3)
        if config.estimate_magnetometer_scale:
            s = config.magnetometer_scale_slice
            qc[s, s] = (
                config.magnetometer_scale_noise_rt_s**2
                / config.initial_magnetometer_scale_sigma**2
                * config.magnetometer_scale_shape()
            )
        self._qc = qc
        self._inv_tau = config.decay_rates
        self._gate_field = config.gate_nis_field
        self._calibrated = False  # initialise has run: the calibration blocks hold an estimate
        self._qc_override: dict[float, FloatArray] = {}

    # ------------------------------------------------------------------ state access

    @property
    def config(self) -> MekfConfig:
        """Return the filter's configuration."""
        return self._cfg

    @property
    def initialised(self) -> bool:
        """Whether :meth:`initialise` has been called (and no step has diverged since)."""
        return bool(self._ist[kern.LIVE])

    @property
    def t_ns(self) -> int | None:
        """Return the current filter time [ns] (``None`` before initialisation)."""
        return int(self._ist[kern.T0]) if self._ist[kern.LIVE] else None

    @property
    def state(self) -> FilterState:
        """
        Return the current estimate.

        (copies; raises ``InputError('not_initialised')`` before :meth:`initialise`).
        """
        t = self._require_init()
        x = self._x
        cfg = self._cfg
        q = quat_normalize(x[kern.Q: kern.Q + 4])
        w = x[kern.W: kern.W + 3].copy()
        p = self._p.copy()
        tau = x[kern.TAU: kern.TAU + 3].copy() if cfg.estimate_disturbance_torque else None
        beta = x[kern.BETA: kern.BETA + 3].copy() if cfg.estimate_observation_bias else None
        m_r = x[kern.M: kern.M + 3].copy() if cfg.estimate_residual_dipole else None
        b_m = (
            x[kern.MAG_BIAS: kern.MAG_BIAS + 3].copy() if cfg.estimate_magnetometer_bias else None
        )
        d_m = (
            x[kern.MAG_SCALE: kern.MAG_SCALE + 9].reshape(3, 3).copy()
            if cfg.estimate_magnetometer_scale
            else None
        )
        for a in (q, w, p, tau, beta, m_r, b_m, d_m):
            if a is not None:
                a.setflags(write=False)
        return FilterState(
            t_ns=t,
            q_ib=q,
            omega_b_rad_s=w,
            cov=p,
            disturbance_b_nm=tau,
            observation_bias_b=beta,
            residual_dipole_b_am2=m_r,
            magnetometer_bias_t=b_m,
            magnetometer_scale=d_m,
        )

    def calibration(self) -> tuple[FloatArray, FloatArray] | None:
        """
        Return the magnetometer calibration.

        (``b_m`` [T] then ``D`` row-major, as estimated) and its covariance, for :meth:`initialise`
        of a re-initialised filter; ``None`` when not estimated or never initialised (after a
        divergence: the last committed estimate).
        """
        cfg = self._cfg
        if not (cfg.field_update and self._calibrated):
            return None
        values = []
        if cfg.estimate_magnetometer_bias:
            values.append(self._x[kern.MAG_BIAS: kern.MAG_BIAS + 3])
        if cfg.estimate_magnetometer_scale:
            values.append(self._x[kern.MAG_SCALE: kern.MAG_SCALE + 9])
        s = cfg.calibration_slice
        return np.concatenate(values), self._p[s, s].copy()

    @property
    def stats(self) -> FilterStats:
        """Update counters (accepted / gated per label) and the last update stamp."""
        return FilterStats(
            accepted=MappingProxyType(dict(self._accepted)),
            rejected=MappingProxyType(dict(self._rejected)),
            predictions=int(self._cnt[kern.PREDICTIONS]),
            last_update_ns=int(self._ist[kern.LAST_UPDATE]) if self._ist[kern.LIVE] else None,
            consecutive_rejections=int(self._cnt[kern.CONSECUTIVE]),
        )

    @property
    def process_noise_density(self) -> FloatArray:
        """
        ``Q_c`` (n×n).

        ``q_τ² I⁻¹ I⁻ᵀ`` on the rate block, ``q_d² I`` on the disturbance block, ….
        """
        return self._qc.copy()

    def _process_noise(self, disturbance_noise_nm_rt_s: float | None) -> FloatArray:
        """Return ``Q_c`` with the disturbance random walk ``disturbance_noise_nm_rt_s`` in it."""
        if disturbance_noise_nm_rt_s is None or not self._cfg.estimate_disturbance_torque:
            return self._qc
        dn = float(disturbance_noise_nm_rt_s)
        qc = self._qc_override.get(dn)
        if qc is None:
            if not (math.isfinite(dn) and dn > 0.0):
                raise InputError(
                    'invalid_noise',
                    'disturbance_noise_nm_rt_s must be finite and > 0, got '
                    f'{disturbance_noise_nm_rt_s!r}',
                )
            qc = self._qc.copy()
            s = self._cfg.disturbance_slice
            qc[s, s] = dn**2 * np.eye(3)
            self._qc_override[dn] = qc
        return qc

    def covariances(self) -> tuple[FloatArray, FloatArray]:
        """Return ``(P_θθ [rad²] body frame, P_ωω [rad²/s²] body axes)``, the covariance blocks."""
        self._require_init()
        return self._p[:3, :3].copy(), self._p[3:6, 3:6].copy()

    def to_arrays(self) -> tuple[FloatArray, FloatArray]:
        """
        Copy of the state as the kernel holds it.

        ``x`` (:data:`~ipss_ros.core.attitude.mekf_kernel.STATE_SIZE`: ``q_ib``, ``ω``, ``τ_d``,
        ``m_r``, ``β``; zeros where not estimated) and ``P``.
        """
        self._require_init()
        return self._x.copy(), self._p.copy()

    def _require_init(self) -> int:
        if not self._ist[kern.LIVE]:
            raise InputError('not_initialised', 'call Mekf.initialise first')
        return int(self._ist[kern.T0])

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
        calibration: tuple[ArrayLike, ArrayLike] | None = None,
    ) -> FilterState:
        """
        (Re-)start the filter, e.g. from a QUEST solution and its Shuster covariance.

        :param t_ns: stamp of the initial state [ns].
        :param q_ib: initial attitude (normalised here).
        :param p_theta_rad2: 3×3 covariance of the body-frame attitude error [rad²]
            (:attr:`~ipss_ros.core.attitude.quest.AttitudeSolution.cov_rad2`).
        :param omega_b_rad_s: initial body rate [rad/s] (e.g. the orbit rate ``(0, −n, 0)`` of the
            Earth-pointing attitude, or zero).
        :param p_omega_rad2_s2: 3×3 covariance of the rate [rad²/s²].
        :param disturbance_b_nm: initial disturbance torque [N·m] (default zero; ignored when not
            estimated).
        :param p_disturbance_nm2: its 3×3 covariance [N²·m²] (default
            ``initial_disturbance_sigma_nm² I``).
        :param calibration: the magnetometer calibration and its covariance as :meth:`calibration`
            gives them (a re-initialisation keeps what the filter had learnt); default zero with
            ``initial_magnetometer_bias_sigma_t² I`` and ``initial_magnetometer_scale_sigma² I``.

        The observation bias (when estimated) starts at zero with its steady-state covariance
        ``observation_bias_sigma_rad² I``, the residual dipole at zero with
        ``initial_residual_dipole_sigma_am2² I``.
        :returns: the initial :class:`FilterState`.
        :raises InputError: ``invalid_stamp``, ``invalid_quaternion``, ``invalid_rate``,
            ``invalid_torque``, ``invalid_calibration`` or ``invalid_covariance``; the previous
            state is kept.
        """
        t = self._check_stamp(t_ns)
        q = np.asarray(q_ib, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or not float(np.sqrt(q @ q)) > 1e-9:
            raise InputError(
                'invalid_quaternion',
                f'q_ib: expected a finite non-zero 4-vector, got {np.asarray(q_ib).tolist()}',
            )
        w = _finite3('omega_b_rad_s', 'invalid_rate', omega_b_rad_s)
        cfg = self._cfg
        p = np.zeros((self._n, self._n))
        p[:3, :3] = _spd('p_theta_rad2', p_theta_rad2, 3)
        p[3:6, 3:6] = _spd('p_omega_rad2_s2', p_omega_rad2_s2, 3)
        tau = np.zeros(3)
        if cfg.estimate_disturbance_torque:
            d = cfg.disturbance_slice
            if disturbance_b_nm is not None:
                tau = _finite3('disturbance_b_nm', 'invalid_torque', disturbance_b_nm)
            if p_disturbance_nm2 is None:
                p[d, d] = cfg.initial_disturbance_sigma_nm**2 * np.eye(3)
            else:
                p[d, d] = _spd('p_disturbance_nm2', p_disturbance_nm2, 3)
        if cfg.estimate_residual_dipole:
            p[cfg.dipole_slice, cfg.dipole_slice] = (
                cfg.initial_residual_dipole_sigma_am2**2 * np.eye(3)
            )
        if cfg.estimate_observation_bias:
            p[cfg.bias_slice, cfg.bias_slice] = cfg.observation_bias_sigma_rad**2 * np.eye(3)
        if cfg.estimate_field_error:
            p[cfg.field_error_slice, cfg.field_error_slice] = (
                cfg.field_error_sigma_t**2 * np.eye(3)
            )
        x = np.zeros(kern.STATE_SIZE)
        cs = cfg.calibration_slice
        if calibration is None:
            if cfg.estimate_magnetometer_bias:
                p[cfg.magnetometer_bias_slice, cfg.magnetometer_bias_slice] = (
                    cfg.initial_magnetometer_bias_sigma_t**2 * np.eye(3)
                )
            if cfg.estimate_magnetometer_scale:
                p[cfg.magnetometer_scale_slice, cfg.magnetometer_scale_slice] = (
                    cfg.magnetometer_scale_shape()
                )
        elif cs.stop > cs.start:
            size = cs.stop - cs.start
            values = np.asarray(calibration[0], dtype=float)
            if values.shape != (size,) or not np.all(np.isfinite(values)):
                raise InputError(
                    'invalid_calibration',
                    f'calibration: expected {size} finite values, got shape {values.shape}',
                )
            p[cs, cs] = _spd('calibration covariance', calibration[1], size)
            at = 0
            if cfg.estimate_magnetometer_bias:
                x[kern.MAG_BIAS: kern.MAG_BIAS + 3] = values[:3]
                at = 3
            if cfg.estimate_magnetometer_scale:
                x[kern.MAG_SCALE: kern.MAG_SCALE + 9] = values[at: at + 9]
        x[kern.Q: kern.Q + 4] = quat_normalize(q)
        x[kern.W: kern.W + 3] = w
        x[kern.TAU: kern.TAU + 3] = tau
        self._x = x
        self._p = p
        self._ist[:] = (t, t, 1, -1, -1)
        self._calibrated = True
        self._cnt[:] = 0
        self._accepted = {}
        self._rejected = {}
        return self.state

    def needs_reinit(self, t_ns: int) -> bool:
        """
        Re-initialisation policy (:func:`~ipss_ros.core.attitude.mekf_kernel.reinit_due`).

        True before :meth:`initialise`, after more than ``max_outage_s`` without an accepted
        update, after ``max_consecutive_rejections`` gated updates in a row, or when the largest
        attitude 1σ exceeds ``max_attitude_sigma_rad``.

        :param t_ns: the current time [ns] (e.g. the stamp of a new measurement).
        """
        cfg = self._cfg
        return bool(
            kern.reinit_due(
                int(t_ns),
                self._ist,
                self._cnt,
                self._p,
                cfg.max_outage_s,
                cfg.max_consecutive_rejections,
                cfg.max_attitude_sigma_rad,
            )
        )

    @staticmethod
    def _check_stamp(t_ns: int) -> int:
        if isinstance(t_ns, bool) or not isinstance(t_ns, (int, np.integer)):
            raise InputError(
                'invalid_stamp', f't_ns must be an integer number of nanoseconds, got {t_ns!r}'
            )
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
        """
        Propagate the state and covariance forward to ``t_ns`` (module docstring).

        :param t_ns: target stamp [ns], not before the filter time (equal: no change).
        :param r_i_m: satellite position in the inertial frame [m] for the gravity-gradient
            torque: a vector held over the interval, or a callable ``r_i_m(t_ns)`` evaluated
            at the middle of each substep; it may return ``None`` where the position is not
            known (that substep then has no gravity-gradient torque). ``None``: no
            gravity-gradient torque.
        :param control_torque_b_nm: known control torque [N·m], constant in body axes over the
            interval.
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
            ``invalid_field``, ``invalid_noise``; the state is unchanged.
        :raises FilterDiverged: the propagated state is not finite / unit / positive definite;
            the state is unchanged.
        """
        t0 = self._require_init()
        t1 = self._check_stamp(t_ns)
        if t1 < t0:
            raise InputError(
                'stale_measurement',
                f'stamp {t1} ns is {(t0 - t1) * 1e-9:.3f} s before the filter time {t0} ns',
            )
        tau_c = (
            np.zeros(3)
            if control_torque_b_nm is None
            else _finite3('control_torque_b_nm', 'invalid_torque', control_torque_b_nm)
        )
        if dipole_b_am2 is not None and mag_i_t is None:
            raise InputError('invalid_torque', 'dipole_b_am2 needs mag_i_t')
        if self._cfg.estimate_residual_dipole and mag_i_t is None:
            raise InputError('invalid_field', 'the residual dipole torque needs mag_i_t')
        field_i = np.zeros(3) if mag_i_t is None else _finite3('mag_i_t', 'invalid_field', mag_i_t)
        dipole = (
            np.zeros(3)
            if dipole_b_am2 is None
            else _finite3('dipole_b_am2', 'invalid_torque', dipole_b_am2)
        )
        position = None if r_i_m is None else _position_fn(r_i_m)
        qc = self._process_noise(disturbance_noise_nm_rt_s)
        if t1 == t0:
            return self.state
        _, _, t_prev, t_next = substep_bounds(t0, t1, self._cfg.max_step_s)
        sub_r = np.zeros((t_prev.size, 3))
        sub_has_r = np.zeros(t_prev.size, dtype=bool)
        if position is not None:
            for k in range(t_prev.size):
                r = position(int(t_prev[k] + (t_next[k] - t_prev[k]) // 2))
                if r is not None:
                    sub_r[k], sub_has_r[k] = r, True
        status = kern.predict_piece(
            self._x,
            self._p,
            (t1 - t0) * 1e-9,
            (t_next - t_prev) * 1e-9,
            sub_r,
            sub_has_r,
            tau_c,
            dipole,
            mag_i_t is not None,
            field_i,
            qc,
            self._inertia,
            self._inv,
            self._hw,
            self._cfg.mu_m3_s2,
            self._cols,
            self._inv_tau,
            _NO_PHI,
        )
        if status != kern.ST_OK:
            raise FilterDiverged(
                'predict', 'the propagated state is not finite, unit and positive definite'
            )
        self._ist[kern.T0] = t1
        self._cnt[kern.PREDICTIONS] += 1
        return self.state

    # ------------------------------------------------------------------ update

    def update_vector(
        self,
        *,
        b_meas_b: ArrayLike,
        r_ref_i: ArrayLike,
        sigma_rad: float,
        label: str = 'vector',
    ) -> UpdateResult:
        """
        Update with one unit-vector observation at the filter time (module docstring).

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
        b = _unit3('b_meas_b', b_meas_b)
        r = _unit3('r_ref_i', r_ref_i)
        sigma = float(sigma_rad)
        if not (math.isfinite(sigma) and sigma > 0.0):
            raise InputError(
                'invalid_weight', f'sigma_rad must be finite and > 0, got {sigma_rad!r}'
            )
        cfg = self._cfg
        biased = cfg.estimate_observation_bias and label == cfg.observation_bias_label
        out = np.zeros(6)
        status = kern.update_vector(
            self._x,
            self._p,
            b,
            r,
            sigma,
            biased,
            self._cols,
            cfg.gate_nis,
            cfg.gate_max_sigma_rad,
            cfg.relinearise_above_rad,
            out,
        )
        return self._update_result(
            'update_vector', status, out, b, label=label, t=t, dof=2, gate_nis=cfg.gate_nis
        )

    def update_field(
        self, *, mag_b_t: ArrayLike, ref_i_t: ArrayLike, sigma_t: float, label: str = 'mag'
    ) -> UpdateResult:
        """
        Update with one magnetometer reading in tesla at the filter time.

        (needs a magnetometer calibration state, ``MekfConfig.field_update``; module docstring,
        "Magnetometer calibration").

        :param mag_b_t: the reading [T], body axes.
        :param ref_i_t: the reference field there [T], inertial frame (IGRF).
        :param sigma_t: 1σ per axis [T]: the magnetometer noise and the field model's error in
            quadrature.
        :param label: counter key for :attr:`stats`.
        :returns: :class:`UpdateResult` with a 3-DOF NIS (``innovation_b``: the reading's direction
            minus the predicted one).
        :raises InputError: ``not_initialised``, ``invalid_vector``, ``invalid_field`` (a reference
            not finite or below 1 nT), ``invalid_weight``, ``no_calibration_state``; the state is
            unchanged.
        :raises FilterDiverged: the updated state is not finite / positive definite; unchanged.
        """
        t = self._require_init()
        cfg = self._cfg
        if not cfg.field_update:
            raise InputError(
                'no_calibration_state',
                'update_field needs estimate_magnetometer_bias or estimate_magnetometer_scale',
            )
        m = _finite3('mag_b_t', 'invalid_vector', mag_b_t)
        ref = _finite3('ref_i_t', 'invalid_field', ref_i_t)
        if not float(ref @ ref) > 1e-18:
            raise InputError('invalid_field', f'ref_i_t: {ref.tolist()} is below 1 nT')
        sigma = float(sigma_t)
        if not (math.isfinite(sigma) and sigma > 0.0):
            raise InputError('invalid_weight', f'sigma_t must be finite and > 0, got {sigma_t!r}')
        out = np.zeros(6)
        gate = self._gate_field
        status = kern.update_field(
            self._x,
            self._p,
            m,
            ref,
            sigma,
            self._cols,
            gate,
            cfg.gate_max_sigma_rad,
            cfg.relinearise_above_rad,
            out,
        )
        norm = float(np.sqrt(m @ m))
        b = m / norm if norm > 0.0 else m
        return self._update_result(
            'update_field', status, out, b, label=label, t=t, dof=3, gate_nis=gate
        )

    def _update_result(
        self,
        name: str,
        status: int,
        out: FloatArray,
        b: FloatArray,
        *,
        label: str,
        t: int,
        dof: int,
        gate_nis: float,
    ) -> UpdateResult:
        """
        Count a kernel update and describe it (``out``: NIS, correction, iterations, prediction).

        ``b`` is the observed direction, the innovation is ``b`` minus the predicted one.

        :raises FilterDiverged: ``status`` says the kernel found the updated state not finite.
        """
        if status == kern.ST_DIVERGED:
            raise FilterDiverged(name, f'non-finite NIS or updated state (NIS {out[0]})')
        h = out[3:6]
        innovation = b - h
        innovation.setflags(write=False)
        accepted = status != kern.ST_GATED
        if accepted:
            self._accepted[label] = self._accepted.get(label, 0) + 1
            self._cnt[kern.CONSECUTIVE] = 0
            self._ist[kern.LAST_UPDATE] = t
        else:
            self._rejected[label] = self._rejected.get(label, 0) + 1
            self._cnt[kern.CONSECUTIVE] += 1
        return UpdateResult(
            accepted=accepted,
            reason=ACCEPTED if accepted else GATED,
            label=label,
            innovation_b=innovation,
            innovation_angle_rad=float(np.arctan2(np.linalg.norm(cross3(b, h)), b @ h)),
            nis=float(out[0]),
            dof=dof,
            gate_nis=gate_nis,
            correction_rad=float(out[1]) if accepted else 0.0,
            iterations=int(out[2]) if accepted else 0,
        )

    # ------------------------------------------------------------------ the pipeline's step

    def run_epochs(
        self,
        table: EpochTable,
        k: int,
        k_stop: int,
        out: EpochOutputs,
        *,
        uncommanded_noise_nm_rt_s: float,
        record: SmootherRecord | None = None,
    ) -> tuple[int, NDArray[np.int64], FloatArray, NDArray[np.int64]]:
        """
        Return the compiled filter step.

        (:func:`~ipss_ros.core.attitude.mekf_kernel.run_epochs`) over the epochs ``k`` … ``k_stop −
        1`` of ``table``: per epoch the prediction pieces, the field and the sun vector updates and
        the output row in ``out``; it stops at the first epoch the caller must handle itself (not
        regular, filter time not at the epoch's start, re-initialisation due).

        :param uncommanded_noise_nm_rt_s: the disturbance random walk of the pieces without a known
            magnetorquer command [N·m/√s].
        :param record: what the offline smoother's backward pass needs, kept per epoch run
            (:class:`~ipss_ros.core.attitude.smoother.SmootherRecord`, sized for ``table``);
            None: nothing kept (the node).
        :returns: ``(first epoch not run, the counter increments (kernel ``cnt`` layout), the NIS
            of the latest mag / sun update (NaN: none), the latest epoch run with a field / a sun
            vector (−1: none))``. A diverged step leaves the filter not initialised.
        """
        cfg = self._cfg
        before = self._cnt.copy()
        last_nis = np.full(2, np.nan)
        self._ist[[kern.LAST_MAG, kern.LAST_SUN]] = -1
        k_next = kern.run_epochs(
            k,
            k_stop,
            self._x,
            self._p,
            self._ist,
            self._cnt,
            last_nis,
            table.stamp_ns,
            table.start_ns,
            table.regular,
            table.has_mag,
            table.mag_b,
            table.mag_ref_i,
            table.mag_sigma_rad,
            table.has_sun,
            table.sun_b,
            table.sun_ref_i,
            table.sun_sigma_rad,
            table.first_piece,
            table.stop_piece,
            table.stale,
            table.known,
            table.span_ns,
            table.sub_first,
            table.n_sub,
            table.sub_dt_s,
            table.sub_r_i_m,
            table.sub_has_r,
            table.dipole_b_am2,
            table.need_field,
            table.field_i_t,
            self._qc,
            self._process_noise(uncommanded_noise_nm_rt_s),
            self._inertia,
            self._inv,
            self._hw,
            cfg.mu_m3_s2,
            self._cols,
            self._inv_tau,
            cfg.estimate_observation_bias and cfg.observation_bias_label == 'mag',
            cfg.estimate_observation_bias and cfg.observation_bias_label == 'sun',
            cfg.gate_nis,
            cfg.gate_max_sigma_rad,
            cfg.relinearise_above_rad,
            cfg.field_update,
            table.mag_t,
            table.mag_ref_t,
            table.mag_sigma_t,
            self._gate_field,
            cfg.max_outage_s,
            cfg.max_consecutive_rejections,
            cfg.max_attitude_sigma_rad,
            out.q_ib,
            out.omega_b_rad_s,
            out.cov_att_b_rad2,
            out.cov_rate_rad2_s2,
            out.updated,
            out.emitted,
            *(_NO_RECORD if record is None else record.kernel_arrays()),
        )
        delta = self._cnt - before
        for counter, label, i in (
            (self._accepted, 'mag', kern.ACC_MAG),
            (self._accepted, 'sun', kern.ACC_SUN),
            (self._rejected, 'mag', kern.REJ_MAG),
            (self._rejected, 'sun', kern.REJ_SUN),
        ):
            if delta[i]:
                counter[label] = counter.get(label, 0) + int(delta[i])
        return int(k_next), delta, last_nis, self._ist[[kern.LAST_MAG, kern.LAST_SUN]].copy()


def _position_fn(r_i_m: PositionInput) -> Callable[[int], FloatArray | None]:
    """
    Return the position at a stamp, checked.

    A held vector, or a callable that may return ``None``.
    """
    if callable(r_i_m):
        fn = r_i_m

        def checked(t: int) -> FloatArray | None:
            value = fn(t)
            if value is None:  # position unknown there: no gravity-gradient torque in that substep
                return None
            r = np.asarray(value, dtype=float)
            if r.shape != (3,) or not np.all(np.isfinite(r)) or not float(r @ r) > 0.0:
                raise InputError(
                    'invalid_orbit',
                    f'r_i_m({t}) must be a finite non-zero 3-vector, got {r.tolist()}',
                )
            return r

        return checked
    r0 = np.asarray(r_i_m, dtype=float)
    if r0.shape != (3,) or not np.all(np.isfinite(r0)) or not float(r0 @ r0) > 0.0:
        raise InputError(
            'invalid_orbit', f'r_i_m must be a finite non-zero 3-vector, got {r0.tolist()}'
        )
    return lambda t: r0
