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
