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
The copyright check of the ament_python template, done here.

``ament_copyright`` is not on the package registries this project installs from, so this test
does what its ``apache2`` check does: every Python source file starts (after an optional
shebang) with a ``Copyright <year> <holder>`` line and the Apache-2.0 header; the license
matches ``package.xml`` and ``LICENSE`` is the Apache License 2.0 text.
"""

from pathlib import Path
import re
import xml.etree.ElementTree as ET

import pytest

REPO = Path(__file__).resolve().parents[1]
TREES = ('ipss_ros', 'test', 'bench')

#: The Apache-2.0 header as ament_copyright's ``apache2`` license writes it (after the
#: copyright line), one ``#`` comment line per entry.
APACHE2_HEADER = [
    'Licensed under the Apache License, Version 2.0 (the "License");',
    'you may not use this file except in compliance with the License.',
    'You may obtain a copy of the License at',
    '',
    '    http://www.apache.org/licenses/LICENSE-2.0',
    '',
    'Unless required by applicable law or agreed to in writing, software',
    'distributed under the License is distributed on an "AS IS" BASIS,',
    'WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.',
    'See the License for the specific language governing permissions and',
    'limitations under the License.',
]
COPYRIGHT = re.compile(r'^# Copyright (19|20)\d\d(-(19|20)\d\d)? \S.*$')


def header_problem(path: Path) -> str | None:
    """Return what is wrong with the copyright header of ``path``, or None."""
    lines = path.read_text(encoding='utf-8').split('\n')
    if lines and lines[0].startswith('#!'):
        lines = lines[1:]
    if not lines or not COPYRIGHT.match(lines[0]):
        return f'{path}: no "# Copyright <year> <holder>" first line'
    want = ['#'] + [('# ' + t) if t else '#' for t in APACHE2_HEADER]
    if lines[1:1 + len(want)] != want:
        return f'{path}: the Apache-2.0 header does not follow the copyright line'
    return None


def sources() -> list[Path]:
    """Return the Python files of the package's trees and setup.py."""
    return sorted(p for t in TREES for p in (REPO / t).rglob('*.py')) + [REPO / 'setup.py']


@pytest.mark.copyright
@pytest.mark.linter
def test_copyright() -> None:
    problems = [p for p in map(header_problem, sources()) if p]
    assert not problems, '\n'.join(problems)


@pytest.mark.linter
def test_license_is_apache2_everywhere() -> None:
    assert ET.parse(REPO / 'package.xml').getroot().findtext('license') == 'Apache-2.0'
    text = (REPO / 'LICENSE').read_text(encoding='utf-8')
    assert 'Apache License' in text and 'Version 2.0, January 2004' in text
    assert re.search(r"license\s*=\s*'Apache-2.0'", (REPO / 'setup.py').read_text())


@pytest.mark.linter
def test_the_check_finds_a_missing_or_altered_header(tmp_path: Path) -> None:
    good = sources()[0].read_text(encoding='utf-8')
    none = tmp_path / 'none.py'
    none.write_text('"""No header."""\n')
    altered = tmp_path / 'altered.py'
    altered.write_text(good.replace('WITHOUT WARRANTIES', 'WITH WARRANTIES', 1))
    shebang = tmp_path / 'shebang.py'
    shebang.write_text('#!/usr/bin/env python3\n' + good)
    assert 'no "# Copyright' in header_problem(none)
    assert 'Apache-2.0 header' in header_problem(altered)
    assert header_problem(shebang) is None
