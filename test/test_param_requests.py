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
Parameters the user asked for are applied or refused loudly (issue 14.5).

Unit part: :mod:`ipss_ros.params.requests` against rcl's rules (node keys, precedence).
Node part: real nodes with ``config/qsat.yaml`` plus an override rcl would drop silently
(a value of another type than the file's, on the command line or in a second file) must stop
with exit 2 naming the key; an empty frame id too; a plain ``-p key:=value`` shadowed by the
file's node block runs, with a warning naming both values.
"""

from __future__ import annotations

from pathlib import Path
import signal
import time

from conftest import assert_exit_2_naming_the_key, REPO_ROOT, StartNode
from ipss_ros.params.requests import matches, requested_values, scalar
import pytest

CONFIG = REPO_ROOT / 'config' / 'qsat.yaml'


@pytest.mark.parametrize(
    'pattern, fqn, expected',
    [
        ('/**', '/ipss_driver', True),
        ('ipss_driver', '/ipss_driver', True),
        ('/ipss_driver', '/ipss_driver', True),
        ('/**/ipss_driver', '/ipss_driver', True),
        ('/**/ipss_driver', '/sat/adcs/ipss_driver', True),
        ('/sat/ipss_driver', '/ipss_driver', False),
        ('ipss_driver', '/sat/ipss_driver', False),
        ('/*/ipss_driver', '/sat/ipss_driver', True),
        ('/*', '/sat/ipss_driver', False),
        ('truth_sim', '/ipss_driver', False),
    ],
)
def test_node_key_matching(pattern: str, fqn: str, expected: bool) -> None:
    assert matches(pattern, fqn) is expected


def test_scalars_typed_as_rcl() -> None:
    assert [scalar(x) for x in ('true', 'off', '3', '-2', '1e-3', '0.0125', 'abc', '')] == [
        True,
        False,
        3,
        -2,
        1e-3,
        0.0125,
        'abc',
        '',
    ]


def test_precedence_and_every_request_kept(tmp_path: Path) -> None:
    second = tmp_path / 'second.yaml'
    second.write_text(
        '/**:\n  ros__parameters:\n    method: eq10\n/sat:\n  ipss_driver:\n    ros__parameters:\n'
        '      min_current_a: 0.02\n',
        encoding='utf-8',
    )
    args = [
        'prog',
        '--ros-args',
        '--params-file',
        str(CONFIG),
        '-p',
        'method:=eq8',
        '--params-file',
        str(second),
        '-p',
        'ipss_driver:averaging_window:=5',
        '-r',
        '__ns:=/x',
        '--',
        '-p',
        'ignored:=1',
    ]
    got = requested_values(args, '/ipss_driver')
    winner, every = got['method']
    # rcl applies every matching block in order, the later winning: config/qsat.yaml's node block
    # (/**/ipss_driver) comes before its /** block, which the plain -p joins, and the second file's
    # /** comes last (checked against rclpy's own resolved overrides for these arguments)
    assert winner.value == 'eq10' and winner.node_pattern == '/**'
    assert [r.value for r in every] == ['ml', 'eq8', 'eq10']
    assert got['averaging_window'][0].value == 5 and 'ignored' not in got
    assert got['min_current_a'][0].value == 0.0125  # /sat/ipss_driver is another node
    assert requested_values(args, '/sat/ipss_driver')['min_current_a'][0].value == 0.02


def test_overrides_rcl_drops_stop_the_node(start_node: StartNode, tmp_path: Path) -> None:
    second = tmp_path / 'second.yaml'
    second.write_text(
        'ipss_driver:\n  ros__parameters:\n    min_current_a: abc\n'
        'truth_sim:\n  ros__parameters:\n    seed: abc\n',
        encoding='utf-8',
    )
    cases = [  # (override, key, node)
        (
            '-p ipss_driver:min_current_a:=abc',
            'min_current_a',
            'ipss_ros.nodes.ipss_driver',
            ['-p', 'ipss_driver:min_current_a:=abc'],
        ),
        (
            'second file min_current_a: abc',
            'min_current_a',
            'ipss_ros.nodes.ipss_driver',
            ['--params-file', str(second)],
        ),
        (
            'second file seed: abc',
            'seed',
            'ipss_ros.nodes.truth_sim',
            ['--params-file', str(second)],
        ),
        (
            'inertial_frame_id ""',
            'inertial_frame_id',
            'ipss_ros.nodes.sun_mag_attitude',
            ['-p', 'sun_mag_attitude:inertial_frame_id:=""'],
        ),
        (
            'frame_id " "',
            'frame_id',
            'ipss_ros.nodes.ipss_driver',
            ['-p', 'ipss_driver:frame_id:=" "'],
        ),
    ]
    procs = [
        (o, key, start_node(module, params_file=CONFIG, extra_args=['--ros-args', *extra]))
        for o, key, module, extra in cases
    ]
    assert_exit_2_naming_the_key(procs, timeout_s=120.0)
    for override, _, proc in procs:  # both values named
        text = proc.log_path.read_text(encoding='utf-8')
        if 'min_current_a' in override:  # the later value wins in rcl, and rclpy refuses its type
            assert "'abc'" in text and (
                '0.0125' in text or "expecting type 'DOUBLE'" in text
            ), text
        if 'seed' in override:
            assert "'abc'" in text and (
                'would run with 1 ' in text or "expecting type 'INTEGER'" in text
            ), text


def test_shadowed_plain_override_warns_with_both_values(
    start_node: StartNode, tmp_path: Path
) -> None:
    # a node key that first appears after /** (which the plain -p joins) shadows a later plain -p:
    # here the key ipss_driver of a second file (config/qsat.yaml's own blocks put /** last, so
    # a plain -p wins over the shipped file alone)
    second = tmp_path / 'second.yaml'
    second.write_text('ipss_driver:\n  ros__parameters:\n    method: ml\n', encoding='utf-8')
    proc = start_node(
        'ipss_ros.nodes.ipss_driver',
        params_file=CONFIG,
        extra_args=['--ros-args', '--params-file', str(second), '-p', 'method:=eq8'],
    )
    deadline = time.monotonic() + 120.0
    while 'waiting for /ipss/raw' not in proc.log_text():
        assert proc.proc.poll() is None and time.monotonic() < deadline, proc.log_text()
        time.sleep(0.1)
    text = proc.log_text()
    assert (
        "'eq8'" in text and "'ml'" in text and 'ipss_driver:method:=' in text and 'WARN' in text
    ), text
    assert 'method=ml' in text
    assert proc.stop(signal.SIGINT) == 0
