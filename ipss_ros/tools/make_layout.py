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
Print the 16-cell Thomson layout and its Fig.-14 coverage.

(the source of ``cell_normals`` in config/qsat.yaml).

Usage: ``python -m ipss_ros.tools.make_layout``
"""

from __future__ import annotations

from ipss_ros.core.sun.layout import coulomb_energy, coverage, THOMSON_ENERGY_16, thomson_normals
import numpy as np


def main() -> None:
    normals = thomson_normals(16)
    print(f'# Thomson energy {coulomb_energy(normals):.9f} (known minimum {THOMSON_ENERGY_16})')
    print('cell_normals: [')
    for i, n in enumerate(normals):
        print(f'  {n[0]: .9f}, {n[1]: .9f}, {n[2]: .9f},   # cell {i:2d}')
    print(']')
    for th in (65.0, 75.0, 85.0):
        c = coverage(normals, th)
        hist = ', '.join(f'{k}: {100 * v:.1f} %' for k, v in sorted(c.histogram.items()))
        print(f'# within {th:.0f} deg: min {c.min_cells}, max {c.max_cells} cells ({hist})')


if __name__ == '__main__':
    np.set_printoptions(suppress=True)
    main()
