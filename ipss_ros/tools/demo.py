"""The main job: the simulated Q-SAT stack end to end, on embedded defaults.

Starts ``truth_sim`` (a scenario of ``config/scenarios.yaml``, faster than real time,
driving ``/clock``), ``ipss_driver`` and ``sun_mag_attitude`` (``use_sim_time``) as
processes, watches their topics from an in-process rclpy node, and writes

* ``<out>/errors.csv``: per epoch the true and estimated sun vectors, the sun-vector
  error and the driver's 1σ, the attitude error and the body-rate error;
* ``<out>/errors.png``: the errors over time (Fig.-17 style);
* ``<out>/summary.md``: the figures printed at the end;
* ``<out>/logs/``: every node's log.

Usage: ``python -m ipss_ros.tools.demo [--scenario NAME] [--rtf N] [--duration-s S] [--out DIR]``;
the default is one orbit of the spring-equinox dawn-dusk scenario at 50x real time (about
two minutes). ``--scenario changsha_pass_20210325 --duration-s 0`` runs the on-orbit pass of
Figs. 18-19, where the sun and the field are within ~15 deg of anti-parallel for minutes and
the attitude about their common line is weakly observed (the paper's remark in Section 4.2).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import Illuminance
from tqdm import tqdm

from ipss_ros.core.frames import angle_between_rad, quat_angle_rad
from ipss_ros.core.simulation import default_scenarios_path, load_scenarios
from ipss_ros.nodes.common import stamp_to_ns
from ipss_ros.tools.stack import Stack

#: Wait this long for the nodes to come up and match [s].
START_TIMEOUT_S = 30.0
#: Attitude statistics exclude the filter's first seconds of convergence [s of simulated
#: time from the first epoch], at most half the run.
SETTLE_S = 60.0


class Monitor:
    """Collects truth and estimates by stamp."""

    def __init__(self, context: Context) -> None:
        self.node = rclpy.create_node("ipss_demo_monitor", context=context)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=500, reliability=ReliabilityPolicy.RELIABLE)
        self.truth: dict[int, np.ndarray] = {}
        self.est: dict[int, np.ndarray] = {}
        self.sigma: dict[int, float] = {}
        self.lux: dict[int, float] = {}
        self.att_truth: dict[int, np.ndarray] = {}
        self.att_est: dict[int, np.ndarray] = {}
        self.node.create_subscription(Vector3Stamped, "truth/sun_vector", lambda m: self._vec(self.truth, m), qos)
        self.node.create_subscription(Vector3Stamped, "ipss/sun_vector", lambda m: self._vec(self.est, m), qos)
        self.node.create_subscription(Vector3Stamped, "ipss/sun_quality", lambda m: self.sigma.__setitem__(stamp_to_ns(m.header.stamp), m.vector.z), qos)
        self.node.create_subscription(Illuminance, "truth/illuminance", lambda m: self.lux.__setitem__(stamp_to_ns(m.header.stamp), m.illuminance), qos)
        self.node.create_subscription(Odometry, "truth/attitude", lambda m: self._att(self.att_truth, m), qos)
        self.node.create_subscription(Odometry, "attitude", lambda m: self._att(self.att_est, m), qos)

    @staticmethod
    def _att(store: dict[int, np.ndarray], msg: Odometry) -> None:
        o, w = msg.pose.pose.orientation, msg.twist.twist.angular
        store[stamp_to_ns(msg.header.stamp)] = np.array([o.x, o.y, o.z, o.w, w.x, w.y, w.z])

    @staticmethod
    def _vec(store: dict[int, np.ndarray], msg: Vector3Stamped) -> None:
        store[stamp_to_ns(msg.header.stamp)] = np.array([msg.vector.x, msg.vector.y, msg.vector.z])


def run_demo(scenario: str, rtf: float, duration_s: float, out: Path) -> int:
    """Run the stack once; returns a process exit code."""
    sc = load_scenarios(default_scenarios_path())[scenario]
    duration = duration_s or sc.duration_s
    n_epochs = int(round(duration / sc.step_s)) + 1
    out.mkdir(parents=True, exist_ok=True)
    print(f"scenario {scenario}: {sc.description}")
    print(f"simulating {duration:g} s ({n_epochs} epochs) at {rtf:g}x real time; outputs in {out}")
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    monitor = Monitor(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(monitor.node)
    stack = Stack(out / "logs")
    try:
        stack.start("ipss_driver", use_sim_time=True)
        stack.start("sun_mag_attitude", use_sim_time=True)
        # the estimator side must be listening before the simulation starts publishing
        deadline = time.monotonic() + START_TIMEOUT_S
        while (monitor.node.count_publishers("ipss/sun_vector") == 0 or monitor.node.count_publishers("attitude") == 0) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        sim = stack.start("truth_sim", f"scenario:={scenario}", f"real_time_factor:={rtf}", f"duration_s:={float(duration)}", "wait_for_subscribers:=true")
        with tqdm(total=n_epochs, unit="epoch", desc="simulated epochs", mininterval=1.0) as bar:
            while sim.proc.poll() is None:
                executor.spin_once(timeout_sec=0.05)
                bar.update(len(monitor.truth) - bar.n)
                if stack.failed():
                    break
            end = time.monotonic() + 2.0  # the last estimates trail the last truth
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
            bar.update(len(monitor.truth) - bar.n)
        failed = stack.failed()
        if failed:
            for n in failed:
                print(f"node {n.name} failed (exit {n.proc.returncode}); its log:\n{n.log_text()[-3000:]}", file=sys.stderr)
            return 1
    finally:
        codes = stack.stop()
        executor.shutdown()
        monitor.node.destroy_node()
        rclpy.try_shutdown(context=context)
    bad_exit = {k: v for k, v in codes.items() if v != 0}
    if bad_exit:
        print(f"nodes exited with errors: {bad_exit}; logs in {out / 'logs'}", file=sys.stderr)
        return 1
    return report(monitor, n_epochs, out)


def report(monitor: Monitor, n_epochs: int, out: Path) -> int:
    """Write the CSV, the plot and the summary; print the summary."""
    stamps = sorted(monitor.truth)
    if not stamps:
        print("no truth received: the simulation did not reach this process", file=sys.stderr)
        return 1
    t0 = stamps[0]
    nan3 = [math.nan] * 3
    rows = []
    for s in stamps:
        est = monitor.est.get(s)
        err = float(np.degrees(angle_between_rad(est, monitor.truth[s]))) if est is not None else math.nan
        att_t, att_e = monitor.att_truth.get(s), monitor.att_est.get(s)
        if att_t is not None and att_e is not None:
            att_err = float(np.degrees(quat_angle_rad(att_e[:4], att_t[:4])))
            rate_err = float(np.degrees(np.linalg.norm(att_e[4:] - att_t[4:])))
        else:
            att_err = rate_err = math.nan
        rows.append((s, (s - t0) / 1e9, monitor.lux.get(s, math.nan), *monitor.truth[s], *(est if est is not None else nan3), err,
                     math.degrees(monitor.sigma.get(s, math.nan)), att_err, rate_err))
    with open(out / "errors.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["stamp_ns", "t_s", "illuminance_lx", "truth_x", "truth_y", "truth_z", "est_x", "est_y", "est_z", "sun_error_deg", "sun_sigma_deg",
                    "attitude_error_deg", "rate_error_deg_s"])
        w.writerows(rows)
    data = np.array([r[1:] for r in rows], dtype=float)
    sunlit = data[:, 1] > 0.0
    err = data[:, 8]
    have = np.isfinite(err)
    lit_err = err[sunlit & have]
    att, rate = data[:, 10], data[:, 11]
    settle_s = min(SETTLE_S, 0.5 * float(data[-1, 0]))
    settled = data[:, 0] >= settle_s
    att_ok = np.isfinite(att) & settled
    lines = [
        "| figure | value |",
        "|---|---|",
        f"| epochs simulated | {len(stamps)} of {n_epochs} |",
        f"| sunlit epochs | {int(sunlit.sum())} |",
        f"| sun vectors published (sunlit) | {int((sunlit & have).sum())} ({100 * (sunlit & have).sum() / max(sunlit.sum(), 1):.1f} %) |",
        f"| sun vectors published in eclipse | {int((~sunlit & have).sum())} |",
    ]
    if lit_err.size:
        lines += [
            f"| sun-vector error, mean | {lit_err.mean():.3f} deg |",
            f"| sun-vector error, RMS | {math.sqrt(np.mean(lit_err**2)):.3f} deg |",
            f"| sun-vector error, p95 / max | {np.percentile(lit_err, 95):.3f} / {lit_err.max():.3f} deg |",
            f"| driver's 1-sigma, RMS | {math.sqrt(np.nanmean(data[sunlit & have, 9] ** 2)):.3f} deg |",
        ]
    lines.append(f"| attitude outputs | {int(np.isfinite(att).sum())} |")
    if att_ok.any():
        lines += [
            f"| attitude error after {settle_s:.0f} s, mean / p95 | {att[att_ok].mean():.3f} / {np.percentile(att[att_ok], 95):.3f} deg |",
            f"| body-rate error after {settle_s:.0f} s, mean | {rate[att_ok].mean():.4f} deg/s |",
        ]
    summary = "\n".join(lines)
    (out / "summary.md").write_text(summary + "\n", encoding="utf-8")
    _plot(data, out / "errors.png")
    print(summary)
    print(f"\nwritten: {out / 'errors.csv'}, {out / 'errors.png'}, {out / 'summary.md'}; node logs in {out / 'logs'}")
    return 0 if lit_err.size and att_ok.any() else 1


def _plot(data: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    axes[0].plot(data[:, 0], data[:, 8], ".", ms=2, label="sun-vector error")
    axes[0].plot(data[:, 0], data[:, 9], ".", ms=1, alpha=0.5, label="driver 1-sigma (a-posteriori)")
    axes[0].set_ylabel("[deg]")
    axes[0].set_title("truth_sim + ipss_driver + sun_mag_attitude vs truth")
    axes[1].plot(data[:, 0], data[:, 10], "-", lw=0.8, label="attitude error")
    axes[1].set_ylabel("[deg]")
    axes[2].plot(data[:, 0], data[:, 11], "-", lw=0.8, label="body-rate error")
    axes[2].set_ylabel("[deg/s]")
    axes[2].set_xlabel("time since start [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="equinox_ltdn18", help="scenario in config/scenarios.yaml")
    p.add_argument("--rtf", type=float, default=50.0, help="real-time factor of the simulation (0 = as fast as possible)")
    p.add_argument("--duration-s", type=float, default=5700.0, help="simulated duration [s] (default: one orbit); 0 = the scenario's")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory")
    a = p.parse_args(argv)
    sys.exit(run_demo(a.scenario, a.rtf, a.duration_s, a.out))


if __name__ == "__main__":
    main()
