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
Encodings of telemetry CSVs (issue 14.3): a BOM-marked UTF-8/16/32 file is read like the UTF-8 one.

A file in another encoding stops with ``file:line: not UTF-8 …`` (exit 2), never a
UnicodeDecodeError traceback. Expectation: the rows of the plain UTF-8 file.
"""

from __future__ import annotations

import codecs
from pathlib import Path

from ipss_ros.tools import csv_import
import pytest

HEADER = ','.join(['utc'] + [f'v{i}' for i in range(16)] + [f't{i}' for i in range(16)])
ROWS = [
    ','.join(
        [f'2021-03-25T03:04:{45 + k}Z']
        + [f'{0.01 * (i + k):.3f}' for i in range(16)]
        + ['20.5'] * 16
    )
    for k in range(3)
]
TEXT = '\n'.join(['# temperatures in °C', HEADER, *ROWS]) + '\n'


def _rows(path: Path) -> list[tuple[int, tuple[float, ...], tuple[float, ...]]]:
    rows, errors = csv_import.read_telemetry_csv(path)
    assert not errors
    return [(r.stamp_ns, tuple(r.voltage_v), tuple(r.temp_c)) for r in rows]


@pytest.mark.parametrize(
    'encoding, bom',
    [
        ('utf-8', codecs.BOM_UTF8),
        ('utf-16-le', codecs.BOM_UTF16_LE),
        ('utf-16-be', codecs.BOM_UTF16_BE),
        ('utf-32-le', codecs.BOM_UTF32_LE),
        ('utf-32-be', codecs.BOM_UTF32_BE),
    ],
)
def test_byte_order_marked_files_are_read(tmp_path: Path, encoding: str, bom: bytes) -> None:
    plain = tmp_path / 'plain.csv'
    plain.write_bytes(TEXT.encode('utf-8'))
    marked = tmp_path / f'{encoding}.csv'
    marked.write_bytes(
        bom + TEXT.replace('\n', '\r\n').encode(encoding)
    )  # a Windows export: CRLF too
    assert _rows(marked) == _rows(plain) and len(_rows(plain)) == 3
    assert csv_import.main([str(marked), str(tmp_path / 'bag')]) == 0


@pytest.mark.parametrize(
    'data, line',
    [
        (TEXT.encode('cp1252'), 1),  # the ° of the comment line
        (TEXT.replace('°', '').replace('20.5', '20.5°', 1).encode('latin-1'), 3),  # in a data row
        (TEXT.encode('utf-16-le'), 1),  # UTF-16 without its mark: NUL bytes
    ],
)
def test_other_encodings_stop_with_file_and_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], data: bytes, line: int
) -> None:
    src = tmp_path / 'tm.csv'
    src.write_bytes(data)
    with pytest.raises(csv_import.CsvError) as err:
        csv_import.read_telemetry_csv(src)
    assert err.value.line == line and (
        'not UTF-8' in str(err.value) or 'save it as UTF-8' in str(err.value)
    ), str(err.value)
    assert csv_import.main([str(src), str(tmp_path / 'bag')]) == 2
    out = capsys.readouterr().err
    assert f'{src}:{line}:' in out and 'Traceback' not in out, out
    assert not (tmp_path / 'bag').exists()
