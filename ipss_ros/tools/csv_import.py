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
Import ground-station telemetry from CSV into a bag (``ipss/raw`` and ``magnetometer``).

Usage::

    python -m ipss_ros.tools.csv_import TELEMETRY.csv OUT_BAG [--skip-bad-rows]
        [--frame-id qsat_body] [--raw-topic /ipss/raw] [--mag-topic /magnetometer]
        [--mag-sigma-t 0] [--compression none|zstd|lz4]

CSV format (comma-separated, UTF-8)
    * Lines starting with ``#`` and blank lines are ignored, anywhere in the file.
    * The first other line is the header: column names, in any order, case-insensitive.
      Columns not listed here are ignored.
    * Time, exactly one of the two columns:

      - ``utc``: ISO-8601 date and time, e.g. ``2021-03-25T03:04:45.250Z``; a space may
        replace the ``T``; up to 9 fractional digits; no offset means UTC, any other offset
        is converted to UTC;
      - ``stamp_ns``: integer nanoseconds since 1970-01-01T00:00:00 UTC.

      Times must increase strictly from row to row.
    * ``v0`` … ``v15``: the 16 sense-resistor voltages [V], cell order of ``ipss_driver``.
    * ``t0`` … ``t15``: the 16 thermistor temperatures [°C].
    * Optional ``bx``, ``by``, ``bz``: magnetometer field, body frame [T]. If the columns
      exist, a row may leave all three empty (no magnetometer sample at that time).
    * Numbers are decimal (``1.5e-3`` allowed); ``nan`` marks a missing reading (the driver
      masks that cell); empty fields, infinities and other text are errors.

Output (:class:`ipss_ros.bag.BagWriter`, MCAP)
    Per row, at log time = the row's time: ``/ipss/raw`` (``sensor_msgs/msg/BatteryState``,
    the input convention of ``ipss_driver`` and ``truth_sim``: ``header.stamp`` = the UTC
    sample time, ``header.frame_id`` = ``--frame-id``, ``cell_voltage`` [V] and
    ``cell_temperature`` [°C] with 16 entries each, the other float fields NaN,
    ``present`` true); and, if the row has a field, ``/magnetometer``
    (``sensor_msgs/msg/MagneticField``, same stamp and frame, ``magnetic_field`` [T],
    covariance diag(σ²) from ``--mag-sigma-t``, all zero = unknown when σ is 0).

Encoding
    UTF-8 (with or without a byte-order mark), or UTF-16 / UTF-32 with a byte-order mark.
    Anything else stops the import with ``file:line: not UTF-8 …`` naming the line and byte.

Errors
    A malformed row is reported as ``file:line: column: problem`` (bad number, missing or
    empty field, a time that does not increase, ...). By default the import stops at the
    first one, writes nothing and exits 2; ``--skip-bad-rows`` skips such rows (each one
    reported, and counted in the summary) and writes the rest. A bad header (no time
    column, both time columns, missing voltage or temperature columns, an incomplete
    ``bx/by/bz`` set) always stops the import.
"""

from __future__ import annotations

import argparse
import codecs
from collections.abc import Sequence
import csv
from dataclasses import dataclass
from datetime import datetime, timezone
import io
import math
from pathlib import Path
import re
import sys

from ipss_ros.bag import BagError, BagWriter, COMPRESSIONS
from ipss_ros.core.errors import IpssError
import numpy as np
from tqdm import tqdm

N_CELLS = 16
VOLTAGE_COLUMNS = tuple(f'v{i}' for i in range(N_CELLS))
TEMPERATURE_COLUMNS = tuple(f't{i}' for i in range(N_CELLS))
MAG_COLUMNS = ('bx', 'by', 'bz')
BATTERY_STATE = 'sensor_msgs/msg/BatteryState'
MAGNETIC_FIELD = 'sensor_msgs/msg/MagneticField'
#: Exit code for malformed input or an unusable output path.
EXIT_INPUT_ERROR = 2

_NS_PER_S = 1_000_000_000
_FRACTION = re.compile(r'[.,](\d+)')


class CsvError(IpssError, ValueError):
    """
    A malformed CSV line: ``str(err)`` is ``'<file>:<line>: <column>: <problem>'``.

    :param line: 1-based line number (0 = the file as a whole).
    :param column: the column concerned ('' if none).
    """

    def __init__(self, path: Path, line: int, column: str, problem: str) -> None:
        where = f'{path}:{line}' if line else str(path)
        super().__init__(f'{where}: {column}: {problem}' if column else f'{where}: {problem}')
        self.path = path
        self.line = line
        self.column = column
        self.problem = problem


@dataclass(frozen=True)
class TelemetryRow:
    """
    One telemetry sample.

    :param stamp_ns: UTC sample time [ns since the epoch].
    :param voltage_v: the 16 cell voltages [V].
    :param temp_c: the 16 cell temperatures [°C].
    :param mag_b_t: magnetometer field in the body frame [T], or None.
    """

    line: int
    stamp_ns: int
    voltage_v: tuple[float, ...]
    temp_c: tuple[float, ...]
    mag_b_t: tuple[float, float, float] | None


def parse_utc_ns(text: str) -> int:
    """
    ISO-8601 date-time → integer ns since the epoch (UTC; no offset = UTC).

    Keeps up to 9 fractional digits exactly (``datetime`` alone stops at microseconds).

    :raises ValueError: not an ISO-8601 date-time.
    """
    text = text.strip()
    frac_ns = 0
    m = _FRACTION.search(text, pos=text.find(':') + 1 if ':' in text else len(text))
    if m:
        digits = m.group(1)
        if len(digits) > 9:
            raise ValueError(f'more than 9 fractional digits in {text!r}')
        frac_ns = int(digits.ljust(9, '0'))
        text = text[: m.start()] + text[m.end():]
    if text.endswith(('Z', 'z')):
        text = text[:-1] + '+00:00'
    dt = datetime.fromisoformat(text)
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    delta = dt.astimezone(timezone.utc) - datetime(1970, 1, 1, tzinfo=timezone.utc)
    return (delta.days * 86400 + delta.seconds) * _NS_PER_S + frac_ns


def _number(text: str) -> float:
    """Return a finite decimal number or ``nan`` (missing reading)."""
    value = float(text)  # ValueError for text and ''
    if math.isinf(value):
        raise ValueError('infinite')
    return value


@dataclass(frozen=True)
class _Header:
    index: dict[str, int]
    time_column: str
    has_mag: bool


def _header(path: Path, line: int, names: Sequence[str]) -> _Header:
    index: dict[str, int] = {}
    for i, raw in enumerate(names):
        name = raw.strip().lower()
        if name in index:
            raise CsvError(path, line, name, 'column appears twice in the header')
        index[name] = i
    times = [c for c in ('utc', 'stamp_ns') if c in index]
    if len(times) != 1:
        raise CsvError(
            path,
            line,
            'utc/stamp_ns',
            'the header needs exactly one time column, utc or stamp_ns '
            f'(found {times or "none"})',
        )
    missing = [c for c in VOLTAGE_COLUMNS + TEMPERATURE_COLUMNS if c not in index]
    if missing:
        raise CsvError(path, line, ','.join(missing), 'missing column(s) in the header')
    mag = [c for c in MAG_COLUMNS if c in index]
    if mag and len(mag) != len(MAG_COLUMNS):
        raise CsvError(
            path,
            line,
            ','.join(c for c in MAG_COLUMNS if c not in index),
            'bx, by and bz come together: missing in the header',
        )
    return _Header(index, times[0], bool(mag))


def _row(path: Path, line: int, header: _Header, fields: Sequence[str]) -> TelemetryRow:
    def field(name: str) -> str:
        i = header.index[name]
        if i >= len(fields):
            raise CsvError(path, line, name, f'missing: the row has {len(fields)} fields')
        return fields[i].strip()

    def number(name: str) -> float:
        text = field(name)
        if not text:
            raise CsvError(path, line, name, 'empty field')
        try:
            return _number(text)
        except ValueError:
            raise CsvError(path, line, name, f'bad number {text!r}') from None

    tcol = header.time_column
    text = field(tcol)
    try:
        stamp_ns = parse_utc_ns(text) if tcol == 'utc' else int(text)
    except ValueError as err:
        what = 'an ISO-8601 UTC time' if tcol == 'utc' else 'integer nanoseconds'
        raise CsvError(path, line, tcol, f'bad time {text!r} (expected {what}: {err})') from None
    if not 0 <= stamp_ns < 2**63:
        raise CsvError(path, line, tcol, f'time {text!r} is before 1970 or beyond 2262')
    voltage = tuple(number(c) for c in VOLTAGE_COLUMNS)
    temp = tuple(number(c) for c in TEMPERATURE_COLUMNS)
    mag = None
    if header.has_mag:
        texts = [field(c) for c in MAG_COLUMNS]
        if any(texts):
            mag = (number('bx'), number('by'), number('bz'))
    return TelemetryRow(line, stamp_ns, voltage, temp, mag)


#: Byte-order marks and the encoding they announce (UTF-32 first: its LE mark starts like
#: UTF-16's).
_BOMS = (
    (codecs.BOM_UTF32_LE, 'utf-32'),
    (codecs.BOM_UTF32_BE, 'utf-32'),
    (codecs.BOM_UTF8, 'utf-8-sig'),
    (codecs.BOM_UTF16_LE, 'utf-16'),
    (codecs.BOM_UTF16_BE, 'utf-16'),
)


def decode_text(path: Path, data: bytes) -> str:
    """
    Return the text of a CSV file: UTF-8, or the UTF-8/16/32 its byte-order mark announces.

    :raises CsvError: ``file:line: not UTF-8 …`` naming the line and the byte (e.g. a cp1252
        ``°`` in a comment), or a file its byte-order mark does not describe.
    """
    for bom, encoding in _BOMS:
        if data.startswith(bom):
            try:
                return data.decode(encoding)
            except UnicodeDecodeError as err:
                line = data[: err.start].decode(encoding, errors='replace').count('\n') + 1
                raise CsvError(
                    path,
                    line,
                    '',
                    f'not valid {encoding.upper()} although the file starts with its '
                    f'byte-order mark ({err.reason} at byte {err.start})',
                ) from None
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as err:
        line = data.count(b'\n', 0, err.start) + 1
        column = err.start - (data.rfind(b'\n', 0, err.start) + 1) + 1
        raise CsvError(
            path,
            line,
            '',
            f'not UTF-8 (byte 0x{data[err.start]:02x} at column {column}; a cp1252 or '
            'Latin-1 file? save it as UTF-8, e.g. iconv -f cp1252 -t utf-8)',
        ) from None


def read_telemetry_csv(
    path: Path | str, *, skip_bad_rows: bool = False
) -> tuple[list[TelemetryRow], list[CsvError]]:
    """
    Parse a telemetry CSV (format in the module docstring).

    :param skip_bad_rows: skip malformed rows instead of raising on the first one.
    :return: the good rows in file order and the errors of the skipped rows.
    :raises CsvError: a bad header, no data row, or (without ``skip_bad_rows``) a bad row.
    :raises OSError: the file cannot be read.
    """
    path = Path(path)
    rows: list[TelemetryRow] = []
    errors: list[CsvError] = []
    header: _Header | None = None
    last_ns: int | None = None
    reader = csv.reader(io.StringIO(decode_text(path, path.read_bytes()), newline=''))
    try:
        for fields in reader:
            line = reader.line_num
            if (
                not fields
                or not any(x.strip() for x in fields)
                or fields[0].lstrip().startswith('#')
            ):
                continue
            if header is None:
                header = _header(path, line, fields)
                continue
            try:
                row = _row(path, line, header, fields)
                if last_ns is not None and row.stamp_ns <= last_ns:
                    raise CsvError(
                        path,
                        line,
                        header.time_column,
                        f'time does not increase ({row.stamp_ns} ns after {last_ns} ns): '
                        'non-monotonic time',
                    )
            except CsvError as err:
                if not skip_bad_rows:
                    raise
                errors.append(err)
                continue
            rows.append(row)
            last_ns = row.stamp_ns
    except csv.Error as err:  # e.g. a NUL byte: UTF-16 without a byte-order mark
        raise CsvError(
            path, reader.line_num + 1, '', f'not a text CSV ({err}); save it as UTF-8'
        ) from None
    if header is None:
        raise CsvError(path, 0, '', 'no header line (and no data)')
    if not rows:
        raise CsvError(
            path,
            0,
            '',
            'no usable data row' + (f' ({len(errors)} bad rows skipped)' if errors else ''),
        )
    return rows, errors


@dataclass(frozen=True)
class ImportReport:
    """What :func:`import_csv` wrote."""

    bag: Path
    raw_messages: int
    mag_messages: int
    bad_rows: tuple[CsvError, ...]
    start_ns: int
    end_ns: int


def import_csv(
    csv_path: Path | str,
    bag_path: Path | str,
    *,
    skip_bad_rows: bool = False,
    frame_id: str = 'qsat_body',
    raw_topic: str = '/ipss/raw',
    mag_topic: str = '/magnetometer',
    mag_sigma_t: float = 0.0,
    compression: str = 'none',
    progress: bool = False,
) -> ImportReport:
    """
    Write the telemetry of ``csv_path`` into a new bag ``bag_path`` (see the module docstring).

    :param mag_sigma_t: 1σ magnetometer noise per axis [T] for the covariance; 0 = unknown.
    :param progress: show a progress bar on stderr (if it is a terminal).
    :raises CsvError: malformed input (nothing is written).
    :raises BagError: the bag cannot be written (e.g. it exists).
    """
    if not mag_sigma_t >= 0.0:
        raise ValueError(f'mag_sigma_t must be >= 0, got {mag_sigma_t}')
    rows, errors = read_telemetry_csv(csv_path, skip_bad_rows=skip_bad_rows)
    with BagWriter(bag_path, compression=compression) as writer:
        reg = writer.registry
        BatteryState = reg.message_class(BATTERY_STATE)
        MagneticField = reg.message_class(MAGNETIC_FIELD)
        Header = reg.message_class('std_msgs/msg/Header')
        Time = reg.message_class('builtin_interfaces/msg/Time')
        Vector3 = reg.message_class('geometry_msgs/msg/Vector3')
        writer.add_topic(raw_topic, BATTERY_STATE)
        has_mag = any(r.mag_b_t is not None for r in rows)
        if has_mag:
            writer.add_topic(mag_topic, MAGNETIC_FIELD)
        covariance = np.diag(np.full(3, mag_sigma_t**2)).reshape(9)
        nan = math.nan
        n_mag = 0
        for row in tqdm(rows, desc='csv_import', unit='row', disable=None if progress else True):
            sec, nanosec = divmod(row.stamp_ns, _NS_PER_S)
            header = Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id)
            raw = BatteryState(
                header=header,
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
                cell_voltage=np.asarray(row.voltage_v, dtype=np.float32),
                cell_temperature=np.asarray(row.temp_c, dtype=np.float32),
                location='',
                serial_number='',
            )
            writer.write_message(raw_topic, row.stamp_ns, raw)
            if row.mag_b_t is not None:
                x, y, z = row.mag_b_t
                mag = MagneticField(
                    header=header,
                    magnetic_field=Vector3(x=x, y=y, z=z),
                    magnetic_field_covariance=covariance.copy(),
                )
                writer.write_message(mag_topic, row.stamp_ns, mag)
                n_mag += 1
    return ImportReport(
        bag=Path(bag_path),
        raw_messages=len(rows),
        mag_messages=n_mag,
        bad_rows=tuple(errors),
        start_ns=rows[0].stamp_ns,
        end_ns=rows[-1].stamp_ns,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; returns the exit code (0, or 2 for malformed input / unusable output)."""
    doc = __doc__ or ''
    parser = argparse.ArgumentParser(
        prog='python -m ipss_ros.tools.csv_import',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description='Import ground-station telemetry (CSV) into a bag (ipss/raw, magnetometer).',
        epilog=doc[doc.index('CSV format'): doc.index('Errors')].rstrip(),
    )
    parser.add_argument('csv', help='the telemetry CSV file')
    parser.add_argument('bag', help='the bag directory to create (must not exist)')
    parser.add_argument(
        '--skip-bad-rows',
        action='store_true',
        help='skip malformed rows (reported and counted) ' 'instead of stopping at the first one',
    )
    parser.add_argument(
        '--frame-id',
        default='qsat_body',
        help='header.frame_id of the messages (default qsat_body)',
    )
    parser.add_argument(
        '--raw-topic', default='/ipss/raw', help='topic of the ADC frames (default /ipss/raw)'
    )
    parser.add_argument(
        '--mag-topic', default='/magnetometer', help='topic of the field (default /magnetometer)'
    )
    parser.add_argument(
        '--mag-sigma-t',
        type=float,
        default=0.0,
        help='1-sigma magnetometer noise per axis [T] for the covariance; 0 = unknown (default)',
    )
    parser.add_argument(
        '--compression', choices=COMPRESSIONS, default='none', help='MCAP chunk compression'
    )
    args = parser.parse_args(argv)
    if not args.mag_sigma_t >= 0.0:
        parser.error('--mag-sigma-t must be >= 0')
    try:
        report = import_csv(
            args.csv,
            args.bag,
            skip_bad_rows=args.skip_bad_rows,
            frame_id=args.frame_id,
            raw_topic=args.raw_topic,
            mag_topic=args.mag_topic,
            mag_sigma_t=args.mag_sigma_t,
            compression=args.compression,
            progress=True,
        )
    except CsvError as err:
        print(f'csv_import: error: {err}', file=sys.stderr)
        print(
            'csv_import: nothing written (use --skip-bad-rows to import the good rows)',
            file=sys.stderr,
        )
        return EXIT_INPUT_ERROR
    except (BagError, OSError) as err:
        print(f'csv_import: error: {err}', file=sys.stderr)
        return EXIT_INPUT_ERROR
    for err in report.bad_rows:
        print(f'csv_import: skipped: {err}', file=sys.stderr)
    print(
        f'wrote {report.bag}: {report.raw_messages} frames on {args.raw_topic}, '
        f'{report.mag_messages} fields on '
        f'{args.mag_topic}, {(report.end_ns - report.start_ns) / 1e9:g} s from {report.start_ns} '
        'ns'
        + (f'; {len(report.bad_rows)} bad row(s) skipped' if report.bad_rows else '')
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
