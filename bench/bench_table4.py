"""Table 4 of the paper, reproduced: sun-vector, attitude and rate errors in four orbits.

For each scenario (spring equinox / summer solstice × LTDN 18:00 / 12:00) the simulator
(``ipss_ros.core.sim.simulator``: TOMS albedo, Table-2 hardware errors, 5 mV ADC, 250 nT
magnetometer, controlled Earth-pointing attitude) feeds the same core code the nodes run —
``core.sun.estimator.estimate`` (the ``ipss_driver`` configuration of ``config/qsat.yaml``) and
``core.attitude.pipeline.AttitudePipeline`` (the ``sun_mag_attitude`` MEKF, with the filter's
inertia 10 % off as in Section 4.2; told the magnetorquer dipole the simulated controller
commands, as ``truth_sim`` publishes it on ``magnetorquer/dipole``, but not the satellite's
residual dipole, which it estimates) — without DDS. ``--no-commands`` runs the filter
without the commands (the control torque is then followed as a disturbance). Printed per
scenario, beside the paper:

* mean sun-vector error over sunlit epochs with a published vector [deg];
* mean attitude error (angle of the rotation between estimate and truth) [deg], after the
  first ``--settle-s`` seconds; also the mean of the per-axis roll/pitch/yaw errors w.r.t. the
  orbit frame, since the paper does not say which measure its "angle" is;
* mean body-rate error (norm) [deg/s];
* availability of the sun vector and the share of epochs in eclipse;
* the mean attitude NEES (3 DOF: 3 for a consistent covariance, below for a conservative one).

Usage: ``python bench/bench_table4.py [--hours 24] [--jobs 2] [--albedo-map PATH]``
(the TOMS map in ``../shared/data/albedo`` is used when present, else the built-in zonal
model). One full day per scenario takes several minutes of CPU each.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from ipss_ros.core.sim import simulator as sim  # noqa: E402
from ipss_ros.core.attitude.pipeline import AttitudePipeline, PipelineConfig  # noqa: E402
from ipss_ros.core.frames import (  # noqa: E402
    angle_between_rad, euler321_from_dcm, orbit_frame_dcm, quat_angle_rad, quat_conjugate, quat_multiply, quat_to_dcm, quat_to_rotvec,
)
from ipss_ros.core.attitude.mekf import MekfConfig  # noqa: E402
from ipss_ros.core.sun.estimator import estimate  # noqa: E402

PAPER = {  # Table 4: sun [deg], attitude [deg], rate [deg/s]
    "equinox_ltdn18": (1.62, 0.32, 0.0014),
    "equinox_ltdn12": (3.12, 0.43, 0.0007),
    "solstice_ltdn18": (2.30, 0.38, 0.0013),
    "solstice_ltdn12": (3.24, 0.61, 0.0013),
}
TOMS = REPO / ".." / "shared" / "data" / "albedo" / "toms_reflectivity_mean_1p25x1.dat"


def _params(node: str) -> dict:
    doc = yaml.safe_load((REPO / "config" / "qsat.yaml").read_text(encoding="utf-8"))
    return {**doc["/**"]["ros__parameters"], **doc["/**/" + node]["ros__parameters"]}


def run_scenario(name: str, hours: float, settle_s: float, albedo_map: str, seed: int, commands: bool = True) -> dict:
    """Simulate one scenario and return its figures."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    drv = _params("ipss_driver")
    att = _params("sun_mag_attitude")
    # the nodes' own parameter → configuration mappings (albedo culling included)
    from ipss_ros.params.driver import build_config as driver_config
    from ipss_ros.params.attitude import build_config as attitude_config

    est_cfg = driver_config({**drv, "disabled_cells": drv["disabled_cells"] or None}).estimator
    cells = est_cfg.cells
    pipe_cfg = attitude_config(att)
    # Section 4.2: the filter runs with a 10 % inertia error
    pipe_cfg = replace(pipe_cfg, mekf=replace(pipe_cfg.mekf, inertia=pipe_cfg.mekf.inertia.scaled(1.1)))
    pipe = AttitudePipeline(pipe_cfg)
    sc = sim.load_scenarios(sim.default_scenarios_path())[name]
    sc = replace(sc, duration_s=hours * 3600.0)
    simulator = sim.Simulator(sim.SimConfig(scenario=sc, cells=cells, seed=seed, albedo_map_file=albedo_map))
    sun_err, att_err, axis_err, rate_err, nees = [], [], [], [], []
    sunlit = published = eclipse = 0
    t0 = time.perf_counter()
    settle_ns = int(settle_s * 1e9)
    for k in range(len(simulator)):
        s = simulator.step(k)
        pipe.add_orbit_fix(stamp_ns=s.stamp_ns, r_i_m=s.gnss_r_i_m, v_i_m_s=s.gnss_v_i_m_s)
        e = estimate(est_cfg, voltage_v=s.voltage_v, temp_c=s.temp_meas_c)
        lit = s.sun_visible_fraction >= 0.999
        sunlit += lit
        eclipse += s.sun_visible_fraction <= 0.0
        if e.valid:
            pipe.submit("sun", stamp_ns=s.stamp_ns, vector_b=e.sun_b, sigma_rad=e.sigma_post_rad)  # what ipss/sun_quality carries
            if lit:
                published += 1
                sun_err.append(math.degrees(float(angle_between_rad(e.sun_b, s.sun_b))))
        pipe.submit("mag", stamp_ns=s.stamp_ns, vector_b=s.mag_meas_b_t)
        if commands:  # the command of this epoch acts until the next one
            pipe.submit_dipole(stamp_ns=s.stamp_ns, dipole_b_am2=s.dipole_b_am2)
        for o in pipe.flush(s.stamp_ns):
            if o.stamp_ns - simulator.stamps_ns[0] < settle_ns:
                continue
            att_err.append(math.degrees(float(quat_angle_rad(o.q_ib, s.q_ib))))
            dcm_oi = orbit_frame_dcm(s.r_i_m, s.v_i_m_s)
            e_est = euler321_from_dcm(quat_to_dcm(o.q_ib).T @ dcm_oi.T)
            e_true = euler321_from_dcm(quat_to_dcm(s.q_ib).T @ dcm_oi.T)
            axis_err.append(np.degrees(np.abs((e_est - e_true + np.pi) % (2 * np.pi) - np.pi)))
            rate_err.append(math.degrees(float(np.linalg.norm(o.omega_b_rad_s - s.omega_b_rad_s))))
            e_i = quat_to_rotvec(quat_multiply(s.q_ib, quat_conjugate(o.q_ib)))  # left error, inertial axes
            nees.append(float(e_i @ np.linalg.solve(o.cov_att_i_rad2, e_i)))
    wall = time.perf_counter() - t0
    axes = np.array(axis_err) if axis_err else np.full((1, 3), math.nan)
    return {
        "name": name,
        "epochs": len(simulator),
        "wall_s": wall,
        "sun_mean": float(np.mean(sun_err)) if sun_err else math.nan,
        "availability": published / max(sunlit, 1),
        "eclipse": eclipse / len(simulator),
        "att_mean": float(np.mean(att_err)) if att_err else math.nan,
        "att_p95": float(np.percentile(att_err, 95)) if att_err else math.nan,
        "axis_mean": axes.mean(axis=0).tolist(),
        "rate_mean": float(np.mean(rate_err)) if rate_err else math.nan,
        "nees_mean": float(np.mean(nees)) if nees else math.nan,
        "inits": pipe.stats.initialisations,
        "rejected": dict(pipe.stats.rejected),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hours", type=float, default=24.0, help="simulated hours per scenario (Table 4: one day)")
    p.add_argument("--settle-s", type=float, default=600.0, help="attitude statistics start after this [s]")
    p.add_argument("--jobs", type=int, default=2, help="scenarios simulated in parallel")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--albedo-map", default=str(TOMS) if TOMS.is_file() else "", help="TOMS mean map; empty = built-in zonal model")
    p.add_argument("--scenarios", nargs="*", default=list(PAPER))
    p.add_argument("--no-commands", action="store_true", help="do not give the filter the magnetorquer commands")
    a = p.parse_args()
    print("command:", " ".join(sys.argv))
    print(f"load average at start: {os.getloadavg()[0]:.2f}; albedo map: {a.albedo_map or 'built-in zonal model'}")
    print(f"{a.hours:g} h per scenario, 1 Hz, attitude statistics after {a.settle_s:g} s, filter inertia +10 %, seed {a.seed}, "
          f"magnetorquer commands {'NOT given' if a.no_commands else 'given'} to the filter\n")
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        results = list(pool.map(run_scenario, a.scenarios, [a.hours] * len(a.scenarios), [a.settle_s] * len(a.scenarios),
                                [a.albedo_map] * len(a.scenarios), [a.seed] * len(a.scenarios),
                                [not a.no_commands] * len(a.scenarios)))
    head = (f"{'scenario':17s} {'sun deg':>8s} {'paper':>6s} {'avail':>6s} {'eclipse':>7s} {'att deg':>8s} {'paper':>6s} {'att p95':>7s} "
            f"{'roll/pitch/yaw mean deg':>24s} {'rate deg/s':>10s} {'paper':>7s} {'better':>7s}")
    print(head)
    for r in results:
        ps, pa, pr = PAPER[r["name"]]
        better = ("yes" if r["att_mean"] < pa else "NO") + "/" + ("yes" if r["rate_mean"] < pr else "NO")
        axes = "/".join(f"{x:.2f}" for x in r["axis_mean"])
        print(f"{r['name']:17s} {r['sun_mean']:8.2f} {ps:6.2f} {100 * r['availability']:5.1f}% {100 * r['eclipse']:6.1f}% {r['att_mean']:8.3f} {pa:6.2f} "
              f"{r['att_p95']:7.2f} {axes:>24s} {r['rate_mean']:10.4f} {pr:7.4f} {better:>7s}")
    print("\n'better' compares our mean attitude error (total rotation angle) / mean rate error with the paper's; the")
    print("per-axis means are the gentler attitude measure. Wall time per scenario: " + ", ".join(f"{r['name']} {r['wall_s']:.0f} s" for r in results))
    print("QUEST initialisations: " + ", ".join(f"{r['name']} {r['inits']}" for r in results))
    print("mean attitude NEES (3 DOF): " + ", ".join(f"{r['name']} {r['nees_mean']:.2f}" for r in results))


if __name__ == "__main__":
    main()
