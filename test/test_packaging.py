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
Packaging: the colcon (ament_python) layout, the installed executable, the venv scripts.

``colcon build`` (colcon from PyPI, installed in the venv) runs on a copy of the package
in a temporary workspace ``src/ipss_ros``; the install tree must have what
``ros2 run ipss_ros ipss_driver`` and ``get_package_share_directory('ipss_ros')`` rely on.
Then the *installed* ``ipss_driver`` is started with the installed ``qsat.yaml`` and a
test-side node waits until it appears in the ROS graph, before SIGINT must end it with
exit code 0.
"""

from __future__ import annotations

import ast
import importlib
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys

from conftest import node_env, REPO_ROOT, RosHandle, StartNode
import pytest

#: What a source checkout of the package consists of (copied into the workspace).
PACKAGE_ENTRIES = (
    'package.xml',
    'setup.py',
    'setup.cfg',
    'README.md',
    'LICENSE',
    'resource',
    'ipss_ros',
    'config',
    'bags',
)
#: Upper bound for ``colcon build`` of this one package (about 2 s on a quiet 2-core box).
COLCON_TIMEOUT_S = 180.0
#: Upper bound for the installed node to show up: rclpy start-up (~0.4 s) plus DDS
#: discovery, which can take about 3 s; generous for a loaded CI machine.
COME_UP_TIMEOUT_S = 20.0


def console_scripts() -> dict[str, str]:
    """``CONSOLE_SCRIPTS`` of setup.py as ``{executable: 'module:function'}`` (AST, not exec)."""
    tree = ast.parse((REPO_ROOT / 'setup.py').read_text(encoding='utf-8'))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == 'CONSOLE_SCRIPTS' for t in node.targets
        ):
            entries = ast.literal_eval(node.value)
            return {k.strip(): v.strip() for k, v in (e.split('=', 1) for e in entries)}
    raise AssertionError('setup.py has no CONSOLE_SCRIPTS list')


def find_colcon() -> Path | None:
    """Return the colcon next to this interpreter (the venv's), else the one on PATH."""
    beside = Path(sys.executable).parent / 'colcon'
    if beside.is_file():
        return beside
    found = shutil.which('colcon')
    return Path(found) if found else None


def copy_package(dest: Path) -> None:
    """Copy the package's source files (no caches, no build outputs) to ``dest``."""
    dest.mkdir(parents=True)
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info')
    for name in PACKAGE_ENTRIES:
        src = REPO_ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=ignore)
        elif src.is_file():
            shutil.copy2(src, dest / name)


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``colcon build`` of a copy of the package; returns the workspace's ``install/``."""
    colcon = find_colcon()
    if colcon is None:
        pytest.skip('colcon is not installed (it is pinned in requirements.txt: run `make test`)')
    ws = tmp_path_factory.mktemp('colcon_ws')
    copy_package(ws / 'src' / 'ipss_ros')
    env = dict(os.environ, COLCON_HOME=str(ws / '.colcon_home'))
    log = ws / 'colcon_build.log'
    with open(log, 'wb') as out:
        rc = subprocess.run(
            [str(colcon), 'build', '--base-paths', 'src'],
            cwd=ws,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            timeout=COLCON_TIMEOUT_S,
        ).returncode
    assert rc == 0, f'colcon build failed (exit {rc}):\n' + log.read_text(errors='replace')
    return ws / 'install'


def installed_site_packages(install: Path) -> Path:
    """``install/ipss_ros/lib/pythonX.Y/site-packages`` (what setup.bash puts on PYTHONPATH)."""
    found = sorted((install / 'ipss_ros' / 'lib').glob('python3*/site-packages'))
    assert len(found) == 1, f'expected one site-packages under {install}, found {found}'
    return found[0]


def installed_overrides(install: Path) -> dict[str, str]:
    """
    Return what ``source install/setup.bash`` sets, plus the venv as an ament prefix.

    (so the message packages stay findable). PYTHONPATH holds the install tree only.
    """
    return {
        'PYTHONPATH': str(installed_site_packages(install)),
        'AMENT_PREFIX_PATH': os.pathsep.join([str(install / 'ipss_ros'), sys.prefix]),
    }


def test_colcon_layout(colcon_install: Path) -> None:
    prefix = colcon_install / 'ipss_ros'
    for exe in console_scripts():
        path = prefix / 'lib' / 'ipss_ros' / exe
        assert path.is_file(), f'{path} missing (setup.cfg install_scripts?)'
        assert os.access(path, os.X_OK), f'{path} is not executable'
    assert (
        prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'ipss_ros'
    ).is_file()
    assert (prefix / 'share' / 'ipss_ros' / 'package.xml').is_file()
    assert (prefix / 'share' / 'ipss_ros' / 'LICENSE').is_file()
    assert (prefix / 'share' / 'ipss_ros' / 'config' / 'qsat.yaml').is_file()
    repo_configs = {p.name for p in (REPO_ROOT / 'config').glob('*.yaml')}
    assert {
        p.name for p in (prefix / 'share' / 'ipss_ros' / 'config').glob('*.yaml')
    } == repo_configs
    repo_bags = {
        p.relative_to(REPO_ROOT / 'bags') for p in (REPO_ROOT / 'bags').rglob('*') if p.is_file()
    }
    share_bags = prefix / 'share' / 'ipss_ros' / 'bags'
    assert {p.relative_to(share_bags) for p in share_bags.rglob('*') if p.is_file()} == repo_bags
    assert (
        installed_site_packages(colcon_install) / 'ipss_ros' / 'core' / '__init__.py'
    ).is_file()
    # the shipped albedo maps sit beside the modules, where albedo.PACKAGED_TOMS_FILE looks
    data = installed_site_packages(colcon_install) / 'ipss_ros' / 'data' / 'albedo'
    assert (data / 'toms_reflectivity_1p25x1.npz').is_file() and (data / 'README.md').is_file()


def test_installed_package_is_the_one_imported(colcon_install: Path) -> None:
    # The venv also holds an editable install of the repo; the install tree must win,
    # as it does after `source install/setup.bash`.
    code = (
        'import ipss_ros, ament_index_python as a; '
        "print(ipss_ros.__file__); print(a.get_package_share_directory('ipss_ros'))"
    )
    # cwd outside the repo: `python -c` puts the working directory first on sys.path.
    out = subprocess.run(
        [sys.executable, '-c', code],
        cwd=colcon_install.parent,
        env=node_env(installed_overrides(colcon_install)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    module_file, share = out.stdout.split()
    assert Path(module_file).is_relative_to(colcon_install)
    assert Path(share) == colcon_install / 'ipss_ros' / 'share' / 'ipss_ros'


def test_installed_driver_comes_up_and_exits_cleanly(
    colcon_install: Path, ros: RosHandle, start_node: StartNode
) -> None:
    prefix = colcon_install / 'ipss_ros'
    exe = prefix / 'lib' / 'ipss_ros' / 'ipss_driver'
    params = prefix / 'share' / 'ipss_ros' / 'config' / 'qsat.yaml'
    # The overrides replace the PYTHONPATH start_node would give (the repo) by the install tree.
    node = start_node(
        [str(exe)],
        params_file=params,
        env=installed_overrides(colcon_install),
        cwd=colcon_install.parent,
    )

    def up() -> bool:
        names = {name for name, _ in ros.node.get_node_names_and_namespaces()}
        return (
            'ipss_driver' in names
            or ros.node.count_publishers('/diagnostics') > 0
            or node.proc.poll() is not None
        )

    ros.spin_until(up, COME_UP_TIMEOUT_S)
    assert (
        node.proc.poll() is None
    ), f'installed ipss_driver exited with {node.proc.returncode}:\n{node.log_text()}'
    assert (
        up()
    ), f'ipss_driver not seen in the graph within {COME_UP_TIMEOUT_S} s:\n{node.log_text()}'
    assert node.stop(signal.SIGINT) == 0, node.log_text()


def test_console_scripts_resolve() -> None:
    for exe, target in console_scripts().items():
        module, _, func = target.partition(':')
        assert callable(getattr(importlib.import_module(module), func)), f'{exe} -> {target}'


def test_venv_has_console_scripts() -> None:
    venv = REPO_ROOT / '.venv'
    if Path(sys.prefix).resolve() != venv.resolve():
        pytest.skip('not running in the project venv (.venv); `make venv` installs the scripts')
    bin_dir = Path(sys.prefix) / 'bin'
    missing = [exe for exe in console_scripts() if not os.access(bin_dir / exe, os.X_OK)]
    assert not missing, f'{missing} not in .venv/bin: run `make venv`'


#: The executables ``ros2 run ipss_ros <name>`` must find besides the nodes: the offline tools and
#: the managed (lifecycle) forms of the driver and the attitude node.
REQUIRED_EXECUTABLES = (
    'bag_process',
    'evaluate',
    'csv_import',
    'bag_recover',
    'ipss_driver_managed',
    'sun_mag_attitude_managed',
)


def test_tools_and_managed_nodes_are_console_scripts() -> None:
    scripts = console_scripts()
    assert set(REQUIRED_EXECUTABLES) <= set(scripts), set(REQUIRED_EXECUTABLES) - set(scripts)
    bin_dir = Path(sys.prefix) / 'bin'
    if Path(sys.prefix).resolve() != (REPO_ROOT / '.venv').resolve():
        pytest.skip('not running in the project venv (.venv)')
    for exe in ('bag_process', 'evaluate', 'csv_import', 'bag_recover'):
        out = subprocess.run(
            [str(bin_dir / exe), '--help'], capture_output=True, text=True, timeout=120
        )
        assert out.returncode == 0 and 'usage' in out.stdout, (exe, out.stderr[-2000:])
