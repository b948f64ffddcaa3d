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
Namespaced and renamed nodes get their own parameters (issue: blocks that match in any namespace).

* :func:`ipss_ros.params.files.node_values` (the offline tools' reading of a params file) gives
  exactly the overrides rclpy resolves for a node of that fully qualified name, for every block
  form the shipped file and the README use (``/**``, ``/**/<node>``, ``/<ns>/<node>``, a bare
  ``<node>``), with rclpy's precedence (file order; a plain ``-p`` joins the ``/**`` block). rclpy
  itself is the oracle: the overrides of an in-process node.
* Two drivers in ``/sat1`` and ``/sat2`` and a renamed one (``-r __node:=ipss_a``) in ``/sat3``
  run from ONE params file (``config/qsat.yaml`` plus one block per satellite) with different
  settings; each is proven to use its own, through its ``get_parameters`` service and its
  ``/diagnostics`` status, whose name (``sat1/ipss_driver: sun vector``) and hardware_id are its
  own, so the three statuses do not collide. The renamed driver also takes a plain
  ``-p weighting:=sin2``, the README's override form, which must win over the file's blocks.
"""

from __future__ import annotations

import copy
from pathlib import Path
import sys
from typing import Any

from conftest import REPO_ROOT, RosHandle, StartNode
from diagnostic_msgs.msg import DiagnosticArray
from ipss_ros.core.errors import ConfigError
from ipss_ros.params.files import node_values
import pytest
from rcl_interfaces.srv import GetParameters
import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions
import yaml

CONFIG = REPO_ROOT / 'config' / 'qsat.yaml'
#: Discovery and the driver's start (the ML kernel loads from numba's cache) take a few seconds.
UP_TIMEOUT_S = 60.0
SERVICE_TIMEOUT_S = 20.0
#: Parameters rclpy declares on every node by itself.
RCLPY_BUILTIN_PARAMS = {'use_sim_time', 'start_type_description_service'}


def rclpy_values(
    params_file: Path, node: str, namespace: str, extra: tuple[str, ...] = ()
) -> dict[str, Any]:
    """
    Return the parameter overrides rclpy gives ``namespace/node`` from ``params_file``.

    (and ``extra`` ros-args).
    """
    context = Context()
    args = [
        'probe',
        '--ros-args',
        '--params-file',
        str(params_file),
        '-r',
        f'__ns:={namespace}',
        *extra,
    ]
    rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        n = rclpy.create_node(node, context=context)
        try:
            # the overrides rclpy resolved for this node (what declare_parameter then reads); a
            # YAML [] is a NOT_SET override (value None), as node_values gives it
            return {
                name: p.value
                for name, p in n._parameter_overrides.items()
                if name not in RCLPY_BUILTIN_PARAMS
            }
        finally:
            n.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def _listify(values: dict[str, Any]) -> dict[str, Any]:
    return {
        k: (v.tolist() if hasattr(v, 'tolist') else list(v) if isinstance(v, (list, tuple)) else v)
        for k, v in values.items()
    }


@pytest.fixture(scope='module')
def blocks_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('params') / 'blocks.yaml'
    path.write_text(
        '/**:\n  ros__parameters:\n    a: every\n    x: every\n'
        '/**/ipss_driver:\n  ros__parameters:\n    x: any_namespace\n    y: any_namespace\n'
        '/sat1/ipss_driver:\n  ros__parameters:\n    y: sat1\n    z: [1.0, 2.0]\n'
        '/*/ipss_a:\n  ros__parameters:\n    x: one_level\n'
        'ipss_driver:\n  ros__parameters:\n    z: [3.0]\n    w: root_only\n',
        encoding='utf-8',
    )
    return path


@pytest.mark.parametrize(
    ('node', 'namespace'),
    [
        ('ipss_driver', '/'),
        ('ipss_driver', '/sat1'),
        ('ipss_driver', '/sat2'),
        ('ipss_driver', '/a/b'),
        ('ipss_a', '/sat3'),
    ],
)
def test_node_values_equal_what_rclpy_gives(blocks_file: Path, node: str, namespace: str) -> None:
    ours = node_values(blocks_file, node, namespace)
    assert _listify(rclpy_values(blocks_file, node, namespace)) == _listify(ours)


def test_qsat_yaml_reaches_namespaced_nodes_and_a_plain_p_wins() -> None:
    for node in ('ipss_driver', 'sun_mag_attitude', 'truth_sim'):
        given = rclpy_values(CONFIG, node, '/sat1')
        assert (
            _listify(given)
            == _listify(node_values(CONFIG, node, '/sat1'))
            == _listify(node_values(CONFIG, node))
        )
        assert 'cell_normals' not in given or len(given['cell_normals']) == 48
    # the README's override form: a plain -p joins the /** block, which the file puts last
    assert rclpy_values(CONFIG, 'ipss_driver', '/sat1', ('-p', 'method:=eq10'))['method'] == 'eq10'
    assert rclpy_values(CONFIG, 'ipss_driver', '/', ('-p', 'method:=eq8'))['method'] == 'eq8'


def test_node_values_refuses_a_node_without_a_block() -> None:
    with pytest.raises(ConfigError, match='no block for /sat1/ipss_a'):
        node_values(CONFIG, 'ipss_a', '/sat1')


# --- two satellites, one params file ------------------------------------------------------------

SATS = {  # fully qualified name -> (its own settings, the command line)
    '/sat1/ipss_driver': ({'method': 'eq8', 'hardware_id': 'ipss_sat1'}, ['-r', '__ns:=/sat1']),
    '/sat2/ipss_driver': ({'method': 'eq10', 'hardware_id': 'ipss_sat2'}, ['-r', '__ns:=/sat2']),
    '/sat3/ipss_a': (
        {'method': 'eq8', 'hardware_id': 'ipss_sat3'},
        ['-r', '__ns:=/sat3', '-r', '__node:=ipss_a', '-p', 'weighting:=sin2'],
    ),
}


def two_satellite_params(path: Path) -> Path:
    """
    qsat.yaml's node blocks, one block per satellite.

    (a renamed node gets the whole driver block under its name), then qsat.yaml's ``/**`` block.
    """
    doc = yaml.safe_load(CONFIG.read_text(encoding='utf-8'))
    driver = doc['/**/ipss_driver']['ros__parameters']
    shared = doc.pop('/**')
    doc['/sat1/ipss_driver'] = {'ros__parameters': SATS['/sat1/ipss_driver'][0]}
    doc['/sat2/ipss_driver'] = {'ros__parameters': SATS['/sat2/ipss_driver'][0]}
    doc['/**/ipss_a'] = {
        'ros__parameters': {**copy.deepcopy(driver), **SATS['/sat3/ipss_a'][0]}
    }  # no YAML alias: rcl refuses them
    doc['/**'] = (
        shared  # last, as in qsat.yaml: a plain -p (which joins it) overrides the node blocks
    )
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding='utf-8')
    return path


def get_parameters(ros: RosHandle, fqn: str, names: list[str]) -> list[Any]:
    client = ros.node.create_client(GetParameters, f'{fqn}/get_parameters')
    try:
        assert ros.spin_until(
            client.service_is_ready, SERVICE_TIMEOUT_S
        ), f'{fqn}/get_parameters not available'
        future = client.call_async(GetParameters.Request(names=names))
        assert ros.spin_until(
            future.done, SERVICE_TIMEOUT_S
        ), f'{fqn}/get_parameters did not answer'
        return [v.string_value for v in future.result().values]
    finally:
        ros.node.destroy_client(client)


def test_two_satellites_from_one_params_file(
    tmp_path: Path, ros: RosHandle, start_node: StartNode
) -> None:
    params = two_satellite_params(tmp_path / 'fleet.yaml')
    procs = {
        fqn: start_node(
            [sys.executable, '-m', 'ipss_ros.nodes.ipss_driver'],
            params_file=params,
            extra_args=['--ros-args', *argv],
        )
        for fqn, (_, argv) in SATS.items()
    }
    statuses: dict[str, dict[str, str]] = {}

    def on_diag(msg: DiagnosticArray) -> None:
        for s in msg.status:
            statuses[s.name] = {
                'hardware_id': s.hardware_id,
                **{kv.key: kv.value for kv in s.values},
            }

    ros.node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)
    names = {f'{fqn.lstrip("/")}: sun vector' for fqn in SATS}

    def all_up() -> bool:
        return names <= set(statuses) or any(p.proc.poll() is not None for p in procs.values())

    ros.spin_until(all_up, UP_TIMEOUT_S)
    logs = '\n'.join(p.log_text()[-2000:] for p in procs.values())
    assert names <= set(statuses), f'statuses seen: {sorted(statuses)}\n{logs}'
    assert 'ipss_driver: sun vector' not in statuses  # no instance fell back to the root name
    for fqn, (own, _) in SATS.items():
        st = statuses[f'{fqn.lstrip("/")}: sun vector']
        assert st['method'] == own['method'] and st['hardware_id'] == own['hardware_id'], (fqn, st)
        method, hardware_id, weighting = get_parameters(
            ros, fqn, ['method', 'hardware_id', 'weighting']
        )
        assert (method, hardware_id) == (own['method'], own['hardware_id']), fqn
        assert weighting == ('sin2' if fqn == '/sat3/ipss_a' else 'binary'), fqn
    for fqn, proc in procs.items():
        assert proc.stop() == 0, f'{fqn}: {proc.log_text()[-2000:]}'
