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
Every dependency key of package.xml resolves with rosdep, or the dependency is pip only.

``rosdep install`` resolves a key that is either a ROS package released in the distribution or a
top-level entry of a rosdistro rule file (``rosdep/python.yaml``, ``rosdep/base.yaml``). The
checks, without network:

* each ``<depend>`` / ``<build_depend>`` / ``<exec_depend>`` / ``<test_depend>`` key is a ROS
  package (a Jazzy package installed here: it is in the ament index of the environment) or an
  entry of ``test/data/rosdep_extract.yaml`` (the rule files' entries for the keys we use, source
  named in its header) with a rule for Ubuntu, the platform of Jazzy's binaries;
* the extract equals the rule files wherever a copy of them is at ``../shared/data/rosdep/``;
* every library pinned in ``requirements.txt`` that the package imports but package.xml does not
  declare is named in package.xml's pip-only comment (test_core_purity checks the imports).
"""

from __future__ import annotations

import os
from pathlib import Path
import re
import sys
import xml.etree.ElementTree as ET

from conftest import REPO_ROOT
import pytest
import yaml

EXTRACT = REPO_ROOT / 'test' / 'data' / 'rosdep_extract.yaml'
DEP_TAGS = ('depend', 'build_depend', 'build_export_depend', 'exec_depend', 'test_depend')
#: The libraries package.xml leaves to pip (no rosdep key exists for them), by PyPI name.
PIP_ONLY = (
    'lz4',
    'zstandard',
    'skyfield',
    'skyfield-data',
    'sgp4',
    'ppigrf',
    'pymsis',
    'mcap',
    'dask',
    'distributed',
)


def package_keys(path: Path = REPO_ROOT / 'package.xml') -> list[str]:
    root = ET.parse(path).getroot()
    return [e.text.strip() for tag in DEP_TAGS for e in root.iter(tag) if e.text]


def rules() -> dict[str, object]:
    doc = yaml.safe_load(EXTRACT.read_text(encoding='utf-8'))
    assert isinstance(doc, dict) and doc
    return doc


def is_ros_package(key: str) -> bool:
    """
    Return True if ``key`` is in the ament index of an ament prefix.

    (``AMENT_PREFIX_PATH``, and the venv, where the ROS wheels install their packages).
    """
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p] + [
        sys.prefix
    ]
    return any(
        (Path(p) / 'share' / 'ament_index' / 'resource_index' / 'packages' / key).is_file()
        for p in prefixes
    )


def unresolvable(keys: list[str], extract: dict[str, object]) -> list[str]:
    """
    Return the keys rosdep could not resolve.

    Neither a ROS package nor a rule with an Ubuntu entry.
    """
    bad = []
    for key in keys:
        rule = extract.get(key)
        if is_ros_package(key):
            continue
        if not (isinstance(rule, dict) and 'ubuntu' in rule):
            bad.append(key)
    return bad


def test_every_package_xml_key_resolves() -> None:
    keys = package_keys()
    assert 'rclpy' in keys and 'python3-numpy' in keys  # the parse found the dependencies
    assert len(keys) == len(set(keys)), 'a key is declared twice'
    assert not unresolvable(keys, rules())


def test_the_check_fails_on_the_keys_rosdistro_does_not_have() -> None:
    # the keys package.xml used to declare, which rosdistro has not (the list), and a typo
    missing = [
        'python3-threadpoolctl',
        'python3-lz4',
        'python3-zstandard',
        'python3-skyfield-pip',
        'python3-skyfield-data-pip',
        'python3-sgp4-pip',
        'python3-ppigrf-pip',
        'python3-mcap-pip',
        'python3-mcap-ros2-support-pip',
        'rclpyy',
    ]
    assert unresolvable(missing + ['rclpy', 'python3-numpy'], rules()) == missing


def test_no_unused_keys() -> None:
    # ament_index_python is only used by the tests; mcap_ros2 (mcap-ros2-support) too
    root = ET.parse(REPO_ROOT / 'package.xml').getroot()
    exec_keys = {
        e.text.strip() for tag in ('depend', 'exec_depend') for e in root.iter(tag) if e.text
    }
    assert not exec_keys & {'ament_index_python', 'mcap-ros2-support'}


def _shared_rule_files() -> Path | None:
    for base in (REPO_ROOT.parent, REPO_ROOT.parent.parent):
        d = base / 'shared' / 'data' / 'rosdep'
        if (d / 'python.yaml').is_file() and (d / 'base.yaml').is_file():
            return d
    return None


def test_extract_equals_the_rosdistro_rule_files() -> None:
    d = _shared_rule_files()
    if d is None:
        pytest.skip('no copy of the rosdistro rule files at ../shared/data/rosdep/')
    full: dict[str, object] = {}
    for name in ('base.yaml', 'python.yaml'):
        full.update(yaml.safe_load((d / name).read_text(encoding='utf-8')))
    for key, rule in rules().items():
        assert full.get(key) == rule, key
    # and the pip-only libraries really have no Python key there (system package or -pip); a bare
    # key of that name is something else (base.yaml's lz4 is the command-line tool)
    for pypi in PIP_ONLY:
        assert not {f'python3-{pypi}', f'python3-{pypi}-pip'} & set(full), pypi


def test_pip_only_libraries_are_documented_and_pinned() -> None:
    xml_text = (REPO_ROOT / 'package.xml').read_text(encoding='utf-8')
    comment = next(c for c in re.findall(r'<!--(.*?)-->', xml_text, re.S) if 'pip only' in c)
    pinned = {
        line.split('==')[0].strip().lower()
        for line in (REPO_ROOT / 'requirements.txt').read_text().splitlines()
        if '==' in line and not line.startswith('#')
    }
    readme = (REPO_ROOT / 'README.md').read_text(encoding='utf-8')
    for pypi in PIP_ONLY:
        assert re.search(
            rf'\b{re.escape(pypi)}\b', comment
        ), f"{pypi} not named in package.xml's pip-only comment"
        assert pypi in pinned, f'{pypi} not pinned in requirements.txt'
        assert f'`{pypi}`' in readme, f'{pypi} not listed in the README'
