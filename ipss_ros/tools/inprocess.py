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
The stack without DDS.

One simulated run through the driver's estimator and the attitude filter, graded against the truth.

The one runner of the benchmarks (``bench/bench_table4.py``, ``bench/bench_mismatch.py``) and
of the Monte-Carlo campaigns (:mod:`ipss_ros.tools.campaign`). The same pieces the nodes and
``bag_process`` run, in the order the stack runs them:

1. :class:`~ipss_ros.core.sim.simulator.Simulator` (``truth_sim``'s loop) for every epoch of
   the scenario: the truth and the sensor readings (ADC frame, thermistors, magnetometer, GNSS
   fix, magnetorquer command);
2. the driver's frame path (:func:`ipss_ros.tools.bag_process.estimate_frames`: cell
   screening, moving average, :func:`~ipss_ros.core.sun.estimator.estimate_batch`), keeping
   the rows ``ipss_driver`` would publish;
3. the attitude filter (``sun_mag_attitude``'s pipeline), fed what it subscribes to: the sun
   vector with its a-posteriori σ (as ``ipss/sun_quality`` carries it), the magnetometer
   reading, the GNSS fix and — unless ``commands=False`` — the commanded magnetorquer dipole;
4. the errors against the truth (:func:`grade` → :class:`RunResult`).

Two drive modes, chosen by need (:func:`run_stack`):

* **batch** (the default): the simulator runs the whole scenario, then the driver's batch
  estimator and the filter's offline batch (:mod:`ipss_ros.core.attitude.batch`, held equal to
  the per-epoch pipeline by its tests) run over all of it;
* **per epoch**: simulator step, driver, :class:`~ipss_ros.core.attitude.pipeline.AttitudePipeline`
  in turn, epoch by epoch. Only when something needs the estimate *during* the run: the
  controller steering with the stack's own output (``control_attitude_source = external``,
  via :meth:`Simulator.supply_estimate`), or the NIS of every vector update (``nis=True``),
  which only the pipeline's counters carry.

Entry points: :func:`run_stack` takes the configurations (``SimConfig`` / ``DriverConfig`` /
``PipelineConfig``; the campaign perturbs them by dotted paths); :func:`run_case` takes a
params file plus ``truth_sim`` overrides (:class:`CaseSpec`, the benches), builds the
configurations with the nodes' own parameter → configuration functions
(:func:`ipss_ros.params.truth_sim.build_sim_config`, so a scenario's ``perturbations`` apply)
and calls :func:`run_stack`.

Figures (:class:`RunResult`): the sun-vector error over sunlit epochs with a published vector;
the attitude error (rotation angle between estimate and truth at the output's stamp) after
``settle_s``: mean, p95, max, and the mean per-axis roll/pitch/yaw error w.r.t. the orbit
frame; the body-rate error (norm); the time from the first epoch until the error is first
below 1°, and until it stays below ``converged_deg`` and 0.5° to the end; NEES of the
attitude covariance (3 DOF) and, per epoch, NIS of the accepted and gated vector updates (2
DOF), each as a mean with the 99 % band of that mean for a consistent filter and the share of
samples inside the per-sample 99 % interval. Consecutive samples are correlated, so the band
of the mean uses the effective number of independent samples ``N / (1 + 2 Σ ρ_k)`` (the
autocorrelation summed up to its first drop below 0.05).
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass, field, replace
import math
import os
import time
from typing import Any

from ipss_ros.core.attitude.batch import BatchInputs, run_batch
from ipss_ros.core.attitude.pipeline import AttitudePipeline, PipelineConfig
from ipss_ros.core.frames import (
    angle_between_rad,
    euler321_from_dcm,
    orbit_frame_dcm,
    quat_angle_rad,
    quat_conjugate,
    quat_multiply,
    quat_to_dcm,
    quat_to_rotvec,
)
from ipss_ros.core.sim.simulator import SimConfig, Simulator
from ipss_ros.params.driver import DriverConfig
from ipss_ros.params.files import DEFAULT_PARAMS, node_values
import numpy as np
from numpy.typing import NDArray
from scipy import stats

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Two-sided 99 % interval of a single χ² sample.
BAND_PROBABILITY = 0.99
#: Default attitude error below which a run counts as converged [deg]
#: (:attr:`RunResult.convergence_s`).
CONVERGED_DEG = 1.0
#: A sun vector counts as sunlit truth when at least this fraction of the solar disc is visible.
SUNLIT_FRACTION = 0.999


@dataclass(frozen=True)
class CaseSpec:
    """
    One simulated case from a params file (:func:`run_case`).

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
    :param nis: record the NIS of every vector update (runs the per-epoch mode).
    """

    scenario: str
    hours: float
    overrides: tuple[tuple[str, Any], ...] = ()
    label: str = ''
    commands: bool = True
    filter_inertia_scale: float = 1.1
    settle_s: float = 600.0
    seed: int = 1
    params_file: str = str(DEFAULT_PARAMS)
    nis: bool = False


@dataclass(frozen=True)
class Consistency:
    """
    A normalised error squared over a run.

    Mean, the 99 % band of the mean, share inside the per-sample band.
    """

    dof: int
    mean: float
    band: tuple[float, float]
    inside: float
    samples: int
    effective_samples: float

    @property
    def consistent(self) -> bool:
        """Return the mean lies inside its band."""
        return self.band[0] <= self.mean <= self.band[1]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Consistency:
        """Back from :func:`dataclasses.asdict` / JSON."""
        return cls(**{**d, 'band': tuple(d['band'])})


@dataclass(frozen=True)
class RunResult:
    """
    The figures of one run (module docstring); angles in degrees, rates in deg/s, times in s.

    Sun-vector errors are over sunlit epochs with a published vector; attitude, per-axis, rate
    and NEES figures over filter outputs at least ``settle_s`` after the first epoch.

    :ivar convergence_s: time from the first epoch until the attitude error stays below
        ``converged_deg`` to the end of the run (NaN: never).
    :ivar time_below_1deg_s: first time the attitude error is below 1° (NaN: never).
    :ivar time_stay_below_05deg_s: as ``convergence_s`` for 0.5°.
    :ivar first_output_s: time from the first epoch to the filter's first output (its start:
        the first sun/field pair, plus the epochs its initialisation fits; NaN: none).
    :ivar axis_mean_deg: mean absolute roll / pitch / yaw error w.r.t. the orbit frame.
    :ivar nees: attitude NEES (3 DOF: mean 3 for a consistent covariance).
    :ivar nis: NIS of the sun and field updates (2 DOF), by label; empty unless the run
        recorded them (per-epoch mode).

    ``compute_s`` and ``cpu_s`` are measurements of this execution; every other field is a
    function of the configuration (seeds included) alone.
    """

    label: str
    scenario: str
    epochs: int
    sim_s: float
    sun_mean_deg: float
    sun_p95_deg: float
    sun_max_deg: float
    sun_availability: float
    eclipse_share: float
    att_mean_deg: float
    att_p95_deg: float
    att_max_deg: float
    axis_mean_deg: tuple[float, float, float]
    rate_mean_deg_s: float
    rate_p95_deg_s: float
    rate_max_deg_s: float
    time_below_1deg_s: float
    convergence_s: float
    time_stay_below_05deg_s: float
    nees: Consistency
    nis: dict[str, Consistency] = field(default_factory=dict)
    initialisations: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    compute_s: float = math.nan  #: wall time of the run in its process [s]
    cpu_s: float = (
        math.nan
    )  #: CPU time of its process during the run [s] (less sensitive to other load than compute_s)
    first_output_s: float = math.nan

    def as_dict(self) -> dict[str, Any]:
        """Plain Python values (JSON-ready)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunResult:
        """Back from :meth:`as_dict` / JSON."""
        return cls(
            **{
                **d,
                'axis_mean_deg': tuple(d['axis_mean_deg']),
                'nees': Consistency.from_dict(d['nees']),
                'nis': {k: Consistency.from_dict(v) for k, v in d['nis'].items()},
            }
        )


@dataclass(frozen=True)
class Truth:
    """
    The truth of every epoch.

    (arrays over the epochs; frames and units as the simulator's step).
    """

    stamp_ns: IntArray
    sun_b: FloatArray
    sun_visible_fraction: FloatArray
    q_ib: FloatArray
    omega_b_rad_s: FloatArray
    r_i_m: FloatArray
    v_i_m_s: FloatArray


@dataclass(frozen=True)
class AttitudeTrack:
    """
    The filter's outputs (what ``attitude`` carries).

    Stamps [ns], ``q_ib``, body rate [rad/s], attitude covariance (inertial axes) [rad²].
    """

    stamp_ns: IntArray
    q_ib: FloatArray
    omega_b_rad_s: FloatArray
    cov_att_i_rad2: FloatArray


def effective_samples(x: FloatArray) -> float:
    """
    ``N / (1 + 2 Σ_k ρ_k)`` with the sample autocorrelation ρ summed while it exceeds 0.05.

    (≥ 1).
    """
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


def consistency(values: list[float] | FloatArray, dof: int) -> Consistency:
    """:class:`Consistency` of χ²(``dof``) samples (NaN figures when there are none)."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return Consistency(dof, math.nan, (math.nan, math.nan), math.nan, 0, 0.0)
    alpha = (1.0 - BAND_PROBABILITY) / 2.0
    lo1, hi1 = stats.chi2.ppf([alpha, 1.0 - alpha], dof)
    n_eff = effective_samples(x)
    lo, hi = stats.chi2.ppf([alpha, 1.0 - alpha], dof * n_eff) / n_eff
    return Consistency(
        dof,
        float(x.mean()),
        (float(lo), float(hi)),
        float(np.mean((x >= lo1) & (x <= hi1))),
        int(x.size),
        n_eff,
    )


def time_below(t_s: FloatArray, err: FloatArray, threshold: float) -> float:
    """First time the error is below ``threshold`` (NaN if never; a NaN error is not below)."""
    idx = np.flatnonzero(err < threshold)
    return float(t_s[idx[0]]) if idx.size else math.nan


def time_stay_below(t_s: FloatArray, err: FloatArray, threshold: float) -> float:
    """
    First time from which the error stays below ``threshold`` to the end.

    (NaN if it ends above it; a NaN error is not below).

    :param t_s: sample times [s] (increasing); ``err``: errors at those times.
    """
    if err.size == 0:
        return math.nan
    above = np.flatnonzero(~(err < threshold))
    if above.size == 0:
        return float(t_s[0])
    if above[-1] == err.size - 1:
        return math.nan
    return float(t_s[above[-1] + 1])


def _stats(x: FloatArray) -> tuple[float, float, float]:
    if x.size == 0:
        return math.nan, math.nan, math.nan
    return float(np.mean(x)), float(np.percentile(x, 95)), float(np.max(x))


def grade(
    truth: Truth,
    *,
    sun_b: FloatArray,
    published: NDArray[np.bool_],
    attitude: AttitudeTrack,
    settle_s: float,
    converged_deg: float = CONVERGED_DEG,
    nis: dict[str, list[float]] | None = None,
    initialisations: int = 0,
    rejected: dict[str, int] | None = None,
    label: str = '',
    scenario: str = '',
    compute_s: float = math.nan,
    cpu_s: float = math.nan,
    nis_dof: dict[str, int] | None = None,
) -> RunResult:
    """
    Return the figures of one run (module docstring) from the truth and the estimators' outputs.

    :param sun_b: ``(N, 3)`` the driver's sun vector at every epoch (read where ``published``).
    :param published: ``(N,)`` epochs with a vector ``ipss_driver`` would publish.
    :param attitude: the filter's outputs; each stamp must be one of ``truth.stamp_ns``.
    :param settle_s: attitude, rate and NEES statistics start this long after the first epoch [s].
    :param converged_deg: threshold of :attr:`RunResult.convergence_s` [deg].
    :param nis: NIS samples by update label, already restricted to after ``settle_s``;
        None: not recorded.
    :param nis_dof: degrees of freedom of each label's NIS (default 2; the filter's field update
        has 3: ``PipelineConfig.nis_dof``).
    """
    stamps = truth.stamp_ns
    n = stamps.size
    lit = truth.sun_visible_fraction >= SUNLIT_FRACTION
    used = published & lit
    sun_err = (
        np.degrees(angle_between_rad(sun_b[used], truth.sun_b[used]))
        if used.any()
        else np.zeros(0)
    )
    k = np.searchsorted(stamps, attitude.stamp_ns)
    t_s = (attitude.stamp_ns - stamps[0]) * 1e-9
    att_all = np.degrees(quat_angle_rad(attitude.q_ib, truth.q_ib[k])) if k.size else np.zeros(0)
    keep = t_s >= settle_s
    kk = k[keep]
    att = att_all[keep]
    if kk.size:
        dcm_io = np.swapaxes(orbit_frame_dcm(truth.r_i_m[kk], truth.v_i_m_s[kk]), 1, 2)
        e_est = euler321_from_dcm(np.swapaxes(quat_to_dcm(attitude.q_ib[keep]), 1, 2) @ dcm_io)
        e_true = euler321_from_dcm(np.swapaxes(quat_to_dcm(truth.q_ib[kk]), 1, 2) @ dcm_io)
        axis = np.degrees(np.abs((e_est - e_true + np.pi) % (2 * np.pi) - np.pi))
        axis_mean = tuple(float(a) for a in axis.mean(axis=0))
        rate = np.degrees(
            np.linalg.norm(attitude.omega_b_rad_s[keep] - truth.omega_b_rad_s[kk], axis=1)
        )
        e_i = quat_to_rotvec(
            quat_multiply(truth.q_ib[kk], quat_conjugate(attitude.q_ib[keep]))
        )  # left error, inertial axes
        nees = np.einsum(
            'ni,ni->n',
            e_i,
            np.linalg.solve(attitude.cov_att_i_rad2[keep], e_i[:, :, None])[:, :, 0],
        )
    else:
        axis_mean, rate, nees = (math.nan,) * 3, np.zeros(0), np.zeros(0)
    sun_s, att_s, rate_s = _stats(sun_err), _stats(att), _stats(rate)
    return RunResult(
        label=label or scenario,
        scenario=scenario,
        epochs=int(n),
        sim_s=float(stamps[-1] - stamps[0]) / 1e9 if n else 0.0,
        sun_mean_deg=sun_s[0],
        sun_p95_deg=sun_s[1],
        sun_max_deg=sun_s[2],
        sun_availability=float(np.count_nonzero(used) / max(int(np.count_nonzero(lit)), 1)),
        eclipse_share=float(np.mean(truth.sun_visible_fraction <= 0.0)) if n else math.nan,
        att_mean_deg=att_s[0],
        att_p95_deg=att_s[1],
        att_max_deg=att_s[2],
        axis_mean_deg=axis_mean,  # type: ignore[arg-type]
        rate_mean_deg_s=rate_s[0],
        rate_p95_deg_s=rate_s[1],
        rate_max_deg_s=rate_s[2],
        time_below_1deg_s=time_below(t_s, att_all, 1.0),
        convergence_s=time_stay_below(t_s, att_all, converged_deg),
        time_stay_below_05deg_s=time_stay_below(t_s, att_all, 0.5),
        first_output_s=float(t_s[0]) if t_s.size else math.nan,
        nees=consistency(nees, 3),
        nis={
            label_: consistency(v, (nis_dof or {}).get(label_, 2))
            for label_, v in (nis or {}).items()
        },
        initialisations=int(initialisations),
        rejected={str(key): int(v) for key, v in sorted((rejected or {}).items())},
        compute_s=compute_s,
        cpu_s=cpu_s,
    )


_TRUTH_KEYS = ('sun_b', 'sun_visible_fraction', 'q_ib', 'omega_b_rad_s', 'r_i_m', 'v_i_m_s')
_READING_KEYS = (
    'voltage_v',
    'temp_meas_c',
    'mag_meas_b_t',
    'gnss_r_i_m',
    'gnss_v_i_m_s',
    'dipole_b_am2',
)


def _collect(rows: dict[str, list[Any]], step: Any) -> None:
    """Append the fields ``rows`` holds of one simulator step."""
    for key, values in rows.items():
        values.append(getattr(step, key))


def _truth(stamps: IntArray, rows: dict[str, list[Any]]) -> Truth:
    n = stamps.size
    shapes = {
        'sun_b': (n, 3),
        'sun_visible_fraction': (n,),
        'q_ib': (n, 4),
        'omega_b_rad_s': (n, 3),
        'r_i_m': (n, 3),
        'v_i_m_s': (n, 3),
    }
    return Truth(
        stamps,
        **{key: np.asarray(rows[key], dtype=float).reshape(shapes[key]) for key in _TRUTH_KEYS},
    )


def _simulate(sim: Simulator) -> tuple[Truth, dict[str, FloatArray]]:
    """
    Every epoch of ``sim``.

    The truth, and the readings by step field name (:data:`_READING_KEYS`).
    """
    rows: dict[str, list[Any]] = {key: [] for key in (*_TRUTH_KEYS, *_READING_KEYS)}
    for k in range(len(sim)):
        _collect(rows, sim.step(k))
    return _truth(sim.stamps_ns.astype(np.int64), rows), {
        key: np.asarray(rows[key], dtype=float) for key in _READING_KEYS
    }


def _run_batch(
    sim: Simulator, driver: DriverConfig, filter_cfg: PipelineConfig, *, commands: bool
) -> tuple[Truth, Any, Any, AttitudeTrack, Any]:
    """
    Return the batch mode (module docstring).

    (truth, sun estimates, publish mask, attitude track, pipeline stats).
    """
    from ipss_ros.tools.bag_process import (
        estimate_frames,
        RawFrames,
    )  # bag_process pulls in the bag layer

    truth, m = _simulate(sim)
    stamps = truth.stamp_ns
    res, publish = estimate_frames(
        driver, RawFrames(stamps, stamps, m['voltage_v'], m['temp_meas_c'], {})
    )
    rows = np.flatnonzero(publish)
    no_cmd = np.zeros(0, dtype=np.int64)
    inputs = BatchInputs(
        fix_stamp_ns=stamps,
        fix_r_i_m=m['gnss_r_i_m'],
        fix_v_i_m_s=m['gnss_v_i_m_s'],
        cmd_stamp_ns=stamps if commands else no_cmd,
        cmd_dipole_b_am2=m['dipole_b_am2'] if commands else np.zeros((0, 3)),
        sun_stamp_ns=stamps[rows],
        sun_b=res.sun_b[rows],
        sun_sigma_rad=res.sigma_post_rad[rows],
        mag_stamp_ns=stamps,
        mag_b_t=m['mag_meas_b_t'],
    )
    out = run_batch(filter_cfg, inputs)
    track = AttitudeTrack(out.stamp_ns, out.q_ib, out.omega_b_rad_s, out.cov_att_i_rad2)
    return truth, res.sun_b, publish, track, out.stats


def _run_per_epoch(
    sim: Simulator,
    driver: DriverConfig,
    filter_cfg: PipelineConfig,
    *,
    commands: bool,
    external: bool,
    settle_s: float,
) -> tuple[Truth, FloatArray, NDArray[np.bool_], AttitudeTrack, Any, dict[str, list[float]]]:
    """
    Return the per-epoch mode (module docstring).

    As :func:`_run_batch`, plus the NIS samples after ``settle_s``.
    """
    from ipss_ros.tools.bag_process import estimate_frames, RawFrames

    n = len(sim)
    stamps = sim.stamps_ns.astype(np.int64)
    pipe = AttitudePipeline(filter_cfg)
    window: deque[Any] = deque(
        maxlen=max(1, int(driver.averaging_window))
    )  # the driver's trailing average
    rows: dict[str, list[Any]] = {key: [] for key in _TRUTH_KEYS}
    sun_b = np.full((n, 3), np.nan)
    published = np.zeros(n, dtype=bool)
    out: list[Any] = []
    nis: dict[str, list[float]] = {'sun': [], 'mag': []}
    seen = dict.fromkeys(nis, 0)
    for k in range(n):
        s = sim.step(k)
        _collect(rows, s)
        pipe.add_orbit_fix(stamp_ns=s.stamp_ns, r_i_m=s.gnss_r_i_m, v_i_m_s=s.gnss_v_i_m_s)
        window.append((s.voltage_v, s.temp_meas_c))
        m = len(window)
        frames = RawFrames(
            np.full(m, s.stamp_ns, dtype=np.int64),
            np.full(m, s.stamp_ns, dtype=np.int64),
            np.array([w[0] for w in window], dtype=float),
            np.array([w[1] for w in window], dtype=float),
            {},
        )
        res, publish = estimate_frames(driver, frames)
        if publish[-1]:
            sun_b[k], published[k] = res.sun_b[-1], True
            pipe.submit(
                'sun',
                stamp_ns=s.stamp_ns,
                vector_b=res.sun_b[-1],
                sigma_rad=float(res.sigma_post_rad[-1]),
            )
        pipe.submit('mag', stamp_ns=s.stamp_ns, vector_b=s.mag_meas_b_t)
        if commands:  # the command of this epoch acts until the next one
            pipe.submit_dipole(stamp_ns=s.stamp_ns, dipole_b_am2=s.dipole_b_am2)
        for o in pipe.flush(s.stamp_ns):
            if external and o.rate_known:
                sim.supply_estimate(
                    stamp_ns=o.stamp_ns, q_ib=o.q_ib, omega_b_rad_s=o.omega_b_rad_s
                )
            out.append(o)
        for (
            label
        ) in nis:  # every update of this stamp, accepted or gated, left its NIS in the counters
            n_now = pipe.stats.accepted[label] + pipe.stats.rejected[label]
            if n_now > seen[label]:
                seen[label] = n_now
                if (s.stamp_ns - stamps[0]) / 1e9 >= settle_s:
                    nis[label].append(float(pipe.stats.last_nis[label]))
    truth = _truth(stamps, rows)
    track = AttitudeTrack(
        np.array([o.stamp_ns for o in out], dtype=np.int64),
        np.array([o.q_ib for o in out]).reshape(-1, 4),
        np.array([o.omega_b_rad_s for o in out]).reshape(-1, 3),
        np.array([o.cov_att_i_rad2 for o in out]).reshape(-1, 3, 3),
    )
    return truth, sun_b, published, track, pipe.stats, nis


def run_stack(
    sim_cfg: SimConfig,
    driver: DriverConfig,
    filter_cfg: PipelineConfig,
    *,
    settle_s: float = 600.0,
    commands: bool = True,
    converged_deg: float = CONVERGED_DEG,
    nis: bool = False,
    label: str = '',
) -> RunResult:
    """
    Simulate ``sim_cfg``, run the driver and the attitude filter over it and grade them.

    (module docstring).

    The per-epoch mode runs when the simulator's controller steers with the stack's output
    (``sim_cfg.perturbations.control_attitude_source == "external"``) or ``nis`` is asked for;
    the batch mode otherwise.

    :param driver: the ``ipss_driver`` configuration (nominal cells; the simulator's are
        perturbed).
    :param filter_cfg: the ``sun_mag_attitude`` configuration.
    :param settle_s: attitude, rate, NEES and NIS statistics start this long after the first epoch
        [s].
    :param commands: give the filter the magnetorquer commands (``magnetorquer/dipole``).
    :param converged_deg: threshold of :attr:`RunResult.convergence_s` [deg].
    :param nis: record the NIS of every vector update.
    :param label: name of the run in tables (default: the scenario's).
    """
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    t_start, cpu_start = time.perf_counter(), time.process_time()
    sim = Simulator(sim_cfg)
    external = sim_cfg.perturbations.control_attitude_source == 'external'
    nis_samples: dict[str, list[float]] | None = None
    if external or nis:
        truth, sun_b, published, track, st, nis_samples = _run_per_epoch(
            sim, driver, filter_cfg, commands=commands, external=external, settle_s=settle_s
        )
    else:
        truth, sun_b, published, track, st = _run_batch(sim, driver, filter_cfg, commands=commands)
    return grade(
        truth,
        sun_b=sun_b,
        published=published,
        attitude=track,
        settle_s=settle_s,
        converged_deg=converged_deg,
        nis=nis_samples,
        initialisations=st.initialisations,
        rejected=dict(st.rejected),
        label=label,
        scenario=sim_cfg.scenario.name,
        compute_s=time.perf_counter() - t_start,
        cpu_s=time.process_time() - cpu_start,
        nis_dof=filter_cfg.nis_dof,
    )


def case_configs(spec: CaseSpec) -> tuple[SimConfig, DriverConfig, PipelineConfig]:
    """
    Return the configurations of a :class:`CaseSpec`.

    Built from its params file as the nodes build theirs.
    """
    from ipss_ros.params.attitude import build_config as attitude_config
    from ipss_ros.params.driver import build_config as driver_config
    from ipss_ros.params.truth_sim import build_sim_config

    driver = driver_config(node_values(spec.params_file, 'ipss_driver'))
    pipe_cfg = attitude_config(node_values(spec.params_file, 'sun_mag_attitude'))
    pipe_cfg = replace(
        pipe_cfg,
        mekf=replace(
            pipe_cfg.mekf, inertia=pipe_cfg.mekf.inertia.scaled(spec.filter_inertia_scale)
        ),
    )
    values = node_values(spec.params_file, 'truth_sim')
    values.update(scenario=spec.scenario, seed=int(spec.seed), duration_s=spec.hours * 3600.0)
    values.update(dict(spec.overrides))
    return build_sim_config(values, allow_external_control=True), driver, pipe_cfg


def run_case(spec: CaseSpec) -> RunResult:
    """Simulate one case from a params file through the stack and grade it (:func:`run_stack`)."""
    sim_cfg, driver, pipe_cfg = case_configs(spec)
    return run_stack(
        sim_cfg,
        driver,
        pipe_cfg,
        settle_s=spec.settle_s,
        commands=spec.commands,
        nis=spec.nis,
        label=spec.label,
    )


__all__ = [
    'AttitudeTrack',
    'CaseSpec',
    'Consistency',
    'RunResult',
    'Truth',
    'case_configs',
    'consistency',
    'effective_samples',
    'grade',
    'run_case',
    'run_stack',
    'time_below',
    'time_stay_below',
]
