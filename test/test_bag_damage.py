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
Damaged summaries of the sample bag (issue 14.2).

Flipped bits and corrupt sizes/offsets in the MCAP summary section of
``bags/changsha_pass_20210325``, built under ``tmp_path``.

Expectation, from an independent reader: the ``mcap`` library's linear stream reader (CRC
checks on) reads the data section of the damaged file, which the summary does not touch, so
the messages it yields are the truth. Every outcome must be either exactly those messages
(the summary's damage detected and read past by a linear scan, with a warning, or harmless),
or a :class:`BagError` whose text says why (never a library traceback, never an empty reason);
``bag_process`` never exits 0 on a partial read.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
import random
import shutil
import struct

from ipss_ros.bag import BagError, BagReader
from ipss_ros.bag.reader import RECOVER_COMMAND
from ipss_ros.tools import bag_process
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / 'bags' / 'changsha_pass_20210325'
MCAP = next(SAMPLE.glob('*.mcap'))
DATA = MCAP.read_bytes()
#: the footer record before the closing magic: opcode, length, summary_start, summary_offset_start,
#: crc
SUMMARY_START, SUMMARY_OFFSET_START = struct.unpack_from('<QQ', DATA, len(DATA) - 8 - 29 + 9)


def _stream_messages(data: bytes) -> list[tuple[str, int, bytes]]:
    """(topic, log time, data) of every message in the data section, by the mcap stream reader."""
    out, topics = [], {}
    records = StreamReader(
        io.BytesIO(data[:SUMMARY_START]), skip_magic=False, emit_chunks=False, validate_crcs=True
    ).records
    with contextlib.suppress(EndOfFile):  # the data section ends where the summary starts
        for rec in records:
            if isinstance(rec, Channel):
                topics[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out.append((topics[rec.channel_id], rec.log_time, bytes(rec.data)))
    return sorted(out, key=lambda m: (m[1], m[0], m[2]))


TRUTH = _stream_messages(DATA)


def _damaged(tmp_path: Path, name: str, data: bytes) -> Path:
    bag = tmp_path / name
    bag.mkdir()
    shutil.copy(SAMPLE / 'metadata.yaml', bag / 'metadata.yaml')
    (bag / MCAP.name).write_bytes(data)
    return bag


def _outcome(bag: Path) -> tuple[str, list[str]]:
    """'ok' (all messages, equal to the truth) or the BagError text; and the reader's warnings."""
    try:
        with BagReader(bag) as r:
            got = sorted(
                ((m.topic, m.log_time_ns, m.data) for m in r.messages()),
                key=lambda m: (m[1], m[0], m[2]),
            )
            assert r.message_count == len(TRUTH)
            assert got == TRUTH, f'{len(got)} messages read, {len(TRUTH)} in the data'
            return 'ok', list(r.warnings)
    except BagError as err:
        assert err.what.strip() and not err.what.rstrip().endswith(':'), f'no reason given: {err}'
        return str(err), []


def test_sample_summary_is_consistent() -> None:
    assert len(TRUTH) == 4144 and SUMMARY_START < SUMMARY_OFFSET_START < len(DATA)
    with BagReader(SAMPLE) as r:
        assert r.warnings == [] and r.message_count == len(TRUTH)


def test_flipped_bits_in_the_summary(tmp_path: Path) -> None:
    """
    48 seeded single-bit flips anywhere in the summary section.

    All messages or a clear error.
    """
    rng = random.Random(14)
    outcomes = []
    for case in range(48):
        data = bytearray(DATA)
        pos = rng.randrange(SUMMARY_START, len(DATA) - 8)
        data[pos] ^= 1 << rng.randrange(8)
        outcomes.append(_outcome(_damaged(tmp_path, f'c{case}', bytes(data))))
    # the sweep must exercise both paths: read past (with a warning) and refused
    assert any(o == 'ok' and w for o, w in outcomes)
    assert any(o != 'ok' for o, _ in outcomes)


def _chunk_index_offsets() -> list[int]:
    """Byte offsets of the chunk index records (opcode 0x08) in the summary section."""
    offsets, pos = [], SUMMARY_START
    while pos < SUMMARY_OFFSET_START:
        opcode, length = struct.unpack_from('<BQ', DATA, pos)
        if opcode == 0x08:
            offsets.append(pos)
        pos += 9 + length
    return offsets


@pytest.mark.parametrize(
    'field, value',
    [
        ('chunk_length', 2**62),  # asked for an impossible read (MemoryError before)
        ('chunk_start_offset', 2**63 + 5),  # a seek beyond any file (OverflowError before)
        ('chunk_start_offset', 40),  # points into the header: not a chunk record
        ('message_end_time', 0),  # time range that would skip the chunk's messages
        ('message_index_length', 1),  # message-index offsets outside the index block
    ],
)
def test_corrupt_chunk_index_field(tmp_path: Path, field: str, value: int) -> None:
    """
    One field of the second chunk index overwritten.

    Detected, read by a linear scan, and bag_process copes without the chunk copy (exit 0, all
    frames processed).
    """
    layout = {
        'message_start_time': 9,
        'message_end_time': 17,
        'chunk_start_offset': 25,
        'chunk_length': 33,
    }
    pos = _chunk_index_offsets()[1]
    data = bytearray(DATA)
    if field == 'message_index_length':
        (n_offsets,) = struct.unpack_from('<I', DATA, pos + 41)
        struct.pack_into('<Q', data, pos + 45 + n_offsets, value)
    else:
        struct.pack_into('<Q', data, pos + layout[field], value % 2**64)
    bag = _damaged(tmp_path, 'bag', bytes(data))
    outcome, warnings = _outcome(bag)
    assert outcome == 'ok' and any('summary disagrees with the data' in w for w in warnings), (
        outcome,
        warnings,
    )
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = bag_process.main([str(bag), str(tmp_path / 'out')])
    assert rc == 0, err.getvalue()
    assert 'summary disagrees' in err.getvalue()
    with BagReader(tmp_path / 'out') as out:
        assert out.topics['/ipss/raw'].message_count == sum(
            1 for m in TRUTH if m[0] == '/ipss/raw'
        )


def test_partial_read_is_never_a_success(tmp_path: Path) -> None:
    """
    metadata.yaml announcing more messages than the data holds.

    (a file cut at a chunk boundary and re-closed by hand): the reader raises after the last
    message, naming the counts, and bag_process exits 2 with that line.
    """
    meta = yaml.safe_load((SAMPLE / 'metadata.yaml').read_text(encoding='utf-8'))
    bag = _damaged(tmp_path, 'bag', DATA)
    raw = sum(1 for m in TRUTH if m[0] == '/ipss/raw')
    info = meta['rosbag2_bagfile_information']
    (entry,) = [
        t for t in info['topics_with_message_count'] if t['topic_metadata']['name'] == '/ipss/raw'
    ]
    assert entry['message_count'] == raw
    entry['message_count'] = raw + 30
    info['message_count'] += 30
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(meta, sort_keys=False), encoding='utf-8')
    with (
        BagReader(bag) as r,
        pytest.raises(BagError, match=rf'read {raw} messages of the {raw + 30}'),
    ):
        for _ in r.messages(['/ipss/raw']):
            pass
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = bag_process.main([str(bag), str(tmp_path / 'out')])
    assert (
        rc == 2 and 'messages of the' in err.getvalue() and RECOVER_COMMAND in err.getvalue()
    ), err.getvalue()
    assert not (tmp_path / 'out').exists()
