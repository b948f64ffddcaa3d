"""Sun + magnetometer attitude determination as one ROS-free pipeline (numpy only).

Shared by the ``sun_mag_attitude`` node and the offline benchmark, so both run the same
code. Inputs are stamped: GNSS fixes (orbit), IPSS sun vectors (with the driver's 1σ) and
magnetometer readings. Outputs are :class:`AttitudeOutput` records.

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
    The MEKF starts from QUEST (sun + field, Shuster covariance) as soon as a sun vector
    and a magnetometer reading no further apart than ``pair_window_s`` are available, with
    the body rate of the orbit frame as the rate prior (the attitude is nominally Earth
    pointing). It is re-initialised the same way when :meth:`Mekf.needs_reinit` says so
    (long outage, persistent rejections, covariance blown up) or after a numerical failure.
    During eclipse only the magnetometer updates the filter; no QUEST is possible then.

Sensor noise
    Magnetometer: ``σ = σ_B / |B|`` per tangent axis (Table 3: 250 nT). Sun: the driver's
    a-posteriori 1σ (``ipss/sun_quality``) combined with ``sun_model_error_rad``:
    ``σ² = σ_driver² + σ_model²`` for the white part. The slowly varying part (albedo on the
    used cells, the uncalibrated cell spread) is not white and is not inflated into σ: with
    ``MekfConfig.observation_bias_sigma_rad > 0`` the filter estimates it as a Gauss–Markov
    bias of the ``sun`` observations (:mod:`ipss_ros.core.attitude.mekf`, "Observation bias").
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ipss_ros.core.attitude.quest import AttitudeSolution, mag_sigma_rad, quest
from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import euler321_from_dcm, normalize, orbit_frame_dcm, quat_to_dcm
from ipss_ros.core.attitude.mekf import FilterDiverged, Mekf, MekfConfig
from ipss_ros.core.attitude.references import OrbitBuffer, OrbitFix, ReferenceCache

FloatArray = NDArray[np.float64]
ESTIMATORS = ("mekf", "quest")
#: The input checks of :meth:`AttitudePipeline.submit` / ``submit_dipole``: a sun vector's norm
#: must be within SUN_NORM_TOLERANCE of 1 (and above MIN_SUN_NORM), a field reading above
#: MIN_FIELD_NORM_T [T], a commanded dipole at most MAX_DIPOLE_AM2 [A·m²] per axis.
MIN_SUN_NORM = 0.5
SUN_NORM_TOLERANCE = 1e-3
MIN_FIELD_NORM_T = 1e-9
MAX_DIPOLE_AM2 = 100.0


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of :class:`AttitudePipeline` (validated on construction).

    :param mekf: the filter's tuning (its inertia may be deliberately wrong, Section 4.2).
    :param estimator: ``mekf`` (filter, default) or ``quest`` (single-frame, no rates).
    :param magnetometer_noise_t: 1σ magnetometer noise per axis [T].
    :param sun_sigma_rad: sun 1σ when the driver's quality is unknown [rad].
    :param sun_model_error_rad: added in quadrature to the driver's noise-only 1σ [rad].
    :param pair_window_s: largest stamp difference of the sun/field pair used by QUEST [s].
    :param initial_rate_sigma_rad_s: 1σ of the rate prior at (re-)initialisation [rad/s].
    :param orbit_max_gap_s: GNSS fixes further apart are not interpolated between [s].
    :param orbit_max_extrapolation_s: J2 extrapolation limit beyond the fixes [s].
    :param dipole_command_timeout_s: a magnetorquer command is held at most this long [s].
    :param uncommanded_disturbance_noise_nm_rt_s: random-walk density of the disturbance
        torque while no fresh magnetorquer command is known [N·m/√s]: the control torque
        (~2e-6 N·m, changing by ~2e-9 N·m/s) is then part of the disturbance.
    """

    mekf: MekfConfig
    estimator: str = "mekf"
    magnetometer_noise_t: float = 250e-9
    sun_sigma_rad: float = math.radians(3.0)
    sun_model_error_rad: float = math.radians(3.0)
    pair_window_s: float = 0.5
    initial_rate_sigma_rad_s: float = 0.002
    orbit_max_gap_s: float = 30.0
    orbit_max_extrapolation_s: float = 30.0
    dipole_command_timeout_s: float = 5.0
    uncommanded_disturbance_noise_nm_rt_s: float = 3e-8

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATORS:
            raise ConfigError("estimator", f"must be one of {ESTIMATORS}, got {self.estimator!r}")
        for key in ("magnetometer_noise_t", "sun_sigma_rad", "pair_window_s", "initial_rate_sigma_rad_s", "dipole_command_timeout_s",
                    "uncommanded_disturbance_noise_nm_rt_s"):
            if not (math.isfinite(getattr(self, key)) and getattr(self, key) > 0.0):
                raise ConfigError(key, "must be finite and > 0")
        if not (math.isfinite(self.sun_model_error_rad) and self.sun_model_error_rad >= 0.0):
            raise ConfigError("sun_model_error_rad", "must be finite and >= 0")


@dataclass(frozen=True)
class AttitudeOutput:
    """The attitude at one stamp.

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


class AttitudePipeline:
    """Queue, synchronise and fuse sun / magnetometer measurements (module docstring)."""

    def __init__(self, cfg: PipelineConfig) -> None:
        self.cfg = cfg
        self.orbit = OrbitBuffer(max_gap_s=cfg.orbit_max_gap_s, max_extrapolation_s=cfg.orbit_max_extrapolation_s)
        self.filter = Mekf(cfg.mekf)
        self.references = ReferenceCache()
        self.stats = PipelineStats()
        self._pending: dict[int, list[_Measurement]] = {}
        self._last: dict[str, tuple[int, FloatArray, FloatArray, float]] = {}  # kind -> (stamp, b, ref, sigma)
        self._commands: list[tuple[int, FloatArray]] = []  # (stamp, dipole [A·m²]) in stamp order

    # --- input ------------------------------------------------------------------------------

    def add_orbit_fix(self, *, stamp_ns: int, r_i_m: FloatArray, v_i_m_s: FloatArray) -> None:
        """A GNSS fix; bad fixes raise :class:`InputError` (counted by the caller)."""
        self.orbit.add(stamp_ns=stamp_ns, r_i_m=r_i_m, v_i_m_s=v_i_m_s)

    def submit(self, kind: str, *, stamp_ns: int, vector_b: FloatArray, sigma_rad: float | None = None) -> None:
        """Queue a ``sun`` (unit vector, optional driver 1σ) or ``mag`` (field [T]) measurement.

        :raises InputError: ``zero_stamp``, ``invalid_vector``, ``stale_measurement``.
        """
        if stamp_ns <= 0:
            raise InputError("zero_stamp", f"{kind}: header.stamp is zero")
        v = np.asarray(vector_b, dtype=float).reshape(3)
        norm = float(np.linalg.norm(v)) if np.all(np.isfinite(v)) else math.nan
        if not (math.isfinite(norm) and norm > (MIN_FIELD_NORM_T if kind == "mag" else MIN_SUN_NORM)):
            raise InputError("invalid_vector", f"{kind}: {v.tolist()} is not a usable direction")
        if kind == "sun" and abs(norm - 1.0) > SUN_NORM_TOLERANCE:
            raise InputError("invalid_vector", f"sun: norm {norm:.6f} is not 1")
        if sigma_rad is not None and not (math.isfinite(sigma_rad) and sigma_rad > 0.0):
            sigma_rad = None
        t = self.filter.t_ns
        if t is not None and stamp_ns < t:
            raise InputError("stale_measurement", f"{kind}: stamp {(t - stamp_ns) / 1e9:.3f} s before the filter time")
        self._pending.setdefault(stamp_ns, []).append(_Measurement(kind, v, sigma_rad))

    def submit_dipole(self, *, stamp_ns: int, dipole_b_am2: FloatArray) -> None:
        """The magnetorquer dipole [A·m², body] commanded from ``stamp_ns`` until the next command.

        :raises InputError: ``zero_stamp``, ``invalid_dipole`` (not finite, or beyond 100 A·m²),
            ``out_of_order_dipole`` (not after the previous command).
        """
        if stamp_ns <= 0:
            raise InputError("zero_stamp", "dipole command: header.stamp is zero")
        m = np.asarray(dipole_b_am2, dtype=float).reshape(3)
        if not (np.all(np.isfinite(m)) and float(np.max(np.abs(m))) <= MAX_DIPOLE_AM2):
            raise InputError("invalid_dipole", f"dipole command {m.tolist()} A*m^2 is not finite or beyond 100 A*m^2")
        if self._commands and stamp_ns <= self._commands[-1][0]:
            raise InputError("out_of_order_dipole", f"dipole command stamp {stamp_ns} ns is not after the previous one")
        self._commands.append((stamp_ns, m))
        t = self.filter.t_ns
        # keep the command in force at the filter time and everything after it
        keep = 0
        while t is not None and keep + 1 < len(self._commands) and self._commands[keep + 1][0] <= t:
            keep += 1
        del self._commands[:keep]
        self.stats.dipole_commands += 1

    def _command_at(self, t_ns: int) -> FloatArray | None:
        """The command in force at ``t_ns``; None when none is known (none yet, or stale)."""
        m = None
        for stamp, dipole in self._commands:
            if stamp > t_ns:
                break
            m = (stamp, dipole)
        if m is None:
            return None
        if (t_ns - m[0]) * 1e-9 > self.cfg.dipole_command_timeout_s:
            self.stats.drops["stale_dipole_command"] += 1
            return None
        return m[1]

    def _orbit_or_none(self, t_ns: int) -> tuple[FloatArray, FloatArray] | None:
        try:
            return self.orbit.state_at(t_ns)
        except InputError:
            return None

    def _position_or_none(self, t_ns: int) -> FloatArray | None:
        """The position for the gravity-gradient torque; None inside a GNSS gap (that substep is
        propagated without it: ~1e-7 N·m, against the filter's torque noise) so that a gap
        does not stop the filter until its outage re-initialisation."""
        state = self._orbit_or_none(t_ns)
        return None if state is None else state[0]

    def _predict(self, stamp: int) -> None:
        """Propagate the filter to ``stamp``, in pieces split at the command stamps."""
        t0 = self.filter.t_ns
        assert t0 is not None
        cuts = [c for c, _ in self._commands if t0 < c < stamp] + [stamp]
        start = t0
        for end in cuts:
            dipole = self._command_at(start)
            field_i = None
            if dipole is not None or self.cfg.mekf.estimate_residual_dipole:
                # at a command stamp inside a GNSS gap: the field where the orbit is next known
                r, v = self._orbit_or_none(end) or self.orbit.state_at(stamp)
                _, field_i = self.references.vectors_i(end, r, v)
            # an unknown command is part of the disturbance torque: its larger random walk
            noise = None if dipole is not None else self.cfg.uncommanded_disturbance_noise_nm_rt_s
            self.filter.predict(end, r_i_m=self._position_or_none, dipole_b_am2=dipole, mag_i_t=field_i,
                                disturbance_noise_nm_rt_s=noise)
            start = end

    def resume(self, *, filter_: Mekf, fixes: list[OrbitFix], commands: list[tuple[int, FloatArray]],
               last: dict[str, tuple[int, FloatArray, FloatArray, float]]) -> None:
        """Continue from a state advanced elsewhere (the offline batch, :mod:`.batch`):
        the filter, the orbit fixes received so far, the commands in force from the filter time on
        and the latest measurement of each kind ``(stamp, b, ref, σ)``; the queue is emptied."""
        self.filter = filter_
        self.orbit.replace(fixes)
        self._commands = list(commands)
        self._last = dict(last)
        self._pending.clear()

    @property
    def last_measurements(self) -> dict[str, tuple[int, FloatArray, FloatArray, float]]:
        """The latest processed measurement of each kind: ``(stamp, b, ref, σ)`` (QUEST's pair)."""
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
        for m in group:
            if m.kind == "mag":
                sigma = float(mag_sigma_rad(noise_t=self.cfg.magnetometer_noise_t, field_norm_t=np.linalg.norm(m.vector_b)))
                obs["mag"] = (normalize(m.vector_b), normalize(mag_i), sigma)
            else:
                base = self.cfg.sun_sigma_rad if m.sigma_rad is None else m.sigma_rad
                obs["sun"] = (m.vector_b, sun_i, math.hypot(base, self.cfg.sun_model_error_rad))
            self._last[m.kind] = (stamp, *obs[m.kind])
            self.stats.last_stamp_ns[m.kind] = stamp
        if self.cfg.estimator == "quest":
            return self._quest_output(stamp, r, v)
        if self.filter.needs_reinit(stamp):
            # the measurements of this stamp went into QUEST; the filter starts here
            return self._filter_output(stamp, r, v, ("init",)) if self._initialise(stamp, r, v) else None
        updated: list[str] = []
        try:
            self._predict(stamp)
            for label in ("mag", "sun"):
                if label in obs:
                    b, ref, sigma = obs[label]
                    res = self.filter.update_vector(b_meas_b=b, r_ref_i=ref, sigma_rad=sigma, label=label)
                    self.stats.last_nis[label] = res.nis
                    (self.stats.accepted if res.accepted else self.stats.rejected)[label] += 1
                    if res.accepted:
                        updated.append(label)
        except FilterDiverged:
            self.stats.divergences += 1
            self.filter = Mekf(self.cfg.mekf)
            return None
        except InputError as err:
            self.stats.drops[err.reason] += 1
            return None
        return self._filter_output(stamp, r, v, tuple(updated))

    def _pair(self, stamp: int) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """(obs_b, ref_i, weights) of the latest sun and field no further apart than the window."""
        if "sun" not in self._last or "mag" not in self._last:
            return None
        (ts, bs, rs, ss), (tm, bm, rm, sm) = self._last["sun"], self._last["mag"]
        window = int(self.cfg.pair_window_s * 1e9)
        if abs(ts - tm) > window or stamp - max(ts, tm) > window:
            return None
        return np.stack([bs, bm]), np.stack([rs, rm]), np.array([1.0 / ss**2, 1.0 / sm**2])

    def _quest(self, stamp: int) -> AttitudeSolution | None:
        """QUEST on the latest sun/field pair, or None (the reason counted as a drop)."""
        pair = self._pair(stamp)
        if pair is None:
            self.stats.drops["waiting_for_sun_and_field"] += 1
            return None
        sol = quest(obs_b=pair[0], ref_i=pair[1], weights=pair[2])
        if not sol.ok:
            self.stats.drops[sol.reason] += 1
            return None
        return sol

    def _initialise(self, stamp: int, r: FloatArray, v: FloatArray) -> bool:
        sol = self._quest(stamp)
        if sol is None:
            return False
        assert sol.q_ib is not None and sol.cov_rad2 is not None
        self.filter = Mekf(self.cfg.mekf)
        self.filter.initialise(
            t_ns=stamp,
            q_ib=sol.q_ib,
            p_theta_rad2=sol.cov_rad2,
            omega_b_rad_s=quat_to_dcm(sol.q_ib).T @ (np.cross(r, v) / float(r @ r)),
            p_omega_rad2_s2=self.cfg.initial_rate_sigma_rad_s**2 * np.eye(3),
        )
        self.stats.initialisations += 1
        return True

    def _quest_output(self, stamp: int, r: FloatArray, v: FloatArray) -> AttitudeOutput | None:
        sol = self._quest(stamp)
        if sol is None:
            return None
        assert sol.q_ib is not None and sol.cov_rad2 is not None
        rot = quat_to_dcm(sol.q_ib)
        return self._output(stamp, sol.q_ib, rot @ sol.cov_rad2 @ rot.T, np.zeros(3), np.eye(3) * 1e9, False, r, v, ("quest",))

    def _filter_output(self, stamp: int, r: FloatArray, v: FloatArray, updated: tuple[str, ...]) -> AttitudeOutput:
        st = self.filter.state
        return self._output(stamp, st.q_ib, st.attitude_cov_i_rad2(), st.omega_b_rad_s, st.rate_cov_rad2_s2(), True, r, v, updated)

    @staticmethod
    def _output(stamp: int, q: FloatArray, cov_i: FloatArray, w: FloatArray, cov_w: FloatArray, known: bool, r: FloatArray, v: FloatArray, updated: tuple[str, ...]) -> AttitudeOutput:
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
