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

"""The ament_python template's pep257 test (``ament_pep257``, the ament convention)."""

from pathlib import Path

from ament_pep257.main import main
import pytest

REPO = Path(__file__).resolve().parents[1]
PATHS = [str(REPO / p) for p in ('ipss_ros', 'test', 'bench', 'setup.py')]


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257() -> None:
    rc = main(argv=PATHS)
    assert rc == 0, 'Found code style errors / warnings'


@pytest.mark.linter
def test_pep257_reports_a_finding(tmp_path: Path) -> None:
    bad = tmp_path / 'bad.py'
    bad.write_text('def f():\n    """Returns nothing"""\n')
    assert main(argv=[str(bad)]) != 0
