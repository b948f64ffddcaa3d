"""The main job: the simulated Q-SAT stack end to end, on embedded defaults.

Starts ``truth_sim`` (a scenario of ``config/scenarios.yaml``, faster than real time,
driving ``/clock``) and ``ipss_driver`` (``use_sim_time``) as processes, watches their
topics from an in-process rclpy node, and writes

* ``<out>/sun_errors.csv``: per epoch the true and estimated sun vectors, the angular
  error and the driver's 1σ;
* ``<out>/sun_error.png``: the error over time (Fig.-17 style);
* ``<out>/summary.md``: the figures printed at the end;
* ``<out>/logs/``: every node's log.

Usage: ``python -m ipss_ros.tools.demo [--scenario NAME] [--rtf N] [--duration-s S] [--out DIR]``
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
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import Illuminance
from tqdm import tqdm

from ipss_ros.core.frames import angle_between_rad
from ipss_ros.core.simulation import default_scenarios_path, load_scenarios
from ipss_ros.nodes.common import stamp_to_ns
from ipss_ros.tools.stack import Stack

#: Wait this long for the nodes to come up and match [s].
START_TIMEOUT_S = 30.0


class Monitor:
    """Collects truth and estimates by stamp."""

    def __init__(self, context: Context) -> None:
        self.node = rclpy.create_node("ipss_demo_monitor", context=context)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=500, reliability=ReliabilityPolicy.RELIABLE)
        self.truth: dict[int, np.ndarray] = {}
        self.est: dict[int, np.ndarray] = {}
        self.sigma: dict[int, float] = {}
        self.lux: dict[int, float] = {}
        self.node.create_subscription(Vector3Stamped, "truth/sun_vector", lambda m: self._vec(self.truth, m), qos)
        self.node.create_subscription(Vector3Stamped, "ipss/sun_vector", lambda m: self._vec(self.est, m), qos)
        self.node.create_subscription(Vector3Stamped, "ipss/sun_quality", lambda m: self.sigma.__setitem__(stamp_to_ns(m.header.stamp), m.vector.z), qos)
        self.node.create_subscription(Illuminance, "truth/illuminance", lambda m: self.lux.__setitem__(stamp_to_ns(m.header.stamp), m.illuminance), qos)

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
        # the estimator side must be listening before the simulation starts publishing
        deadline = time.monotonic() + START_TIMEOUT_S
        while monitor.node.count_publishers("ipss/sun_vector") == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        sim = stack.start("truth_sim", f"scenario:={scenario}", f"real_time_factor:={rtf}", f"duration_s:={duration}")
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
    rows = []
    for s in stamps:
        est = monitor.est.get(s)
        err = float(np.degrees(angle_between_rad(est, monitor.truth[s]))) if est is not None else math.nan
        rows.append((s, (s - t0) / 1e9, monitor.lux.get(s, math.nan), *monitor.truth[s], *(est if est is not None else [math.nan] * 3), err, math.degrees(monitor.sigma.get(s, math.nan))))
    with open(out / "sun_errors.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["stamp_ns", "t_s", "illuminance_lx", "truth_x", "truth_y", "truth_z", "est_x", "est_y", "est_z", "error_deg", "sigma_deg"])
        w.writerows(rows)
    data = np.array([r[1:] for r in rows], dtype=float)
    sunlit = data[:, 1] > 0.0
    err = data[:, 8]
    have = np.isfinite(err)
    lit_err = err[sunlit & have]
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
    summary = "\n".join(lines)
    (out / "summary.md").write_text(summary + "\n", encoding="utf-8")
    _plot(data, out / "sun_error.png")
    print(summary)
    print(f"\nwritten: {out / 'sun_errors.csv'}, {out / 'sun_error.png'}, {out / 'summary.md'}; node logs in {out / 'logs'}")
    return 0 if lit_err.size else 1


def _plot(data: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(data[:, 0], data[:, 8], ".", ms=2, label="sun-vector error")
    ax.plot(data[:, 0], data[:, 9], "-", lw=0.8, label="driver 1-sigma")
    ax.set_xlabel("time since start [s]")
    ax.set_ylabel("[deg]")
    ax.set_title("IPSS sun-vector error vs truth (truth_sim + ipss_driver)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="changsha_pass_20210325", help="scenario in config/scenarios.yaml")
    p.add_argument("--rtf", type=float, default=20.0, help="real-time factor of the simulation (0 = as fast as possible)")
    p.add_argument("--duration-s", type=float, default=0.0, help="simulated duration [s]; 0 = the scenario's")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory")
    a = p.parse_args(argv)
    sys.exit(run_demo(a.scenario, a.rtf, a.duration_s, a.out))


if __name__ == "__main__":
    main()
