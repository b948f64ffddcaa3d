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
What the IPSS cells see of the Earth, from a known attitude and position.

(paper §3.1.4, Figs. 9–13).

With the attitude ``q_ib`` and the position ``r_i_m`` known (the ``sun_mag_attitude`` output and
the GNSS fix), the Earth disc and its sunlit part are known in the body frame: the disc is the
cap of half-angle ``asin(R / |r|)`` around nadir, the terminator follows from the Sun (skyfield,
:mod:`ipss_ros.core.world.ephemeris`). :class:`AlbedoPredictor` integrates the reflectivity map
over that sunlit visible cap with the simulator's own integration
(:class:`ipss_ros.core.world.albedo.AlbedoModel`, the cells' Kelly response of
:func:`ipss_ros.core.sun.cell_model.relative_response`), which gives each cell's predicted
albedo irradiance ratio: the known term the estimator fits inside its model
(:mod:`ipss_ros.core.sun.estimator`), or, for attitude-aided culling, the cells that see the
sunlit Earth (the paper's "yellow region" of Fig. 12 from the real geometry).

The ratio is evaluated at the reference temperature ``T0`` (the Kelly response divided by
``I_max`` changes by < 1 % over −25…60 °C) and scaled by the Sun-distance factor, as the
simulator does; the estimator turns it into a current with the frame's own ``I_max(T)``.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import quat_to_dcm
from ipss_ros.core.sun.cell_model import CellParams, relative_response
from ipss_ros.core.world import ephemeris
from ipss_ros.core.world.albedo import AlbedoModel, EARTH_RADIUS_M, ReflectivityMap
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Default culling threshold: a cell whose predicted albedo irradiance exceeds this fraction of
#: the normal-incidence solar irradiance "sees the sunlit Earth" (1 % of I_max ≈ 1.7 mA, about
#: the 1σ model error of the residual test; the paper's threshold current is 12.5 mA).
DEFAULT_CULL_RATIO = 0.01


@dataclass(frozen=True)
class EarthView:
    """
    The Earth as the cells see it at one epoch (body frame ``b``).

    :ivar albedo_ratio: ``(n_cells,)`` predicted albedo irradiance per cell, a fraction of the
        normal-incidence solar irradiance, through the cell's angular response.
    :ivar sees_sunlit_earth: ``(n_cells,)`` ``albedo_ratio > cull_ratio``.
    :ivar nadir_b: unit nadir direction.
    :ivar disc_half_angle_rad: angular radius of the Earth disc, ``asin(R / |r|)``.
    :ivar sun_b: unit satellite → Sun direction predicted from the attitude and the ephemeris.
    :ivar sun_visible_fraction: visible fraction of the solar disc (0 umbra, 1 full sun).
    """

    albedo_ratio: FloatArray
    sees_sunlit_earth: BoolArray
    nadir_b: FloatArray
    disc_half_angle_rad: float
    sun_b: FloatArray
    sun_visible_fraction: float


class AlbedoPredictor:
    """
    Per-cell albedo prediction for one cell layout and one reflectivity map.

    :param cells: the cell model (nominal normals, Kelly response).
    :param refl_map: the estimator's reflectivity map (e.g. the TOMS mean map).
    :param cull_ratio: threshold of :attr:`EarthView.sees_sunlit_earth` (fraction, ≥ 0).
    """

    def __init__(
        self,
        cells: CellParams,
        refl_map: ReflectivityMap,
        *,
        cull_ratio: float = DEFAULT_CULL_RATIO,
    ) -> None:
        if not (math.isfinite(cull_ratio) and cull_ratio >= 0.0):
            raise ConfigError('albedo_cull_ratio', f'must be finite and >= 0, got {cull_ratio}')
        self.cells = cells
        self.cull_ratio = float(cull_ratio)
        self.model = AlbedoModel(refl_map)
        t0 = cells.t0_c
        self._response = lambda c: relative_response(cells, c.T, t0).T

    def views(self, *, stamp_ns: ArrayLike, r_i_m: ArrayLike, q_ib: ArrayLike) -> list[EarthView]:
        """
        :class:`EarthView` for N epochs (one ephemeris evaluation for all).

        :param stamp_ns: ``(N,)`` stamps [ns, UTC].
        :param r_i_m: ``(N, 3)`` satellite positions, inertial [m].
        :param q_ib: ``(N, 4)`` attitude quaternions ``[x, y, z, w]``, body w.r.t. inertial
            (``v_i = R(q_ib) v_b``).
        :raises InputError: a position not above the Earth, or a non-unit quaternion.
        """
        st = ephemeris.as_stamps_ns(stamp_ns)
        r = np.asarray(r_i_m, dtype=float).reshape(-1, 3)
        q = np.asarray(q_ib, dtype=float).reshape(-1, 4)
        if not (r.shape[0] == q.shape[0] == st.shape[0]):
            raise ValueError(
                f'stamp_ns {st.shape}, r_i_m {r.shape} and q_ib {q.shape} must have one row per '
                'epoch'
            )
        qn = np.linalg.norm(q, axis=1)
        if not np.all(np.isfinite(qn) & (np.abs(qn - 1.0) < 1e-3)):
            raise InputError('attitude', 'q_ib must be a finite unit quaternion')
        rn = np.linalg.norm(r, axis=1)
        if not np.all(np.isfinite(rn) & (rn > EARTH_RADIUS_M)):
            raise InputError('position', "r_i_m must be finite and above the Earth's surface")
        table = ephemeris.ephemeris_table(st)
        dcm_ei = table.dcm_ei
        visible = ephemeris.eclipse_fraction(st, r, sun_i_m=table.sun_i_m, dcm_ei=dcm_ei)
        irr = ephemeris.solar_irradiance_ratio(st, r_i_m=r, sun_i_m=table.sun_i_m)
        sun_sat_i = table.sun_i_m - r
        sun_sat_i /= np.linalg.norm(sun_sat_i, axis=1, keepdims=True)
        earth_sun_i = table.sun_i_m / np.linalg.norm(table.sun_i_m, axis=1, keepdims=True)
        normals_b = self.cells.normals_b
        out = []
        for k in range(st.shape[0]):
            dcm_bi = quat_to_dcm(q[k] / qn[k]).T
            dcm_eb = dcm_ei[k] @ dcm_bi.T
            alb = self.model.irradiance(
                r_sat_e_m=dcm_ei[k] @ r[k],
                sun_dir_e=dcm_ei[k] @ earth_sun_i[k],
                normals_e=normals_b @ dcm_eb.T,
                response=self._response,
                sun_distance_ratio_sq=float(irr[k]),
            )
            ratio = alb.cell_ratio[0]
            ratio.setflags(write=False)
            out.append(
                EarthView(
                    albedo_ratio=ratio,
                    sees_sunlit_earth=ratio > self.cull_ratio,
                    nadir_b=dcm_bi @ (-r[k] / rn[k]),
                    disc_half_angle_rad=math.asin(EARTH_RADIUS_M / rn[k]),
                    sun_b=dcm_bi @ sun_sat_i[k],
                    sun_visible_fraction=float(visible[k]),
                )
            )
        return out

    def view(self, *, stamp_ns: int, r_i_m: ArrayLike, q_ib: ArrayLike) -> EarthView:
        """:meth:`views` for one epoch."""
        return self.views(
            stamp_ns=np.array([stamp_ns], dtype=np.int64),
            r_i_m=np.reshape(r_i_m, (1, 3)),
            q_ib=np.reshape(q_ib, (1, 4)),
        )[0]


def sun_visible_fraction(*, stamp_ns: int, r_i_m: ArrayLike) -> float:
    """
    Visible fraction of the solar disc from the orbit geometry alone (0 umbra, 1 full sun).

    :param stamp_ns: stamp [ns, UTC].
    :param r_i_m: ``(3,)`` satellite position, inertial [m].
    :raises InputError: a position inside the Earth.
    """
    return float(
        ephemeris.eclipse_fraction(
            np.array([stamp_ns], dtype=np.int64), np.reshape(r_i_m, (1, 3))
        )[0]
    )
