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
Params files read without rclpy.

:func:`node_values` gives what a ROS params file gives one node (the blocks whose node-name key
matches the node's fully qualified name, in rcl's order and with its wildcards);
:data:`DEFAULT_PARAMS` is the shipped ``config/qsat.yaml``.

rcl (Jazzy, ``rcl_yaml_param_parser`` + rclpy) matches a block's key against the node's fully
qualified name: ``/**`` matches every node, ``/**/ipss_driver`` a node named ``ipss_driver`` in
any namespace (the root one included), ``*`` one name token, a key without a leading ``/`` is
taken from the root namespace (``ipss_driver`` = ``/ipss_driver``). Every matching block applies,
in the order the keys first appear in the file; a later block overrides an earlier one key by
key. A ``-p key:=value`` on the command line joins the ``/**`` block (at that block's place),
which is why ``config/qsat.yaml`` puts its ``/**`` block last: a plain ``-p`` then overrides the
node blocks, in any namespace and under any node name.
"""

from __future__ import annotations

from pathlib import Path
import re
from typing import Any

from ipss_ros.core.errors import ConfigError
import yaml

#: The params file shipped with the package (repo-relative).
DEFAULT_PARAMS = Path(__file__).resolve().parents[2] / 'config' / 'qsat.yaml'

_TOKEN = r'[A-Za-z0-9_]+'


def key_pattern(key: str) -> re.Pattern[str]:
    """
    Return the fully qualified node names a params-file block key matches (rcl's wildcards).

    :param key: e.g. ``/**``, ``/**/ipss_driver``, ``/sat1/ipss_driver``, ``/*/ipss_driver``,
        ``ipss_driver``.
    """
    if not key.startswith('/'):
        key = '/' + key
    out = ''
    for part in key.split('/')[1:]:
        if part == '**':
            out += f'(/{_TOKEN})*'
        elif part == '*':
            out += f'/{_TOKEN}'
        else:
            out += '/' + re.escape(part)
    if key == '/**':
        out = f'(/{_TOKEN})+'
    elif key.endswith('/**'):
        out = out[: -len(f'(/{_TOKEN})*')] + f'(/{_TOKEN})+'
    return re.compile(out)


def fully_qualified_name(node: str, namespace: str = '/') -> str:
    """``/ns/node`` from a node name and a namespace (``''`` or ``/`` = the root namespace)."""
    ns = namespace.rstrip('/')
    if ns and not ns.startswith('/'):
        ns = '/' + ns
    return f'{ns}/{node}'


def node_values(params_file: Path | str, node: str, namespace: str = '/') -> dict[str, Any]:
    """
    Return what a ROS params file gives the node ``namespace``/``node``.

    Every block whose key matches its fully qualified name, in file order, each overriding the ones
    before; ``[]`` → None (an array parameter given as ``[]`` stays unset in rclpy).

    :raises ConfigError: the file cannot be read, or no block but ``/**`` matches the node.
    """
    path = Path(params_file)
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError('params_file', f'{path}: cannot read: {err}') from None
    if not isinstance(doc, dict):
        raise ConfigError(
            'params_file', f'{path}: not a mapping of node names to ros__parameters blocks'
        )
    fqn = fully_qualified_name(node, namespace)
    values: dict[str, Any] = {}
    own = False
    for key, block in doc.items():
        if not (isinstance(key, str) and key_pattern(key).fullmatch(fqn)):
            continue
        params = block.get('ros__parameters') if isinstance(block, dict) else None
        if not isinstance(params, dict):
            raise ConfigError(
                'params_file', f'{path}: block {key!r} has no ros__parameters mapping'
            )
        own = own or key != '/**'
        values.update(params)
    if not own:
        raise ConfigError(
            'params_file', f'{path}: no block for {fqn} (e.g. /**/{node}: ros__parameters)'
        )
    return {k: (None if v == [] else v) for k, v in values.items()}
