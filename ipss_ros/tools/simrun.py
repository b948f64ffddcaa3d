"""One simulated run of the whole stack in-process, without DDS: truth → driver → filter → metrics.

The same pieces the nodes and ``bag_process`` run, in the order the stack runs them:

1. :class:`~ipss_ros.core.sim.simulator.Simulator` (``truth_sim``'s loop) for every epoch of
   the scenario: the truth and the sensor readings (ADC frame, thermistors, magnetometer,
   GNSS fix, magnetorquer command);
2. the driver's batch path over all frames (:func:`ipss_ros.tools.bag_process.estimate_frames`:
   cell screening, moving average, :func:`~ipss_ros.core.sun.estimator.estimate_batch`), keeping
   the rows ``ipss_driver`` would publish;
3. the attitude filter's offline batch (:func:`attitude_batch`, the one place that calls
   :mod:`ipss_ros.core.attitude.batch`), fed what ``sun_mag_attitude`` subscribes to;
4. the errors against the truth (:class:`RunMetrics`).

Used by ``bench/bench_table4.py`` (Table 4) and ``ipss_ros.tools.campaign`` (Monte-Carlo runs).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from ipss_ros.core.attitude.batch import BatchInputs, BatchResult, run_batch
from ipss_ros.core.attitude.pipeline import PipelineConfig
from ipss_ros.core.frames import angle_between_rad, euler321_from_dcm, orbit_frame_dcm, quat_angle_rad, quat_conjugate, quat_multiply, quat_to_dcm, quat_to_rotvec
from ipss_ros.core.sim.simulator import SimConfig, Simulator
from ipss_ros.params.driver import DriverConfig

FloatArray = NDArray[np.float64]

#: Default attitude error below which a run counts as converged [deg] (:attr:`RunMetrics.convergence_s`).
CONVERGED_DEG = 1.0
#: A sun vector counts as sunlit truth when at least this fraction of the solar disc is visible.
SUNLIT_FRACTION = 0.999


@dataclass(frozen=True)
class RunMetrics:
    """The figures of one run (angles in degrees, rates in deg/s, times in seconds).

    Sun-vector errors are over sunlit epochs with a published vector; attitude, per-axis and
    rate errors over filter outputs at least ``settle_s`` after the first epoch.

    :ivar convergence_s: time from the first epoch until the attitude error stays below
        ``converged_deg`` for the rest of the run (NaN: never).
    :ivar nees_mean: mean attitude NEES (3 DOF: 3 for a consistent covariance).
    :ivar axis_mean_deg: mean absolute roll / pitch / yaw error w.r.t. the orbit frame.

    ``compute_s`` and ``cpu_s`` are measurements of this execution; every other field is a
    function of the configuration (seeds included) alone.
    """

    epochs: int
    sim_s: float
    sun_mean_deg: float
    sun_p95_deg: float
    sun_max_deg: float
    availability: float
    eclipse: float
    att_mean_deg: float
    att_p95_deg: float
    att_max_deg: float
    axis_mean_deg: tuple[float, float, float]
    rate_mean_deg_s: float
    rate_p95_deg_s: float
    rate_max_deg_s: float
    nees_mean: float
    convergence_s: float
    initialisations: int
    rejected: dict[str, int]
    compute_s: float  #: wall time of the run in its process [s]
    cpu_s: float  #: CPU time of its process during the run [s] (less sensitive to other load than compute_s)

    def as_dict(self) -> dict[str, object]:
        """Plain Python values (JSON-ready)."""
        return asdict(self)


def attitude_batch(cfg: PipelineConfig, inputs: BatchInputs) -> BatchResult:
    """The attitude filter over a whole run (``sun_mag_attitude``'s pipeline, offline batch form).

    The single call into :mod:`ipss_ros.core.attitude.batch` of the simulated-stack tools: a
    change of that API touches only this function.
    """
    return run_batch(cfg, inputs)


def _stats(x: FloatArray) -> tuple[float, float, float]:
    if x.size == 0:
        return math.nan, math.nan, math.nan
    return float(np.mean(x)), float(np.percentile(x, 95)), float(np.max(x))


def convergence_time_s(t_s: FloatArray, err_deg: FloatArray, threshold_deg: float) -> float:
    """First time from which ``err_deg`` stays below ``threshold_deg`` to the end (NaN: never).

    :param t_s: sample times [s] (increasing); ``err_deg``: errors at those times.
    """
    if err_deg.size == 0:
        return math.nan
    above = np.flatnonzero(~(err_deg < threshold_deg))
    if above.size == 0:
        return float(t_s[0])
    if above[-1] == err_deg.size - 1:
        return math.nan
    return float(t_s[above[-1] + 1])


def run_stack(sim_cfg: SimConfig, driver: DriverConfig, filter_cfg: PipelineConfig, *, settle_s: float = 600.0,
              commands: bool = True, converged_deg: float = CONVERGED_DEG) -> RunMetrics:
    """Simulate ``sim_cfg`` and run the driver and the attitude filter over it (module docstring).

    :param driver: the ``ipss_driver`` configuration (nominal cells; the simulator's are perturbed).
    :param filter_cfg: the ``sun_mag_attitude`` configuration.
    :param settle_s: attitude, rate and NEES statistics start this long after the first epoch [s].
    :param commands: give the filter the magnetorquer commands (``magnetorquer/dipole``).
    :param converged_deg: threshold of :attr:`RunMetrics.convergence_s` [deg].
    """
    t_start, cpu_start = time.perf_counter(), time.process_time()
    sim = Simulator(sim_cfg)
    n = len(sim)
    n_cells = sim_cfg.cells.n_cells
    stamps = sim.stamps_ns.astype(np.int64)
    volt = np.empty((n, n_cells))
    temp = np.empty((n, n_cells))
    sun_true = np.empty((n, 3))
    visible = np.empty(n)
    q_true = np.empty((n, 4))
    w_true = np.empty((n, 3))
    r_true = np.empty((n, 3))
    v_true = np.empty((n, 3))
    mag = np.empty((n, 3))
    gnss_r = np.empty((n, 3))
    gnss_v = np.empty((n, 3))
    dipole = np.empty((n, 3))
    for k in range(n):
        s = sim.step(k)
        volt[k], temp[k] = s.voltage_v, s.temp_meas_c
        sun_true[k], visible[k] = s.sun_b, s.sun_visible_fraction
        q_true[k], w_true[k], r_true[k], v_true[k] = s.q_ib, s.omega_b_rad_s, s.r_i_m, s.v_i_m_s
        mag[k], gnss_r[k], gnss_v[k], dipole[k] = s.mag_meas_b_t, s.gnss_r_i_m, s.gnss_v_i_m_s, s.dipole_b_am2

    # the driver (ipss_driver's batch path); imported here: bag_process pulls in the bag layer
    from ipss_ros.tools.bag_process import RawFrames, estimate_frames

    res, publish = estimate_frames(driver, RawFrames(stamps, stamps, volt, temp, {}))
    rows = np.flatnonzero(publish)
    lit = visible >= SUNLIT_FRACTION
    sun_err = np.degrees(angle_between_rad(res.sun_b[publish & lit], sun_true[publish & lit]))

    # the filter (sun_mag_attitude), fed what it subscribes to
    no_cmd = np.zeros(0, dtype=np.int64)
    inputs = BatchInputs(fix_stamp_ns=stamps, fix_r_i_m=gnss_r, fix_v_i_m_s=gnss_v,
                         cmd_stamp_ns=stamps if commands else no_cmd, cmd_dipole_b_am2=dipole if commands else np.zeros((0, 3)),
                         sun_stamp_ns=stamps[rows], sun_b=res.sun_b[rows], sun_sigma_rad=res.sigma_post_rad[rows],
                         mag_stamp_ns=stamps, mag_b_t=mag)
    out = attitude_batch(filter_cfg, inputs)
    k = np.searchsorted(stamps, out.stamp_ns)
    t_s = (out.stamp_ns - stamps[0]) * 1e-9
    att_all = np.degrees(quat_angle_rad(out.q_ib, q_true[k]))
    keep = t_s >= settle_s
    kk = k[keep]
    att = att_all[keep]
    dcm_oi = orbit_frame_dcm(r_true[kk], v_true[kk])
    e_est = euler321_from_dcm(np.swapaxes(quat_to_dcm(out.q_ib[keep]), 1, 2) @ np.swapaxes(dcm_oi, 1, 2))
    e_true = euler321_from_dcm(np.swapaxes(quat_to_dcm(q_true[kk]), 1, 2) @ np.swapaxes(dcm_oi, 1, 2))
    axis = np.degrees(np.abs((e_est - e_true + np.pi) % (2 * np.pi) - np.pi))
    rate = np.degrees(np.linalg.norm(out.omega_b_rad_s[keep] - w_true[kk], axis=1))
    e_i = quat_to_rotvec(quat_multiply(q_true[kk], quat_conjugate(out.q_ib[keep])))  # left error, inertial axes
    nees = np.einsum("ni,ni->n", e_i, np.linalg.solve(out.cov_att_i_rad2[keep], e_i[:, :, None])[:, :, 0]) if kk.size else np.zeros(0)
    sun_s, att_s, rate_s = _stats(sun_err), _stats(att), _stats(rate)
    axis_mean = tuple(float(a) for a in axis.mean(axis=0)) if kk.size else (math.nan,) * 3
    return RunMetrics(
        epochs=n,
        sim_s=float(stamps[-1] - stamps[0]) / 1e9,
        sun_mean_deg=sun_s[0], sun_p95_deg=sun_s[1], sun_max_deg=sun_s[2],
        availability=float(np.count_nonzero(publish & lit) / max(int(np.count_nonzero(lit)), 1)),
        eclipse=float(np.mean(visible <= 0.0)),
        att_mean_deg=att_s[0], att_p95_deg=att_s[1], att_max_deg=att_s[2],
        axis_mean_deg=axis_mean,  # type: ignore[arg-type]
        rate_mean_deg_s=rate_s[0], rate_p95_deg_s=rate_s[1], rate_max_deg_s=rate_s[2],
        nees_mean=float(np.mean(nees)) if nees.size else math.nan,
        convergence_s=convergence_time_s(t_s, att_all, converged_deg),
        initialisations=int(out.stats.initialisations),
        rejected={str(key): int(v) for key, v in sorted(out.stats.rejected.items())},
        compute_s=time.perf_counter() - t_start,
        cpu_s=time.process_time() - cpu_start,
    )
