"""``ipss_driver``: the IPSS sun-vector estimator as a ROS 2 node (paper §2.3, eqs. 3–10).

A thin node: each ADC frame goes message → Python floats → the core's per-sample path
(:func:`ipss_ros.core.sun.adc_frame.check_lengths_one`, :func:`~ipss_ros.core.sun.adc_frame.screen_cells_one`,
:func:`ipss_ros.core.sun.estimator.estimate_values`) → message. All physics and screening live
in :mod:`ipss_ros.core`. The sun vector is published before the quality message and the
diagnostics bookkeeping, which the timer turns into ``/diagnostics``.

Topics
    ``ipss/raw`` (subscribed, ``sensor_msgs/msg/BatteryState``): one ADC frame.
    ``header.stamp`` = sample time (UTC epoch), ``cell_voltage`` = the 16 sense-resistor
    voltages [V] in cell order, ``cell_temperature`` = the 16 thermistor readings [°C].
    Best-effort, KEEP_LAST 50: matches reliable and best-effort publishers.

    ``ipss/sun_vector`` (``geometry_msgs/msg/Vector3Stamped``): unit sun vector in the body
    frame, ``header.stamp`` copied from the frame, ``header.frame_id`` = ``frame_id``.
    Published only for a valid estimate.

    ``ipss/sun_quality`` (``geometry_msgs/msg/Vector3Stamped``, same stamp and frame_id,
    published with every sun vector): ``vector.x`` = number of cells used, ``vector.y`` =
    RMS post-fit current residual [A], ``vector.z`` = 1σ angular uncertainty [rad] from the
    estimator's information matrix, a-posteriori: scaled by √max(1, χ²/dof) of the residuals,
    so a fit that misfits (albedo, calibration) reports a larger uncertainty.

    ``/diagnostics`` (``diagnostic_msgs/msg/DiagnosticArray``, every ``diagnostics_period_s``):
    one status ``<node>: sun vector`` with the counters below, ``<node>`` = the node's fully
    qualified name without the leading ``/`` (``ipss_driver``, ``sat1/ipss_driver``), hardware_id
    = the ``hardware_id`` parameter (``ipss``).

Cell health (``fdi``, :mod:`ipss_ros.core.sun.health`): every frame is fitted without the cells
declared failed, and every cell's evidence is updated from its residual against the fit. The
``/diagnostics`` status carries ``fdi`` (on/off), ``fdi.excluded_cells`` (the cells excluded now,
0-based), ``fdi.cell_state`` (16 entries: ``healthy``, ``suspect`` = some evidence but still
used, ``failed`` = excluded), ``fdi.evidence`` (16 numbers: net disagreeing frames, failed at
``fdi_fail_evidence``) and ``fdi.changes`` (state changes so far); the level is WARN while a
cell is excluded. ``ipss/sun_quality``'s ``x`` (cells used) counts the cells of the fit, the
excluded ones not among them. Every change is logged (a warning when a cell is declared failed,
an info line when it is used again).

Per frame: stamp check (zero / duplicate / out of order) → array lengths → stamp accepted →
per-cell screening (NaN/Inf, negative beyond noise, saturated, bad temperature: the cell is
masked and counted) → optional moving average → estimate. A frame error drops the frame
(counter ``drop.<reason>`` and a throttled warning); an invalid estimate (``eclipse``,
``too_few_cells``, ``degenerate_geometry``, ``not_converged``) publishes nothing and is counted
the same way. A non-finite or non-unit vector is never published (``drop.nonfinite_output``).

Diagnostics level: WARN while waiting for the first frame, when no frame came for
:data:`NO_INPUT_WARN_S`, in eclipse, after a drop or a masked cell in the last
:data:`RECENT_PROBLEM_S`, or with disabled cells; ERROR when frames arrive but neither a
valid vector nor an eclipse was seen for :data:`NO_OUTPUT_ERROR_S`; OK otherwise.

Forms: :class:`IpssDriver` (``ipss_driver``, active from the start) and :class:`IpssDriverManaged`
(``ipss_driver_managed``, a lifecycle node, :mod:`ipss_ros.nodes.lifecycle`), one logic
(:class:`IpssDriverLogic`).

Parameters: the table :data:`PARAMETERS` (mirrored key by key in ``config/qsat.yaml``).
Every parameter is read-only: the cell model and estimator are validated and built once
at start-up; a bad value stops the node with one fatal log line naming the key (exit 2).
"""

from __future__ import annotations

from collections.abc import Sequence
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import BatteryState

from ipss_ros.core.sun.adc_frame import (
    CELL_OK,
    CELL_REASONS,
    FRAME_REASONS,
    FrameAverager,
    StampGate,
    check_lengths_one,
    screen_cells_one,
)
from ipss_ros.core.errors import InputError
from ipss_ros.core.sun.estimator import OK, REASONS, estimate_values, warm_up
from ipss_ros.core.sun.health import STATES, CellChange, CellHealth, warm_up as warm_up_health
from ipss_ros.nodes.common import (
    NS_PER_S,
    OUTPUT_QOS_DEPTH,
    declare_parameter_table,
    diagnostic_status,
    run,
    sensor_input_qos,
)
from ipss_ros.nodes.lifecycle import ManagedNode, NodeLogic
from ipss_ros.params.driver import PARAMETERS, build_config

NODE_NAME = 'ipss_driver'
#: The /diagnostics status is named ``<fully qualified node name without the leading />: sun vector``
#: (:data:`DIAGNOSTIC_NAME` for the node ``/ipss_driver``).
DIAGNOSTIC_TASK = 'sun vector'
DIAGNOSTIC_NAME = f'{NODE_NAME}: {DIAGNOSTIC_TASK}'
RAW_TOPIC = 'ipss/raw'
SUN_TOPIC = 'ipss/sun_vector'
QUALITY_TOPIC = 'ipss/sun_quality'

#: Frames arriving but no valid vector and no eclipse for this long [s] → diagnostics ERROR.
NO_OUTPUT_ERROR_S = 5.0
#: A drop or a masked cell keeps the diagnostics at WARN for this long [s].
RECENT_PROBLEM_S = 5.0
#: No frame for this long [s] (after the first one) → diagnostics WARN.
NO_INPUT_WARN_S = 5.0
#: Largest accepted deviation of the published vector's norm from 1.
UNIT_NORM_TOL = 1e-9
#: Warnings about bad frames are throttled to one per this many seconds per call site.
WARN_THROTTLE_S = 5.0

#: Estimate reasons that publish nothing (every entry of REASONS except 'ok').
ESTIMATE_REASONS = tuple(r for r in REASONS if r != 'ok')
#: Every reason a frame can end without output, in diagnostics order.
DROP_REASONS = FRAME_REASONS + ESTIMATE_REASONS + ('nonfinite_output',)
#: Cell screening reasons (every entry of CELL_REASONS except 'ok').
MASK_REASONS = tuple(r for r in CELL_REASONS if r != 'ok')


class IpssDriverLogic(NodeLogic):
    """ADC frames on ``ipss/raw`` → sun vector, quality and diagnostics (see the module docstring);
    the logic of both node forms, :class:`IpssDriver` and :class:`IpssDriverManaged`."""

    def _declare(self) -> None:
        self._values = declare_parameter_table(self, PARAMETERS)  # type: ignore[arg-type]

    def _configure(self) -> None:
        self._cfg = build_config(self._values)
        cfg = self._cfg
        # the status name carries the node's real name: two drivers (namespaces, renamed) do not collide
        self._diag_name = f'{self.get_fully_qualified_name().lstrip("/")}: {DIAGNOSTIC_TASK}'
        self._gate = StampGate()
        self._averager = FrameAverager(cfg.averaging_window) if cfg.averaging_window > 1 else None

        self._samples_in = 0
        self._published = 0
        self._drops = dict.fromkeys(DROP_REASONS, 0)
        self._masked = [0] * len(CELL_REASONS)  # masked cells summed over all frames, by reason code
        self._last_problem_s: dict[str, float] = {}  # reason -> monotonic time of the last occurrence
        self._eclipse = False
        self._last_cells_used = 0
        self._last_residual_a = math.nan
        self._last_sigma_rad = math.nan
        self._first_frame_s: float | None = None
        self._last_frame_s = 0.0
        self._last_ok_s = 0.0  # last valid vector or eclipse
        self._last_invalid_reason = ''
        self._period_frames = 0
        self._period_cb_ns = 0
        self._period_cb_max_ns = 0
        self._last_diag_s = time.monotonic()
        # output messages, reused: publish() serialises synchronously, so each frame only
        # sets the fields that change (stamp and values); frame_id is set once
        self._sun_msg = Vector3Stamped()
        self._sun_msg.header.frame_id = cfg.frame_id
        self._quality_msg = Vector3Stamped()
        self._quality_msg.header.frame_id = cfg.frame_id

        # load (or, first on a machine, compile) the ML kernel before the first frame arrives
        warm_up(cfg.estimator)
        self._health = CellHealth(cfg.estimator, cfg.health) if cfg.health is not None else None
        if self._health is not None:
            warm_up_health(self._health)
        self._sun_pub = self._publisher(Vector3Stamped, SUN_TOPIC, OUTPUT_QOS_DEPTH)
        self._quality_pub = self._publisher(Vector3Stamped, QUALITY_TOPIC, OUTPUT_QOS_DEPTH)
        self._diag_pub = self._publisher(DiagnosticArray, '/diagnostics', OUTPUT_QOS_DEPTH)

        est = cfg.estimator
        if cfg.culled_cells:
            self.get_logger().info(f'albedo culling: cells {list(cfg.culled_cells)} face within '
                                   f'{self._values["albedo_cull_angle_deg"]:g} deg of nadir_b and are not used')
        if cfg.disabled_cells:
            msg = f'cells {list(cfg.disabled_cells)} disabled'
            if cfg.enabled_min_cells < 3:
                self.get_logger().warning(
                    f'{msg}: some directions now see only {cfg.enabled_min_cells} enabled cell(s) within '
                    f'max_incidence_deg={math.degrees(est.max_incidence_rad):g}; no estimate there')
            else:
                self.get_logger().info(msg)
        self.get_logger().info(
            f'method={est.method} weighting={est.weighting} averaging_window={cfg.averaging_window} '
            f'min_current_a={est.min_current_a:g} frame_id={cfg.frame_id} hardware_id={cfg.hardware_id}; '
            f'waiting for {self.resolve_topic_name(RAW_TOPIC)}')

    def _start(self) -> None:
        self._subscription(BatteryState, RAW_TOPIC, self._on_raw, sensor_input_qos())
        self._timer(self._cfg.diagnostics_period_s, self._publish_diagnostics)

    # --- per frame -------------------------------------------------------------------------

    def _on_raw(self, msg: BatteryState) -> None:
        if not self.active:
            return
        t0 = time.perf_counter_ns()
        stamp = msg.header.stamp
        self._process(stamp.sec, stamp.nanosec, msg.cell_voltage, msg.cell_temperature)
        dt = time.perf_counter_ns() - t0
        self._period_frames += 1
        self._period_cb_ns += dt
        if dt > self._period_cb_max_ns:
            self._period_cb_max_ns = dt

    def _process(self, sec: int, nanosec: int, cell_voltage: Sequence[float], cell_temperature: Sequence[float]) -> None:
        # The per-sample path works on plain Python floats (numpy's per-call overhead is far
        # larger than the work on 16 values) and publishes the sun vector before the quality
        # message and the bookkeeping of the diagnostics.
        now = time.monotonic()
        self._samples_in += 1
        self._last_frame_s = now
        if self._first_frame_s is None:
            self._first_frame_s = now
            self._last_ok_s = now
        stamp_ns = sec * NS_PER_S + nanosec
        limits = self._cfg.limits
        try:
            self._gate.check(stamp_ns)
            voltage_v, temp_c = check_lengths_one(limits, cell_voltage, cell_temperature)
        except InputError as err:
            self._drop(err.reason, now)
            self.get_logger().warning(f'frame at stamp {stamp_ns} ns dropped: {err}', throttle_duration_sec=WARN_THROTTLE_S)
            return
        self._gate.accept(stamp_ns)

        code = screen_cells_one(limits, voltage_v, temp_c)
        usable: list[bool] | None = None  # None: every cell passed screening
        if any(code):
            usable = [c == CELL_OK for c in code]
            self._count_masked(code, stamp_ns, now)
        if self._averager is not None:
            v_avg, t_avg, u_avg = self._averager.push(np.array(voltage_v), np.array(temp_c),
                                                      np.array(usable if usable is not None else [True] * len(code)))
            voltage_v, temp_c, usable = v_avg.tolist(), t_avg.tolist(), u_avg.tolist()
        if self._health is not None:
            frame = self._health.step(voltage_v=voltage_v, temp_c=temp_c, usable=usable)
            result = frame.result
            if frame.changes:
                self._log_health_changes(frame.changes, stamp_ns)
        else:
            result = estimate_values(self._cfg.estimator, voltage_v=voltage_v, temp_c=temp_c, usable=usable)
        if result.reason != OK:
            reason = REASONS[result.reason]
            self._last_invalid_reason = reason
            if reason == 'eclipse':
                self._drops['eclipse'] += 1
                if not self._eclipse:
                    self.get_logger().info('eclipse: no cell above min_current_a')
                self._eclipse = True
                self._last_ok_s = now
            else:
                self._drop(reason, now)
                self.get_logger().warning(f'no sun vector for stamp {stamp_ns} ns: {reason}', throttle_duration_sec=WARN_THROTTLE_S)
            return

        x, y, z = result.sun_b  # type: ignore[misc]  # valid ⇒ sun_b is set
        norm = math.sqrt(x * x + y * y + z * z)
        if not (math.isfinite(norm) and abs(norm - 1.0) < UNIT_NORM_TOL):
            self._drop('nonfinite_output', now)
            self.get_logger().error(f'estimator returned a non-unit vector {[x, y, z]} for stamp {stamp_ns} ns; dropped',
                                    throttle_duration_sec=WARN_THROTTLE_S)
            return
        sun = self._sun_msg
        stamp = sun.header.stamp
        stamp.sec = sec
        stamp.nanosec = nanosec
        vec = sun.vector
        vec.x = x
        vec.y = y
        vec.z = z
        self._sun_pub.publish(sun)

        quality = self._quality_msg
        stamp = quality.header.stamp
        stamp.sec = sec
        stamp.nanosec = nanosec
        vec = quality.vector
        vec.x = float(result.cells_used)
        vec.y = result.residual_a
        vec.z = result.sigma_post_rad
        self._quality_pub.publish(quality)
        if self._eclipse:
            self.get_logger().info('out of eclipse')
        self._eclipse = False
        self._last_ok_s = now
        self._published += 1
        self._last_cells_used = result.cells_used
        self._last_residual_a = result.residual_a
        self._last_sigma_rad = result.sigma_post_rad

    def _log_health_changes(self, changes: tuple[CellChange, ...], stamp_ns: int) -> None:
        """One log line per cell that was declared failed or healthy again (every change, unthrottled)."""
        assert self._health is not None
        excluded = list(self._health.excluded_cells)
        for c in changes:
            if c.failed:
                self.get_logger().warning(
                    f'cell {c.cell} declared failed and excluded: evidence {c.evidence:g} >= '
                    f'fdi_fail_evidence (residual {c.z:.1f} sigma at stamp {stamp_ns} ns); excluded cells {excluded}')
            else:
                self.get_logger().info(
                    f'cell {c.cell} healthy again: agreed with the fit for fdi_recover_frames frames '
                    f'(stamp {stamp_ns} ns); excluded cells {excluded}')

    def _count_masked(self, code: list[int], stamp_ns: int, now: float) -> None:
        """Count and (throttled) report the cells screening masked in one frame."""
        bad = [i for i, c in enumerate(code) if c != CELL_OK]
        for i in bad:
            self._masked[code[i]] += 1
            self._last_problem_s[CELL_REASONS[code[i]]] = now
        self.get_logger().warning(
            'masked cells ' + ', '.join(f'{i}: {CELL_REASONS[code[i]]}' for i in bad)
            + f' (frame at stamp {stamp_ns} ns)', throttle_duration_sec=WARN_THROTTLE_S)

    def _drop(self, reason: str, now: float) -> None:
        self._drops[reason] = self._drops.get(reason, 0) + 1  # a reason the core adds later shows up too
        self._last_problem_s[reason] = now

    # --- diagnostics -----------------------------------------------------------------------

    def _level_and_message(self, now: float) -> tuple[bytes, str]:
        if self._first_frame_s is None:
            return DiagnosticStatus.WARN, f'waiting for {RAW_TOPIC}'
        parts: list[str] = []
        level = DiagnosticStatus.OK
        if now - self._last_frame_s > NO_INPUT_WARN_S:
            level = DiagnosticStatus.WARN
            parts.append(f'no frame on {RAW_TOPIC} for {now - self._last_frame_s:.1f} s')
        elif now - self._last_ok_s > NO_OUTPUT_ERROR_S:
            level = DiagnosticStatus.ERROR
            parts.append(f'no valid sun vector for {now - self._last_ok_s:.1f} s (last reason: {self._last_invalid_reason})')
        if self._eclipse:
            level = max(level, DiagnosticStatus.WARN)
            parts.append('eclipse')
        recent = [r for r, t in self._last_problem_s.items() if now - t <= RECENT_PROBLEM_S and r != 'eclipse']
        if recent:
            level = max(level, DiagnosticStatus.WARN)
            parts.append(f'in the last {RECENT_PROBLEM_S:g} s: ' + ', '.join(sorted(recent)))
        if self._cfg.disabled_cells:
            level = max(level, DiagnosticStatus.WARN)
            parts.append(f'disabled cells {list(self._cfg.disabled_cells)}')
        if self._health is not None and self._health.excluded.any():
            level = max(level, DiagnosticStatus.WARN)
            parts.append(f'failed cells {list(self._health.excluded_cells)} excluded')
        if not parts:
            parts.append('sun vector valid')
        return level, '; '.join(parts)

    def _publish_diagnostics(self) -> None:
        if not self.active:
            return
        now = time.monotonic()
        level, message = self._level_and_message(now)
        elapsed = max(now - self._last_diag_s, 1e-9)
        frames = self._period_frames
        values: dict[str, object] = {
            'samples_in': self._samples_in,
            'published': self._published,
            'input_rate_hz': frames / elapsed,
        }
        values.update({f'drop.{r}': n for r, n in self._drops.items()})
        values.update({f'masked.{r}': self._masked[CELL_REASONS.index(r)] for r in MASK_REASONS})
        values.update({
            'cells_used': self._last_cells_used,
            'residual_a': self._last_residual_a,
            'sigma_deg': math.degrees(self._last_sigma_rad),
            'eclipse': self._eclipse,
            'disabled_cells': list(self._cfg.disabled_cells),
            'albedo_culled_cells': list(self._cfg.culled_cells),
            'method': self._cfg.estimator.method,
            'averaging_window': self._cfg.averaging_window,
            'frame_id': self._cfg.frame_id,
            'fdi': self._health is not None,
        })
        if self._health is not None:
            h = self._health
            values.update({
                'fdi.excluded_cells': list(h.excluded_cells),
                'fdi.cell_state': [STATES[s] for s in h.state.tolist()],
                'fdi.evidence': [round(e, 2) for e in h.evidence.tolist()],
                'fdi.changes': h.changes_total,
            })
        values.update({
            'callback_mean_us': self._period_cb_ns / frames / 1e3 if frames else math.nan,
            'callback_max_us': self._period_cb_max_ns / 1e3 if frames else math.nan,
        })
        self._period_frames = 0
        self._period_cb_ns = 0
        self._period_cb_max_ns = 0
        self._last_diag_s = now
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [diagnostic_status(name=self._diag_name, hardware_id=self._cfg.hardware_id, level=level,
                                          message=message, values=values)]
        self._diag_pub.publish(array)


class IpssDriver(IpssDriverLogic, Node):
    """The driver as a plain node: configured and active from the start."""

    def __init__(self) -> None:
        Node.__init__(self, NODE_NAME)
        self._bring_up()


class IpssDriverManaged(IpssDriverLogic, ManagedNode):
    """The driver as a managed (lifecycle) node: see :mod:`ipss_ros.nodes.lifecycle`."""

    def __init__(self) -> None:
        ManagedNode.__init__(self, NODE_NAME)


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``ipss_driver``: run the node until SIGINT/SIGTERM (exit 0)."""
    return run(IpssDriver, name=NODE_NAME, args=args)


def main_managed(args: Sequence[str] | None = None) -> int:
    """Console script ``ipss_driver_managed``: the lifecycle node, starting *unconfigured*."""
    return run(IpssDriverManaged, name=NODE_NAME, args=args)


if __name__ == '__main__':
    sys.exit(main())
