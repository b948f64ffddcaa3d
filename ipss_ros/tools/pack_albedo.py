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
Pack the TOMS-EP reflectivity maps into the package data file (``ipss_ros/data/albedo/``).

Usage: ``python -m ipss_ros.tools.pack_albedo MEAN.dat STD.dat [OUT.npz]``

Reads the Earth Albedo Toolbox / Basilisk files (``earthReflectivity{Mean,Std}_1p25x1.dat``,
288 × 180, percent) with :func:`ipss_ros.core.world.albedo.load_toms_map` and writes them with
:func:`~ipss_ros.core.world.albedo.pack_toms_map` (uint16, 7.6e-6 rounding); OUT defaults to
the shipped file. Prints the largest rounding error of each layer.
"""

from __future__ import annotations

import argparse
import sys

from ipss_ros.core.errors import ConfigError
from ipss_ros.core.world.albedo import (
    load_packaged_toms_map,
    load_toms_map,
    pack_toms_map,
    PACKAGED_TOMS_FILE,
)
import numpy as np


def main(argv: list[str] | None = None) -> int:
    """Console entry point; returns the exit code (2 on a bad input file)."""
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument('mean', help='TOMS mean reflectivity map (.dat, percent)')
    ap.add_argument('std', help='TOMS standard-deviation map (.dat, percent)')
    ap.add_argument('out', nargs='?', default=str(PACKAGED_TOMS_FILE), help='packed output (.npz)')
    a = ap.parse_args(argv)
    try:
        src = load_toms_map(a.mean, a.std)
    except ConfigError as err:
        print(f'error: {err}', file=sys.stderr)
        return 2
    pack_toms_map(src, a.out)
    back = load_packaged_toms_map(a.out)
    assert src.std is not None and back.std is not None
    print(
        f'wrote {a.out}: max rounding error mean '
        f'{np.max(np.abs(back.reflectivity - src.reflectivity)):.2e}, '
        f'std {np.max(np.abs(back.std - src.std)):.2e} (fraction)'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
