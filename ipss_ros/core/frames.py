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
Frames, quaternions and rotations shared by every module (numpy only).

Frames (documented once, here):

``b`` — body frame ``qsat_body``
    Origin at the centre of the sphere; X_b forward (along the velocity in the
    nominal Earth-pointing attitude), Y_b along the bias-wheel spin axis, Z_b to
    nadir (Fig. 1 of the paper). Cell normals are given in this frame.
``i`` — inertial frame ``eci``
    Earth-centred inertial, axes of the GCRS (ICRF-aligned, equal to J2000 to
    within tens of milliarcseconds). REP-105 has no inertial frame; this one is ours.
``e`` — Earth-fixed frame ``ecef``
    ITRS, the frame of geodetic latitude/longitude and of the IGRF field.
``o`` — orbit frame ``orbit`` (local-vertical/local-horizontal)
    Z_o to nadir (-r), Y_o along the negative orbit normal (-(r × v)), X_o = Y_o × Z_o,
    i.e. along the velocity for a circular orbit. The nominal attitude is body = orbit.

Conventions:

* Quaternions are scalar-last ``[x, y, z, w]`` (the ROS message order), unit norm.
* ``q_ab`` is the orientation of frame ``b`` with respect to frame ``a`` as in a ROS
  pose: ``v_a = R(q_ab) @ v_b``. So ``q_ib`` (body w.r.t. inertial) is what
  ``nav_msgs/Odometry.pose.pose.orientation`` carries with ``frame_id = eci`` and
  ``child_frame_id = qsat_body``.
* ``dcm_ba`` maps coordinates of frame ``a`` into frame ``b``: ``v_b = dcm_ba @ v_a``;
  hence ``dcm_bi = R(q_ib).T``.
* Euler angles are 3-2-1 (yaw ψ about Z, then pitch θ about the new Y, then roll φ about
  the new X) of the body w.r.t. the orbit frame, as in Fig. 19: ``dcm_bo = R_x(φ) R_y(θ) R_z(ψ)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def normalize(v: ArrayLike) -> FloatArray:
    """Return the unit vectors along the last axis (input must be non-zero)."""
    a = np.asarray(v, dtype=float)
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def quat_normalize(q: ArrayLike) -> FloatArray:
    """Return the unit quaternion with non-negative scalar part (a canonical sign)."""
    a = normalize(q)
    return np.where(a[..., 3:4] < 0.0, -a, a)


def quat_multiply(q1: ArrayLike, q2: ArrayLike) -> FloatArray:
    """Hamilton product ``q1 ⊗ q2`` (scalar last); ``R(q1 ⊗ q2) = R(q1) @ R(q2)``."""
    a = np.asarray(q1, dtype=float)
    b = np.asarray(q2, dtype=float)
    x1, y1, z1, w1 = np.moveaxis(a, -1, 0)
    x2, y2, z2, w2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        axis=-1,
    )


def quat_conjugate(q: ArrayLike) -> FloatArray:
    """Inverse of a unit quaternion."""
    a = np.array(q, dtype=float)
    a[..., :3] *= -1.0
    return a


def quat_to_dcm(q: ArrayLike) -> FloatArray:
    """Rotation matrix ``R(q)`` with ``v_a = R(q_ab) @ v_b`` (shape ``(..., 3, 3)``)."""
    u = normalize(q)
    if u.ndim == 1:
        # one quaternion (the filters' per-step path): the same formulas on Python floats,
        # without the stacking overhead of the broadcasting form below
        x, y, z, w = u.tolist()
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
    x, y, z, w = np.moveaxis(u, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def dcm_to_quat(r: ArrayLike) -> FloatArray:
    """Quaternion ``q`` with ``quat_to_dcm(q) == r`` (Shepperd's method, vectorised)."""
    m = np.asarray(r, dtype=float)
    tr = np.trace(m, axis1=-2, axis2=-1)
    cand = np.stack(
        [
            np.stack(
                [
                    1 + 2 * m[..., 0, 0] - tr,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 2, 1] - m[..., 1, 2],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 1] + m[..., 1, 0],
                    1 + 2 * m[..., 1, 1] - tr,
                    m[..., 1, 2] + m[..., 2, 1],
                    m[..., 0, 2] - m[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 + 2 * m[..., 2, 2] - tr,
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                    1 + tr,
                ],
                -1,
            ),
        ],
        axis=-2,
    )
    diag = np.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], tr], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def quat_rotate(q_ab: ArrayLike, v_b: ArrayLike) -> FloatArray:
    """``v_a = R(q_ab) @ v_b``."""
    return np.einsum('...ij,...j->...i', quat_to_dcm(q_ab), np.asarray(v_b, dtype=float))


def rotvec_to_quat(phi: ArrayLike) -> FloatArray:
    """Quaternion of a rotation vector (axis × angle [rad])."""
    p = np.asarray(phi, dtype=float)
    angle = np.linalg.norm(p, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x with its series near zero
    k = np.where(
        angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48.0
    )
    return np.concatenate([p * k, np.cos(half)], axis=-1)


def quat_to_rotvec(q: ArrayLike) -> FloatArray:
    """Rotation vector (axis × angle [rad], angle in [0, π]) of a quaternion."""
    a = quat_normalize(q)
    s = np.linalg.norm(a[..., :3], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, a[..., 3:4])
    k = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return a[..., :3] * k


def quat_angle_rad(q1: ArrayLike, q2: ArrayLike) -> FloatArray:
    """Angle [rad] of the rotation between two orientations."""
    d = np.abs(np.sum(normalize(q1) * normalize(q2), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def angle_between_rad(u: ArrayLike, v: ArrayLike) -> FloatArray:
    """Angle [rad] between vectors, accurate for small angles (atan2 form)."""
    a = np.asarray(u, dtype=float)
    b = np.asarray(v, dtype=float)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def orbit_frame_dcm(r_i_m: ArrayLike, v_i_m_s: ArrayLike) -> FloatArray:
    """Return ``dcm_oi`` (inertial → orbit) from inertial position [m] and velocity [m/s]."""
    r = np.asarray(r_i_m, dtype=float)
    v = np.asarray(v_i_m_s, dtype=float)
    z = -normalize(r)
    y = -normalize(np.cross(r, v))
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-2)


def euler321_from_dcm(dcm_bo: ArrayLike) -> FloatArray:
    """(roll φ, pitch θ, yaw ψ) [rad] of ``dcm_bo = R_x(φ) R_y(θ) R_z(ψ)``."""
    m = np.asarray(dcm_bo, dtype=float)
    roll = np.arctan2(m[..., 1, 2], m[..., 2, 2])
    pitch = -np.arcsin(np.clip(m[..., 0, 2], -1.0, 1.0))
    yaw = np.arctan2(m[..., 0, 1], m[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def dcm_from_euler321(rpy: ArrayLike) -> FloatArray:
    """``dcm_bo = R_x(φ) R_y(θ) R_z(ψ)`` from (roll, pitch, yaw) [rad] (passive rotations)."""
    a = np.asarray(rpy, dtype=float)
    cr, cp, cy = np.cos(a[..., 0]), np.cos(a[..., 1]), np.cos(a[..., 2])
    sr, sp, sy = np.sin(a[..., 0]), np.sin(a[..., 1]), np.sin(a[..., 2])
    return np.stack(
        [
            np.stack([cp * cy, cp * sy, -sp], -1),
            np.stack([sr * sp * cy - cr * sy, sr * sp * sy + cr * cy, sr * cp], -1),
            np.stack([cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp], -1),
        ],
        axis=-2,
    )


def skew(v: ArrayLike) -> FloatArray:
    """Return the cross-product matrix ``[a]×``, with ``[a]× @ b == cross(a, b)``."""
    a = np.asarray(v, dtype=float)
    if a.ndim == 1:
        x, y, z = a.tolist()
        return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    x, y, z = np.moveaxis(a, -1, 0)
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2
    )


def covariance_6x6(linear_var: float, angular: ArrayLike) -> list[float]:
    """
    Row-major 6×6 covariance of a ROS pose/twist.

    ``linear_var``·I₃ for the linear block and ``angular`` (a 3×3 matrix, or a scalar variance for
    ``angular``·I₃) for the angular block.
    """
    a = np.asarray(angular, dtype=float)
    return covariance_6x6_rows([linear_var], (a if a.ndim == 2 else np.eye(3) * a)[None])[
        0
    ].tolist()


def covariance_6x6_rows(linear_var: ArrayLike, angular: ArrayLike) -> NDArray[np.float64]:
    """:func:`covariance_6x6` for n rows: ``linear_var`` (n,), ``angular`` (n, 3, 3) → (n, 36)."""
    lin = np.asarray(linear_var, dtype=float).reshape(-1)
    c = np.zeros((lin.size, 6, 6))
    c[:, [0, 1, 2], [0, 1, 2]] = lin[:, None]
    c[:, 3:, 3:] = angular
    return c.reshape(lin.size, 36)
