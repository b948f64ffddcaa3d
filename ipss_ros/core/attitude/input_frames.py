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
The frames of the attitude inputs.

Which ``header.frame_id`` each input may carry, and the conversion of the accepted ones into the
frames the attitude pipeline works in.

* ``ipss/sun_vector``, ``ipss/sun_quality``, ``magnetorquer/dipole``: the body frame only.
* ``magnetometer``: the body frame, or the magnetometer's own frame
  (``magnetometer_frame_id``), rotated into the body frame with the mounting quaternion
  ``q_bm`` (``v_b = R(q_bm) v_m``, ``[x, y, z, w]``: the sensor frame's orientation in the body
  frame, as a static transform body → sensor gives it).
* ``gnss/odom`` (``nav_msgs/Odometry``): ``header.frame_id`` the inertial frame (GCRS axes) or the
  Earth-fixed frame (ITRS, what a GNSS receiver reports). The Odometry twist is expressed in
  ``child_frame_id``, so the child must be the GNSS fix frame ``gnss_frame_id``: at the
  satellite, axes parallel to ``header.frame_id`` — then ``twist.linear`` is the velocity w.r.t.
  the header frame in its axes, as a receiver reports it. An Earth-fixed fix is converted with
  the simulator's own Earth-rotation model (:func:`ipss_ros.core.world.ephemeris.ecef_to_eci`:
  skyfield's ITRS rotation, ``v_i = dcm_eiᵀ (v_e + ω⊕ × r_e)``).

Anything else raises :class:`InputError` with reason ``wrong_frame`` (the node counts and drops
it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import quat_to_dcm
from ipss_ros.core.world import ephemeris
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
#: The reason of every frame rejection.
WRONG_FRAME = 'wrong_frame'


@dataclass(frozen=True)
class InputFrames:
    """
    The accepted input frames (see the module docstring); validated on construction.

    :param body_frame_id: the body frame (``qsat_body``).
    :param inertial_frame_id: the inertial frame, GCRS axes (``eci``).
    :param ecef_frame_id: the Earth-fixed frame, ITRS (``ecef``); ``''`` = not accepted.
    :param gnss_frame_id: the ``child_frame_id`` of ``gnss/odom`` (``qsat_gnss``).
    :param magnetometer_frame_id: the magnetometer's frame; ``''`` = body frame only.
    :param magnetometer_q_bm: the magnetometer frame's orientation in the body frame, ``[x, y, z,
        w]`` (unit).
    """

    body_frame_id: str
    inertial_frame_id: str
    ecef_frame_id: str
    gnss_frame_id: str
    magnetometer_frame_id: str
    magnetometer_q_bm: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    dcm_bm: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for key in ('body_frame_id', 'inertial_frame_id', 'gnss_frame_id'):
            if not getattr(self, key):
                raise ConfigError(key, 'must not be empty')
        named = {
            k: getattr(self, k)
            for k in (
                'body_frame_id',
                'inertial_frame_id',
                'ecef_frame_id',
                'gnss_frame_id',
                'magnetometer_frame_id',
            )
            if getattr(self, k)
        }
        if len(set(named.values())) != len(named):
            key = next(k for k, v in named.items() if list(named.values()).count(v) > 1)
            raise ConfigError(key, f'{named[key]!r} names two different frames ({named})')
        q = np.asarray(self.magnetometer_q_bm, dtype=float)
        if (
            q.shape != (4,)
            or not np.all(np.isfinite(q))
            or not math.isclose(float(np.linalg.norm(q)), 1.0, abs_tol=1e-6)
        ):
            raise ConfigError(
                'magnetometer_q_bm', f'expected a unit quaternion [x, y, z, w], got {q.tolist()}'
            )
        dcm = quat_to_dcm(q / np.linalg.norm(q))
        dcm.setflags(write=False)
        object.__setattr__(self, 'dcm_bm', dcm)

    def check_body(self, topic: str, frame_id: str) -> None:
        """
        Return a body-frame input (sun vector, sun quality, dipole command).

        :raises InputError: ``wrong_frame`` if ``frame_id`` is not the body frame.
        """
        if frame_id != self.body_frame_id:
            raise InputError(
                WRONG_FRAME, f'{topic}: frame_id {frame_id!r}, expected {self.body_frame_id!r}'
            )

    def field_to_body(self, frame_id: str, b_t: ArrayLike) -> FloatArray:
        """
        Return a magnetometer reading [T] in the body frame.

        :raises InputError: ``wrong_frame`` if ``frame_id`` is neither the body nor the
            magnetometer frame.
        """
        b = np.asarray(b_t, dtype=float)
        if frame_id == self.body_frame_id:
            return b
        if self.magnetometer_frame_id and frame_id == self.magnetometer_frame_id:
            return self.dcm_bm @ b
        expected = [f for f in (self.body_frame_id, self.magnetometer_frame_id) if f]
        raise InputError(
            WRONG_FRAME, f'magnetometer: frame_id {frame_id!r}, expected one of {expected}'
        )

    def orbit_fix_to_inertial(
        self,
        *,
        stamp_ns: int,
        frame_id: str,
        child_frame_id: str,
        r_m: ArrayLike,
        v_m_s: ArrayLike,
    ) -> tuple[FloatArray, FloatArray]:
        """
        Return a GNSS fix.

        (position [m], velocity [m/s] in ``frame_id``) as ``(r_i_m, v_i_m_s)``, inertial.

        :raises InputError: ``wrong_frame`` for another frame or child frame.
        """
        if child_frame_id != self.gnss_frame_id:
            raise InputError(
                WRONG_FRAME,
                f'gnss/odom: child_frame_id {child_frame_id!r}, expected {self.gnss_frame_id!r} '
                '(the twist is expressed in the child frame: axes parallel to frame_id)',
            )
        r = np.asarray(r_m, dtype=float)
        v = np.asarray(v_m_s, dtype=float)
        if frame_id == self.inertial_frame_id:
            return r, v
        if self.ecef_frame_id and frame_id == self.ecef_frame_id:
            r_i, v_i = ephemeris.ecef_to_eci(
                np.array([stamp_ns], dtype=np.int64), r[None], v[None]
            )
            return r_i[0], v_i[0]
        expected = [f for f in (self.inertial_frame_id, self.ecef_frame_id) if f]
        raise InputError(
            WRONG_FRAME, f'gnss/odom: frame_id {frame_id!r}, expected one of {expected}'
        )
