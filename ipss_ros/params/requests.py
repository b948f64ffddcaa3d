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
What the user asked a node for on its command line.

Every ``-p`` and ``--params-file`` entry of the ROS arguments, read without rclpy
(:func:`requested_values`), so that a node can check that each one was applied.

rcl merges the overrides silently into one table of node keys: a key keeps the place where it
first appeared (a plain ``-p key:=value`` joins ``/**``), a later value under the same key
replaces an earlier one unless its type differs (then it is dropped), and a node applies every
matching key in table order, the last winning. :func:`requested_values` applies the same
precedence and keeps every entry, so a caller can name both values.

Node keys follow rcl: ``node``, ``/node``, ``/ns/node``, ``/**`` (any namespaces),
``/**/node``, ``*`` (one name token); a YAML block may also be nested by namespace
(``/ns: {node: {ros__parameters: …}}``); nested parameter dicts are flattened with ``.``.
Scalars are typed as rcl types them: bool words, then integer, then float, else string.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
import re
from typing import Any

import yaml

_BOOL = {
    'true': True,
    'True': True,
    'TRUE': True,
    'yes': True,
    'Yes': True,
    'YES': True,
    'on': True,
    'On': True,
    'ON': True,
    'false': False,
    'False': False,
    'FALSE': False,
    'no': False,
    'No': False,
    'NO': False,
    'off': False,
    'Off': False,
    'OFF': False,
}
#: ROS options that take one argument (skipped), besides -p and --params-file.
_WITH_ARGUMENT = {
    '-r',
    '--remap',
    '-e',
    '--enclave',
    '--log-level',
    '--log-config-file',
    '--log-file-name',
}


@dataclass(frozen=True)
class Request:
    """
    One requested value.

    :param key: the parameter name.
    :param value: the value as rcl types it.
    :param node_pattern: the node key it was given for (``/**`` for a plain ``-p``).
    :param source: where it came from, for messages (``-p …`` or the file).
    :param order: position among all requests (later wins among equals).
    """

    key: str
    value: Any
    node_pattern: str
    source: str
    order: int

    @property
    def wildcard(self) -> bool:
        """Return True for a key with ``*`` (lower precedence than the node's own name)."""
        return '*' in self.node_pattern


def scalar(text: str) -> Any:
    """Return a scalar as rcl's parameter parser types it: bool, int, float or str."""
    if text in _BOOL:
        return _BOOL[text]
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _typed(node: Any) -> Any:
    if isinstance(node, list):
        return [_typed(x) for x in node]
    if isinstance(node, str):
        return scalar(node)
    return node


def matches(pattern: str, fqn: str) -> bool:
    """Return True if the node key ``pattern`` selects the node of fully qualified name ``fqn``."""
    p = pattern if pattern.startswith('/') else '/' + pattern
    regex = ''.join(
        '(/[^/]+)*' if t == '**' else '/' + re.escape(t).replace(r'\*', '[^/]+')
        for t in p.strip('/').split('/')
    )
    return re.fullmatch(regex or '/', fqn) is not None


def _file_requests(path: Path, start: int) -> list[Request]:
    try:
        doc = yaml.load(
            path.read_text(encoding='utf-8'), Loader=yaml.BaseLoader
        )  # strings: typed as rcl does
    except (
        OSError,
        ValueError,
        yaml.YAMLError,
    ):  # ValueError: a NUL in the path, or a decode error
        return []  # rcl itself refuses such a file at init, with its own message
    out: list[Request] = []

    def params(prefix: str, node: str, d: Any) -> None:
        if not isinstance(d, dict):
            return
        for k, v in d.items():
            name = f'{prefix}{k}'
            if isinstance(v, dict):
                params(name + '.', node, v)
            else:
                out.append(Request(name, _typed(v), node, f'{path} ({node})', start + len(out)))

    def walk(ns: str, d: Any) -> None:
        if not isinstance(d, dict):
            return
        for k, v in d.items():
            key = f'{ns}/{k.strip("/")}' if ns else str(k)
            if isinstance(v, dict) and 'ros__parameters' in v:
                params('', key, v['ros__parameters'])
            elif isinstance(v, dict):
                walk(key, v)

    walk('', doc)
    return out


def requests_from_args(args: Sequence[str]) -> list[Request]:
    """Every ``-p`` / ``--params-file`` request in the ROS arguments of ``args`` (argv order)."""
    out: list[Request] = []
    in_ros = False
    i = 0
    while i < len(args):
        a = args[i]
        if a == '--ros-args':
            in_ros = True
        elif a == '--':
            in_ros = False
        elif in_ros and a in ('-p', '--param') and i + 1 < len(args):
            i += 1
            name, sep, text = args[i].partition(':=')
            if sep:
                node, colon, key = name.rpartition(':')
                try:
                    value = _typed(yaml.load(text, Loader=yaml.BaseLoader)) if text.strip() else ''
                except yaml.YAMLError:
                    value = text
                out.append(
                    Request(key, value, node if colon else '/**', f'-p {args[i]}', len(out))
                )
        elif in_ros and a == '--params-file' and i + 1 < len(args):
            i += 1
            out.extend(_file_requests(Path(args[i]), len(out)))
        elif in_ros and a in _WITH_ARGUMENT:
            i += 1
        i += 1
    return [Request(r.key, r.value, r.node_pattern, r.source, k) for k, r in enumerate(out)]


def requested_values(args: Sequence[str], fqn: str) -> dict[str, tuple[Request, list[Request]]]:
    """
    Return, per key, the request that should win for the node ``fqn``.

    And every request for that key that matched, in argv order.

    rcl merges every params file and ``-p`` (which joins ``/**``) into one table of node keys, a
    key keeping the place where it first appeared and a later value replacing an earlier one
    under the same key; a node then applies every matching key in that order, the last winning.
    So the winner is the latest request of the matching node key that appeared last.
    """
    every = requests_from_args(args)
    first: dict[str, int] = {}
    for r in every:
        first.setdefault(_node_key(r.node_pattern), r.order)
    by_key: dict[str, list[Request]] = {}
    for r in every:
        if matches(r.node_pattern, fqn):
            by_key.setdefault(r.key, []).append(r)
    return {
        k: (max(rs, key=lambda r: (first[_node_key(r.node_pattern)], r.order)), rs)
        for k, rs in by_key.items()
    }


def _node_key(pattern: str) -> str:
    """
    Return a node key as rcl's table holds it.

    (``ipss_driver`` and ``/ipss_driver`` are one key).
    """
    return pattern if pattern.startswith('/') else '/' + pattern
