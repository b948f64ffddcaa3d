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
The numpy core stays ROS-free, and package.xml declares what the package imports.

Checks, all from the source tree (no node is started):

* every module under ``ipss_ros/core`` imports neither rclpy nor any ROS message or
  interface package (AST scan, relative imports resolved, literal ``import_module``
  / ``__import__`` calls included), and nothing outside the stdlib, the allowed
  science libraries and ``ipss_ros.core`` itself;
* importing every ``ipss_ros.core`` module in a fresh interpreter leaves no ROS module
  in ``sys.modules`` (catches indirect imports through a third-party module);
* every non-stdlib module imported anywhere under ``ipss_ros/`` maps, through the
  explicit tables below, to an ``<exec_depend>`` of package.xml, or (a library without a
  rosdep key) to a name in package.xml's pip-only comment.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
import json
from pathlib import Path
import re
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET

REPO_ROOT = Path(__file__).resolve().parents[1]
PKG_DIR = REPO_ROOT / 'ipss_ros'
CORE_DIR = PKG_DIR / 'core'

#: Third-party top-level modules ``ipss_ros.core`` may import: numpy, scipy and the
#: well-kept science libraries (``skyfield_data`` ships the ephemeris offline), plus
#: PyYAML for reading plain scenario/config files and numba (the compiled sun estimator and
#: MEKF kernels) and pymsis (NRLMSIS atmosphere density of the simulator's drag torque).
CORE_ALLOWED = frozenset(
    {'numpy', 'scipy', 'skyfield', 'skyfield_data', 'sgp4', 'ppigrf', 'yaml', 'numba', 'pymsis'}
)

#: Import name -> package.xml key for the non-ROS libraries with a rosdep key (test_rosdep checks
#: that each resolves). ROS packages (``rclpy``, ``*_msgs``, ``*_interfaces``,
#: ``ament_index_python``) use their own name as key.
IMPORT_TO_ROSDEP = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'numba': 'python3-numba',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'tqdm': 'python3-tqdm',
    'rosbags': 'python3-rosbags-pip',
    'mcap_ros2': 'mcap-ros2-support',
}
#: Import name -> PyPI name of the libraries without a rosdep key: not in package.xml, pinned in
#: requirements.txt and named in package.xml's pip-only comment (test_rosdep).
PIP_ONLY_IMPORTS = {
    'skyfield': 'skyfield',
    'skyfield_data': 'skyfield-data',
    'sgp4': 'sgp4',
    'ppigrf': 'ppigrf',
    'mcap': 'mcap',
    'lz4': 'lz4',
    'zstandard': 'zstandard',
    'pymsis': 'pymsis',
    'dask': 'dask',
    'distributed': 'distributed',
}
ROS_SELF_NAMED = frozenset({'rclpy', 'ament_index_python'})


def is_ros_module(name: str) -> bool:
    """Return True for rclpy, ROS message/interface packages and the ROS middleware layers."""
    top = name.split('.', 1)[0]
    return (
        top in {'rclpy', 'rcl', 'rmw', 'rpyutils'}
        or top.endswith(('_msgs', '_interfaces'))
        or top.startswith(('rosidl_', 'rcl_', 'rmw_', 'ament_'))
    )


def module_name(path: Path) -> str:
    """Dotted module name of a file under the repo root."""
    parts = list(path.relative_to(REPO_ROOT).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def imports_of(path: Path, source: str | None = None) -> Iterator[tuple[str, int]]:
    """
    Absolute names of the modules ``path`` imports, with their line numbers.

    Relative imports are resolved against the file's package; a literal
    ``importlib.import_module('x')`` or ``__import__('x')`` counts as an import.
    ``source`` replaces the file's text (for the scanner's self-test).
    """
    text = path.read_text(encoding='utf-8') if source is None else source
    tree = ast.parse(text, filename=str(path))
    mod = module_name(path)
    package = mod if path.name == '__init__.py' else mod.rpartition('.')[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')
                base = base[: len(base) - (node.level - 1)]
                target = '.'.join(base + ([node.module] if node.module else []))
                names = [target] if node.module else [f'{target}.{a.name}' for a in node.names]
                for name in names:
                    yield name, node.lineno
            elif node.module:
                yield node.module, node.lineno
        elif isinstance(node, ast.Call) and node.args:
            func = node.func
            called = (
                func.id
                if isinstance(func, ast.Name)
                else func.attr if isinstance(func, ast.Attribute) else ''
            )
            arg = node.args[0]
            if (
                called in {'import_module', '__import__'}
                and isinstance(arg, ast.Constant)
                and isinstance(arg.value, str)
            ):
                yield arg.value, node.lineno


def python_files(root: Path) -> list[Path]:
    """Every ``.py`` file below ``root``, sorted."""
    return sorted(p for p in root.rglob('*.py') if '__pycache__' not in p.parts)


def test_core_has_modules() -> None:
    # Guards the scans below against passing vacuously on a moved or empty directory.
    assert (CORE_DIR / '__init__.py').is_file()
    assert len(python_files(CORE_DIR)) >= 2


def test_core_imports_no_ros() -> None:
    bad = [
        f'{p.relative_to(REPO_ROOT)}:{line}: {name}'
        for p in python_files(CORE_DIR)
        for name, line in imports_of(p)
        if is_ros_module(name)
    ]
    assert not bad, 'ipss_ros/core must not import ROS modules:\n' + '\n'.join(bad)


def test_core_imports_only_stdlib_science_and_core() -> None:
    bad = []
    for p in python_files(CORE_DIR):
        for name, line in imports_of(p):
            top = name.split('.', 1)[0]
            if top in sys.stdlib_module_names or top in CORE_ALLOWED:
                continue
            if name == 'ipss_ros.core' or name.startswith('ipss_ros.core.'):
                continue
            bad.append(f'{p.relative_to(REPO_ROOT)}:{line}: {name}')
    assert not bad, (
        'ipss_ros/core may import only the stdlib, '
        f'{sorted(CORE_ALLOWED)} and ipss_ros.core:\n' + '\n'.join(bad)
    )


def test_importing_core_loads_no_ros_module() -> None:
    code = textwrap.dedent(f"""
        import importlib, json, pkgutil, sys
        sys.path.insert(0, {str(REPO_ROOT)!r})
        import ipss_ros.core as core
        names = sorted(m.name for m in pkgutil.walk_packages(core.__path__, 'ipss_ros.core.'))
        for name in names:
            importlib.import_module(name)
        print(json.dumps({{'imported': names, 'loaded': sorted(sys.modules)}}))
    """)
    out = subprocess.run(
        [sys.executable, '-c', code], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result['imported'], 'no ipss_ros.core module was found to import'
    ros = sorted({m.split('.', 1)[0] for m in result['loaded'] if is_ros_module(m)})
    assert not ros, f'importing ipss_ros.core loaded ROS packages: {ros}'
    assert 'ipss_ros.nodes' not in result['loaded']


def exec_depends() -> set[str]:
    """Return the ``<exec_depend>`` keys of package.xml."""
    root = ET.parse(REPO_ROOT / 'package.xml').getroot()
    keys = {e.text.strip() for e in root.iter('exec_depend') if e.text}
    keys |= {e.text.strip() for e in root.iter('depend') if e.text}
    return keys


def pip_only_comment() -> set[str]:
    """Return the words of package.xml's pip-only comment (the libraries rosdep has no key for)."""
    text = (REPO_ROOT / 'package.xml').read_text(encoding='utf-8')
    comments = [c for c in re.findall(r'<!--(.*?)-->', text, re.S) if 'pip only' in c]
    return set(re.findall(r'[A-Za-z0-9_-]+', ' '.join(comments)))


def test_package_xml_declares_every_import() -> None:
    declared = exec_depends()
    pip_only = pip_only_comment()
    missing, unknown = [], []
    for p in python_files(PKG_DIR):
        for name, line in imports_of(p):
            top = name.split('.', 1)[0]
            if top in sys.stdlib_module_names or top == 'ipss_ros':
                continue
            where = f'{p.relative_to(REPO_ROOT)}:{line}: {name}'
            if top in PIP_ONLY_IMPORTS:
                if PIP_ONLY_IMPORTS[top] not in pip_only:
                    missing.append(
                        f"{where}: {PIP_ONLY_IMPORTS[top]} is not named in package.xml's "
                        'pip-only comment'
                    )
                continue
            if top in IMPORT_TO_ROSDEP:
                key = IMPORT_TO_ROSDEP[top]
            elif top in ROS_SELF_NAMED or top.endswith(('_msgs', '_interfaces')):
                key = top
            else:
                unknown.append(where)
                continue
            if key not in declared:
                missing.append(f'{where} needs <exec_depend>{key}</exec_depend>')
    problems = []
    if unknown:
        problems.append(
            'imports with no package.xml key in IMPORT_TO_ROSDEP '
            '(add the key there and to package.xml):\n' + '\n'.join(unknown)
        )
    if missing:
        problems.append('package.xml lacks exec_depends:\n' + '\n'.join(missing))
    assert not problems, '\n'.join(problems)


def test_package_xml_is_valid_format_3() -> None:
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(REPO_ROOT / 'package.xml'))
    pkg.validate()
    assert pkg.package_format == 3
    assert pkg.name == 'ipss_ros'
    assert [e.tagname for e in pkg.exports if e.tagname == 'build_type'] == ['build_type']
    assert next(e.content for e in pkg.exports if e.tagname == 'build_type') == 'ament_python'
    assert 'python3-pytest' in {d.name for d in pkg.test_depends}


def test_scanner_resolves_relative_and_dynamic_imports() -> None:
    # Self-test of imports_of() on synthetic source placed (virtually) in ipss_ros/core.
    src = (
        'from . import frames\nfrom .. import nodes\nfrom ..nodes.x import y\n'
        "import importlib\nimportlib.import_module('rclpy.node')\n__import__('std_msgs')\n"
    )
    names = {n for n, _ in imports_of(CORE_DIR / 'probe.py', source=src)}
    assert names == {
        'ipss_ros.core.frames',
        'ipss_ros.nodes',
        'ipss_ros.nodes.x',
        'importlib',
        'rclpy.node',
        'std_msgs',
    }
    assert {n for n in names if is_ros_module(n)} == {'rclpy.node', 'std_msgs'}
