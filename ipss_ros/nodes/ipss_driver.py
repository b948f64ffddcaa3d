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
``ipss_driver``: the IPSS sun-vector estimator as a ROS 2 node (paper §2.3, eqs. 3–10).

A thin node: each ADC frame goes message → Python floats → the core's per-sample path
(:func:`ipss_ros.core.sun.adc_frame.check_lengths_one`,
:func:`~ipss_ros.core.sun.adc_frame.screen_cells_one`,
:func:`ipss_ros.core.sun.estimator.estimate_values`) → message. All physics and screening live in
:mod:`ipss_ros.core`. The sun vector is published before the quality message and the diagnostics
bookkeeping, which the timer turns into ``/diagnostics``.

Topics
    ``ipss/raw`` (subscribed, ``sensor_msgs/msg/BatteryState``): one ADC frame.
    ``header.stamp`` = sample time (UTC epoch), ``cell_voltage`` = the 16 sense-resistor
    voltages [V] in cell order, ``cell_temperature`` = the 16 thermistor readings [°C].
    Best-effort, KEEP_LAST 50: matches reliable and best-effort publishers. A callback also
    takes the frames queued behind its own (at most :data:`DRAIN_MAX`), so a backlog costs the
    processing alone, not an executor round per frame.

    ``ipss/sun_vector`` (``geometry_msgs/msg/Vector3Stamped``): unit sun vector in the body
    frame, ``header.stamp`` copied from the frame, ``header.frame_id`` = ``frame_id``.
    Published only for a valid estimate. Reliable, KEEP_LAST 50 (as ``ipss/sun_quality``).

    ``ipss/sun_quality`` (``geometry_msgs/msg/Vector3Stamped``, same stamp and frame_id,
    published with every sun vector): ``vector.x`` = number of cells used, ``vector.y`` =
    RMS post-fit current residual [A], ``vector.z`` = 1σ angular uncertainty [rad] from the
    estimator's information matrix, a-posteriori: scaled by √max(1, χ²/dof) of the residuals,
    so a fit that misfits (albedo, calibration) reports a larger uncertainty.

    ``ipss/albedo_mode`` (``std_msgs/msg/String``, transient local, published when it changes):
    the albedo handling of the last estimate — ``modelled`` (the predicted albedo current of
    each cell fitted in the ML model), ``culled`` (the cells seeing the sunlit Earth not used),
    ``threshold`` (``min_current_a`` alone: no fresh attitude or position), ``none``
    (``min_current_a`` = 0 and no aiding).

    ``attitude`` (subscribed, optional, ``nav_msgs/msg/Odometry``, the ``sun_mag_attitude``
    output): ``pose.pose.orientation`` = ``q_ib`` (body w.r.t. ``inertial_frame_id``),
    ``header.frame_id`` = ``inertial_frame_id``, ``child_frame_id`` = ``frame_id``.
    ``gnss/odom`` (subscribed, optional, ``nav_msgs/msg/Odometry``): position [m] and velocity
    [m/s] in ``inertial_frame_id`` or ``ecef_frame_id`` (converted), ``child_frame_id`` =
    ``gnss_frame_id`` (the frame rules of :mod:`ipss_ros.core.attitude.input_frames`). Neither is
    subscribed with ``albedo_mode: threshold``. Either older than its timeout
    (``attitude_timeout_s``, ``position_timeout_s``, against the frame stamp): threshold mode.
    The albedo prediction is made in these inputs' callbacks and cached
    (:class:`~ipss_ros.core.sun.albedo_aid.AlbedoAid`); a frame only reads the cache.
    A wrong frame or an impossible value (non-unit quaternion, position inside the Earth) is
    dropped and counted (``aid_drop.<input>.<reason>``).

    Eclipse is reported when no cell is lit (currents), or, with a fresh position, when the
    orbit geometry puts the satellite in the umbra — never because culled cells were the lit ones.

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

Per frame: stamp check (:class:`~ipss_ros.core.stamps.StampGate`: invalid, zero, negative,
more than ``max_future_s`` ahead of the node clock, duplicate, out of order; a run of
increasing older stamps re-anchors the gate, so one bad stamp cannot blind the driver) →
array lengths → stamp accepted →
per-cell screening (NaN/Inf, negative beyond noise, saturated, bad temperature: the cell is
masked and counted) → optional moving average → estimate. A frame error drops the frame
(counter ``drop.<reason>`` and a throttled warning); an invalid estimate (``eclipse``,
``too_few_cells``, ``degenerate_geometry``, ``not_converged``) publishes nothing and is counted
the same way. A non-finite or non-unit vector is never published (``drop.nonfinite_output``).
Cells the ML residual test excludes from a valid fit are counted per cell
(``excluded_by_cell``, ``excluded_total``); those excluded in the last
:data:`RECENT_PROBLEM_S` are the ``suspect_cells`` (diagnostics WARN).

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
from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.stamps import checked_stamp_ns
from ipss_ros.core.sun.adc_frame import (
    CELL_OK,
    CELL_REASONS,
    check_lengths_one,
    FRAME_REASONS,
    FrameAverager,
    screen_cells_one,
    StampGate,
)
from ipss_ros.core.sun.albedo_aid import AlbedoAid, AlbedoPredictor, CULL_FALLBACK_REASONS
from ipss_ros.core.sun.estimator import (
    ECLIPSE,
    estimate_batch,
    estimate_values,
    OK,
    REASONS,
    SunValues,
    warm_up,
)
from ipss_ros.core.sun.health import CellChange, CellHealth, STATES
from ipss_ros.core.sun.health import warm_up as warm_up_health
from ipss_ros.core.world.albedo import EARTH_RADIUS_M, reflectivity_map, ZONAL_MAP
from ipss_ros.nodes.common import (
    declare_parameter_table,
    diagnostic_status,
    NS_PER_S,
    OUTPUT_QOS_DEPTH,
    run,
    sensor_input_qos,
)
from ipss_ros.nodes.lifecycle import ManagedNode, NodeLogic
from ipss_ros.params.driver import build_config, PARAMETERS
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState
from std_msgs.msg import String

NODE_NAME = 'ipss_driver'
#: The /diagnostics status is named ``<fully qualified node name without the leading />: sun
#: vector`` (:data:`DIAGNOSTIC_NAME` for the node ``/ipss_driver``).
DIAGNOSTIC_TASK = 'sun vector'
DIAGNOSTIC_NAME = f'{NODE_NAME}: {DIAGNOSTIC_TASK}'
RAW_TOPIC = 'ipss/raw'
SUN_TOPIC = 'ipss/sun_vector'
QUALITY_TOPIC = 'ipss/sun_quality'
ALBEDO_MODE_TOPIC = 'ipss/albedo_mode'
ATTITUDE_TOPIC = 'attitude'
GNSS_TOPIC = 'gnss/odom'
#: Albedo handling of an estimate (``ipss/albedo_mode``, diagnostics ``albedo_mode``).
ALBEDO_MODES_IN_USE = ('modelled', 'culled', 'threshold', 'none')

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
#: Queue depth of ``ipss/raw`` (KEEP_LAST) and of the sun vector and quality writers.
RAW_QUEUE_DEPTH = 50
#: Frames one ``ipss/raw`` callback processes at most: its own and those queued behind it.
DRAIN_MAX = 20

#: Estimate reasons that publish nothing (every entry of REASONS except 'ok').
ESTIMATE_REASONS = tuple(r for r in REASONS if r != 'ok')
#: Every reason a frame can end without output, in diagnostics order.
DROP_REASONS = FRAME_REASONS + ESTIMATE_REASONS + ('nonfinite_output',)
#: Cell screening reasons (every entry of CELL_REASONS except 'ok').
MASK_REASONS = tuple(r for r in CELL_REASONS if r != 'ok')

#: How the start-up log names the albedo map of ``albedo_map_file``.
MAP_LABELS = {'': 'the shipped TOMS map', ZONAL_MAP: 'the built-in zonal model'}


class IpssDriverLogic(NodeLogic):
    """
    ADC frames on ``ipss/raw`` → sun vector, quality and diagnostics (see the module docstring).

    The logic of both node forms, :class:`IpssDriver` and :class:`IpssDriverManaged`.
    """

    def _declare(self) -> None:
        self._values = declare_parameter_table(self, PARAMETERS)  # type: ignore[arg-type]

    def _configure(self) -> None:
        self._cfg = build_config(self._values)
        cfg = self._cfg
        # the status name carries the node's real name: two drivers (namespaces, renamed) do not
        # collide
        self._diag_name = f'{self.get_fully_qualified_name().lstrip("/")}: {DIAGNOSTIC_TASK}'
        self._gate = StampGate(max_future_ns=cfg.max_future_ns, what='frame stamp')
        est = cfg.estimator
        # the ML fit's candidate cells: enabled (not disabled, not culled), screened usable and
        # above min_current_a (the estimator's `lit`); the residual test excludes from these
        self._ml_enabled = [bool(e) for e in est.enabled] if est.method == 'ml' else None
        self._ml_enabled_idx = [i for i, e in enumerate(est.enabled) if e]
        self._r_p_ohm = np.broadcast_to(
            est.cells.sense_resistance_ohm, (cfg.limits.n_cells,)
        ).tolist()
        self._excluded = [0] * cfg.limits.n_cells  # χ² exclusions per cell, over all frames
        self._last_excluded_s = [
            -math.inf
        ] * cfg.limits.n_cells  # monotonic time of each cell's last exclusion
        self._averager = FrameAverager(cfg.averaging_window) if cfg.averaging_window > 1 else None

        self._samples_in = 0
        self._published = 0
        self._drops = dict.fromkeys(DROP_REASONS, 0)
        self._masked = [0] * len(
            CELL_REASONS
        )  # masked cells summed over all frames, by reason code
        self._last_problem_s: dict[str, float] = (
            {}
        )  # reason -> monotonic time of the last occurrence
        self._warned_s: dict[str, float] = {}  # warning site -> monotonic time of its last line
        self._eclipse = False
        self._last_cells_used = 0
        self._last_residual_a = math.nan
        self._last_sigma_rad = math.nan
        self._last_albedo_scale = math.nan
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
        # attitude-aware albedo handling: the map is read and the integration built once here
        self._aided = cfg.albedo_mode != 'threshold'
        self._aid: AlbedoAid | None = None
        if self._aided:
            try:
                refl = reflectivity_map(cfg.albedo_map_file)
            except (
                ConfigError
            ) as err:  # the loader names the file; the parameter is albedo_map_file
                raise ConfigError('albedo_map_file', f'{err.key}: {err.why}') from None
            predictor = AlbedoPredictor(
                cfg.estimator.cells, refl, cull_ratio=cfg.albedo_cull_ratio
            )
            # load the ephemeris (skyfield, DE421) now rather than with the first aiding input
            predictor.view(
                stamp_ns=time.time_ns(),
                r_i_m=(2.0 * EARTH_RADIUS_M, 0.0, 0.0),
                q_ib=(0.0, 0.0, 0.0, 1.0),
            )
            self._aid = AlbedoAid(
                predictor,
                attitude_timeout_s=cfg.attitude_timeout_s,
                position_timeout_s=cfg.position_timeout_s,
                update_period_s=cfg.albedo_update_period_s,
            )
        # the orbit-geometry eclipse of the last frame (NaN: unknown)
        self._sun_fraction = math.nan
        self._mode_counts = dict.fromkeys(ALBEDO_MODES_IN_USE, 0)
        self._mode = ''
        self._aid_drops: dict[str, int] = {}
        self._health = CellHealth(cfg.estimator, cfg.health) if cfg.health is not None else None
        self._fit_usable: list[bool] | None = None  # the mask and albedo term of the last fit
        self._fit_albedo: list[float] | None = None
        if self._health is not None:
            warm_up_health(self._health)
        # a drained backlog (DRAIN_MAX frames per callback) goes out as a burst: the writers
        # keep as many samples as the input queue, so reliable readers lose none of it
        self._sun_pub = self._publisher(Vector3Stamped, SUN_TOPIC, RAW_QUEUE_DEPTH)
        self._quality_pub = self._publisher(Vector3Stamped, QUALITY_TOPIC, RAW_QUEUE_DEPTH)
        self._diag_pub = self._publisher(DiagnosticArray, '/diagnostics', OUTPUT_QOS_DEPTH)
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._mode_pub = self._publisher(String, ALBEDO_MODE_TOPIC, latched)
        self._mode_msg = String()

        est = cfg.estimator
        if cfg.culled_cells:
            self.get_logger().info(
                f'albedo culling: cells {list(cfg.culled_cells)} face within '
                f'{self._values["albedo_cull_angle_deg"]:g} deg of nadir_b and are not used'
            )
        if cfg.disabled_cells:
            msg = f'cells {list(cfg.disabled_cells)} disabled'
            if cfg.enabled_min_cells < 3:
                self.get_logger().warning(
                    f'{msg}: some directions now see only {cfg.enabled_min_cells} enabled '
                    'cell(s) within '
                    f'max_incidence_deg={math.degrees(est.max_incidence_rad):g}; no estimate there'
                )
            else:
                self.get_logger().info(msg)
        if self._aided:
            self.get_logger().info(
                f'albedo_mode={cfg.albedo_mode} with {self.resolve_topic_name(ATTITUDE_TOPIC)} '
                f'(<= {cfg.attitude_timeout_s:g} s) '
                f'and {self.resolve_topic_name(GNSS_TOPIC)} (<= {cfg.position_timeout_s:g} s), '
                'map '
                f'{MAP_LABELS.get(cfg.albedo_map_file, cfg.albedo_map_file)}; '
                'else the min_current_a threshold'
            )
        self.get_logger().info(
            f'method={est.method} weighting={est.weighting} '
            f'averaging_window={cfg.averaging_window} '
            f'min_current_a={est.min_current_a:g} frame_id={cfg.frame_id} '
            f'hardware_id={cfg.hardware_id}; '
            f'waiting for {self.resolve_topic_name(RAW_TOPIC)}'
        )

    def _start(self) -> None:
        self._raw_sub = self._subscription(
            BatteryState, RAW_TOPIC, self._on_raw, sensor_input_qos(RAW_QUEUE_DEPTH)
        )
        if self._aided:
            self._subscription(Odometry, ATTITUDE_TOPIC, self._on_attitude, sensor_input_qos(10))
            self._subscription(Odometry, GNSS_TOPIC, self._on_gnss, sensor_input_qos(10))
        self._timer(self._cfg.diagnostics_period_s, self._publish_diagnostics)

    # --- aiding inputs ----------------------------------------------------------------------

    def _aid_drop(self, topic: str, reason: str, detail: str) -> None:
        key = f'{topic}.{reason}'
        self._aid_drops[key] = self._aid_drops.get(key, 0) + 1
        self._last_problem_s[f'aid_drop.{key}'] = time.monotonic()
        if self._may_warn('aid_drop'):
            self.get_logger().warning(f'{topic} dropped: {detail}')

    def _on_attitude(self, msg: Odometry) -> None:
        if not self.active:
            return
        o = msg.pose.pose.orientation
        stamp_ns = msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec
        assert self._aid is not None
        try:
            self._aid.take_attitude(
                self._cfg.frames,
                stamp_ns=stamp_ns,
                frame_id=msg.header.frame_id,
                child_frame_id=msg.child_frame_id,
                q_ib=(o.x, o.y, o.z, o.w),
            )
        except InputError as err:
            self._aid_drop(ATTITUDE_TOPIC, err.reason, str(err))
            return
        self._refresh_aid(attitude_arrived=True)

    def _on_gnss(self, msg: Odometry) -> None:
        if not self.active:
            return
        p, v = msg.pose.pose.position, msg.twist.twist.linear
        stamp_ns = msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec
        assert self._aid is not None
        try:
            self._aid.take_fix(
                self._cfg.frames,
                stamp_ns=stamp_ns,
                frame_id=msg.header.frame_id,
                child_frame_id=msg.child_frame_id,
                r_m=(p.x, p.y, p.z),
                v_m_s=(v.x, v.y, v.z),
            )
        except InputError as err:
            self._aid_drop(GNSS_TOPIC, err.reason, str(err))
            return
        self._refresh_aid(attitude_arrived=False)

    def _refresh_aid(self, *, attitude_arrived: bool) -> None:
        """
        Recompute the albedo prediction after an aiding input, when it is due.

        Here, not in the frame callback: a frame only reads the cached prediction
        (:meth:`~ipss_ros.core.sun.albedo_aid.AlbedoAid.lookup`).
        """
        assert self._aid is not None
        try:
            self._aid.refresh(attitude_arrived=attitude_arrived)
        except InputError as err:  # the fix extrapolated below the surface: forgotten
            self._aid_drop(GNSS_TOPIC, err.reason, str(err))

    def _estimate(
        self,
        stamp_ns: int,
        voltage_v: Sequence[float],
        temp_c: Sequence[float],
        usable: list[bool] | None,
    ) -> tuple[SunValues, str]:
        """
        Return the estimate and its albedo mode (``ALBEDO_MODES_IN_USE``).

        With ``fdi`` the fit runs through the cell health
        (:class:`~ipss_ros.core.sun.health.CellHealth`), which also updates every cell's evidence
        from this frame.
        """
        est = self._cfg.estimator
        plain = 'threshold' if est.min_current_a > 0.0 else 'none'
        if self._aid is None:
            self._sun_fraction = math.nan
            return self._fit(stamp_ns, voltage_v, temp_c, usable, None), plain
        aid = self._aid.lookup(stamp_ns)
        self._sun_fraction = aid.sun_visible_fraction
        if aid.albedo_ratio is not None and self._cfg.albedo_mode == 'model':
            return self._fit(stamp_ns, voltage_v, temp_c, usable, aid.albedo_ratio), 'modelled'
        if aid.usable is not None:  # cull
            keep = aid.usable if usable is None else [a and b for a, b in zip(usable, aid.usable)]
            result = self._fit(stamp_ns, voltage_v, temp_c, keep, None)
            # culling that leaves too few cells, or only dark ones, must not decide: the threshold
            # mode does
            if result.reason not in CULL_FALLBACK_REASONS:
                return result, 'culled'
            if (
                self._health is not None
            ):  # the health has seen this frame: the fallback fit leaves it alone
                self._fit_usable = [
                    u and not x
                    for u, x in zip(usable or [True] * len(voltage_v), self._health.excluded)
                ]
                self._fit_albedo = None
                return (
                    estimate_values(
                        est, voltage_v=voltage_v, temp_c=temp_c, usable=self._fit_usable
                    ),
                    plain,
                )
        return self._fit(stamp_ns, voltage_v, temp_c, usable, None), plain

    def _fit(
        self,
        stamp_ns: int,
        voltage_v: Sequence[float],
        temp_c: Sequence[float],
        usable: list[bool] | None,
        albedo_ratio: list[float] | None,
    ) -> SunValues:
        """
        One fit: through the cell health when ``fdi`` is on.

        (its changes logged), else the estimator.
        """
        # what the fit saw, for the χ² exclusion count (:meth:`_count_excluded`)
        self._fit_albedo = albedo_ratio
        if self._health is None:
            self._fit_usable = usable
            return estimate_values(
                self._cfg.estimator,
                voltage_v=voltage_v,
                temp_c=temp_c,
                usable=usable,
                albedo_ratio=albedo_ratio,
            )
        excluded = self._health.excluded
        if excluded.any():
            flags = usable or [True] * len(voltage_v)
            self._fit_usable = [u and not x for u, x in zip(flags, excluded.tolist())]
        else:
            self._fit_usable = usable
        frame = self._health.step(
            voltage_v=voltage_v,
            temp_c=temp_c,
            usable=usable,
            albedo_ratio=albedo_ratio,
            stamp_s=stamp_ns * 1e-9,
        )
        if frame.changes:
            self._log_health_changes(frame.changes, stamp_ns)
        return frame.result

    def _set_mode(self, mode: str) -> None:
        self._mode_counts[mode] += 1
        if mode != self._mode:
            self._mode = mode
            self._mode_msg.data = mode
            self._mode_pub.publish(self._mode_msg)

    # --- per frame -------------------------------------------------------------------------

    def _on_raw(self, msg: BatteryState) -> None:
        """
        Process a frame, then the frames already queued behind it (at most :data:`DRAIN_MAX`).

        Taking the queued frames here spares each one the executor's wait-set round (the
        larger part of a frame's cost in rclpy), so a backlog is worked off at the cost of
        the processing alone; frames are processed in arrival order either way, and the
        bound returns control to the executor for the timers and the other inputs.
        """
        sub = self._raw_sub
        for k in range(DRAIN_MAX):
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
            if k == DRAIN_MAX - 1:  # the rest stays queued for the executor's next round
                return
            try:
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
            except InvalidHandle:  # the subscription was destroyed (cleanup) meanwhile
                return
            if taken is None:
                return
            msg = taken[0]

    def _process(
        self,
        sec: int,
        nanosec: int,
        cell_voltage: Sequence[float],
        cell_temperature: Sequence[float],
    ) -> None:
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
        gate = self._gate
        try:
            checked_stamp_ns(sec, nanosec)
            gate.check(stamp_ns, self.get_clock().now().nanoseconds)
            voltage_v, temp_c = check_lengths_one(limits, cell_voltage, cell_temperature)
        except InputError as err:
            self._drop(err.reason, now)
            if self._may_warn('frame_drop'):
                self.get_logger().warning(f'frame at stamp {stamp_ns} ns dropped: {err}')
            return
        if gate.reanchoring:
            self.get_logger().warning(
                f'frame stamps went back: {gate.reanchor_after} increasing frames before the '
                'last accepted stamp '
                f'{gate.last_ns} ns; that stamp is taken as the outlier and the gate follows the '
                'new stamps'
            )
            if self._averager is not None:
                self._averager.reset()
        gate.accept(stamp_ns)

        code = screen_cells_one(limits, voltage_v, temp_c)
        usable: list[bool] | None = None  # None: every cell passed screening
        if any(code):
            usable = [c == CELL_OK for c in code]
            self._count_masked(code, stamp_ns, now)
        if self._averager is not None:
            v_avg, t_avg, u_avg = self._averager.push(
                np.array(voltage_v),
                np.array(temp_c),
                np.array(usable if usable is not None else [True] * len(code)),
            )
            voltage_v, temp_c, usable = v_avg.tolist(), t_avg.tolist(), u_avg.tolist()
        result, mode = self._estimate(stamp_ns, voltage_v, temp_c, usable)
        if (
            self._sun_fraction == 0.0
        ):  # fresh position: the orbit geometry puts the satellite in the umbra
            result = _ECLIPSE_VALUES
        if result.reason != OK:
            reason = REASONS[result.reason]
            self._last_invalid_reason = reason
            if reason == 'eclipse':
                self._drops['eclipse'] += 1
                if not self._eclipse:
                    self.get_logger().info(
                        'eclipse: umbra by the orbit geometry'
                        if self._sun_fraction == 0.0
                        else 'eclipse: no cell above min_current_a'
                    )
                self._eclipse = True
                self._last_ok_s = now
            else:
                self._drop(reason, now)
                if self._may_warn('no_sun_vector'):
                    self.get_logger().warning(f'no sun vector for stamp {stamp_ns} ns: {reason}')
            return

        x, y, z = result.sun_b  # type: ignore[misc]  # valid ⇒ sun_b is set
        norm = math.sqrt(x * x + y * y + z * z)
        if not (math.isfinite(norm) and abs(norm - 1.0) < UNIT_NORM_TOL):
            if self._ml_enabled is not None:
                self._count_excluded(
                    voltage_v, temp_c, self._fit_usable, result.cells_used, stamp_ns, now
                )
            self._drop('nonfinite_output', now)
            if self._may_warn('nonfinite_output'):
                self.get_logger().error(
                    f'estimator returned a non-unit vector {[x, y, z]} '
                    f'for stamp {stamp_ns} ns; dropped'
                )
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
        # bookkeeping after the outputs are out
        if self._ml_enabled is not None:
            self._count_excluded(
                voltage_v, temp_c, self._fit_usable, result.cells_used, stamp_ns, now
            )
        self._set_mode(mode)
        if self._eclipse:
            self.get_logger().info('out of eclipse')
        self._eclipse = False
        self._last_ok_s = now
        self._published += 1
        self._last_cells_used = result.cells_used
        self._last_residual_a = result.residual_a
        self._last_sigma_rad = result.sigma_post_rad
        self._last_albedo_scale = result.albedo_scale

    def _log_health_changes(self, changes: tuple[CellChange, ...], stamp_ns: int) -> None:
        """
        One log line per cell that was declared failed or healthy again.

        (every change, unthrottled).
        """
        assert self._health is not None
        excluded = list(self._health.excluded_cells)
        for c in changes:
            if c.failed:
                self.get_logger().warning(
                    f'cell {c.cell} declared failed and excluded: evidence {c.evidence:g} >= '
                    f'fdi_fail_evidence (residual {c.z:.1f} sigma at stamp {stamp_ns} ns); '
                    f'excluded cells {excluded}'
                )
            else:
                self.get_logger().info(
                    f'cell {c.cell} healthy again: agreed with the fit for fdi_recover_frames '
                    'frames '
                    f'(stamp {stamp_ns} ns); excluded cells {excluded}'
                )

    def _count_masked(self, code: list[int], stamp_ns: int, now: float) -> None:
        """Count and (throttled) report the cells screening masked in one frame."""
        bad = [i for i, c in enumerate(code) if c != CELL_OK]
        for i in bad:
            self._masked[code[i]] += 1
            self._last_problem_s[CELL_REASONS[code[i]]] = now
        if self._may_warn('masked'):
            self.get_logger().warning(
                'masked cells '
                + ', '.join(f'{i}: {CELL_REASONS[code[i]]}' for i in bad)
                + f' (frame at stamp {stamp_ns} ns)'
            )

    def _count_excluded(
        self,
        voltage_v: list[float],
        temp_c: list[float],
        usable: list[bool] | None,
        cells_used: int,
        stamp_ns: int,
        now: float,
    ) -> None:
        """
        Count the cells the ML residual (χ²) test excluded from a valid fit.

        The fit starts from every candidate cell (enabled, usable, finite, current ≥
        ``min_current_a``); fewer used means the test excluded some. Only then (a fault, rare)
        is the frame run through :func:`estimate_batch`, whose result names the cells used.
        """
        enabled = self._ml_enabled
        assert enabled is not None
        est = self._cfg.estimator
        r_p, i_min, isfinite = self._r_p_ohm, est.min_current_a, math.isfinite
        # the dark cells (half of them) fail the first test; the set is the same in any order
        candidates = [
            i
            for i in self._ml_enabled_idx
            if voltage_v[i] > 0.0
            and voltage_v[i] / r_p[i] >= i_min
            and isfinite(voltage_v[i])
            and isfinite(temp_c[i])
            and (usable is None or usable[i])
        ]
        if cells_used >= len(candidates):
            return
        used = estimate_batch(
            est,
            voltage_v=[voltage_v],
            temp_c=[temp_c],
            usable=None if usable is None else [usable],
            albedo_ratio=None if self._fit_albedo is None else [self._fit_albedo],
        ).used[0]
        excluded = [i for i in candidates if not used[i]]
        for i in excluded:
            self._excluded[i] += 1
            self._last_excluded_s[i] = now
        if excluded and self._may_warn('excluded'):
            self.get_logger().warning(
                f'cells {excluded} excluded by the residual test '
                f'(inconsistent with the others) at stamp {stamp_ns} ns'
            )

    def _may_warn(self, site: str) -> bool:
        """
        Return whether a throttled warning of ``site`` is due (one per :data:`WARN_THROTTLE_S`).

        The node's own gate, before the logger is called: rclpy's ``throttle_duration_sec``
        inspects the caller's frame and source file on every call (0.4 ms and more per call
        here), even when the line is then suppressed.
        """
        now = time.monotonic()
        last = self._warned_s.get(site)
        if last is not None and now - last < WARN_THROTTLE_S:
            return False
        self._warned_s[site] = now
        return True

    def _suspect_cells(self, now: float) -> list[int]:
        """Cells the residual test excluded in the last :data:`RECENT_PROBLEM_S`."""
        return [i for i, t in enumerate(self._last_excluded_s) if now - t <= RECENT_PROBLEM_S]

    def _drop(self, reason: str, now: float) -> None:
        self._drops[reason] = (
            self._drops.get(reason, 0) + 1
        )  # a reason the core adds later shows up too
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
            parts.append(
                f'no valid sun vector for {now - self._last_ok_s:.1f} s (last reason: '
                f'{self._last_invalid_reason})'
            )
        if self._eclipse:
            level = max(level, DiagnosticStatus.WARN)
            parts.append('eclipse')
        recent = [
            r
            for r, t in self._last_problem_s.items()
            if now - t <= RECENT_PROBLEM_S and r != 'eclipse'
        ]
        suspects = self._suspect_cells(now)
        if suspects:
            level = max(level, DiagnosticStatus.WARN)
            parts.append(f'suspect cells {suspects} (excluded by the residual test)')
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

    def _age_s(self, sample: tuple | None) -> float:
        """Age [s] of an aiding input against the last accepted frame stamp (NaN: none yet)."""
        last = self._gate.last_ns
        if sample is None or last is None:
            return math.nan
        return (last - sample[0]) / NS_PER_S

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
        values.update(
            {
                'cells_used': self._last_cells_used,
                'residual_a': self._last_residual_a,
                'sigma_deg': math.degrees(self._last_sigma_rad),
                'albedo_scale': self._last_albedo_scale,
                'eclipse': self._eclipse,
                'disabled_cells': list(self._cfg.disabled_cells),
                'excluded_total': sum(self._excluded),
                'excluded_by_cell': list(self._excluded),
                'suspect_cells': self._suspect_cells(now),
                'albedo_culled_cells': list(self._cfg.culled_cells),
                'albedo_mode': self._mode,
                'albedo_mode_setting': self._cfg.albedo_mode,
                **{f'albedo_mode.{m}': n for m, n in self._mode_counts.items()},
                'attitude_age_s': self._age_s(None if self._aid is None else self._aid.attitude),
                'position_age_s': self._age_s(None if self._aid is None else self._aid.fix),
                'sun_visible_fraction': self._sun_fraction,
                **{f'aid_drop.{k}': n for k, n in sorted(self._aid_drops.items())},
                'method': self._cfg.estimator.method,
                'averaging_window': self._cfg.averaging_window,
                'frame_id': self._cfg.frame_id,
                'fdi': self._health is not None,
            }
        )
        if self._health is not None:
            h = self._health
            values.update(
                {
                    'fdi.excluded_cells': list(h.excluded_cells),
                    'fdi.cell_state': [STATES[s] for s in h.state.tolist()],
                    'fdi.evidence': [round(e, 2) for e in h.evidence.tolist()],
                    'fdi.changes': h.changes_total,
                }
            )
        values.update(
            {
                'callback_mean_us': self._period_cb_ns / frames / 1e3 if frames else math.nan,
                'callback_max_us': self._period_cb_max_ns / 1e3 if frames else math.nan,
            }
        )
        self._period_frames = 0
        self._period_cb_ns = 0
        self._period_cb_max_ns = 0
        self._last_diag_s = now
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [
            diagnostic_status(
                name=self._diag_name,
                hardware_id=self._cfg.hardware_id,
                level=level,
                message=message,
                values=values,
            )
        ]
        self._diag_pub.publish(array)


#: The result reported when the orbit geometry says umbra.
_ECLIPSE_VALUES = SunValues(ECLIPSE, None, 0, math.nan, math.nan, math.nan, math.nan)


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
