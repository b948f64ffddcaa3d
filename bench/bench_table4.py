"""Table 4 of the paper, reproduced: sun-vector, attitude and rate errors in four orbits.

For each scenario (spring equinox / summer solstice × LTDN 18:00 / 12:00) the simulator
(``ipss_ros.core.sim.simulator``: TOMS albedo, Table-2 hardware errors, 5 mV ADC, 250 nT
magnetometer, controlled Earth-pointing attitude) feeds the same core code the nodes run,
through :func:`ipss_ros.tools.simrun.run_stack` (shared with ``ipss_ros.tools.campaign``) —
the driver's batch path (the ``ipss_driver`` configuration of ``config/qsat.yaml``) and the
attitude filter's offline batch (the ``sun_mag_attitude`` MEKF, with the filter's inertia 10 %
off as in Section 4.2; told the magnetorquer dipole the simulated controller commands, as
``truth_sim`` publishes it on ``magnetorquer/dipole``, but not the satellite's residual dipole,
which it estimates) — without DDS. ``--no-commands`` runs the filter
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
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from ipss_ros.core.sim.simulator import SimConfig, default_scenarios_path, load_scenarios  # noqa: E402
from ipss_ros.params.files import DEFAULT_PARAMS, node_values  # noqa: E402
from ipss_ros.tools.simrun import run_stack  # noqa: E402

PAPER = {  # Table 4: sun [deg], attitude [deg], rate [deg/s]
    "equinox_ltdn18": (1.62, 0.32, 0.0014),
    "equinox_ltdn12": (3.12, 0.43, 0.0007),
    "solstice_ltdn18": (2.30, 0.38, 0.0013),
    "solstice_ltdn12": (3.24, 0.61, 0.0013),
}
TOMS = REPO / ".." / "shared" / "data" / "albedo" / "toms_reflectivity_mean_1p25x1.dat"


def run_scenario(name: str, hours: float, settle_s: float, albedo_map: str, seed: int, commands: bool = True) -> dict:
    """Simulate one scenario through the in-process stack (:func:`ipss_ros.tools.simrun.run_stack`) and return its figures."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    # the nodes' own parameter → configuration mappings (albedo culling included)
    from ipss_ros.params.driver import build_config as driver_config
    from ipss_ros.params.attitude import build_config as attitude_config

    driver = driver_config(node_values(DEFAULT_PARAMS, "ipss_driver"))
    pipe_cfg = attitude_config(node_values(DEFAULT_PARAMS, "sun_mag_attitude"))
    # Section 4.2: the filter runs with a 10 % inertia error
    pipe_cfg = replace(pipe_cfg, mekf=replace(pipe_cfg.mekf, inertia=pipe_cfg.mekf.inertia.scaled(1.1)))
    sc = load_scenarios(default_scenarios_path())[name]
    sc = replace(sc, duration_s=hours * 3600.0)
    sim_cfg = SimConfig(scenario=sc, cells=driver.estimator.cells, seed=seed, albedo_map_file=albedo_map)
    m = run_stack(sim_cfg, driver, pipe_cfg, settle_s=settle_s, commands=commands)
    return {
        "name": name,
        "epochs": m.epochs,
        "wall_s": m.compute_s,
        "sun_mean": m.sun_mean_deg,
        "availability": m.availability,
        "eclipse": m.eclipse,
        "att_mean": m.att_mean_deg,
        "att_p95": m.att_p95_deg,
        "axis_mean": list(m.axis_mean_deg),
        "rate_mean": m.rate_mean_deg_s,
        "nees_mean": m.nees_mean,
        "inits": m.initialisations,
        "rejected": m.rejected,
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
