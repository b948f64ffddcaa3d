"""The stack without DDS: one simulated case through the driver's estimator and the attitude pipeline, graded against the truth.

Shared by ``bench/bench_table4.py`` (Table 4) and ``bench/bench_mismatch.py`` (the mismatch
matrix). :func:`run_case` builds the simulator from the ``truth_sim`` parameters of a params
file (``config/qsat.yaml``, plus the case's overrides, through
:func:`ipss_ros.params.truth_sim.build_sim_config`, so a scenario's ``perturbations`` apply),
and the estimators from the ``ipss_driver`` and ``sun_mag_attitude`` blocks with the nodes'
own parameter → configuration functions. Per epoch it does what the nodes do: the driver's
:func:`~ipss_ros.core.sun.estimator.estimate` on the ADC frame, then the sun vector (with its
a-posteriori σ, as ``ipss/sun_quality`` carries it), the magnetometer reading, the GNSS fix
and — unless ``commands=False`` — the commanded magnetorquer dipole into
:class:`~ipss_ros.core.attitude.pipeline.AttitudePipeline`. The filter runs with its inertia
scaled by ``filter_inertia_scale`` (Section 4.2 of the paper: +10 %). With
``control_attitude_source = external`` the simulator's controller steers with the pipeline's
latest output (the stack in closed loop).

Figures (:class:`CaseResult`): the sun-vector error over sunlit epochs with a published vector;
the attitude error (rotation angle between estimate and truth) after ``settle_s``: mean, p95,
max, and the mean per-axis roll/pitch/yaw error w.r.t. the orbit frame; the body-rate error
(norm); the time from the first measurement until the error is first below 1°, and until it
stays below 1° and 0.5° to the end; NEES of the attitude covariance (3 DOF) and NIS of the
accepted and gated vector updates (2 DOF, from the pipeline's counters), each as a mean with
the 99 % band of that mean for a consistent filter and the share of epochs inside the
per-sample 99 % interval. Consecutive samples are correlated, so the band of the mean uses
the effective number of independent samples ``N / (1 + 2 Σ ρ_k)`` (the autocorrelation summed
up to its first drop below 0.05).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from ipss_ros.core.attitude.pipeline import AttitudePipeline
from ipss_ros.core.frames import angle_between_rad, euler321_from_dcm, orbit_frame_dcm, quat_angle_rad, quat_conjugate, quat_multiply, quat_to_dcm, quat_to_rotvec
from ipss_ros.core.sim.simulator import Simulator
from ipss_ros.core.sun.estimator import estimate
from ipss_ros.params.files import DEFAULT_PARAMS, node_values

FloatArray = NDArray[np.float64]

#: Two-sided 99 % interval of a single χ² sample.
BAND_PROBABILITY = 0.99


@dataclass(frozen=True)
class CaseSpec:
    """One simulated case.

    :param scenario: scenario name (``config/scenarios.yaml``).
    :param hours: simulated duration [h].
    :param overrides: ``truth_sim`` parameter values replacing those of the params file
        (``control_attitude_source = external`` is allowed here).
    :param label: name of the case in tables.
    :param commands: give the filter the commanded magnetorquer dipole.
    :param filter_inertia_scale: the filter's inertia is its configured one times this.
    :param settle_s: attitude statistics start this long after the first epoch [s].
    :param seed: simulation seed.
    :param params_file: the params file of the three nodes.
    """

    scenario: str
    hours: float
    overrides: tuple[tuple[str, Any], ...] = ()
    label: str = ""
    commands: bool = True
    filter_inertia_scale: float = 1.1
    settle_s: float = 600.0
    seed: int = 1
    params_file: str = str(DEFAULT_PARAMS)


@dataclass(frozen=True)
class Consistency:
    """A normalised error squared over a run: mean, the 99 % band of the mean, share inside the per-sample band."""

    dof: int
    mean: float
    band: tuple[float, float]
    inside: float
    samples: int
    effective_samples: float

    @property
    def consistent(self) -> bool:
        """The mean lies inside its band."""
        return self.band[0] <= self.mean <= self.band[1]


@dataclass(frozen=True)
class CaseResult:
    """Figures of one case (module docstring); angles in degrees, rates in deg/s, times in s."""

    label: str
    scenario: str
    epochs: int
    wall_s: float
    sun_mean_deg: float
    sun_availability: float
    eclipse_share: float
    att_mean_deg: float
    att_p95_deg: float
    att_max_deg: float
    axis_mean_deg: tuple[float, float, float]
    rate_mean_deg_s: float
    time_below_1deg_s: float
    time_stay_below_1deg_s: float
    time_stay_below_05deg_s: float
    nees: Consistency
    nis: dict[str, Consistency] = field(default_factory=dict)
    initialisations: int = 0
    rejected: dict[str, int] = field(default_factory=dict)


def effective_samples(x: FloatArray) -> float:
    """``N / (1 + 2 Σ_k ρ_k)`` with the sample autocorrelation ρ summed while it exceeds 0.05 (≥ 1)."""
    n = x.size
    if n < 3:
        return float(n)
    d = x - x.mean()
    var = float(d @ d)
    if var == 0.0:
        return float(n)
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(d, size)
    acf = np.fft.irfft(f * np.conj(f), size)[:n] / var
    below = np.flatnonzero(acf[1:] < 0.05)
    cut = int(below[0]) + 1 if below.size else n
    return float(max(1.0, n / (1.0 + 2.0 * acf[1:cut].sum())))


def consistency(values: list[float], dof: int) -> Consistency:
    """:class:`Consistency` of χ²(``dof``) samples (NaN figures when there are none)."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return Consistency(dof, math.nan, (math.nan, math.nan), math.nan, 0, 0.0)
    alpha = (1.0 - BAND_PROBABILITY) / 2.0
    lo1, hi1 = stats.chi2.ppf([alpha, 1.0 - alpha], dof)
    n_eff = effective_samples(x)
    lo, hi = stats.chi2.ppf([alpha, 1.0 - alpha], dof * n_eff) / n_eff
    return Consistency(dof, float(x.mean()), (float(lo), float(hi)), float(np.mean((x >= lo1) & (x <= hi1))), int(x.size), n_eff)


def time_below(t_s: FloatArray, err: FloatArray, threshold: float) -> float:
    """First time the error is below ``threshold`` (NaN if never)."""
    idx = np.flatnonzero(err < threshold)
    return float(t_s[idx[0]]) if idx.size else math.nan


def time_stay_below(t_s: FloatArray, err: FloatArray, threshold: float) -> float:
    """Time from which the error stays below ``threshold`` to the end (NaN if it ends above it)."""
    if err.size == 0 or err[-1] >= threshold:
        return math.nan
    above = np.flatnonzero(err >= threshold)
    return float(t_s[0]) if above.size == 0 else float(t_s[above[-1] + 1])


def _config(spec: CaseSpec) -> tuple[Any, Any, Any]:
    from ipss_ros.params.attitude import build_config as attitude_config
    from ipss_ros.params.driver import build_config as driver_config
    from ipss_ros.params.truth_sim import build_sim_config

    drv = node_values(spec.params_file, "ipss_driver")
    est_cfg = driver_config({**drv, "disabled_cells": drv.get("disabled_cells") or None}).estimator
    pipe_cfg = attitude_config(node_values(spec.params_file, "sun_mag_attitude"))
    pipe_cfg = replace(pipe_cfg, mekf=replace(pipe_cfg.mekf, inertia=pipe_cfg.mekf.inertia.scaled(spec.filter_inertia_scale)))
    values = node_values(spec.params_file, "truth_sim")
    values.update(scenario=spec.scenario, seed=int(spec.seed), duration_s=spec.hours * 3600.0)
    values.update(dict(spec.overrides))
    return est_cfg, pipe_cfg, build_sim_config(values, allow_external_control=True)


def run_case(spec: CaseSpec) -> CaseResult:
    """Simulate one case through the stack and grade it (module docstring)."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    est_cfg, pipe_cfg, sim_cfg = _config(spec)
    pipe = AttitudePipeline(pipe_cfg)
    simulator = Simulator(sim_cfg)
    external = sim_cfg.perturbations.control_attitude_source == "external"
    sun_err: list[float] = []
    t_out: list[float] = []
    att_err: list[float] = []
    axis_err: list[FloatArray] = []
    rate_err: list[float] = []
    nees: list[float] = []
    nis: dict[str, list[float]] = {"sun": [], "mag": []}
    seen = {label: 0 for label in nis}
    sunlit = published = eclipse = 0
    t0 = time.perf_counter()
    start_ns = int(simulator.stamps_ns[0])
    for k in range(len(simulator)):
        s = simulator.step(k)
        pipe.add_orbit_fix(stamp_ns=s.stamp_ns, r_i_m=s.gnss_r_i_m, v_i_m_s=s.gnss_v_i_m_s)
        e = estimate(est_cfg, voltage_v=s.voltage_v, temp_c=s.temp_meas_c)
        lit = s.sun_visible_fraction >= 0.999
        sunlit += lit
        eclipse += s.sun_visible_fraction <= 0.0
        if e.valid:
            pipe.submit("sun", stamp_ns=s.stamp_ns, vector_b=e.sun_b, sigma_rad=e.sigma_post_rad)
            if lit:
                published += 1
                sun_err.append(math.degrees(float(angle_between_rad(e.sun_b, s.sun_b))))
        pipe.submit("mag", stamp_ns=s.stamp_ns, vector_b=s.mag_meas_b_t)
        if spec.commands:  # the command of this epoch acts until the next one
            pipe.submit_dipole(stamp_ns=s.stamp_ns, dipole_b_am2=s.dipole_b_am2)
        for o in pipe.flush(s.stamp_ns):
            if external and o.rate_known:
                simulator.supply_estimate(stamp_ns=o.stamp_ns, q_ib=o.q_ib, omega_b_rad_s=o.omega_b_rad_s)
            t_out.append((o.stamp_ns - start_ns) / 1e9)
            att_err.append(math.degrees(float(quat_angle_rad(o.q_ib, s.q_ib))))
            dcm_oi = orbit_frame_dcm(s.r_i_m, s.v_i_m_s)
            e_est = euler321_from_dcm(quat_to_dcm(o.q_ib).T @ dcm_oi.T)
            e_true = euler321_from_dcm(quat_to_dcm(s.q_ib).T @ dcm_oi.T)
            axis_err.append(np.degrees(np.abs((e_est - e_true + np.pi) % (2 * np.pi) - np.pi)))
            rate_err.append(math.degrees(float(np.linalg.norm(o.omega_b_rad_s - s.omega_b_rad_s))))
            e_i = quat_to_rotvec(quat_multiply(s.q_ib, quat_conjugate(o.q_ib)))  # left error, inertial axes
            nees.append(float(e_i @ np.linalg.solve(o.cov_att_i_rad2, e_i)))
        for label in nis:  # every update of this stamp, accepted or gated, left its NIS in the counters
            n_now = pipe.stats.accepted[label] + pipe.stats.rejected[label]
            if n_now > seen[label]:
                seen[label] = n_now
                if (s.stamp_ns - start_ns) / 1e9 >= spec.settle_s:
                    nis[label].append(float(pipe.stats.last_nis[label]))
    wall = time.perf_counter() - t0
    t = np.asarray(t_out)
    err = np.asarray(att_err)
    settled = t >= spec.settle_s
    a = err[settled]
    axes = np.asarray(axis_err)[settled] if settled.any() else np.full((1, 3), math.nan)
    nan = math.nan
    return CaseResult(
        label=spec.label or spec.scenario,
        scenario=spec.scenario,
        epochs=len(simulator),
        wall_s=wall,
        sun_mean_deg=float(np.mean(sun_err)) if sun_err else nan,
        sun_availability=published / max(sunlit, 1),
        eclipse_share=eclipse / len(simulator),
        att_mean_deg=float(a.mean()) if a.size else nan,
        att_p95_deg=float(np.percentile(a, 95)) if a.size else nan,
        att_max_deg=float(a.max()) if a.size else nan,
        axis_mean_deg=tuple(float(x) for x in axes.mean(axis=0)),
        rate_mean_deg_s=float(np.mean(np.asarray(rate_err)[settled])) if a.size else nan,
        time_below_1deg_s=time_below(t, err, 1.0),
        time_stay_below_1deg_s=time_stay_below(t, err, 1.0),
        time_stay_below_05deg_s=time_stay_below(t, err, 0.5),
        nees=consistency(list(np.asarray(nees)[settled]), 3),
        nis={label: consistency(v, 2) for label, v in nis.items()},
        initialisations=pipe.stats.initialisations,
        rejected=dict(pipe.stats.rejected),
    )


__all__ = ["CaseResult", "CaseSpec", "Consistency", "consistency", "effective_samples", "run_case", "time_below", "time_stay_below"]
