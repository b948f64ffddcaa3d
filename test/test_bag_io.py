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
Tests of :mod:`ipss_ros.bag` (and the CSV import and recovery commands built on it).

Every bag written by the adapter is read back with an INDEPENDENT reader, the ``mcap``
library plus the ``mcap_ros2`` decoder (CRC validation on), and the decoded field values are
compared with what was written; raw bytes are never compared, because rclpy leaves CDR
padding bytes uninitialised. Bags written by other writers (rosbags' own Writer with mcap
and sqlite3 storage, the ``mcap_ros2`` writer for a bare ``.mcap``) are read by the adapter
and compared the same way.

Damaged input: truncations at many byte offsets (recovery must return exactly the messages
of the chunks that are complete before the cut, checked against the chunk index of the
intact file), missing metadata.yaml or storage file, empty bags, unknown types, and a seeded
corruption sweep (flipped, overwritten, cut bytes) in which every outcome must be a clean read
or a :class:`BagError` naming the file, each within a few seconds.
"""

from __future__ import annotations

from collections.abc import Sequence
import dataclasses
import math
from pathlib import Path
import random
import shutil
import time
from typing import Any

from ipss_ros import bag as bag_layer
from ipss_ros.bag import (
    BagCorrupt,
    BagError,
    BagNotFound,
    BagReader,
    BagWriter,
    definition_from_share,
    EmptyBag,
    OfferedQos,
    recover,
    TypeRegistry,
    UnknownMessageType,
)
from ipss_ros.tools import bag_recover, csv_import
from mcap.reader import make_reader
from mcap.records import Channel as McapChannel
from mcap.records import Chunk as McapChunk
from mcap.records import Schema as McapSchema
from mcap.stream_reader import breakup_chunk, StreamReader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as McapRos2Writer
import numpy as np
import pytest
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
import yaml

T0_NS = 1_616_641_485_000_000_000  # 2021-03-25T03:04:45Z, start of the Fig. 18 pass
BATTERY = 'sensor_msgs/msg/BatteryState'
VECTOR = 'geometry_msgs/msg/Vector3Stamped'
MAGNETIC = 'sensor_msgs/msg/MagneticField'
REG = TypeRegistry()


# --- helpers ---------------------------------------------------------------------------------


def _cls(name: str) -> Any:
    return REG.message_class(name)


def header(stamp_ns: int, frame_id: str) -> Any:
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return _cls('std_msgs/msg/Header')(
        stamp=_cls('builtin_interfaces/msg/Time')(sec=sec, nanosec=nanosec), frame_id=frame_id
    )


def battery(rng: np.random.Generator, stamp_ns: int) -> Any:
    nan = math.nan
    return _cls(BATTERY)(
        header=header(stamp_ns, 'qsat_body'),
        voltage=nan,
        temperature=nan,
        current=nan,
        charge=nan,
        capacity=nan,
        design_capacity=nan,
        percentage=nan,
        power_supply_status=0,
        power_supply_health=0,
        power_supply_technology=0,
        present=True,
        cell_voltage=rng.uniform(0.0, 0.45, 16).astype(np.float32),
        cell_temperature=rng.uniform(-25.0, 60.0, 16).astype(np.float32),
        location='',
        serial_number='',
    )


def vector(rng: np.random.Generator, stamp_ns: int, frame_id: str = 'qsat_body') -> Any:
    x, y, z = rng.normal(size=3)
    return _cls(VECTOR)(
        header=header(stamp_ns, frame_id),
        vector=_cls('geometry_msgs/msg/Vector3')(x=float(x), y=float(y), z=float(z)),
    )


def magnetic(rng: np.random.Generator, stamp_ns: int) -> Any:
    b = rng.normal(scale=3e-5, size=3)
    return _cls(MAGNETIC)(
        header=header(stamp_ns, 'qsat_body'),
        magnetic_field=_cls('geometry_msgs/msg/Vector3')(x=b[0], y=b[1], z=b[2]),
        magnetic_field_covariance=np.diag([6.25e-14] * 3).reshape(9),
    )


def assert_same(expected: Any, decoded: Any, where: str = 'msg') -> None:
    """
    Assert field-by-field equality of a rosbags message and a decoded object.

    The object has the same attribute names (mcap_ros2, rosbags). Arrays and floats compare
    exactly, NaN == NaN: both sides hold the same IEEE value (float32 fields widened to float64
    exactly).
    """
    if dataclasses.is_dataclass(expected):
        for f in dataclasses.fields(expected):
            if (
                f.name.startswith('__') or f.name.isupper()
            ):  # type name, constants (ROS: upper case)
                continue
            assert_same(getattr(expected, f.name), getattr(decoded, f.name), f'{where}.{f.name}')
    elif isinstance(expected, (np.ndarray, list, tuple)):
        a, b = np.asarray(expected, dtype=float), np.asarray(decoded, dtype=float)
        assert a.shape == b.shape, where
        assert np.array_equal(a, b, equal_nan=True), f'{where}: {a} != {b}'
    elif isinstance(expected, float):
        assert (
            math.isnan(expected) and math.isnan(decoded)
        ) or expected == decoded, f'{where}: {expected} != {decoded}'
    else:
        assert expected == decoded, f'{where}: {expected!r} != {decoded!r}'


def mcap_file(bag: Path) -> Path:
    return bag / f'{bag.name}.mcap'


def independent_read(path: Path) -> list[tuple[str, str, int, Any]]:
    """(topic, schema name, log time, decoded) through mcap + mcap_ros2, CRCs validated."""
    with open(path, 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        return [
            (ch.topic, sc.name, m.log_time, dec)
            for sc, ch, m, dec in reader.iter_decoded_messages(log_time_order=True)
        ]


def write_sample_bag(
    path: Path,
    n: int = 60,
    *,
    compression: str = 'none',
    chunk_size_bytes: int = 4096,
    seed: int = 7,
) -> list[tuple[str, int, Any]]:
    """
    Return a bag with /ipss/raw, /magnetometer and /truth/sun_vector at 1 Hz.

    Returns what was written.
    """
    rng = np.random.default_rng(seed)
    written = []
    with BagWriter(path, compression=compression, chunk_size_bytes=chunk_size_bytes) as w:
        w.add_topic(
            '/ipss/raw',
            BATTERY,
            offered_qos=[OfferedQos(history='unknown', depth=0, reliability='best_effort')],
        )
        w.add_topic(
            '/magnetometer', MAGNETIC, offered_qos=[OfferedQos(durability='transient_local')]
        )
        w.add_topic('/truth/sun_vector', VECTOR)
        for i in range(n):
            t = T0_NS + i * 1_000_000_000
            for topic, msg, dt in (
                ('/ipss/raw', battery(rng, t), 1000),
                ('/magnetometer', magnetic(rng, t), 2000),
                ('/truth/sun_vector', vector(rng, t), 3000),
            ):
                w.write_message(topic, t + dt, msg)
                written.append((topic, t + dt, msg))
    return written


# --- writing and reading ---------------------------------------------------------------------


@pytest.mark.parametrize('compression', ['none', 'zstd', 'lz4'])
def test_roundtrip_with_independent_reader(tmp_path: Path, compression: str) -> None:
    bag = tmp_path / 'bag'
    written = write_sample_bag(bag, compression=compression)
    got = independent_read(mcap_file(bag))
    assert [(t, lt) for t, _, lt, _ in got] == [(t, lt) for t, lt, _ in written]
    for (topic, _, msg), (_, schema, _, decoded) in zip(written, got, strict=True):
        assert (
            schema
            == {'/ipss/raw': BATTERY, '/magnetometer': MAGNETIC, '/truth/sun_vector': VECTOR}[
                topic
            ]
        )
        assert_same(msg, decoded, topic)

    with open(mcap_file(bag), 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        assert {c.topic for c in summary.channels.values()} == {
            '/ipss/raw',
            '/magnetometer',
            '/truth/sun_vector',
        }
        assert len(summary.chunk_indexes) > 3, 'small chunks expected (chunk_size_bytes=4096)'
        assert {ci.compression for ci in summary.chunk_indexes} == {
            '' if compression == 'none' else compression
        }
        qos = {
            c.topic: yaml.safe_load(c.metadata['offered_qos_profiles'])
            for c in summary.channels.values()
        }
    assert (
        qos['/ipss/raw'][0]['reliability'] == 'best_effort'
        and qos['/ipss/raw'][0]['history'] == 'unknown'
    )
    assert qos['/magnetometer'][0]['durability'] == 'transient_local'
    # infinite durations as rmw writes RMW_DURATION_INFINITE
    assert qos['/magnetometer'][0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}

    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['relative_file_paths'] == ['bag.mcap']
    assert meta['message_count'] == len(written)
    assert {
        t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']
    } == {'/ipss/raw': 60, '/magnetometer': 60, '/truth/sun_vector': 60}
    assert all(
        t['topic_metadata']['type_description_hash'].startswith('RIHS01_')
        for t in meta['topics_with_message_count']
    )

    with BagReader(bag) as r:
        assert r.message_count == len(written)
        assert r.start_ns == written[0][1] and r.end_ns == written[-1][1]
        assert r.topics['/ipss/raw'].offered_qos == (
            OfferedQos(history='unknown', depth=0, reliability='best_effort'),
        )
        msgs = list(r.messages())
        assert [(m.topic, m.log_time_ns) for m in msgs] == [(t, lt) for t, lt, _ in written]
        for (_, _, msg), m in zip(written, msgs, strict=True):
            assert_same(msg, r.deserialize(m))
        raw_only = list(r.messages(['/ipss/raw'], start_ns=written[30][1]))
        assert [m.log_time_ns for m in raw_only] == [
            lt for t, lt, _ in written[30:] if t == '/ipss/raw'
        ]
        assert list(r.messages(['/not/there'])) == []


def test_rclpy_serialized_bytes_roundtrip(tmp_path: Path) -> None:
    # what the recorder does: raw bytes from rclpy (uninitialised padding) go in untouched
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.serialization import serialize_message

    sent = []
    with BagWriter(tmp_path / 'b') as w:
        w.add_topic('/v', VECTOR)
        for i in range(20):
            m = Vector3Stamped()
            m.header.frame_id = 'imu_link'
            m.header.stamp.sec, m.header.stamp.nanosec = 1_700_000_000 + i, 123 * i
            m.vector.x, m.vector.y, m.vector.z = float(i), -0.5 * i, 1e-3
            w.write('/v', T0_NS + i, serialize_message(m))
            sent.append(m)
    got = independent_read(mcap_file(tmp_path / 'b'))
    assert len(got) == len(sent)
    for m, (_, _, _, d) in zip(sent, got, strict=True):
        assert (d.header.stamp.sec, d.header.stamp.nanosec, d.header.frame_id) == (
            m.header.stamp.sec,
            m.header.stamp.nanosec,
            m.header.frame_id,
        )
        assert (d.vector.x, d.vector.y, d.vector.z) == (m.vector.x, m.vector.y, m.vector.z)


def test_reads_bag_written_by_rosbags_writer(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    ts = bag_layer.jazzy_typestore()
    msgs = [battery(rng, T0_NS + i) for i in range(15)]
    with RosbagsWriter(tmp_path / 'rb', version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection('/ipss/raw', BATTERY, typestore=ts)
        for i, m in enumerate(msgs):
            w.write(c, T0_NS + 10 * i, ts.serialize_cdr(m, BATTERY))
    with BagReader(tmp_path / 'rb') as r:
        got = list(r.messages())
        assert [m.log_time_ns for m in got] == [T0_NS + 10 * i for i in range(15)]
        for m, g in zip(msgs, got, strict=True):
            assert_same(m, r.deserialize(g))


@pytest.mark.parametrize('via', ['rosbags_writer', 'bag_writer'])
def test_sqlite3_storage(tmp_path: Path, via: str) -> None:
    rng = np.random.default_rng(4)
    msgs = [vector(rng, T0_NS + i) for i in range(12)]
    bag = tmp_path / 'sq'
    if via == 'rosbags_writer':
        ts = bag_layer.jazzy_typestore()
        with RosbagsWriter(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
            c = w.add_connection('/v', VECTOR, typestore=ts)
            for i, m in enumerate(msgs):
                w.write(c, T0_NS + i, ts.serialize_cdr(m, VECTOR))
        with BagReader(bag) as r:
            assert r.topics['/v'].msgtype == VECTOR
            for m, g in zip(msgs, r.messages(), strict=True):
                assert_same(m, r.deserialize(g))
        with BagReader(bag / 'sq.db3') as r:  # the bare database file
            assert r.message_count == len(msgs)
    else:
        with BagWriter(bag, storage='sqlite3') as w:
            w.add_topic('/v', VECTOR)
            for i, m in enumerate(msgs):
                w.write_message('/v', T0_NS + i, m)
        assert (bag / 'sq.db3').is_file()
        ts = bag_layer.jazzy_typestore()
        with RosbagsReader(bag) as r:  # rosbags' reader, not the adapter
            got = [ts.deserialize_cdr(raw, conn.msgtype) for conn, _, raw in r.messages()]
        for m, g in zip(msgs, got, strict=True):
            assert_same(m, g)


def test_bare_mcap_files(tmp_path: Path) -> None:
    # (1) the .mcap of one of our bags, without its directory
    written = write_sample_bag(tmp_path / 'bag', n=10)
    bare = tmp_path / 'alone.mcap'
    shutil.copy(mcap_file(tmp_path / 'bag'), bare)
    with BagReader(bare) as r:
        assert r.message_count == len(written)
        for (_, lt, msg), m in zip(written, r.messages(), strict=True):
            assert m.log_time_ns == lt
            assert_same(msg, r.deserialize(m))
    # (2) a file from an independent writer (mcap_ros2), messages given as dicts
    other = tmp_path / 'other.mcap'
    msgdef, _ = bag_layer.jazzy_typestore().generate_msgdef(VECTOR, ros_version=2)
    with open(other, 'wb') as f:
        w = McapRos2Writer(f)
        schema = w.register_msgdef(VECTOR, msgdef)
        for i in range(5):
            w.write_message(
                '/sun',
                schema,
                {
                    'header': {'stamp': {'sec': 100 + i, 'nanosec': 7}, 'frame_id': 'b'},
                    'vector': {'x': 1.0 * i, 'y': 2.0, 'z': -3.0},
                },
                log_time=T0_NS + i,
            )
        w.finish()
    with BagReader(other) as r:
        assert r.topics['/sun'].msgtype == VECTOR and r.topics['/sun'].msgdef_encoding == 'ros2msg'
        got = [r.deserialize(m) for m in r.messages()]
    assert [(g.header.stamp.sec, g.header.stamp.nanosec, g.vector.x) for g in got] == [
        (100 + i, 7, 1.0 * i) for i in range(5)
    ]


def _records_by_id(path: Path) -> dict[tuple[str, int], list[Any]]:
    """Every Schema and Channel record of an MCAP file (chunk contents included), by (kind, id)."""
    found: dict[tuple[str, int], list[Any]] = {}
    with open(path, 'rb') as f:
        for rec in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
            for r in (
                breakup_chunk(rec, validate_crc=True) if isinstance(rec, McapChunk) else [rec]
            ):
                if isinstance(r, (McapSchema, McapChannel)):
                    found.setdefault((type(r).__name__, r.id), []).append(r)
    return found


@pytest.mark.parametrize('source', ['our_bag', 'mcap_ros2_file'])
def test_pass_through_copies_the_chunks_unchanged(tmp_path: Path, source: str) -> None:
    # the input: one of our bags (zstd chunks, schema/channel records in the first chunk), or a
    # bare .mcap from an independent writer (mcap_ros2)
    if source == 'our_bag':
        write_sample_bag(tmp_path / 'in', n=40, compression='zstd')
        src = tmp_path / 'in'
        src_file = mcap_file(src)
    else:
        src = src_file = tmp_path / 'in.mcap'
        msgdef, _ = bag_layer.jazzy_typestore().generate_msgdef(VECTOR, ros_version=2)
        with open(src, 'wb') as f:
            mw = McapRos2Writer(f, chunk_size=2048)
            schema = mw.register_msgdef(VECTOR, msgdef)
            for i in range(200):
                mw.write_message(
                    '/sun',
                    schema,
                    {
                        'header': {'stamp': {'sec': 100 + i, 'nanosec': 7}, 'frame_id': 'b'},
                        'vector': {'x': 1.0 * i, 'y': 2.0, 'z': -3.0},
                    },
                    log_time=T0_NS + i * 10**9,
                )
            mw.finish()
    expected = independent_read(src_file)
    rng = np.random.default_rng(3)
    extra = [
        (T0_NS + i * 10**9 + 500, vector(rng, T0_NS + i * 10**9)) for i in range(0, 40, 3)
    ]  # interleaved in time
    out = tmp_path / 'out'
    with BagReader(src) as r, BagWriter(out, compression='lz4', chunk_size_bytes=1024) as w:
        assert w.add_topics_from(r, pass_through=True)
        w.add_topic('/extra', VECTOR)
        for lt, msg in extra:
            w.write_message('/extra', lt, msg)
        copied = sum(n for t, n in w.topic_counts.items() if t != '/extra')
    assert copied == len(expected)

    # the same messages, decoded by mcap + mcap_ros2 (CRCs checked), in log-time order
    got = independent_read(mcap_file(out))
    want = sorted(
        [(t, lt, d) for t, _, lt, d in expected] + [('/extra', lt, m) for lt, m in extra],
        key=lambda x: (x[1], x[0]),
    )
    assert sorted([(t, lt) for t, _, lt, _ in got]) == sorted([(t, lt) for t, lt, _ in want])
    assert [lt for _, _, lt, _ in got] == sorted(lt for _, lt, _ in want)
    by_key = {(t, lt): d for t, _, lt, d in got}
    for t, lt, d in want:
        (
            assert_same(d, by_key[(t, lt)], t)
            if t == '/extra'
            else assert_same_decoded(d, by_key[(t, lt)], t)
        )
    # the input's chunks are in the output byte for byte (compressed, as they were)
    data_in, data_out = src_file.read_bytes(), mcap_file(out).read_bytes()
    with open(src_file, 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 3 and all(
        data_in[c.chunk_start_offset: c.chunk_start_offset + c.chunk_length] in data_out
        for c in chunks
    )
    # MCAP: records that share an id are identical (the copied chunks carry the input's)
    records = _records_by_id(mcap_file(out))
    assert all(all(r == rs[0] for r in rs) for rs in records.values()), records
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    counts = {
        t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']
    }
    assert counts == {
        **{t: sum(1 for x in expected if x[0] == t) for t, *_ in expected},
        '/extra': len(extra),
    }
    assert (
        meta['message_count'] == len(want)
        and meta['starting_time']['nanoseconds_since_epoch'] == want[0][1]
    )
    with BagReader(out) as r:  # rosbags, through the index: every message, in log-time order
        assert [(m.topic, m.log_time_ns) for m in r.messages()] == [(t, lt) for t, _, lt, _ in got]


def assert_same_decoded(expected: Any, decoded: Any, where: str) -> None:
    """Two mcap_ros2-decoded messages with the same fields and values."""
    names = [n for n in dir(expected) if not n.startswith('_')]
    for n in names:
        a, b = getattr(expected, n), getattr(decoded, n)
        if hasattr(a, '__slots__') and not isinstance(a, (str, bytes)):
            assert_same_decoded(a, b, f'{where}.{n}')
        elif isinstance(a, float) and math.isnan(a):
            assert math.isnan(b), f'{where}.{n}'
        else:
            assert np.array_equal(np.asarray(a), np.asarray(b)), f'{where}.{n}: {a!r} != {b!r}'


def test_pass_through_declines_when_it_cannot_copy_unchanged(tmp_path: Path) -> None:
    write_sample_bag(tmp_path / 'in', n=10, compression='zstd')
    # a topic left out: its messages are in every chunk, so no chunk is copied (the caller writes
    # one by one)
    with BagReader(tmp_path / 'in') as r, BagWriter(tmp_path / 'a') as w:
        assert not w.add_topics_from(r, exclude=['/magnetometer'], pass_through=True)
        assert (
            w.message_count == 0 and w.has_topic('/ipss/raw') and not w.has_topic('/magnetometer')
        )
    # this bag already holds a message
    with BagReader(tmp_path / 'in') as r, BagWriter(tmp_path / 'b') as w:
        w.add_topic('/first', VECTOR)
        w.write_message('/first', T0_NS, vector(np.random.default_rng(1), T0_NS))
        assert not w.add_topics_from(r, pass_through=True)
        assert w.message_count == 1
    # sqlite3 on either side
    with BagWriter(tmp_path / 'sq', storage='sqlite3') as w:
        w.add_topic('/v', VECTOR)
        w.write_message('/v', T0_NS, vector(np.random.default_rng(2), T0_NS))
    with BagReader(tmp_path / 'sq') as r, BagWriter(tmp_path / 'c') as w:
        assert (
            not w.add_topics_from(r, pass_through=True)
            and w.has_topic('/v')
            and w.message_count == 0
        )
    with BagReader(tmp_path / 'in') as r, BagWriter(tmp_path / 'd', storage='sqlite3') as w:
        assert not w.add_topics_from(r, pass_through=True) and w.message_count == 0


def test_custom_type_from_definition_text(tmp_path: Path) -> None:
    text = 'std_msgs/Header header\nfloat64[3] sun_b\nuint8 cells_used\nstring note\n'
    with BagWriter(tmp_path / 'c') as w:
        with pytest.raises(UnknownMessageType, match='my_pkg/msg/SunFix.*definition') as err:
            w.add_topic('/fix', 'my_pkg/msg/SunFix')
        assert str(tmp_path / 'c') in str(err.value)
        w.add_topic('/fix', 'my_pkg/msg/SunFix', msgdef=text)
        cls = w.registry.message_class('my_pkg/msg/SunFix')
        w.write_message(
            '/fix',
            T0_NS,
            cls(
                header=header(T0_NS, 'qsat_body'),
                sun_b=np.array([0.6, 0.0, 0.8]),
                cells_used=5,
                note='ok',
            ),
        )
    # the independent decoder builds the type from the definition stored in the bag
    ((_, schema, _, d),) = independent_read(mcap_file(tmp_path / 'c'))
    assert schema == 'my_pkg/msg/SunFix'
    assert (list(d.sun_b), d.cells_used, d.note, d.header.frame_id) == (
        [0.6, 0.0, 0.8],
        5,
        'ok',
        'qsat_body',
    )
    with BagReader(tmp_path / 'c') as r:  # a fresh registry learns the type from the bag too
        assert r.deserialize(next(r.messages())).cells_used == 5


def test_type_registry_definitions(tmp_path: Path) -> None:
    reg = TypeRegistry()
    for bad, why in (
        ('', 'empty'),
        ('garbage ###', 'does not parse'),
        ('int32 x\nnope/Missing y', 'incomplete'),
    ):
        with pytest.raises(ValueError, match=why):
            reg.add_definition('a/msg/B', bad)
        assert not reg.knows('a/msg/B')  # a failed definition leaves nothing behind
    # a definition that differs from the Jazzy one (another distribution) gets its own store
    reg.add_definition(BATTERY, 'float64 voltage\n')
    m = reg.message_class(BATTERY)(voltage=3.5)
    assert reg.deserialize(reg.serialize(m, BATTERY), BATTERY).voltage == 3.5
    assert 'cell_voltage' in [
        f.name for f in dataclasses.fields(TypeRegistry().message_class(BATTERY))
    ]

    share = tmp_path / 'share'
    (share / 'my_pkg' / 'msg').mkdir(parents=True)
    (share / 'my_pkg' / 'msg' / 'Outer.msg').write_text(
        '# comment\nHeader header\nInner[] inner\nfloat64 K=1.5\n'
        'geometry_msgs/Vector3 v\nstring<=5 s\n'
    )
    (share / 'my_pkg' / 'msg' / 'Inner.msg').write_text('int32 c  # counts\n')
    text = definition_from_share('my_pkg/msg/Outer', [share], reg)
    assert (
        text is not None and 'MSG: my_pkg/msg/Inner' in text and 'MSG: geometry_msgs' not in text
    )
    reg.add_definition('my_pkg/msg/Outer', text)
    assert reg.knows('my_pkg/msg/Inner')
    assert definition_from_share('my_pkg/msg/Absent', [share], reg) is None


def test_offered_qos_conversion() -> None:
    from rosbags.interfaces import QosTime

    q = OfferedQos(
        history='keep_all',
        depth=5,
        reliability='best_effort',
        durability='transient_local',
        deadline_ns=1_500_000_000,
        lifespan_ns=0,
        liveliness='manual_by_topic',
        liveliness_lease_duration_ns=bag_layer.INFINITE_NS,
        avoid_ros_namespace_conventions=True,
    )
    assert OfferedQos.from_rosbags(q.to_rosbags()) == q
    assert q.to_rosbags().deadline == QosTime(1, 500_000_000)
    legacy = q.to_rosbags()._replace(
        lifespan=QosTime(0x7FFFFFFF, 0xFFFFFFFF)
    )  # pre-Galactic "infinite"
    assert OfferedQos.from_rosbags(legacy).lifespan_ns == bag_layer.INFINITE_NS
    with pytest.raises(ValueError, match='reliability'):
        OfferedQos(reliability='sometimes')


# --- damaged and unusual input ---------------------------------------------------------------


def test_missing_and_not_a_bag(tmp_path: Path) -> None:
    with pytest.raises(BagNotFound, match='no such file') as err:
        BagReader(tmp_path / 'nothing')
    assert str(tmp_path / 'nothing') in str(err.value)
    (tmp_path / 'dir').mkdir()
    with pytest.raises(BagNotFound, match='no metadata.yaml and no .mcap'):
        BagReader(tmp_path / 'dir')
    (tmp_path / 'notes.txt').write_text('hello')
    with pytest.raises(BagNotFound, match='not a bag'):
        BagReader(tmp_path / 'notes.txt')
    (tmp_path / 'fake.mcap').write_bytes(b'PK\x03\x04' + bytes(200))
    with pytest.raises(BagCorrupt, match='not an MCAP file') as err:
        BagReader(tmp_path / 'fake.mcap')
    assert 'fake.mcap' in str(err.value)


def test_missing_metadata_and_missing_storage_file(tmp_path: Path) -> None:
    write_sample_bag(tmp_path / 'a', n=5)
    (tmp_path / 'a' / 'metadata.yaml').unlink()
    with pytest.raises(BagCorrupt, match='metadata.yaml is missing.*bag_recover') as err:
        BagReader(tmp_path / 'a')
    assert str(tmp_path / 'a') in str(err.value)
    write_sample_bag(tmp_path / 'b', n=5)
    mcap_file(tmp_path / 'b').unlink()
    with pytest.raises(BagCorrupt, match='missing') as err:
        BagReader(tmp_path / 'b')
    assert str(tmp_path / 'b') in str(err.value)
    write_sample_bag(tmp_path / 'c', n=5)
    (tmp_path / 'c' / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed')
    with pytest.raises(BagCorrupt, match='YAML'):
        BagReader(tmp_path / 'c')


def test_empty_bags(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'e') as w:
        w.add_topic('/ipss/raw', BATTERY)
    with pytest.raises(EmptyBag, match='no message') as err:
        BagReader(tmp_path / 'e')
    assert str(tmp_path / 'e') in str(err.value)
    with BagReader(tmp_path / 'e', allow_empty=True) as r:
        assert r.message_count == 0 and list(r.messages()) == [] and set(r.topics) == {'/ipss/raw'}
    (tmp_path / 'zero.mcap').touch()
    with pytest.raises(EmptyBag, match='0 bytes'):
        BagReader(tmp_path / 'zero.mcap')


def test_unknown_type_without_definition(tmp_path: Path) -> None:
    ts = bag_layer.jazzy_typestore()
    with RosbagsWriter(tmp_path / 'u', version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection('/odd', 'my_pkg/msg/Odd', msgdef='', rihs01='RIHS01_' + '0' * 64)
        w.write(c, T0_NS, bytes(ts.serialize_cdr(vector(np.random.default_rng(0), T0_NS), VECTOR)))
    with BagReader(tmp_path / 'u') as r:
        (m,) = list(r.messages())  # raw bytes are readable
        assert m.msgtype == 'my_pkg/msg/Odd'
        with pytest.raises(UnknownMessageType, match='/odd.*my_pkg/msg/Odd.*no definition') as err:
            r.check_types()
        assert str(tmp_path / 'u') in str(err.value)
        with pytest.raises(UnknownMessageType):
            r.deserialize(m)


def _chunk_ends_and_times(path: Path) -> list[tuple[int, int]]:
    """(end offset, last log time) of every chunk, from the intact file's chunk index."""
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    return sorted(
        (ci.chunk_start_offset + ci.chunk_length, ci.message_end_time)
        for ci in summary.chunk_indexes
    )


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_truncated_mcap_recovers_every_complete_chunk(tmp_path: Path, compression: str) -> None:
    written = write_sample_bag(
        tmp_path / 'bag', n=80, compression=compression, chunk_size_bytes=3000
    )
    data = mcap_file(tmp_path / 'bag').read_bytes()
    chunks = _chunk_ends_and_times(mcap_file(tmp_path / 'bag'))
    assert len(chunks) >= 8
    rng = random.Random(11)
    cuts = sorted(
        {
            chunks[2][0],
            chunks[2][0] + 1,
            chunks[5][0] - 1,
            len(data) - 40,
            len(data) - 1,
            *rng.sample(range(chunks[0][0] + 1, len(data)), 6),
        }
    )
    for cut in cuts:
        src = tmp_path / f'cut{cut}.mcap'
        src.write_bytes(data[:cut])
        with pytest.raises(BagCorrupt, match='truncated.*bag_recover') as err:
            BagReader(src)
        assert src.name in str(err.value)
        # expected: the messages of the chunks that end at or before the cut (all chunks
        # when only summary/footer bytes are missing)
        last_time = max((t for end, t in chunks if end <= cut), default=-1)
        expected = [(topic, lt, msg) for topic, lt, msg in written if lt <= last_time]
        report = recover(src, tmp_path / f'rec{cut}')
        assert report.messages == len(expected), (cut, report.summary())
        assert report.chunks == sum(1 for end, _ in chunks if end <= cut)
        if cut == chunks[2][0]:  # a cut on a record boundary leaves no torn record
            assert (
                report.bytes_dropped == 0 and 'after the last complete record' in report.summary()
            )
        elif cut in (chunks[2][0] + 1, len(data) - 1):
            assert report.bytes_dropped > 0 and 'truncated record' in report.summary()
        rec = tmp_path / f'rec{cut}'
        got = independent_read(mcap_file(rec))
        assert [(t, lt) for t, _, lt, _ in got] == [(t, lt) for t, lt, _ in expected]
        for (_, _, msg), (_, _, _, d) in zip(expected, got, strict=True):
            assert_same(msg, d)
        with BagReader(rec) as r:
            assert r.message_count == len(expected)
            assert (
                r.topics['/ipss/raw'].offered_qos[0].reliability == 'best_effort'
            )  # QoS carried over
            for (_, _, msg), m in zip(expected, r.messages(), strict=True):
                assert_same(msg, r.deserialize(m))


def test_recover_bag_directory_and_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # what a killed recorder leaves: no metadata.yaml, an .mcap without summary
    written = write_sample_bag(tmp_path / 'killed', n=30, chunk_size_bytes=2048)
    (tmp_path / 'killed' / 'metadata.yaml').unlink()
    f = mcap_file(tmp_path / 'killed')
    data = f.read_bytes()
    chunks = _chunk_ends_and_times(f)
    f.write_bytes(data[: chunks[-2][0] + 100])  # mid-way through the last chunk
    assert (
        bag_recover.main([str(tmp_path / 'killed'), str(tmp_path / 'out'), '--compression', 'lz4'])
        == 0
    )
    out = capsys.readouterr().out
    expected = [w for w in written if w[1] <= chunks[-2][1]]
    assert f'recovered {len(expected)} messages on 3 topics' in out and 'truncated record' in out
    with BagReader(tmp_path / 'out') as r:
        assert r.message_count == len(expected)
    # errors: exit 2, one line naming the file
    assert bag_recover.main([str(tmp_path / 'killed'), str(tmp_path / 'out')]) == 2
    assert 'exists already' in capsys.readouterr().err
    (tmp_path / 'junk.mcap').write_bytes(b'not mcap at all, not at all')
    assert bag_recover.main([str(tmp_path / 'junk.mcap'), str(tmp_path / 'o2')]) == 2
    err = capsys.readouterr().err
    assert 'junk.mcap' in err and 'not an MCAP file' in err
    (tmp_path / 'head.mcap').write_bytes(data[:60])  # header only
    assert bag_recover.main([str(tmp_path / 'head.mcap'), str(tmp_path / 'o3')]) == 2
    assert 'nothing to recover' in capsys.readouterr().err
    assert not (tmp_path / 'o3').exists()


def test_corrupted_chunk_is_detected(tmp_path: Path) -> None:
    write_sample_bag(tmp_path / 'bag', n=40, chunk_size_bytes=4096)
    f = mcap_file(tmp_path / 'bag')
    data = bytearray(f.read_bytes())
    end, _ = _chunk_ends_and_times(f)[1]
    data[end - 200] ^= 0xFF  # a payload byte of the second chunk; lengths stay intact
    f.write_bytes(bytes(data))
    with BagReader(tmp_path / 'bag') as r, pytest.raises(BagCorrupt, match='checksum') as err:
        for _ in r.messages():
            pass
    assert str(tmp_path / 'bag') in str(err.value)
    report = recover(
        tmp_path / 'bag', tmp_path / 'rec'
    )  # the damaged chunk is skipped, the rest kept
    assert report.chunks_skipped == 1 and 'CRC mismatch' in report.summary()


@pytest.mark.timeout(120)
def test_corruption_sweep_gives_bag_errors_only(tmp_path: Path) -> None:
    # Seeded random damage; every outcome is a clean read or a BagError naming the file,
    # and no single attempt takes long (a damaged length must not make a reader hang).
    rng = random.Random(5)
    bases = []
    for comp in ('none', 'zstd', 'lz4'):
        write_sample_bag(tmp_path / comp, n=12, compression=comp, chunk_size_bytes=1500)
        bases.append(mcap_file(tmp_path / comp).read_bytes())
    outcomes: dict[str, int] = {}
    for trial in range(96):
        data = bytearray(bases[trial % 3])
        kind = trial % 4
        if kind == 0:
            for _ in range(rng.randint(1, 4)):
                data[rng.randrange(len(data))] = rng.randrange(256)
        elif kind == 1:
            data = data[: rng.randrange(len(data))]
        else:
            p = rng.randrange(len(data) - 8)
            data[p: p + 8] = rng.randbytes(8) if kind == 2 else b'\xff' * 8
        src = tmp_path / f't{trial}.mcap'
        src.write_bytes(bytes(data))
        for action in ('read', 'recover'):
            t0 = time.monotonic()
            try:
                if action == 'read':
                    with BagReader(src) as r:
                        for m in r.messages():
                            r.deserialize(m)
                else:
                    recover(src, tmp_path / f'r{trial}')
                outcome = 'ok'
            except BagError as err:
                assert src.name in str(err), str(err)
                outcome = type(err).__name__
            assert time.monotonic() - t0 < 5.0, (trial, action)
            outcomes[f'{action}:{outcome}'] = outcomes.get(f'{action}:{outcome}', 0) + 1
    # the sweep really damaged things (guards against a vacuous pass)
    assert outcomes.get('read:BagCorrupt', 0) > 30, outcomes


# --- CSV import --------------------------------------------------------------------------------


def csv_header(mag: bool = True) -> str:
    cols = (
        ['utc']
        + [f'v{i}' for i in range(16)]
        + [f't{i}' for i in range(16)]
        + (['bx', 'by', 'bz'] if mag else [])
    )
    return ','.join(cols)


def csv_row(
    utc: str, v: Sequence[float], t: Sequence[float], b: Sequence[str] | None = None
) -> str:
    fields = (
        [utc]
        + [repr(float(x)) for x in v]
        + [repr(float(x)) for x in t]
        + (list(b) if b is not None else [])
    )
    return ','.join(fields)


def test_csv_import_good_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    v = rng.uniform(0, 0.45, (3, 16))
    t = rng.uniform(-20, 50, (3, 16))
    v[1, 5] = math.nan  # a missing reading stays NaN
    text = (
        '\n'.join(
            [
                '# Q-SAT ground station export',
                csv_header().upper().replace('UTC', 'utc'),
                csv_row('2021-03-25T03:04:45.123456789Z', v[0], t[0], ['1e-5', '-2.5e-5', '3e-6']),
                '',
                '# a comment between rows',
                csv_row('2021-03-25 03:04:46', v[1], t[1], ['', '', '']),  # no magnetometer sample
                csv_row(
                    '2021-03-25T04:04:47.5+01:00', v[2], t[2], ['0', '0', '4e-5']
                ),  # = 03:04:47.5 UTC
            ]
        )
        + '\n'
    )
    src = tmp_path / 'tm.csv'
    src.write_text(text)
    assert csv_import.main([str(src), str(tmp_path / 'bag'), '--mag-sigma-t', '2.5e-7']) == 0
    stamps = [1_616_641_485_123_456_789, 1_616_641_486_000_000_000, 1_616_641_487_500_000_000]
    got = independent_read(mcap_file(tmp_path / 'bag'))
    raw = [(lt, d) for topic, _, lt, d in got if topic == '/ipss/raw']
    mag = [(lt, d) for topic, _, lt, d in got if topic == '/magnetometer']
    assert [lt for lt, _ in raw] == stamps
    for i, (lt, d) in enumerate(raw):
        assert d.header.stamp.sec * 1_000_000_000 + d.header.stamp.nanosec == stamps[i]
        assert d.header.frame_id == 'qsat_body' and d.present
        assert np.array_equal(np.asarray(d.cell_voltage), v[i].astype(np.float32), equal_nan=True)
        assert np.array_equal(np.asarray(d.cell_temperature), t[i].astype(np.float32))
        assert all(
            math.isnan(getattr(d, f)) for f in ('voltage', 'temperature', 'current', 'percentage')
        )
    assert [lt for lt, _ in mag] == [stamps[0], stamps[2]]
    assert (
        mag[0][1].magnetic_field.x,
        mag[0][1].magnetic_field.y,
        mag[0][1].magnetic_field.z,
    ) == (1e-5, -2.5e-5, 3e-6)
    assert np.allclose(
        np.asarray(mag[0][1].magnetic_field_covariance).reshape(3, 3),
        np.eye(3) * 2.5e-7**2,
        rtol=1e-12,
        atol=0,
    )


def test_csv_stamp_ns_and_no_magnetometer(tmp_path: Path) -> None:
    header = csv_header(mag=False).replace('utc', 'stamp_ns')
    rows = [csv_row(str(T0_NS + i * 500_000_000), [0.1] * 16, [20.0] * 16) for i in range(4)]
    src = tmp_path / 'ns.csv'
    src.write_text('\n'.join([header, *rows]) + '\n')
    report = csv_import.import_csv(src, tmp_path / 'bag')
    assert (report.raw_messages, report.mag_messages) == (4, 0)
    with BagReader(tmp_path / 'bag') as r:
        assert set(r.topics) == {'/ipss/raw'}
        assert [m.log_time_ns for m in r.messages()] == [T0_NS + i * 500_000_000 for i in range(4)]


@pytest.mark.parametrize(
    'line, column, problem',
    [
        (
            csv_row(
                '2021-03-25T03:04:46Z',
                [0.1] * 3 + [math.nan] * 13,
                [20.0] * 16,
                ['1e-5', '2e-5', '3e-5'],
            ).replace('nan', 'abc', 1),
            'v3',
            "bad number 'abc'",
        ),
        (
            csv_row('2021-03-25T03:04:46Z', [0.1] * 16, [20.0] * 16, ['1e-5', '', '3e-5']),
            'by',
            'empty field',
        ),
        (
            csv_row('2021-03-25T03:04:46Z', [0.1] * 16, [20.0] * 16, ['1e-5', 'inf', '3e-5']),
            'by',
            "bad number 'inf'",
        ),
        (csv_row('2021-03-25T03:04:46Z', [0.1] * 16, [20.0] * 10), 't10', 'missing'),
        (
            csv_row('2021-03-25T03:04:44Z', [0.1] * 16, [20.0] * 16, ['', '', '']),
            'utc',
            'non-monotonic',
        ),
        (
            csv_row('2021-03-25T03:04:45Z', [0.1] * 16, [20.0] * 16, ['', '', '']),
            'utc',
            'non-monotonic',
        ),
        (csv_row('25/03/2021 03:04:46', [0.1] * 16, [20.0] * 16, ['', '', '']), 'utc', 'bad time'),
    ],
)
def test_csv_bad_rows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], line: str, column: str, problem: str
) -> None:
    good = csv_row('2021-03-25T03:04:45Z', [0.1] * 16, [20.0] * 16, ['1e-5', '2e-5', '3e-5'])
    last = csv_row('2021-03-25T03:04:50Z', [0.2] * 16, [21.0] * 16, ['', '', ''])
    src = tmp_path / 'bad.csv'
    src.write_text('\n'.join([csv_header(), good, line, last]) + '\n')
    # default: stop at the first bad row, name file:line and the column, write nothing
    with pytest.raises(csv_import.CsvError) as err:
        csv_import.read_telemetry_csv(src)
    assert f'{src}:3: {column}:' in str(err.value) and problem in str(err.value)
    assert csv_import.main([str(src), str(tmp_path / 'bag')]) == 2
    assert f'{src}:3: {column}:' in capsys.readouterr().err
    assert not (tmp_path / 'bag').exists()
    # --skip-bad-rows: the good rows are imported, the bad one reported and counted
    assert csv_import.main([str(src), str(tmp_path / 'bag'), '--skip-bad-rows']) == 0
    out = capsys.readouterr()
    assert '1 bad row(s) skipped' in out.out and f'{src}:3' in out.err
    with BagReader(tmp_path / 'bag') as r:
        assert r.topics['/ipss/raw'].message_count == 2


@pytest.mark.parametrize(
    'header, problem',
    [
        (csv_header().replace('utc,', ''), 'exactly one time column'),
        (csv_header().replace('utc', 'utc,stamp_ns'), 'exactly one time column'),
        (csv_header().replace(',v7,', ','), 'missing column'),
        (csv_header().replace(',bz', ''), 'bx, by and bz come together'),
    ],
)
def test_csv_bad_header(tmp_path: Path, header: str, problem: str) -> None:
    src = tmp_path / 'h.csv'
    src.write_text(header + '\n')
    with pytest.raises(csv_import.CsvError, match=problem) as err:
        csv_import.read_telemetry_csv(src, skip_bad_rows=True)  # a bad header is never skipped
    assert f'{src}:1:' in str(err.value)


def test_parse_utc_ns() -> None:
    assert csv_import.parse_utc_ns('1970-01-01T00:00:00Z') == 0
    assert csv_import.parse_utc_ns('2021-03-25T03:04:45.000000001') == 1_616_641_485_000_000_001
    assert csv_import.parse_utc_ns('2021-03-25T05:34:45.5+02:30') == 1_616_641_485_500_000_000
    with pytest.raises(ValueError):
        csv_import.parse_utc_ns('yesterday')


def test_read_messages_helper(tmp_path: Path) -> None:
    write_sample_bag(tmp_path / 'b', n=3)
    assert [m.topic for m in bag_layer.read_messages(tmp_path / 'b', ['/magnetometer'])] == [
        '/magnetometer'
    ] * 3
