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
The ament_python template's flake8 test, on the package's Python trees.

``ament_flake8`` with its own configuration (max line 99, google import order, single quotes,
the ament docstring codes); the paths are named so that the check does not depend on the
directory pytest runs in, and a colcon workspace's build/install trees are not linted.
"""

from pathlib import Path

from ament_flake8.main import main_with_errors
import pytest

REPO = Path(__file__).resolve().parents[1]
PATHS = [str(REPO / p) for p in ('ipss_ros', 'test', 'bench', 'setup.py')]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8() -> None:
    rc, errors = main_with_errors(argv=PATHS)
    assert rc == 0, 'Found %d code style errors / warnings:\n' % len(errors) + '\n'.join(errors)


@pytest.mark.linter
def test_flake8_reports_a_finding(tmp_path: Path) -> None:
    bad = tmp_path / 'bad.py'
    bad.write_text('import os\nx = "double quotes and an unused import"\n')
    rc, errors = main_with_errors(argv=[str(bad)])
    assert rc != 0
    assert any('F401' in e for e in errors) and any('Q000' in e for e in errors)
