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
Offline processing of a bag without DDS: the driver's batch estimator (and the attitude filter).

Usage::

    python -m ipss_ros.tools.bag_process IN_BAG OUT_BAG [--attitude [--no-smooth]]
    [--params-file config/qsat.yaml] [--compression none|zstd|lz4]

What it does
    1. Reads every ``ipss/raw`` frame (``sensor_msgs/msg/BatteryState``, the ``ipss_driver``
       input convention) of ``IN_BAG`` through :class:`ipss_ros.bag.BagReader`.
    2. Applies the driver's per-frame rules to all frames at once: the stamp gate (zero,
       duplicate and out-of-order stamps dropped, in log-time order), array lengths,
       per-cell screening (:func:`ipss_ros.core.sun.adc_frame.screen_cells`), the optional
       moving average, then one batch :func:`ipss_ros.core.sun.estimator.estimate_batch`
       (paper eqs. 3–10) with the ``ipss_driver`` configuration of the params file
       (:func:`ipss_ros.nodes.ipss_driver.build_config`: albedo culling, disabled cells …);
       with the driver's cell health on (``fdi``), the same frames in one sequential pass
       of :func:`ipss_ros.core.sun.health.estimate_sequence`, the driver's per-frame code.
       With ``albedo_mode`` model or cull and a ``gnss/odom`` topic in the bag, the driver's
       albedo aiding as the node does it live (:class:`~ipss_ros.core.sun.albedo_aid.AlbedoAid`,
       :func:`~ipss_ros.core.sun.albedo_aid.lookup_sequence`):
       the recorded ``attitude`` (the ``sun_mag_attitude`` output) and fixes in log-time order
       with the frames, the same checks, rate limit and staleness limits; the frames with a
       fresh prediction fitted with it, those in the umbra by the orbit geometry reported as
       eclipse (the fixes alone give that).
    3. With ``--attitude``: runs :class:`ipss_ros.core.attitude.pipeline.AttitudePipeline`
       (the ``sun_mag_attitude`` configuration of the params file) over ``gnss/odom``,
       the new sun vectors (with their a-posteriori 1σ), ``magnetometer`` and, when the bag
       has it, ``magnetorquer/dipole`` (the commanded dipole), in stamp order; per stamp the
       orbit fix and the command go in first, then the sun vector and the field, then the
       stamp is flushed (the node's synchronisation with every measurement on time).
       Then (unless ``--no-smooth``; the ``mekf`` estimator only) the offline
       Rauch–Tung–Striebel smoother (:mod:`ipss_ros.core.attitude.smoother`) backwards over
       the filter's record of the run: the best attitude the whole recording allows.
    4. Writes ``OUT_BAG`` (:class:`ipss_ros.bag.BagWriter`, MCAP): every input topic
       copied byte for byte (QoS and definitions kept; from an indexed MCAP input the
       compressed chunks themselves, :meth:`~ipss_ros.bag.BagWriter.add_topics_from`, and
       then only the estimators' inputs are decoded), plus

       * ``ipss/sun_vector`` and ``ipss/sun_quality`` (``geometry_msgs/msg/Vector3Stamped``),
         exactly as ``ipss_driver`` publishes them: ``header.stamp`` copied from the frame,
         ``header.frame_id`` = the driver's ``frame_id``, quality ``x`` = cells used,
         ``y`` = RMS residual [A], ``z`` = a-posteriori 1σ [rad]; only valid, unit vectors;
       * with ``--attitude``: ``attitude`` (``nav_msgs/msg/Odometry``) and
         ``attitude/euler_orbit`` (``Vector3Stamped``) as ``sun_mag_attitude`` publishes them,
         and ``attitude/smoothed`` (``nav_msgs/msg/Odometry`` as ``attitude``, the same stamps
         and log times): the smoothed attitude and rate with their covariance, the filter's
         own output at the epochs the smoother has no record of (the QUEST
         (re-)initialisations and the epochs handed to the pipeline, which end a segment).

       An output message gets the log time of the input that produced it (the frame; for the
       attitude, the latest input of its stamp). Input topics with the name of an output
       topic (a bag recorded from the live stack) are replaced, not copied. The copied
       inputs, the sun vectors and the attitude are written one group after the other, so
       their chunks overlap in time; readers order the messages by the MCAP index. The
       attitude filter runs in a thread while the sun vectors are written (its compiled loop
       releases the GIL); a failed run removes the partial output.

Topic names are matched with or without the leading ``/``; the outputs follow the input's
style (``/ipss/raw`` → ``/ipss/sun_vector``).

Errors: an unreadable, empty or corrupt bag, a bag without ``ipss/raw``, an existing output
path or a bad params file print one line naming the file and exit 2.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
import queue
import shutil
import sys
import threading
from typing import Any, NamedTuple

from ipss_ros.bag import (
    BagError,
    BagReader,
    BagWriter,
    COMPRESSIONS,
    ODOMETRY,
    stamp_ns_of,
    VECTOR3_STAMPED,
)
from ipss_ros.bag.messages import decode_raw_frame, decode_stamped, encode_stamped_rows
from ipss_ros.core.errors import ConfigError, InputError, IpssError
from ipss_ros.core.frames import covariance_6x6_rows
from ipss_ros.core.stamps import StampGate
from ipss_ros.core.sun.adc_frame import CELL_OK, moving_average_batch, screen_cells
from ipss_ros.core.sun.albedo_aid import AidEvent, AidSequence, CULL_FALLBACK_REASONS
from ipss_ros.core.sun.estimator import ECLIPSE, estimate_batch, SunEstimateBatch
from ipss_ros.core.sun.health import estimate_sequence
from ipss_ros.params.files import DEFAULT_PARAMS, node_values
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

#: Exit code for malformed input, an unusable output path or a bad params file.
EXIT_INPUT_ERROR = 2
RAW_TOPIC = 'ipss/raw'
MAG_TOPIC = 'magnetometer'
GNSS_TOPIC = 'gnss/odom'
DIPOLE_TOPIC = 'magnetorquer/dipole'
SUN_TOPIC = 'ipss/sun_vector'
QUALITY_TOPIC = 'ipss/sun_quality'
ATTITUDE_TOPIC = 'attitude'
EULER_TOPIC = 'attitude/euler_orbit'
SMOOTHED_TOPIC = 'attitude/smoothed'
#: Largest accepted deviation of an output vector's norm from 1 (as ``ipss_driver``).
UNIT_NORM_TOL = 1e-9
#: Show progress bars from this many messages on.
PROGRESS_MIN_MESSAGES = 20_000
#: The attitude filter hands its outputs over in blocks of this many epochs (written while it
#: computes the next).
ATTITUDE_BLOCK_EPOCHS = 10_000

_NS_PER_S = 1_000_000_000
#: Columns of a ``nav_msgs/Odometry``'s doubles (:func:`_odometry_doubles`): position,
#: orientation (x, y, z, w), twist linear.
ODOM_POSITION = [0, 1, 2]
ODOM_ORIENTATION = [3, 4, 5, 6]
ODOM_LINEAR = [43, 44, 45]
ODOM_DOUBLES = 85
FloatArray = NDArray[np.float64]


# --- parameters ------------------------------------------------------------------------------


# --- processing ------------------------------------------------------------------------------


@dataclass(frozen=True)
class RawFrames:
    """
    The ``ipss/raw`` frames accepted by the stamp gate and the length check, in log order.

    :ivar stamp_ns: ``(N,)`` header stamps [ns]; ``log_ns``: their log times [ns].
    :ivar voltage_v, temp_c: ``(N, 16)`` readings [V], [°C].
    :ivar drops: frames dropped, by the driver's reason names.
    """

    stamp_ns: NDArray[np.int64]
    log_ns: NDArray[np.int64]
    voltage_v: FloatArray
    temp_c: FloatArray
    drops: dict[str, int]


def gate_frames(
    stamps_ns: Sequence[int],
    log_ns: Sequence[int],
    voltages: Sequence[Sequence[float]],
    temps: Sequence[Sequence[float]],
    *,
    n_cells: int,
) -> RawFrames:
    """
    Return the driver's frame checks over all frames.

    Its stamp gate (:class:`~ipss_ros.core.stamps.StampGate`: zero, negative, duplicate, out of
    order) and array lengths, in the given (log-time) order.
    """
    drops: dict[str, int] = {}
    keep: list[int] = []
    gate = (
        StampGate()
    )  # offline there is no node clock: no future check, the re-anchoring rule applies
    for i, s in enumerate(stamps_ns):
        try:
            gate.check(int(s))
            if len(voltages[i]) != n_cells:
                raise InputError('bad_voltage_length', f'expected {n_cells} cell voltages')
            if len(temps[i]) != n_cells:
                raise InputError('bad_temperature_length', f'expected {n_cells} cell temperatures')
        except InputError as err:
            drops[err.reason] = drops.get(err.reason, 0) + 1
            continue
        gate.accept(int(s))  # the gate accepts the stamp once the lengths are fine (as the node)
        keep.append(i)
    v = np.array([voltages[i] for i in keep], dtype=np.float64).reshape(len(keep), n_cells)
    t = np.array([temps[i] for i in keep], dtype=np.float64).reshape(len(keep), n_cells)
    return RawFrames(
        np.asarray([stamps_ns[i] for i in keep], dtype=np.int64),
        np.asarray([log_ns[i] for i in keep], dtype=np.int64),
        v,
        t,
        drops,
    )


def estimate_frames(
    driver: Any, frames: RawFrames, aid: AidSequence | None = None
) -> tuple[SunEstimateBatch, NDArray[np.bool_]]:
    """
    Screen, average and estimate all frames, as the driver does frame by frame.

    Screening + moving average + :func:`estimate_batch` (``driver``: a
    :class:`~ipss_ros.params.driver.DriverConfig`); with ``aid`` (the recording's attitude and
    fixes through :func:`~ipss_ros.core.sun.albedo_aid.lookup_sequence`) the driver's albedo
    handling: the aided frames fitted with the predicted albedo term (``albedo_mode`` model)
    or without the cells that see the sunlit Earth (cull; the threshold fit where culling
    leaves too few or only dark cells), and the frames the orbit geometry puts in the umbra
    reported as eclipse.

    :return: the batch result and the mask of rows that ``ipss_driver`` would publish
        (valid, finite, unit norm within :data:`UNIT_NORM_TOL`).
    """
    v, t = frames.voltage_v, frames.temp_c
    usable = screen_cells(driver.limits, v, t) == CELL_OK
    if driver.averaging_window > 1:
        v, t, usable = moving_average_batch(v, t, usable, driver.averaging_window)
    albedo = None
    fit_usable = usable
    cull = None
    if aid is not None and aid.aided.any():
        if driver.albedo_mode == 'model':
            albedo = aid.albedo_ratio
        else:  # cull
            cull = aid.aided
            fit_usable = usable & aid.usable
    est = driver.estimator
    excluded = None
    if (
        driver.health is not None
    ):  # cell health across frames: the driver's sequential pass (parameter fdi)
        seq = estimate_sequence(
            est,
            voltage_v=v,
            temp_c=t,
            usable=fit_usable,
            albedo_ratio=albedo,
            cfg=driver.health,
            stamp_s=frames.stamp_ns * 1e-9,
        )
        res, excluded = seq.estimates, seq.excluded
    else:
        res = estimate_batch(est, voltage_v=v, temp_c=t, usable=fit_usable, albedo_ratio=albedo)
    if cull is not None:
        # culling must not decide where it leaves too few or only dark cells: the threshold fit
        # (the frame's health already updated: the cells it excluded stay out)
        redo = np.flatnonzero(cull & np.isin(res.reason, CULL_FALLBACK_REASONS))
        if redo.size:
            u = usable[redo] if excluded is None else usable[redo] & ~excluded[redo]
            again = estimate_batch(est, voltage_v=v[redo], temp_c=t[redo], usable=u)
            _replace_rows(res, redo, again)
    if aid is not None:
        # the orbit geometry puts the satellite in the umbra: eclipse, whatever the currents
        umbra = np.flatnonzero(aid.sun_visible_fraction == 0.0)
        res.reason[umbra] = ECLIPSE
        res.valid[umbra] = False
        res.cells_used[umbra] = 0
        for name in ('sun_b', 'residual_a', 'sigma_rad', 'sigma_post_rad', 'irradiance_scale'):
            getattr(res, name)[umbra] = np.nan
    with np.errstate(invalid='ignore'):
        norm = np.linalg.norm(res.sun_b, axis=1)
        publish = res.valid & np.isfinite(norm) & (np.abs(norm - 1.0) < UNIT_NORM_TOL)
    return res, publish


def _replace_rows(res: SunEstimateBatch, rows: NDArray[np.int64], new: SunEstimateBatch) -> None:
    """Overwrite ``rows`` of ``res`` with the rows of ``new`` (in place)."""
    for name in (
        'valid',
        'reason',
        'sun_b',
        'used',
        'cells_used',
        'residual_a',
        'sigma_rad',
        'sigma_post_rad',
        'irradiance_scale',
    ):
        getattr(res, name)[rows] = getattr(new, name)


def aid_events(records: StampedRecords, kind: str) -> list[AidEvent]:
    """Return decoded ``attitude`` (``kind`` 'attitude') or ``gnss/odom`` ('fix') as events."""
    cols = ODOM_ORIENTATION if kind == 'attitude' else ODOM_POSITION + ODOM_LINEAR
    values = records.values[:, cols].tolist()
    return [
        AidEvent(log, kind, stamp, ids[0], ids[1], tuple(v))
        for log, stamp, ids, v in zip(
            records.log_ns.tolist(), records.stamp_ns.tolist(), records.frame_ids, values
        )
    ]


def albedo_aiding(
    driver: Any,
    attitude_records: StampedRecords | None,
    fix_records: StampedRecords,
    frames: RawFrames,
) -> AidSequence:
    """
    Run the driver's albedo aiding over a recording.

    The recorded attitude and fixes with the frames, through
    :func:`~ipss_ros.core.sun.albedo_aid.lookup_sequence`.
    """
    from ipss_ros.core.sun.albedo_aid import AlbedoAid, AlbedoPredictor, lookup_sequence
    from ipss_ros.core.world.albedo import reflectivity_map

    try:
        refl = reflectivity_map(driver.albedo_map_file)
    except ConfigError as err:  # the loader names the file; the parameter is albedo_map_file
        raise ConfigError('albedo_map_file', f'{err.key}: {err.why}') from None
    predictor = AlbedoPredictor(driver.estimator.cells, refl, cull_ratio=driver.albedo_cull_ratio)
    aid = AlbedoAid(
        predictor,
        attitude_timeout_s=driver.attitude_timeout_s,
        position_timeout_s=driver.position_timeout_s,
        update_period_s=driver.albedo_update_period_s,
    )
    events = aid_events(attitude_records, 'attitude') if attitude_records is not None else []
    events += aid_events(fix_records, 'fix')
    return lookup_sequence(aid, driver.frames, events, frames.stamp_ns, frames.log_ns)


@dataclass(frozen=True)
class ProcessReport:
    """What :func:`process_bag` did."""

    out: Path
    frames: int
    drops: dict[str, int]
    sun_vectors: int
    reasons: dict[str, int]
    albedo_aided: int  # frames fitted with the albedo aiding (the recorded attitude and fixes)
    aid_drops: dict[str, int]
    attitude_outputs: int
    smoothed_outputs: int  # attitude/smoothed messages (the offline smoother)
    copied_messages: int
    topic_counts: dict[str, int]


def _resolve(topics: Iterable[str], name: str) -> str | None:
    for t in topics:
        if t.lstrip('/') == name:
            return t
    return None


def process_bag(
    bag_in: Path | str,
    bag_out: Path | str,
    *,
    attitude: bool = False,
    smooth: bool = True,
    params_file: Path | str = DEFAULT_PARAMS,
    compression: str = 'zstd',
    progress: bool | None = None,
) -> ProcessReport:
    """
    Run the driver's batch estimator.

    (and with ``attitude`` the attitude pipeline) over ``bag_in`` and write ``bag_out`` (module
    docstring).

    :param smooth: with ``attitude`` and the ``mekf`` estimator, also the offline smoother's
        ``attitude/smoothed`` (:mod:`ipss_ros.core.attitude.smoother`).
    :param progress: progress bars on stderr; None = only for inputs of
        :data:`PROGRESS_MIN_MESSAGES` messages or more.
    :raises BagError: unreadable / empty / corrupt input, no ``ipss/raw``, unusable output.
    :raises ConfigError: a bad params file (the key is named).
    """
    # the nodes' own parameter → configuration mappings (imported here: they import rclpy's
    # parameter types, but nothing here starts ROS or DDS)
    from ipss_ros.params.driver import build_config as driver_config

    driver = driver_config(node_values(params_file, 'ipss_driver'))
    pipe_cfg = None
    frames_att: tuple[str, str, str] = ('eci', 'qsat_body', 'orbit')
    if attitude:
        from ipss_ros.params.attitude import build_config as attitude_config

        att_values = node_values(params_file, 'sun_mag_attitude')
        pipe_cfg = attitude_config(att_values)
        smooth = smooth and pipe_cfg.estimator == 'mekf'
        frames_att = (
            str(att_values['inertial_frame_id']),
            str(att_values['body_frame_id']),
            str(att_values['orbit_frame_id']),
        )
    bag_in = Path(bag_in)
    bag_out = Path(bag_out)
    if bag_out.exists():
        raise BagError(bag_out, 'exists already; a bag is never overwritten')
    with BagReader(bag_in) as reader:
        for warning in reader.warnings:
            print(f'bag_process: warning: {warning}', file=sys.stderr)
        show = (reader.message_count >= PROGRESS_MIN_MESSAGES) if progress is None else progress
        raw_topic = _resolve(reader.topics, RAW_TOPIC)
        if raw_topic is None:
            raise BagError(
                bag_in,
                f'no {RAW_TOPIC} topic (topics: {", ".join(sorted(reader.topics)) or "none"})',
            )
        if reader.topics[raw_topic].msgtype != 'sensor_msgs/msg/BatteryState':
            raise BagError(
                bag_in,
                f'{raw_topic} is {reader.topics[raw_topic].msgtype}, expected '
                'sensor_msgs/msg/BatteryState',
            )
        prefix = '/' if raw_topic.startswith('/') else ''
        out_names = (
            [SUN_TOPIC, QUALITY_TOPIC]
            + ([ATTITUDE_TOPIC, EULER_TOPIC] if attitude else [])
            + ([SMOOTHED_TOPIC] if attitude and smooth else [])
        )
        out_topics = {name: prefix + name for name in out_names}
        replaced = {t for t in reader.topics if t.lstrip('/') in out_names}
        reader.check_types([raw_topic])

        try:
            with BagWriter(bag_out, compression=compression) as writer:
                # the input's messages: their chunks copied unchanged when the input allows it,
                # else one by one below
                passed = writer.add_topics_from(reader, exclude=replaced, pass_through=True)
                report = _process(
                    reader,
                    writer,
                    driver,
                    pipe_cfg,
                    frames_att,
                    raw_topic,
                    out_topics,
                    keep=None if passed else set(reader.topics) - replaced,
                    show=show,
                )
        except BaseException:
            shutil.rmtree(bag_out, ignore_errors=True)  # a failed run leaves no partial bag
            raise
    return report


def _process(
    reader: BagReader,
    writer: BagWriter,
    driver: Any,
    pipe_cfg: Any,
    frames_att: tuple[str, str, str],
    raw_topic: str,
    out_topics: dict[str, str],
    *,
    keep: set[str] | None,
    show: bool,
) -> ProcessReport:
    """
    Return the body of :func:`process_bag`.

    One pass over the input, the estimators, the output topics. ``keep``: the input topics to copy
    message by message (None: their chunks were copied).
    """
    # one pass over the input: the messages to copy kept (bytes), the frames decoded
    in_log: list[int] = []
    in_topic: list[str] = []
    in_data: list[bytes] = []
    stamps: list[int] = []
    logs: list[int] = []
    volts: list[Any] = []
    temps: list[Any] = []
    # the attitude step's inputs, kept from this one pass (re-reading a topic decompresses the
    # whole bag)
    attitude_topics: dict[str, list[Any]] = {}
    if pipe_cfg is not None:
        attitude_topics = {
            t: []
            for t in (_resolve(reader.topics, n) for n in (GNSS_TOPIC, MAG_TOPIC, DIPOLE_TOPIC))
            if t
        }
    # the driver's albedo aiding: the recorded attitude and fixes
    aid_topics: dict[str, list[Any]] = {}
    att_in, gnss_in = _resolve(reader.topics, ATTITUDE_TOPIC), _resolve(reader.topics, GNSS_TOPIC)
    if driver.albedo_mode != 'threshold' and gnss_in is not None:
        reader.check_types([t for t in (att_in, gnss_in) if t is not None])
        aid_topics = {t: [] for t in (att_in, gnss_in) if t is not None}
    read = None if keep is not None else {raw_topic, *attitude_topics, *aid_topics}
    total = (
        reader.message_count if read is None else sum(reader.topics[t].message_count for t in read)
    )
    for m in tqdm(
        reader.messages(read), total=total, desc='read', unit='msg', disable=not show, leave=False
    ):
        if m.topic in attitude_topics:
            attitude_topics[m.topic].append(m)
        if m.topic in aid_topics:
            aid_topics[m.topic].append(m)
        if m.topic == raw_topic:
            fast = decode_raw_frame(m.data)
            if fast is None:
                msg = reader.deserialize(m)
                fast = (stamp_ns_of(msg), msg.cell_voltage, msg.cell_temperature)
            stamps.append(fast[0])
            logs.append(m.log_time_ns)
            volts.append(fast[1])
            temps.append(fast[2])
        if keep is not None and m.topic in keep:
            in_log.append(m.log_time_ns)
            in_topic.append(m.topic)
            in_data.append(m.data)
    frames = gate_frames(stamps, logs, volts, temps, n_cells=driver.estimator.cells.n_cells)
    del volts, temps
    # the fixes are decoded once, for the aiding and the attitude step
    fixes = (
        read_odometry(reader, aid_topics.get(gnss_in) or attitude_topics.get(gnss_in, []))
        if gnss_in is not None and (gnss_in in aid_topics or gnss_in in attitude_topics)
        else None
    )
    aid = None
    if aid_topics:
        assert fixes is not None
        recorded = read_odometry(reader, aid_topics[att_in]) if att_in else None
        aid = albedo_aiding(driver, recorded, fixes, frames)
    res, publish = estimate_frames(driver, frames, aid)

    # written one group after the other, each in log-time order (MCAP chunks may overlap in time;
    # readers order by the index): the inputs copied one by one, the sun vectors and their quality,
    # the attitude and its Euler angles. The attitude filter runs in a thread meanwhile, block by
    # block: its compiled loop (mekf_kernel.run_epochs) releases the GIL while the sun vectors and
    # the previous attitude block are written.
    for name, topic in out_topics.items():
        writer.add_topic(
            topic, ODOMETRY if name in (ATTITUDE_TOPIC, SMOOTHED_TOPIC) else VECTOR3_STAMPED
        )
    copied = len(in_log) if keep is not None else sum(writer.topic_counts.values())
    _write_in_order(writer, np.asarray(in_log, dtype=np.int64), in_topic, in_data, show)
    del in_topic, in_data
    rows = np.flatnonzero(publish)
    attitude = (
        _Ahead(
            _run_attitude(
                reader,
                attitude_topics,
                fixes,
                pipe_cfg,
                frames,
                res,
                rows,
                frames_att,
                smooth=SMOOTHED_TOPIC in out_topics,
            )
        )
        if pipe_cfg is not None
        else None
    )
    n_att = 0
    n_smoothed = 0
    try:
        sun_stamps = frames.stamp_ns[rows]
        quality = np.stack(
            [res.cells_used.astype(np.float64), res.residual_a, res.sigma_post_rad], axis=1
        )
        _write_pairs(
            writer,
            frames.log_ns[rows],
            (
                out_topics[SUN_TOPIC],
                encode_stamped_rows(sun_stamps, (driver.frame_id,), res.sun_b[rows]),
            ),
            (
                out_topics[QUALITY_TOPIC],
                encode_stamped_rows(sun_stamps, (driver.frame_id,), quality[rows]),
            ),
            show,
        )
        for att_logs, odom, euler in attitude or ():
            if euler is None:  # the smoother's output, after the filter's
                topic = out_topics[SMOOTHED_TOPIC]
                _write_in_order(writer, att_logs, [topic] * len(odom), odom, show)
                n_smoothed += len(odom)
                continue
            _write_pairs(
                writer,
                att_logs,
                (out_topics[ATTITUDE_TOPIC], odom),
                (out_topics[EULER_TOPIC], euler),
                show,
            )
            n_att += len(odom)
    finally:
        if attitude is not None:
            attitude.close()
    reasons: dict[str, int] = {}
    from ipss_ros.core.sun.estimator import REASONS

    for code, n in zip(*np.unique(res.reason, return_counts=True)):
        reasons[REASONS[int(code)]] = int(n)
    return ProcessReport(
        out=writer.path,
        frames=len(frames.stamp_ns),
        drops=frames.drops,
        sun_vectors=int(publish.sum()),
        reasons=reasons,
        albedo_aided=0 if aid is None else int(aid.aided.sum()),
        aid_drops={} if aid is None else aid.drops,
        attitude_outputs=n_att,
        smoothed_outputs=n_smoothed,
        copied_messages=copied,
        topic_counts=writer.topic_counts,
    )


def _write_in_order(
    writer: BagWriter,
    log_ns: NDArray[np.int64],
    topics: Sequence[str],
    data: Sequence[bytes],
    show: bool,
) -> None:
    """Write messages in log-time order (ties: in the given order)."""
    for i in tqdm(
        np.argsort(log_ns, kind='stable').tolist(),
        desc='write',
        unit='msg',
        disable=not show or not len(topics),
        leave=False,
    ):
        writer.write(topics[i], int(log_ns[i]), data[i])


def _write_pairs(
    writer: BagWriter,
    log_ns: NDArray[np.int64],
    first: tuple[str, list[bytes]],
    second: tuple[str, list[bytes]],
    show: bool,
) -> None:
    """Interleave two output topics of the same log times, the first's message first."""
    data: list[bytes] = [b''] * (2 * len(first[1]))
    data[0::2], data[1::2] = first[1], second[1]
    _write_in_order(
        writer, np.repeat(log_ns, 2), [first[0], second[0]] * len(first[1]), data, show
    )


class StampedRecords(NamedTuple):
    """A topic's messages decoded (:func:`read_stamped`)."""

    stamp_ns: NDArray[np.int64]
    log_ns: NDArray[np.int64]
    values: FloatArray  # (n, count) the doubles after the strings
    frame_ids: list[tuple[str, ...]]  # per message: the header's frame_id, the strings after it


def read_stamped(
    reader: BagReader, records: Sequence[Any], count: int, strings: int, fields: Any
) -> StampedRecords:
    """
    Decode a topic's messages (the records of one pass over the bag).

    :func:`~ipss_ros.bag.messages.decode_stamped`, or the full deserializer (``fields(msg)`` →
    the same doubles; ``strings`` 1: the message's ``child_frame_id`` follows the header) for
    bytes that are not plain little-endian CDR.
    """
    stamps: list[int] = []
    logs: list[int] = []
    values: list[Any] = []
    ids: list[tuple[str, ...]] = []
    for m in records:
        fast = decode_stamped(m.data, count, strings_after_header=strings)
        if fast is None:
            msg = reader.deserialize(m)
            names = (msg.header.frame_id,) + ((msg.child_frame_id,) if strings else ())
            fast = (stamp_ns_of(msg), names, np.asarray(fields(msg), dtype=np.float64))
        stamps.append(fast[0])
        ids.append(fast[1])
        logs.append(m.log_time_ns)
        values.append(fast[2])
    return StampedRecords(
        np.asarray(stamps, dtype=np.int64),
        np.asarray(logs, dtype=np.int64),
        np.asarray(values, dtype=np.float64).reshape(len(values), count),
        ids,
    )


def read_odometry(reader: BagReader, records: Sequence[Any]) -> StampedRecords:
    """Decode ``nav_msgs/Odometry`` messages (``gnss/odom``, ``attitude``)."""
    return read_stamped(reader, records, ODOM_DOUBLES, 1, _odometry_doubles)


def _odometry_doubles(m: Any) -> list[float]:
    p, q, t = m.pose.pose, m.pose.covariance, m.twist.twist
    return [
        p.position.x,
        p.position.y,
        p.position.z,
        p.orientation.x,
        p.orientation.y,
        p.orientation.z,
        p.orientation.w,
        *q,
        t.linear.x,
        t.linear.y,
        t.linear.z,
        t.angular.x,
        t.angular.y,
        t.angular.z,
        *m.twist.covariance,
    ]


def _run_attitude(
    reader: BagReader,
    records: dict[str, list[Any]],
    fixes: StampedRecords | None,
    pipe_cfg: Any,
    frames: RawFrames,
    res: SunEstimateBatch,
    rows: NDArray[np.int64],
    frame_ids: tuple[str, str, str],
    *,
    smooth: bool = False,
) -> Iterator[tuple[NDArray[np.int64], list[bytes], list[bytes] | None]]:
    """
    Run the attitude pipeline over the bag's fixes, fields, commands and new sun vectors.

    In stamp order (:func:`ipss_ros.core.attitude.batch.iter_batch`), in blocks of
    :data:`ATTITUDE_BLOCK_EPOCHS` epochs: per block the outputs' log times, and their ``attitude``
    and ``attitude/euler_orbit`` CDR. With ``smooth``, then one last item: the log times and the
    ``attitude/smoothed`` CDR of the same outputs (``None`` in the Euler place): the
    Rauch–Tung–Striebel smoother's estimate (:mod:`ipss_ros.core.attitude.smoother`) where the
    forward filter recorded the epoch, the filter's own output where it did not (the QUEST
    (re-)initialisations and the epochs handed to the pipeline, which end a smoothing segment).
    """
    from ipss_ros.core.attitude.batch import BatchInputs, fix_checks, iter_batch
    from ipss_ros.core.attitude.smoother import smooth as run_smoother, SmootherRecord
    from ipss_ros.core.frames import quat_to_dcm

    inertial, body, orbit = frame_ids
    gnss_topic = _resolve(reader.topics, GNSS_TOPIC)
    mag_topic = _resolve(reader.topics, MAG_TOPIC)
    dipole_topic = _resolve(reader.topics, DIPOLE_TOPIC)
    reader.check_types([t for t in (gnss_topic, mag_topic, dipole_topic) if t is not None])
    ct, cl, cmd, _ = read_stamped(
        reader, records.get(dipole_topic, []), 3, 0, lambda m: [m.vector.x, m.vector.y, m.vector.z]
    )
    gt, gl, odo, _ = fixes if fixes is not None else read_odometry(reader, [])
    mt, ml, mag, _ = read_stamped(
        reader,
        records.get(mag_topic, []),
        3,
        0,
        lambda m: [m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z],
    )
    st, sl = frames.stamp_ns[rows], frames.log_ns[rows]

    # the events of a stamp go in together (as bag_process always did): sort each kind by stamp,
    # ties by log time
    def by_stamp(t: NDArray[np.int64], lt: NDArray[np.int64]) -> NDArray[np.int64]:
        return np.lexsort((lt, t))

    oc, og, om, os_ = by_stamp(ct, cl), by_stamp(gt, gl), by_stamp(mt, ml), by_stamp(st, sl)
    inputs = BatchInputs(
        fix_stamp_ns=gt[og],
        fix_r_i_m=odo[og, 0:3],
        fix_v_i_m_s=odo[og, 43:46],
        cmd_stamp_ns=ct[oc],
        cmd_dipole_b_am2=cmd[oc],
        sun_stamp_ns=st[os_],
        sun_b=res.sun_b[rows][os_],
        sun_sigma_rad=res.sigma_post_rad[rows][os_],
        mag_stamp_ns=mt[om],
        mag_b_t=mag[om],
    )
    # the log time of an output: the latest input of its stamp; the GNSS variance: the latest
    # usable one
    all_t = np.concatenate([ct, gt, mt, st])
    all_l = np.concatenate([cl, gl, ml, sl])
    order = np.lexsort((all_l, all_t))
    all_t, all_l = all_t[order], all_l[order]
    gnss_var = odo[og, 7]
    accepted = fix_checks(gt[og], odo[og, 0:3], odo[og, 43:46])[2]
    usable_var = np.flatnonzero(
        np.isfinite(gnss_var) & (gnss_var > 0.0) & accepted
    )  # the variance of an accepted fix
    var_t, var_m2 = gt[og][usable_var], gnss_var[usable_var]

    def odometry_rows(
        q_ib: FloatArray,
        r_i_m: FloatArray,
        v_i_m_s: FloatArray,
        var_m2: FloatArray,
        cov_att_i_rad2: FloatArray,
        omega_b_rad_s: FloatArray,
        cov_rate_rad2_s2: FloatArray,
    ) -> FloatArray:
        linear = (
            np.einsum('nji,nj->ni', quat_to_dcm(q_ib), v_i_m_s) if len(q_ib) else np.zeros((0, 3))
        )
        pose = np.concatenate(
            [r_i_m, q_ib, covariance_6x6_rows(var_m2, cov_att_i_rad2)], axis=1
        )
        twist = np.concatenate(
            [linear, omega_b_rad_s, covariance_6x6_rows(np.ones(len(q_ib)), cov_rate_rad2_s2)],
            axis=1,
        )
        return np.concatenate([pose, twist], axis=1)

    record = SmootherRecord() if smooth else None
    kept: list[dict[str, Any]] = []  # the forward outputs, for the smoothed topic
    for batch in iter_batch(
        pipe_cfg, inputs, block_epochs=ATTITUDE_BLOCK_EPOCHS, record=record
    ):
        last_of_stamp = np.searchsorted(all_t, batch.stamp_ns, side='right') - 1
        k_var = np.searchsorted(var_t, batch.stamp_ns, side='right') - 1
        var = np.where(k_var >= 0, var_m2[np.maximum(k_var, 0)] if var_m2.size else 25.0, 25.0)
        good = (
            np.all(np.isfinite(batch.q_ib), axis=1)
            & (np.abs(np.linalg.norm(batch.q_ib, axis=1) - 1.0) < 1e-9)
            & np.all(np.isfinite(batch.omega_b_rad_s), axis=1)
        )
        batch.stats.drops['nonfinite_output'] += int(np.count_nonzero(~good))
        ok = np.flatnonzero(good)
        row = {
            'stamp_ns': batch.stamp_ns[ok],
            'log_ns': all_l[last_of_stamp[ok]],
            'q_ib': batch.q_ib[ok],
            'r_i_m': batch.r_i_m[ok],
            'v_i_m_s': batch.v_i_m_s[ok],
            'var_m2': var[ok],
            'cov_att_i_rad2': batch.cov_att_i_rad2[ok],
            'omega_b_rad_s': batch.omega_b_rad_s[ok],
            'cov_rate_rad2_s2': batch.cov_rate_rad2_s2[ok],
        }
        if record is not None:
            kept.append(row)
        yield (
            row['log_ns'],
            encode_stamped_rows(
                row['stamp_ns'],
                (inertial, body),
                odometry_rows(*(row[key] for key in _ODOMETRY_KEYS)),
            ),
            encode_stamped_rows(row['stamp_ns'], (orbit,), batch.euler_orbit_rad[ok]),
        )
    if record is None:
        return
    # the smoothed estimate at the forward outputs' epochs (the filter's where none)
    fwd = {key: np.concatenate([r[key] for r in kept]) for key in kept[0]} if kept else {}
    del kept
    if not fwd or not fwd['stamp_ns'].size:
        return
    sm = run_smoother(record)
    del record
    at = np.searchsorted(sm.stamp_ns, fwd['stamp_ns'])
    at_c = np.minimum(at, max(sm.stamp_ns.size - 1, 0))
    has = (
        (at < sm.stamp_ns.size) & (sm.stamp_ns[at_c] == fwd['stamp_ns'])
        if sm.stamp_ns.size
        else np.zeros(fwd['stamp_ns'].size, dtype=bool)
    )
    rows_s = at_c[has]
    good_s = np.zeros(has.size, dtype=bool)
    good_s[has] = np.all(np.isfinite(sm.q_ib[rows_s]), axis=1) & np.all(
        np.isfinite(sm.omega_b_rad_s[rows_s]), axis=1
    )
    use = np.flatnonzero(good_s)
    src = at_c[use]
    q_s = fwd['q_ib'].copy()
    q_s[use] = sm.q_ib[src]
    w_s = fwd['omega_b_rad_s'].copy()
    w_s[use] = sm.omega_b_rad_s[src]
    cov_i = fwd['cov_att_i_rad2'].copy()
    rot = quat_to_dcm(sm.q_ib[src]) if use.size else np.zeros((0, 3, 3))
    cov_i[use] = rot @ sm.cov_att_b_rad2[src] @ np.swapaxes(rot, 1, 2)
    cov_w = fwd['cov_rate_rad2_s2'].copy()
    cov_w[use] = sm.cov_rate_rad2_s2[src]
    yield (
        fwd['log_ns'],
        encode_stamped_rows(
            fwd['stamp_ns'],
            (inertial, body),
            odometry_rows(q_s, fwd['r_i_m'], fwd['v_i_m_s'], fwd['var_m2'], cov_i, w_s, cov_w),
        ),
        None,
    )


#: The :func:`_run_attitude` row fields of an ``Odometry``, in its ``odometry_rows`` order.
_ODOMETRY_KEYS = (
    'q_ib',
    'r_i_m',
    'v_i_m_s',
    'var_m2',
    'cov_att_i_rad2',
    'omega_b_rad_s',
    'cov_rate_rad2_s2',
)


class _Ahead:
    """
    An iterator run in a thread from construction on, up to two items ahead of the caller.

    The caller handles an item while the next ones are computed. Iterate it once; an exception of
    the iterator is re-raised to the caller; :meth:`close` (also at the end of the iteration) lets
    the thread end without its items being taken.
    """

    def __init__(self, items: Iterator[Any]) -> None:
        self._queue: queue.Queue[tuple[bool, Any]] = queue.Queue(maxsize=2)
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._work, args=(items,), name='bag_process attitude', daemon=True
        )
        self._thread.start()

    def _put(self, entry: tuple[bool, Any]) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(entry, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _work(self, items: Iterator[Any]) -> None:
        try:
            for item in items:
                if not self._put((True, item)):
                    return
            self._put((False, None))
        except BaseException as err:  # handed to the caller
            self._put((False, err))

    def __iter__(self) -> Iterator[Any]:
        try:
            while True:
                more, item = self._queue.get()
                if not more:
                    if item is not None:
                        raise item
                    return
                yield item
        finally:
            self.close()

    def close(self) -> None:
        """Stop taking items; the thread ends after the item it is computing."""
        self._stop.set()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; returns the exit code (0, or 2 for bad input / output / params)."""
    parser = argparse.ArgumentParser(
        prog='python -m ipss_ros.tools.bag_process',
        description=(__doc__ or '').split('\n\n')[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        'bag_in', help='input bag (rosbag2 directory, .mcap or .db3) with ipss/raw'
    )
    parser.add_argument('bag_out', help='output bag directory to create (must not exist)')
    parser.add_argument(
        '--attitude',
        action='store_true',
        help='also run the sun + magnetometer attitude filter '
        '(needs magnetometer and gnss/odom in the input)',
    )
    parser.add_argument(
        '--no-smooth',
        dest='smooth',
        action='store_false',
        help='with --attitude, skip the offline smoother (no attitude/smoothed topic)',
    )
    parser.add_argument(
        '--params-file',
        default=str(DEFAULT_PARAMS),
        help="ROS params YAML (default: the package's config/qsat.yaml)",
    )
    parser.add_argument(
        '--compression',
        choices=COMPRESSIONS,
        default='zstd',
        help='MCAP chunk compression of the output (default zstd)',
    )
    args = parser.parse_args(argv)
    try:
        rep = process_bag(
            args.bag_in,
            args.bag_out,
            attitude=args.attitude,
            smooth=args.smooth,
            params_file=args.params_file,
            compression=args.compression,
            progress=None,
        )
    except BagError as err:
        print(f'bag_process: error: {err}', file=sys.stderr)
        return EXIT_INPUT_ERROR
    except ConfigError as err:
        print(f'bag_process: error: {args.params_file}: {err}', file=sys.stderr)
        return EXIT_INPUT_ERROR
    except IpssError as err:
        print(f'bag_process: error: {args.bag_in}: {err}', file=sys.stderr)
        return EXIT_INPUT_ERROR
    drops = ', '.join(f'{k} {v}' for k, v in sorted(rep.drops.items())) or 'none'
    reasons = ', '.join(f'{k} {v}' for k, v in sorted(rep.reasons.items()))
    print(
        f'wrote {rep.out}: {rep.frames} frames, {rep.sun_vectors} sun vectors ({reasons}; frames '
        f'dropped: {drops})'
        + (f', {rep.albedo_aided} frames with the albedo aiding' if rep.albedo_aided else '')
        + (f' (aiding inputs dropped: {rep.aid_drops})' if rep.aid_drops else '')
        + (f', {rep.attitude_outputs} attitude outputs' if args.attitude else '')
        + (f' ({rep.smoothed_outputs} smoothed)' if rep.smoothed_outputs else '')
        + f', {rep.copied_messages} input messages copied'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
