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

"""The 6x6 covariance layout shared by the nodes and the bag tools (ipss_ros.core.frames)."""

from __future__ import annotations

from ipss_ros.core.frames import covariance_6x6
import numpy as np
from scipy.linalg import block_diag


def test_covariance_6x6_is_the_row_major_block_diagonal() -> None:
    # independent construction: scipy's block_diag, row-major as ROS stores covariance[36]
    rot = np.array([[1.0, 0.1, 0.2], [0.1, 2.0, 0.3], [0.2, 0.3, 3.0]])
    np.testing.assert_array_equal(
        covariance_6x6(25.0, rot), block_diag(25.0 * np.eye(3), rot).ravel()
    )
    # a scalar angular variance fills the whole diagonal of its block (x, y and z alike)
    np.testing.assert_array_equal(
        covariance_6x6(25.0, 1e9), np.diag([25.0, 25.0, 25.0, 1e9, 1e9, 1e9]).ravel()
    )
