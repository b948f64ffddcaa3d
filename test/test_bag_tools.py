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
The offline bag tools: the shipped sample bag, ``bag_process``, ``evaluate``, ``make_sample_bags``.

The sample bag ``bags/changsha_pass_20210325`` (SYNTHETIC, see ``bags/README.md``) is the
regression input: the outputs of ``bag_process --attitude`` are checked against its truth
topics with stated bounds, and the evaluation report against errors recomputed here from
the decoded messages.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
import subprocess
import sys
from typing import Any

from ipss_ros.bag import BagReader, BagWriter
from ipss_ros.bag import messages as bag_messages
from ipss_ros.core.sun.estimator import estimate
from ipss_ros.params.files import DEFAULT_PARAMS, node_values
from ipss_ros.tools import bag_process, make_sample_bags
import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / 'bags' / 'changsha_pass_20210325'
N_EPOCHS = 518  # 03:04:45 … 03:13:22 UTC at 1 Hz, both ends included
TOPICS = set(make_sample_bags.TOPICS)
_NS = 1_000_000_000


def _decode_all(path: Path) -> dict[str, list[tuple[int, Any]]]:
    out: dict[str, list[tuple[int, Any]]] = {}
    with BagReader(path) as r:
        for m in r.messages():
            out.setdefault(m.topic, []).append((m.log_time_ns, r.deserialize(m)))
    return out


def _stamp(msg: Any) -> int:
    return msg.header.stamp.sec * _NS + msg.header.stamp.nanosec


def _mcap_decode(path: Path) -> dict[str, list[Any]]:
    """Decode with the independent reader: mcap + mcap_ros2's decoder (no rosbags)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list[Any]] = {}
    files = sorted(path.glob('*.mcap'))
    assert len(files) == 1
    with files[0].open('rb') as f:
        for _schema, channel, message, decoded in make_reader(
            f, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


@pytest.fixture(scope='module')
def processed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``bag_process --attitude`` over the sample bag (run once: the command line itself)."""
    out = tmp_path_factory.mktemp('proc') / 'out'
    res = subprocess.run(
        [sys.executable, '-m', 'ipss_ros.tools.bag_process', str(SAMPLE), str(out), '--attitude'],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    return out


# --- the sample bag ------------------------------------------------------------------------------


def test_sample_bag_is_shipped_small_and_complete() -> None:
    assert (SAMPLE / 'metadata.yaml').is_file()
    size = sum(p.stat().st_size for p in SAMPLE.iterdir())
    assert size < 2_000_000  # issue 5: sample bags together well under 5 MB
    with BagReader(SAMPLE) as r:
        assert set(r.topics) == TOPICS
        assert all(info.message_count == N_EPOCHS for info in r.topics.values())
        assert (r.end_ns - r.start_ns) == (N_EPOCHS - 1) * _NS


def test_sample_bag_decodes_identically_with_an_independent_reader() -> None:
    ours = _decode_all(SAMPLE)
    theirs = _mcap_decode(SAMPLE)
    assert set(theirs) == TOPICS
    for topic in TOPICS:
        assert [t for t, _ in theirs[topic]] == [t for t, _ in ours[topic]]
    for (_, a), (_, b) in zip(ours['/ipss/raw'], theirs['/ipss/raw']):
        assert _stamp(a) == b.header.stamp.sec * _NS + b.header.stamp.nanosec
        assert a.header.frame_id == b.header.frame_id == 'qsat_body'
        np.testing.assert_array_equal(a.cell_voltage, np.asarray(b.cell_voltage, dtype=np.float32))
        np.testing.assert_array_equal(
            a.cell_temperature, np.asarray(b.cell_temperature, dtype=np.float32)
        )
    for (_, a), (_, b) in zip(ours['/truth/attitude'], theirs['/truth/attitude']):
        qa, qb = a.pose.pose.orientation, b.pose.pose.orientation
        assert (qa.x, qa.y, qa.z, qa.w) == (qb.x, qb.y, qb.z, qb.w)
        assert (
            (a.header.frame_id, a.child_frame_id)
            == (b.header.frame_id, b.child_frame_id)
            == ('eci', 'qsat_body')
        )
    for (lt, a), (_, b) in zip(ours['/gnss/odom'], theirs['/gnss/odom']):
        assert lt == _stamp(a)  # log time = header stamp = the epoch
        # the twist is expressed in the child frame: the fix frame with eci axes, not the body
        assert (
            (a.header.frame_id, a.child_frame_id)
            == (b.header.frame_id, b.child_frame_id)
            == ('eci', 'qsat_gnss')
        )
        assert list(a.pose.covariance) == list(b.pose.covariance)
        assert a.pose.covariance[0] == pytest.approx(25.0)  # truth_sim: (5 m)^2, rotation 1e9
        assert a.pose.covariance[35] == 1e9


def _assert_same_message(a: Any, b: Any, where: str) -> None:
    """
    Field by field: strings, integers and stamps exactly, floats to 1e-9 relative.

    The simulation's floating-point path (BLAS, libm) differs in the last bits between
    CPUs, so a regenerated float64 field may move by a few ulp; anything a seed or a
    model change would alter moves by far more than 1e-9.
    """
    if hasattr(a, '__dataclass_fields__'):
        assert type(a).__name__ == type(b).__name__, where
        for name in a.__dataclass_fields__:
            _assert_same_message(getattr(a, name), getattr(b, name), f'{where}.{name}')
    elif isinstance(a, np.ndarray) and a.dtype.kind == 'f':
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=0, err_msg=where)  # NaN == NaN here
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-9, abs=0, nan_ok=True), where
    elif isinstance(a, (list, tuple, np.ndarray)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same_message(x, y, f'{where}[{i}]')
    else:
        assert a == b, where


def test_regenerating_the_sample_bag_gives_the_same_messages(tmp_path: Path) -> None:
    rep = make_sample_bags.make_pass_bag(tmp_path, seed=1)
    assert rep.size_bytes < 2_000_000
    new, shipped = _decode_all(rep.bag), _decode_all(SAMPLE)
    assert set(new) == set(shipped)
    for topic in shipped:
        assert len(new[topic]) == len(shipped[topic])
        for (ta, a), (tb, b) in zip(new[topic], shipped[topic]):
            assert ta == tb
            _assert_same_message(a, b, topic)


# --- bag_process -------------------------------------------------------------------------------


def test_bag_process_sun_vectors_against_truth(processed: Path) -> None:
    out = _decode_all(processed)
    truth = {
        _stamp(m): np.array([m.vector.x, m.vector.y, m.vector.z])
        for _, m in out['/truth/sun_vector']
    }
    raw_stamps = {_stamp(m) for _, m in out['/ipss/raw']}
    sun = out['/ipss/sun_vector']
    quality = out['/ipss/sun_quality']
    assert (
        len(sun) == len(quality) >= 0.95 * N_EPOCHS
    )  # sunlit pass: almost every frame gives a vector
    errs = []
    for (lt, s), (_, q) in zip(sun, quality):
        st = _stamp(s)
        assert st in raw_stamps and lt == st  # stamp copied from the frame; log time = the frame's
        assert _stamp(q) == st and s.header.frame_id == q.header.frame_id == 'qsat_body'
        v = np.array([s.vector.x, s.vector.y, s.vector.z])
        assert abs(np.linalg.norm(v) - 1.0) < 1e-9
        assert 3 <= q.vector.x <= 16 and q.vector.z > 0.0
        errs.append(
            math.degrees(math.atan2(np.linalg.norm(np.cross(v, truth[st])), float(v @ truth[st])))
        )
    # the live stack gets ~1.3 deg mean on this pass (albedo culling, Table-2 errors); 2.5 deg
    # leaves room for another seed's noise but fails on a broken screening or configuration
    assert np.mean(errs) < 2.5
    assert max(errs) < 8.0  # no outlier beyond the driver's residual test
    # every input topic was copied unchanged
    assert set(out) == TOPICS | {
        '/ipss/sun_vector',
        '/ipss/sun_quality',
        '/attitude',
        '/attitude/euler_orbit',
        '/attitude/smoothed',
    }
    assert all(len(out[t]) == N_EPOCHS for t in TOPICS)


def test_bag_process_attitude_against_truth(processed: Path) -> None:
    out = _decode_all(processed)
    truth = {_stamp(m): m for _, m in out['/truth/attitude']}
    att = out['/attitude']
    euler = out['/attitude/euler_orbit']
    assert len(att) == len(euler) >= 0.9 * N_EPOCHS
    t0 = min(truth)
    errs = []
    for (_, a), (_, e) in zip(att, euler):
        st = _stamp(a)
        assert _stamp(e) == st and e.header.frame_id == 'orbit'
        assert (a.header.frame_id, a.child_frame_id) == ('eci', 'qsat_body')
        q = a.pose.pose.orientation
        qe = np.array([q.x, q.y, q.z, q.w])
        assert abs(np.linalg.norm(qe) - 1.0) < 1e-9
        qt = truth[st].pose.pose.orientation
        d = abs(float(qe @ np.array([qt.x, qt.y, qt.z, qt.w])))
        if st - t0 >= 60 * _NS:  # after the filter's convergence (evaluate's default settle time)
            errs.append(math.degrees(2.0 * math.acos(min(d, 1.0))))
    # the sun and the field are within ~15 deg of anti-parallel in this pass, so the rotation
    # about their common line is observed mainly through the dynamics (the bag carries the
    # magnetorquer commands): 1.3 deg mean offline with the shipped config (0.85 deg with the
    # single-QUEST start, init_epochs 1: the 30-s fit of the start sees the rate about that line
    # least well); 1.5 deg bounds it (the filter is 30 s out of its start, still converging, so
    # the mean moves with the seed)
    assert np.mean(errs) < 1.5


def test_bag_process_smoothed_attitude_against_truth(processed: Path) -> None:
    # the offline smoother (on by default with --attitude) against the bag's truth, over the
    # same epochs as the forward filter
    out = _decode_all(processed)
    truth = {_stamp(m): m for _, m in out['/truth/attitude']}
    fwd = {_stamp(m): m for _, m in out['/attitude']}
    sm = out['/attitude/smoothed']
    assert [_stamp(m) for _, m in sm] == list(fwd)  # one smoothed output per forward output
    t0 = min(truth)
    errs: dict[str, list[float]] = {'fwd': [], 'sm': [], 'fwd_rate': [], 'sm_rate': []}
    for lt, m in sm:
        st = _stamp(m)
        f = fwd[st]
        assert (m.header.frame_id, m.child_frame_id) == ('eci', 'qsat_body')
        # the smoothed covariance is below the filter's (trace: independent of the frame's
        # rotation by the small attitude difference; 1e-12 deg² of rounding)
        c_s = np.array(m.pose.covariance).reshape(6, 6)
        c_f = np.array(f.pose.covariance).reshape(6, 6)
        assert np.trace(c_s[3:, 3:]) <= np.trace(c_f[3:, 3:]) * (1 + 1e-9)
        np.testing.assert_array_equal(c_s[:3, :3], c_f[:3, :3])  # the GNSS position part
        if st - t0 < 60 * _NS:
            continue
        qt = truth[st].pose.pose.orientation
        wt = truth[st].twist.twist.angular
        for key, msg in (('fwd', f), ('sm', m)):
            q = msg.pose.pose.orientation
            d = abs(q.x * qt.x + q.y * qt.y + q.z * qt.z + q.w * qt.w)
            errs[key].append(math.degrees(2.0 * math.acos(min(d, 1.0))))
            w = msg.twist.twist.angular
            rate_err = math.dist((w.x, w.y, w.z), (wt.x, wt.y, wt.z))
            errs[key + '_rate'].append(math.degrees(rate_err))
    # on this pass: forward 0.85 deg mean / 2.0 deg p95, smoothed 0.78 / 0.96; the rate error
    # 0.006 vs 0.0025 deg/s. The smoother uses the later measurements too, so it must beat the
    # filter on the same epochs; the p95 (the filter's convergence tail) by a wide margin
    assert np.mean(errs['sm']) < np.mean(errs['fwd'])
    assert np.percentile(errs['sm'], 95) < 0.7 * np.percentile(errs['fwd'], 95)
    assert np.mean(errs['sm_rate']) < 0.7 * np.mean(errs['fwd_rate'])


def test_bag_process_no_smooth_leaves_the_topic_out(tmp_path: Path) -> None:
    rep = bag_process.process_bag(
        SAMPLE, tmp_path / 'out', attitude=True, smooth=False, progress=False
    )
    assert rep.smoothed_outputs == 0 and rep.attitude_outputs > 0
    with BagReader(tmp_path / 'out') as r:
        assert '/attitude/smoothed' not in r.topics and '/attitude' in r.topics


def test_batch_sun_vectors_equal_the_per_sample_path(processed: Path) -> None:
    from ipss_ros.params.driver import build_config

    driver = build_config(node_values(DEFAULT_PARAMS, 'ipss_driver'))
    out = _decode_all(processed)
    by_stamp = {_stamp(m): m for _, m in out['/ipss/sun_vector']}
    from ipss_ros.core.sun.adc_frame import screen_cells

    raws = out['/ipss/raw'][::17]  # a subset of ~30 frames
    for _, raw in raws:
        v = np.asarray(raw.cell_voltage, dtype=float)
        t = np.asarray(raw.cell_temperature, dtype=float)
        one = estimate(
            driver.estimator, voltage_v=v, temp_c=t, usable=screen_cells(driver.limits, v, t) == 0
        )
        got = by_stamp.get(_stamp(raw))
        assert one.valid == (got is not None)
        if one.valid:
            # the scalar path is a transcription of the batch algorithm: equal to rounding
            np.testing.assert_allclose(
                [got.vector.x, got.vector.y, got.vector.z], one.sun_b, rtol=0, atol=1e-12
            )


# --- evaluate ----------------------------------------------------------------------------------


def test_evaluate_report_matches_recomputed_errors(processed: Path, tmp_path: Path) -> None:
    res = subprocess.run(
        [
            sys.executable,
            '-m',
            'ipss_ros.tools.evaluate',
            str(processed),
            '--out',
            str(tmp_path / 'ev'),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    ev = tmp_path / 'ev'
    for name in ('errors.csv', 'summary.md', 'summary.csv', 'errors.png'):
        assert (ev / name).is_file() and str(ev / name) in res.stdout
    assert (ev / 'errors.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    # recompute from the decoded messages, independently of evaluate's code
    out = _decode_all(processed)
    truth = {
        _stamp(m): np.array([m.vector.x, m.vector.y, m.vector.z])
        for _, m in out['/truth/sun_vector']
    }
    lux = {_stamp(m): m.illuminance for _, m in out['/truth/illuminance']}
    est = {
        _stamp(m): np.array([m.vector.x, m.vector.y, m.vector.z])
        for _, m in out['/ipss/sun_vector']
    }
    tatt = {_stamp(m): m for _, m in out['/truth/attitude']}
    eatt = {_stamp(m): m for _, m in out['/attitude']}
    t0 = min(truth)
    sun_err = [
        math.degrees(math.acos(np.clip(est[s] @ truth[s] / np.linalg.norm(est[s]), -1, 1)))
        for s in truth
        if s in est and lux[s] > 0
    ]
    att_err, rate_err = [], []
    for s, e in eatt.items():
        if s - t0 < 60 * _NS:
            continue
        qa, qb = e.pose.pose.orientation, tatt[s].pose.pose.orientation
        d = abs(qa.x * qb.x + qa.y * qb.y + qa.z * qb.z + qa.w * qb.w)
        att_err.append(math.degrees(2 * math.acos(min(d, 1.0))))
        wa, wb = e.twist.twist.angular, tatt[s].twist.twist.angular
        rate_err.append(math.degrees(math.dist((wa.x, wa.y, wa.z), (wb.x, wb.y, wb.z))))
    with (ev / 'summary.csv').open(encoding='utf-8') as f:
        summary = {row['figure']: float(row['value']) for row in csv.DictReader(f)}
    # acos vs atan2 forms differ by ~1e-8 deg at these angles
    assert summary['sun_error_mean_deg'] == pytest.approx(np.mean(sun_err), abs=1e-6)
    assert summary['sun_availability'] == pytest.approx(
        len(sun_err) / sum(1 for s in truth if lux[s] > 0)
    )
    assert summary['attitude_error_mean_deg'] == pytest.approx(np.mean(att_err), abs=1e-5)
    assert summary['attitude_error_p95_deg'] == pytest.approx(np.percentile(att_err, 95), abs=1e-5)
    assert summary['rate_error_mean_deg_s'] == pytest.approx(np.mean(rate_err), rel=1e-9)
    satt = {_stamp(m): m for _, m in out['/attitude/smoothed']}
    sm_err = []
    for s, e in satt.items():
        if s - t0 < 60 * _NS:
            continue
        qa, qb = e.pose.pose.orientation, tatt[s].pose.pose.orientation
        d = abs(qa.x * qb.x + qa.y * qb.y + qa.z * qb.z + qa.w * qb.w)
        sm_err.append(math.degrees(2 * math.acos(min(d, 1.0))))
    assert summary['smoothed_attitude_error_mean_deg'] == pytest.approx(np.mean(sm_err), abs=1e-5)
    assert summary['smoothed_to_forward_mean_ratio'] == pytest.approx(
        np.mean(sm_err) / np.mean(att_err), rel=1e-4
    )
    md = (ev / 'summary.md').read_text(encoding='utf-8')
    assert f"{summary['sun_error_mean_deg']:.4f}" in md
    with (ev / 'errors.csv').open(encoding='utf-8') as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == N_EPOCHS
    assert [int(r['stamp_ns']) for r in rows] == sorted(truth)


# --- malformed input ---------------------------------------------------------------------------


def _run(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, '-m', module, *args], cwd=REPO, capture_output=True, text=True, timeout=60
    )


def test_malformed_inputs_exit_2_naming_the_file(tmp_path: Path) -> None:
    missing = tmp_path / 'nope'
    empty = tmp_path / 'empty'
    with BagWriter(empty) as w:
        w.add_topic('/ipss/raw', 'sensor_msgs/msg/BatteryState')
    noraw = tmp_path / 'noraw'
    with BagWriter(noraw) as w:
        w.add_topic('/truth/sun_vector', 'geometry_msgs/msg/Vector3Stamped')
        w.write_message(
            '/truth/sun_vector',
            1,
            bag_messages.MessageFactory(w.registry).vector3_stamped(1, 'b', (1, 0, 0)),
        )
    for bag in (missing, empty, noraw):
        res = _run('ipss_ros.tools.bag_process', str(bag), str(tmp_path / f'out_{bag.name}'))
        assert res.returncode == 2, res.stderr
        assert str(bag) in res.stderr and 'Traceback' not in res.stderr
        assert not (tmp_path / f'out_{bag.name}').exists()
    assert (
        'no ipss/raw' in _run('ipss_ros.tools.bag_process', str(noraw), str(tmp_path / 'x')).stderr
    )
    for bag in (missing, empty):
        res = _run('ipss_ros.tools.evaluate', str(bag), '--out', str(tmp_path / 'ev'))
        assert res.returncode == 2 and str(bag) in res.stderr and 'Traceback' not in res.stderr


def test_fast_cdr_paths_equal_the_rosbags_serializer() -> None:
    """
    bag_process reads frames and writes vectors with struct/numpy.

    Same bytes / values as rosbags.
    """
    with BagReader(SAMPLE) as r:
        raws = list(r.messages(['/ipss/raw']))[:50]
        for m in raws:
            msg = r.deserialize(m)
            fast = bag_messages.decode_raw_frame(m.data)
            assert fast is not None
            assert fast[0] == _stamp(msg)
            np.testing.assert_array_equal(fast[1], msg.cell_voltage)
            np.testing.assert_array_equal(fast[2], msg.cell_temperature)
        reg = r.registry
    assert (
        bag_messages.decode_raw_frame(b'\x00\x00\x00\x00' + bytes(40)) is None
    )  # big-endian: full deserializer
    make = bag_messages.MessageFactory(reg)
    rng = np.random.default_rng(5)
    for frame_id in ('', 'b', 'qsat_body', 'abcdefg', 'orbit_frame'):  # every padding length
        v = rng.normal(size=3).tolist()
        stamp = int(rng.integers(1, 2**31 - 1)) * _NS + int(
            rng.integers(0, _NS)
        )  # int32 seconds of Time
        assert bag_messages.encode_vector3_stamped(stamp, frame_id, v) == reg.serialize(
            make.vector3_stamped(stamp, frame_id, v), 'geometry_msgs/msg/Vector3Stamped'
        )


def test_encode_stamped_rows_of_no_rows_is_no_message() -> None:
    """Check that a topic without rows encodes to no message (a bag with no sun vector)."""
    assert bag_messages.encode_stamped_rows([], ('qsat_body',), np.zeros((0, 3))) == []
    assert bag_messages.encode_stamped_rows(np.zeros(0, np.int64), ('a', 'b'), []) == []


def test_fast_attitude_cdr_paths_equal_the_rosbags_serializer() -> None:
    """
    Check that the attitude step reads and writes with struct/numpy as rosbags does.

    It reads fixes / fields / commands and writes Odometry.
    """
    with BagReader(SAMPLE) as r:
        reg = r.registry
        for topic, count, strings in (
            ('/gnss/odom', 85, 1),
            ('/magnetometer', 3, 0),
            ('/magnetorquer/dipole', 3, 0),
        ):
            for m in list(r.messages([topic]))[:20]:
                msg = r.deserialize(m)
                stamp, values = bag_messages.decode_stamped_doubles(
                    m.data, count, strings_after_header=strings
                )
                assert stamp == _stamp(msg)
                names = (msg.header.frame_id,) + ((msg.child_frame_id,) if strings else ())
                assert bag_messages.decode_stamped(
                    m.data, count, strings_after_header=strings
                )[1] == names
                if topic == '/gnss/odom':
                    expected = bag_process._odometry_doubles(msg)
                elif topic == '/magnetometer':
                    f = msg.magnetic_field
                    expected = [f.x, f.y, f.z]
                else:
                    expected = [msg.vector.x, msg.vector.y, msg.vector.z]
                np.testing.assert_array_equal(values, expected)
    assert (
        bag_messages.decode_stamped_doubles(b'\x00\x00\x00\x00' + bytes(40), 3) is None
    )  # big-endian
    assert (
        bag_messages.decode_stamped_doubles(bag_messages._CDR_LE + bytes(20), 85) is None
    )  # truncated
    make = bag_messages.MessageFactory(reg)
    rng = np.random.default_rng(8)
    for frame_id, child in (
        ('', 'b'),
        ('eci', 'qsat_body'),
        ('abcdefg', ''),
        ('orbit_frame', 'xy'),
    ):  # every padding
        stamp = int(rng.integers(1, 2**31 - 1)) * _NS + int(rng.integers(0, _NS))
        pose, twist = rng.normal(size=43), rng.normal(size=42)
        msg = make.odometry(
            stamp,
            frame_id,
            child,
            position=pose[:3],
            q_xyzw=pose[3:7],
            pose_cov=pose[7:],
            linear=twist[:3],
            angular=twist[3:6],
            twist_cov=twist[6:],
        )
        data = reg.serialize(msg, 'nav_msgs/msg/Odometry')
        assert bag_messages.encode_odometry(
            stamp, frame_id, child, pose.tolist(), twist.tolist()
        ) == data
        got_stamp, got_ids, got_values = bag_messages.decode_stamped(
            data, 85, strings_after_header=1
        )  # and read back, at every padding of the two strings
        assert (got_stamp, got_ids) == (stamp, (frame_id, child))
        np.testing.assert_array_equal(got_values, np.concatenate([pose, twist]))


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with BagReader(path) as r:
        return [(m.topic, m.log_time_ns, m.data) for m in r.messages()]


def test_chunk_copy_and_message_copy_give_the_same_bag(
    processed: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the shipped path copies the input's chunks (BagWriter.add_topics_from); force the
    # message-by-message copy (the path of a sqlite3 input, or of a bag whose output topics are
    # replaced) and compare: the same messages, log times and bytes, in the same order
    with BagReader(SAMPLE) as r, BagWriter(tmp_path / 'probe') as w:
        assert w.add_topics_from(r, pass_through=True)  # the sample bag does allow the chunk copy
    original = BagWriter.add_topics_from
    monkeypatch.setattr(
        BagWriter,
        'add_topics_from',
        lambda self, reader, **kw: original(self, reader, **{**kw, 'pass_through': False}),
    )
    report = bag_process.process_bag(
        SAMPLE, tmp_path / 'one_by_one', attitude=True, progress=False
    )
    assert report.copied_messages == 8 * N_EPOCHS
    assert _messages(tmp_path / 'one_by_one') == _messages(processed)


def test_a_failure_in_the_attitude_thread_is_reported_and_leaves_no_bag(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ipss_ros.core.attitude import batch as attitude_batch

    real = attitude_batch.iter_batch

    def failing(*args: Any, **kwargs: Any) -> Any:
        yield next(real(*args, **kwargs))  # a block written, then the filter fails
        raise RuntimeError('filter failed in block 2')

    monkeypatch.setattr(attitude_batch, 'iter_batch', failing)
    with pytest.raises(RuntimeError, match='block 2'):
        bag_process.process_bag(SAMPLE, tmp_path / 'out', attitude=True, progress=False)
    assert not (tmp_path / 'out').exists()


def _with_attitude(path: Path, *, umbra_after_s: float | None = None) -> None:
    """
    Write the sample bag plus an ``/attitude`` topic.

    The truth attitude, as ``sun_mag_attitude`` publishes it.
    """
    from ipss_ros.bag.messages import encode_stamped_rows

    with BagReader(SAMPLE) as r, BagWriter(path) as w:
        w.add_topics_from(r)
        w.add_topic('/attitude', 'nav_msgs/msg/Odometry')
        rows = []
        for m in r.messages(None):
            w.write(m.topic, m.log_time_ns, m.data)
            if m.topic == '/truth/attitude':
                msg = r.deserialize(m)
                p = msg.pose.pose
                pose = [
                    p.position.x,
                    p.position.y,
                    p.position.z,
                    p.orientation.x,
                    p.orientation.y,
                    p.orientation.z,
                    p.orientation.w,
                ]
                rows.append((m.log_time_ns, _stamp(msg), pose + [0.0] * 78))
        stamps = np.array([s for _, s, _ in rows], dtype=np.int64)
        data = encode_stamped_rows(stamps, ('eci', 'qsat_body'), np.array([v for _, _, v in rows]))
        for (log_ns, _, _), d in zip(rows, data):
            w.write('/attitude', log_ns, d)


def _sun_errors_deg(path: Path) -> np.ndarray:
    out = _decode_all(path)
    truth = {
        _stamp(m): np.array([m.vector.x, m.vector.y, m.vector.z])
        for _, m in out['/truth/sun_vector']
    }
    errs = []
    for _, s in out['/ipss/sun_vector']:
        v = np.array([s.vector.x, s.vector.y, s.vector.z])
        t = truth[_stamp(s)]
        errs.append(math.degrees(math.atan2(np.linalg.norm(np.cross(v, t)), float(v @ t))))
    return np.array(errs)


def test_bag_process_uses_the_recorded_attitude_and_fixes_for_the_albedo(
    processed: Path, tmp_path: Path
) -> None:
    # a recording with the attitude (here the truth's) and gnss/odom: bag_process fits each frame
    # with the albedo predicted from the shipped TOMS map, as the live driver does; the truth's
    # albedo is the zonal model, so the map is not graded against itself
    aided_in = tmp_path / 'with_attitude'
    _with_attitude(aided_in)
    rep = bag_process.process_bag(aided_in, tmp_path / 'aided', progress=False)
    assert rep.albedo_aided >= 0.98 * N_EPOCHS and rep.aid_drops == {}
    aided, plain = _sun_errors_deg(tmp_path / 'aided'), _sun_errors_deg(processed)
    assert len(aided) >= 0.95 * N_EPOCHS
    # measured: 0.95 deg mean against 1.65 deg with the threshold alone
    assert np.mean(aided) < 0.75 * np.mean(plain), (np.mean(aided), np.mean(plain))
    assert np.mean(aided) < 1.2
    # the same recording with albedo_mode threshold: no aiding, the threshold result
    params = tmp_path / 'threshold.yaml'
    doc = yaml.safe_load((REPO / 'config' / 'qsat.yaml').read_text(encoding='utf-8'))
    doc['/**/ipss_driver']['ros__parameters']['albedo_mode'] = 'threshold'
    params.write_text(yaml.safe_dump(doc), encoding='utf-8')
    rep = bag_process.process_bag(
        aided_in, tmp_path / 'threshold', params_file=params, progress=False
    )
    assert rep.albedo_aided == 0
    np.testing.assert_array_equal(_sun_errors_deg(tmp_path / 'threshold'), plain)


def test_batch_albedo_modes_cull_and_umbra(tmp_path: Path) -> None:
    # the driver's batch path with a given aiding: cull mode masks the cells that see the sunlit
    # Earth (the threshold fit where that leaves too few cells), and a frame in the umbra by the
    # orbit geometry is an eclipse whatever its currents
    from ipss_ros.core.sun.albedo_aid import AidSequence
    from ipss_ros.core.sun.estimator import REASONS
    from ipss_ros.params.driver import build_config

    values = node_values(DEFAULT_PARAMS, 'ipss_driver')
    tr = make_truth_frames(40)
    n = tr.voltage_v.shape[0]
    stamps = np.arange(1, n + 1, dtype=np.int64)
    frames = bag_process.RawFrames(stamps, stamps, tr.voltage_v, tr.temp_c, {})
    usable = np.ones((n, 16), dtype=bool)
    usable[:20, :14] = False  # 2 cells left in the first 20 frames: the threshold fit answers
    usable[20:, 0] = False
    fraction = np.ones(n)
    fraction[5] = fraction[25] = 0.0
    aid = AidSequence(np.ones(n, dtype=bool), np.zeros((n, 16)), usable, fraction, {})
    plain, plain_pub = bag_process.estimate_frames(build_config(values), frames)
    cull = build_config({**values, 'albedo_mode': 'cull'})
    res, pub = bag_process.estimate_frames(cull, frames, aid)
    assert REASONS[res.reason[5]] == REASONS[res.reason[25]] == 'eclipse'
    assert not pub[5] and not pub[25]
    assert np.isnan(res.sun_b[[5, 25]]).all()
    keep = np.setdiff1d(np.arange(n), [5, 25])
    assert pub[keep].all() and plain_pub.all()
    for i in keep[keep < 20]:  # the threshold fallback: the plain fit, bit for bit
        np.testing.assert_array_equal(res.sun_b[i], plain.sun_b[i])
    assert all(res.cells_used[i] <= plain.cells_used[i] for i in keep[keep >= 20])
    assert any(not np.array_equal(res.sun_b[i], plain.sun_b[i]) for i in keep[keep >= 20])


def make_truth_frames(n: int) -> Any:
    """``n`` noisy frames of random sun directions (the test truth of the driver tests)."""
    import truth

    p = truth.driver_parameters()
    return truth.make_truth(truth.cell_params(p), n=n, seed=123, noise_v=0.005)


def test_bag_process_albedo_aiding_is_the_live_drivers(tmp_path: Path) -> None:
    # the recorded attitude, fixes and frames through the live node's callbacks (no DDS), in
    # log-time order, against bag_process: the same frames aided, the same vectors (to the
    # ephemeris evaluated once for all predictions in the batch, 1e-6 measured)
    from nav_msgs.msg import Odometry
    import rclpy

    src = tmp_path / 'with_attitude'
    _with_attitude(src)
    rep = bag_process.process_bag(src, tmp_path / 'out', progress=False)
    batch = {
        _stamp(m): np.array([m.vector.x, m.vector.y, m.vector.z])
        for _, m in _decode_all(tmp_path / 'out')['/ipss/sun_vector']
    }
    rclpy.init(args=['--ros-args', '--params-file', str(DEFAULT_PARAMS)])
    try:
        from ipss_ros.nodes.ipss_driver import IpssDriver

        node = IpssDriver()
        live: dict[int, np.ndarray] = {}
        node._sun_pub.publish = lambda m: live.__setitem__(
            _stamp(m), np.array([m.vector.x, m.vector.y, m.vector.z])
        )
        node._quality_pub.publish = lambda m: None
        with BagReader(src) as r:
            # a message and a frame logged together: the message first (as bag_process)
            msgs = sorted(
                (
                    (m.log_time_ns, m.topic == '/ipss/raw', i, m.topic, r.deserialize(m))
                    for i, m in enumerate(r.messages({'/ipss/raw', '/gnss/odom', '/attitude'}))
                ),
                key=lambda x: x[:3],
            )
        for _, _, _, topic, msg in msgs:
            if topic == '/ipss/raw':
                node._process(
                    msg.header.stamp.sec,
                    msg.header.stamp.nanosec,
                    [float(x) for x in msg.cell_voltage],
                    [float(x) for x in msg.cell_temperature],
                )
                continue
            o = Odometry()
            o.header.stamp.sec, o.header.stamp.nanosec = (
                msg.header.stamp.sec,
                msg.header.stamp.nanosec,
            )
            o.header.frame_id, o.child_frame_id = msg.header.frame_id, msg.child_frame_id
            p, q, v = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear
            o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z = p.x, p.y, p.z
            o.pose.pose.orientation.x, o.pose.pose.orientation.y = q.x, q.y
            o.pose.pose.orientation.z, o.pose.pose.orientation.w = q.z, q.w
            o.twist.twist.linear.x, o.twist.twist.linear.y, o.twist.twist.linear.z = v.x, v.y, v.z
            (node._on_gnss if topic == '/gnss/odom' else node._on_attitude)(o)
        modelled = node._mode_counts['modelled']
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert set(live) == set(batch) and len(live) == rep.sun_vectors
    assert modelled == len(live) and rep.albedo_aided == N_EPOCHS
    assert max(float(np.max(np.abs(live[s] - batch[s]))) for s in live) < 1e-5
