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

from collections.abc import Sequence
from dataclasses import dataclass
import math
from typing import Any, NamedTuple

from ipss_ros.core.errors import ConfigError, InputError
from ipss_ros.core.frames import quat_to_dcm
from ipss_ros.core.sun.cell_model import CellParams, relative_response
from ipss_ros.core.sun.kernel import DEGENERATE_GEOMETRY, ECLIPSE, TOO_FEW_CELLS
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


#: Largest accepted deviation of an attitude quaternion's norm from 1.
QUAT_NORM_TOL = 1e-3


def check_attitude(q_ib: Sequence[float]) -> tuple[float, float, float, float]:
    """
    Return an attitude quaternion ``[x, y, z, w]`` normalised, or raise.

    :raises InputError: ``bad_value``: not finite, or its norm more than :data:`QUAT_NORM_TOL`
        from 1.
    """
    x, y, z, w = (float(c) for c in q_ib)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not (math.isfinite(norm) and abs(norm - 1.0) < QUAT_NORM_TOL):
        raise InputError('bad_value', f'orientation {[x, y, z, w]} is not a unit quaternion')
    return (x / norm, y / norm, z / norm, w / norm)


def check_fix(r_m: Sequence[float], v_m_s: Sequence[float]) -> None:
    """
    Raise unless a fix is finite and above the Earth's surface.

    :raises InputError: ``bad_value``.
    """
    rx, ry, rz = (float(c) for c in r_m)
    vx, vy, vz = (float(c) for c in v_m_s)
    # a sum of finite components is finite (components of ~1e308 are no orbit either)
    if not math.isfinite(rx + ry + rz + vx + vy + vz) or math.hypot(rx, ry, rz) <= EARTH_RADIUS_M:
        raise InputError(
            'bad_value',
            f'position {[rx, ry, rz]} m / velocity {[vx, vy, vz]} m/s is not an orbit',
        )


class AidLookup(NamedTuple):
    """
    What the cached prediction gives one frame (:meth:`AlbedoAid.lookup`).

    :ivar albedo_ratio: per-cell predicted albedo ratio, or ``None``: attitude or position stale
        (the threshold mode answers).
    :ivar usable: per-cell ``not sees_sunlit_earth`` (the cull mode's mask), ``None`` with it.
    :ivar sun_visible_fraction: from the orbit geometry (0 umbra); NaN without a fresh position.
    """

    albedo_ratio: list[float] | None
    usable: list[bool] | None
    sun_visible_fraction: float


_NO_AID = AidLookup(None, None, math.nan)


class AlbedoAid:
    """
    Attitude and position inputs of the albedo handling, and the prediction cached from them.

    The one logic of the driver node (its inputs as they arrive) and of ``bag_process`` (a
    recording's inputs in log-time order). :meth:`set_attitude` and :meth:`set_fix` take the
    inputs (checked by :func:`check_attitude` / :func:`check_fix` and converted to the
    inertial frame); :meth:`refresh`, called after each, recomputes the prediction at the
    newest input's stamp when it is due: after a newer attitude, at most once per
    ``update_period_s`` of stamps (the fix extrapolated ``r + v dt`` to that stamp); after a
    fix only when there is no prediction yet or it has gone stale (the next attitude brings
    the fix in); and whenever the attitude and the fix of one stamp are both in and the
    prediction has not used them both (they arrive in either order: one prediction per
    stamp where both come at one rate, as the stack publishes them).
    Without a fresh attitude only the orbit-geometry eclipse is computed, at the same rate.
    A frame (:meth:`lookup`) only reads the cache: the prediction applies while the attitude
    is fresh (``attitude_timeout_s``), the fix is fresh (``position_timeout_s``) and the
    prediction itself is within ``attitude_timeout_s`` of the frame stamp; the orbit-geometry
    eclipse under the same limits, without the attitude's.

    :param predictor: the per-cell prediction (cell layout, map).
    :param attitude_timeout_s: staleness limit of the attitude and of the cached prediction [s].
    :param position_timeout_s: staleness limit of the fix [s].
    :param update_period_s: shortest interval of stamps between two predictions [s].
    """

    def __init__(
        self,
        predictor: AlbedoPredictor,
        *,
        attitude_timeout_s: float,
        position_timeout_s: float,
        update_period_s: float,
    ) -> None:
        self.predictor = predictor
        self._att_timeout_ns = attitude_timeout_s * 1e9
        self._pos_timeout_ns = position_timeout_s * 1e9
        self._period_ns = update_period_s * 1e9
        # (stamp_ns, q_ib) and (stamp_ns, r_i_m, v_i_m_s)
        self.attitude: tuple[int, tuple[float, float, float, float]] | None = None
        self.fix: tuple[int, FloatArray, FloatArray] | None = None
        #: the cache: (stamp_ns, (attitude stamp or -1, fix stamp), lookup); replaced as a whole
        self._view: tuple[int, tuple[int, int], AidLookup] | None = None
        self._geometry: tuple[int, int, float] | None = None  # (stamp_ns, fix stamp, sun fraction)
        #: the last prediction made (None: none yet); for diagnostics and tests
        self.last_view: EarthView | None = None
        self.predictions = 0
        #: batch mode (:func:`lookup_sequence`): the predictions asked for, made all at once
        #: afterwards (the cache then holds their indices); None: made when asked (the node)
        self._requests: list[tuple[str, int, FloatArray, Any]] | None = None

    def set_attitude(self, stamp_ns: int, q_ib: tuple[float, float, float, float]) -> None:
        """Take an attitude (``q_ib`` checked by :func:`check_attitude`)."""
        self.attitude = (int(stamp_ns), q_ib)

    def set_fix(self, stamp_ns: int, r_i_m: ArrayLike, v_i_m_s: ArrayLike) -> None:
        """Take a fix, inertial (checked by :func:`check_fix`)."""
        r, v = np.asarray(r_i_m, dtype=float), np.asarray(v_i_m_s, dtype=float)
        self.fix = (int(stamp_ns), r, v)

    def take_attitude(
        self,
        frames: Any,
        *,
        stamp_ns: int,
        frame_id: str,
        child_frame_id: str,
        q_ib: Sequence[float],
    ) -> None:
        """
        Check an ``attitude`` message's content and take it (:meth:`set_attitude`).

        :param frames: the input frames
            (:class:`~ipss_ros.core.attitude.input_frames.InputFrames`): ``frame_id`` must be
            its inertial frame, ``child_frame_id`` its body frame.
        :raises InputError: ``wrong_frame``, ``bad_value`` (:func:`check_attitude`) or
            ``bad_stamp`` (not positive), in this order.
        """
        if frame_id != frames.inertial_frame_id or child_frame_id != frames.body_frame_id:
            raise InputError(
                'wrong_frame',
                f'frame_id {frame_id!r} / child_frame_id {child_frame_id!r}, '
                f'expected {frames.inertial_frame_id!r} / {frames.body_frame_id!r}',
            )
        q = check_attitude(q_ib)
        if stamp_ns <= 0:
            raise InputError('bad_stamp', f'stamp {stamp_ns} ns')
        self.set_attitude(stamp_ns, q)

    def take_fix(
        self,
        frames: Any,
        *,
        stamp_ns: int,
        frame_id: str,
        child_frame_id: str,
        r_m: Sequence[float],
        v_m_s: Sequence[float],
    ) -> None:
        """
        Check a ``gnss/odom`` message's content, convert it to the inertial frame and take it.

        :param frames: the input frames (their ``orbit_fix_to_inertial``: inertial or ECEF fixes).
        :raises InputError: ``bad_stamp``, ``bad_value`` (:func:`check_fix`) or ``wrong_frame``,
            in this order.
        """
        if stamp_ns <= 0:
            raise InputError('bad_stamp', f'stamp {stamp_ns} ns')
        check_fix(r_m, v_m_s)
        r_i, v_i = frames.orbit_fix_to_inertial(
            stamp_ns=stamp_ns,
            frame_id=frame_id,
            child_frame_id=child_frame_id,
            r_m=r_m,
            v_m_s=v_m_s,
        )
        self.set_fix(stamp_ns, r_i, v_i)

    def clear_fix(self) -> None:
        """Forget the fix and everything computed from it (a fix the prediction refused)."""
        self.fix = None
        self._view = None
        self._geometry = None

    def refresh(self, *, attitude_arrived: bool = True) -> bool:
        """
        Recompute the cached prediction at the newest input's stamp if it is due.

        :param attitude_arrived: the input just taken was an attitude (False: a fix).

        :returns: whether a prediction (or the geometry alone) was computed.
        :raises InputError: the fix extrapolated to that stamp is not above the Earth (the fix
            is then forgotten, :meth:`clear_fix`).
        """
        fix, att = self.fix, self.attitude
        if fix is None:
            return False
        stamp = fix[0] if att is None else max(fix[0], att[0])
        if abs(stamp - fix[0]) > self._pos_timeout_ns:
            return False
        r = fix[1] + fix[2] * ((stamp - fix[0]) / 1e9)
        try:
            if att is not None and abs(stamp - att[0]) <= self._att_timeout_ns:
                key = (att[0], fix[0])
                cached = self._view
                # a pair: attitude and fix of one stamp, not both used by the prediction
                pair = att[0] == fix[0] and key != (cached[1] if cached is not None else None)
                if (
                    cached is not None
                    and abs(stamp - cached[0]) <= self._att_timeout_ns
                    and not pair
                    and (
                        not attitude_arrived
                        or key == cached[1]
                        or abs(stamp - cached[0]) < self._period_ns
                    )
                ):
                    return False
                self.predictions += 1
                if (
                    self._requests is not None
                ):  # batch: the prediction is made later, with the others
                    _check_above_surface(r)  # what the predictor would refuse
                    self._requests.append(('view', stamp, r, att[1]))
                    self._view = (stamp, key, len(self._requests) - 1)
                    self._geometry = (stamp, fix[0], len(self._requests) - 1)
                    return True
                view = self.predictor.view(stamp_ns=stamp, r_i_m=r, q_ib=att[1])
                self.last_view = view
                lookup = AidLookup(
                    view.albedo_ratio.tolist(),
                    (~view.sees_sunlit_earth).tolist(),
                    view.sun_visible_fraction,
                )
                self._view = (stamp, key, lookup)
                self._geometry = (stamp, fix[0], view.sun_visible_fraction)
                return True
            geo = self._geometry
            if (
                geo is not None
                and (fix[0] == geo[1] or abs(stamp - geo[0]) < self._period_ns)
                and abs(stamp - geo[0]) <= self._att_timeout_ns
            ):
                return False
            if self._requests is not None:
                _check_outside_earth(r)  # what the eclipse computation would refuse
                self._requests.append(('geometry', stamp, r, None))
                self._geometry = (stamp, fix[0], len(self._requests) - 1)
                return True
            self._geometry = (stamp, fix[0], sun_visible_fraction(stamp_ns=stamp, r_i_m=r))
            return True
        except InputError:
            self.clear_fix()
            raise

    def lookup(self, stamp_ns: int) -> AidLookup:
        """Return the cached prediction for a frame at ``stamp_ns`` (no computation)."""
        found = self._find(stamp_ns)
        if found is None:
            return _NO_AID
        kind, payload = found
        return payload if kind == 'view' else AidLookup(None, None, payload)

    def _find(self, stamp_ns: int) -> tuple[str, Any] | None:
        """
        Return the cache entry that applies to a frame at ``stamp_ns``.

        ``('view' | 'geometry', payload)``.
        """
        fix = self.fix
        if fix is None or abs(stamp_ns - fix[0]) > self._pos_timeout_ns:
            return None
        att, view = self.attitude, self._view
        if (
            att is not None
            and view is not None
            and abs(stamp_ns - att[0]) <= self._att_timeout_ns
            and abs(stamp_ns - view[0]) <= self._att_timeout_ns
        ):
            return 'view', view[2]
        geo = self._geometry
        if geo is not None and abs(stamp_ns - geo[0]) <= self._att_timeout_ns:
            return 'geometry', geo[2]
        return None


def _check_above_surface(r_i_m: FloatArray) -> None:
    """Raise as :meth:`AlbedoPredictor.views` does for a position not above the Earth's surface."""
    rn = math.hypot(*r_i_m)
    if not (math.isfinite(rn) and rn > EARTH_RADIUS_M):
        raise InputError('position', "r_i_m must be finite and above the Earth's surface")


def _check_outside_earth(r_i_m: FloatArray) -> None:
    """Raise as :func:`~ipss_ros.core.world.ephemeris.eclipse_fraction` does inside the Earth."""
    rn = math.hypot(*r_i_m)
    if rn < ephemeris.WGS84_A_M:
        raise InputError('r_i_m', f'position inside the Earth (|r| = {rn:.0f} m)')


#: Fit results of the cull mode that the threshold mode answers instead (culling that leaves too
#: few cells, or only dark ones, must not decide).
CULL_FALLBACK_REASONS = (ECLIPSE, TOO_FEW_CELLS, DEGENERATE_GEOMETRY)


class AidEvent(NamedTuple):
    """One ``attitude`` or ``gnss/odom`` message of a recording (:func:`lookup_sequence`)."""

    log_ns: int  # log (arrival) time [ns]
    kind: str  # 'attitude' or 'fix'
    stamp_ns: int
    frame_id: str
    child_frame_id: str
    values: tuple[float, ...]  # q_ib (4) or r_m + v_m_s (6)


@dataclass(frozen=True)
class AidSequence:
    """
    The aiding of N recorded frames (:func:`lookup_sequence`).

    :ivar aided: ``(N,)`` a fresh prediction applied to the frame.
    :ivar albedo_ratio: ``(N, n_cells)`` its albedo ratios (0 where not aided).
    :ivar usable: ``(N, n_cells)`` its cull mask (True where not aided).
    :ivar sun_visible_fraction: ``(N,)`` the orbit-geometry eclipse (NaN: no fresh position).
    :ivar drops: aiding messages dropped, ``'<kind>.<reason>'`` → count.
    """

    aided: BoolArray
    albedo_ratio: FloatArray
    usable: BoolArray
    sun_visible_fraction: FloatArray
    drops: dict[str, int]


def lookup_sequence(
    aid: AlbedoAid,
    frames: Any,
    events: Sequence[AidEvent],
    frame_stamp_ns: ArrayLike,
    frame_log_ns: ArrayLike,
) -> AidSequence:
    """
    Run a recording's aiding messages and frames through ``aid`` in log-time order.

    As the node takes them: each message is checked and taken (:meth:`AlbedoAid.take_attitude`,
    :meth:`AlbedoAid.take_fix`) and the prediction refreshed; each frame reads the cache
    (:meth:`AlbedoAid.lookup`). A message and a frame logged at the same time: the message
    first. The predictions the pass asks for are made afterwards, all together
    (:meth:`AlbedoPredictor.views`: one ephemeris evaluation; the orbit-geometry eclipses in one
    :func:`~ipss_ros.core.world.ephemeris.eclipse_fraction`), so a day of 1 Hz fixes costs
    seconds, not a skyfield call per fix; which prediction a frame gets does not depend on
    the predicted values, so the outcome is the node's.

    :param aid: a new :class:`AlbedoAid` (its cache is used in batch mode).
    :param frames: the input frames of the messages (see :meth:`AlbedoAid.take_attitude`).
    :param events: the messages, any order.
    :param frame_stamp_ns: ``(N,)`` the frames' stamps; ``frame_log_ns``: their log times.
    """
    stamps = np.asarray(frame_stamp_ns, dtype=np.int64)
    logs = np.asarray(frame_log_ns, dtype=np.int64)
    n, n_cells = stamps.shape[0], aid.predictor.cells.n_cells
    drops: dict[str, int] = {}
    ev = sorted(events, key=lambda e: e.log_ns)
    requests: list[tuple[str, int, FloatArray, Any]] = []
    aid._requests = requests
    aid._view = aid._geometry = None
    kind_of = np.zeros(n, dtype=np.int8)  # 0 none, 1 view, 2 geometry alone
    request_of = np.full(n, -1, dtype=np.int64)
    k = 0
    try:
        for i in range(n):
            while k < len(ev) and ev[k].log_ns <= logs[i]:
                e = ev[k]
                k += 1
                try:
                    if e.kind == 'attitude':
                        aid.take_attitude(
                            frames,
                            stamp_ns=e.stamp_ns,
                            frame_id=e.frame_id,
                            child_frame_id=e.child_frame_id,
                            q_ib=e.values,
                        )
                    else:
                        aid.take_fix(
                            frames,
                            stamp_ns=e.stamp_ns,
                            frame_id=e.frame_id,
                            child_frame_id=e.child_frame_id,
                            r_m=e.values[:3],
                            v_m_s=e.values[3:],
                        )
                except InputError as err:
                    drops[f'{e.kind}.{err.reason}'] = drops.get(f'{e.kind}.{err.reason}', 0) + 1
                    continue
                try:
                    aid.refresh(attitude_arrived=e.kind == 'attitude')
                except InputError as err:
                    drops[f'fix.{err.reason}'] = drops.get(f'fix.{err.reason}', 0) + 1
            found = aid._find(int(stamps[i]))
            if found is not None:
                kind_of[i] = 1 if found[0] == 'view' else 2
                request_of[i] = found[1]
    finally:
        aid._requests = None
        aid._view = aid._geometry = None
    # the predictions asked for, all at once
    n_req = len(requests)
    fraction_req = np.full(n_req, np.nan)
    ratio_req = np.zeros((n_req, n_cells))
    usable_req = np.ones((n_req, n_cells), dtype=bool)
    is_view = np.array([r[0] == 'view' for r in requests], dtype=bool)
    views = np.flatnonzero(is_view)
    if views.size:
        got = aid.predictor.views(
            stamp_ns=np.array([requests[j][1] for j in views], dtype=np.int64),
            r_i_m=np.array([requests[j][2] for j in views]),
            q_ib=np.array([requests[j][3] for j in views]),
        )
        for j, view in zip(views, got):
            ratio_req[j] = view.albedo_ratio
            usable_req[j] = ~view.sees_sunlit_earth
            fraction_req[j] = view.sun_visible_fraction
        aid.last_view = got[-1]
    geometry = np.flatnonzero(~is_view)
    if geometry.size:
        fraction_req[geometry] = ephemeris.eclipse_fraction(
            np.array([requests[j][1] for j in geometry], dtype=np.int64),
            np.array([requests[j][2] for j in geometry]),
        )
    aided = kind_of == 1
    ratio = np.zeros((n, n_cells))
    usable = np.ones((n, n_cells), dtype=bool)
    ratio[aided] = ratio_req[request_of[aided]]
    usable[aided] = usable_req[request_of[aided]]
    fraction = np.full(n, np.nan)
    known = kind_of > 0
    fraction[known] = fraction_req[request_of[known]]
    return AidSequence(aided, ratio, usable, fraction, drops)
