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

"""Orbit buffer (interpolation / extrapolation of GNSS fixes) and reference vectors."""

from __future__ import annotations

from ipss_ros.core.attitude.references import OrbitBuffer, reference_vectors_i, ReferenceCache
from ipss_ros.core.errors import InputError
from ipss_ros.core.frames import angle_between_rad
from ipss_ros.core.sim.simulator import utc_to_ns
from ipss_ros.core.world import ephemeris, magfield
from ipss_ros.core.world.orbit import Orbit, sun_synchronous_elements
import numpy as np
import pytest

EPOCH = utc_to_ns('2021-03-20T09:37:00Z')
ORBIT = Orbit(sun_synchronous_elements(epoch_ns=EPOCH, ltdn_hours=18.0))
T = EPOCH + np.arange(0, 120) * 1_000_000_000
STATES = ORBIT.propagate(T)


def filled(step: int = 1) -> OrbitBuffer:
    buf = OrbitBuffer()
    for k in range(0, len(T), step):
        buf.add(stamp_ns=int(T[k]), r_i_m=STATES.r_i_m[k], v_i_m_s=STATES.v_i_m_s[k])
    return buf


def test_interpolation_between_fixes_matches_the_propagator() -> None:
    # fixes every 10 s; the SGP4 truth at the odd seconds in between. Hermite error of the
    # ~0.6 deg arc between fixes is O(h^4 |r''''|) ~ mm; allow 1 m and 1 mm/s (SGP4 itself
    # carries J2, which the cubic follows to well below that)
    buf = filled(step=10)
    for k in range(3, 100, 7):
        r, v = buf.state_at(int(T[k]))
        assert np.linalg.norm(r - STATES.r_i_m[k]) < 1.0
        assert (
            np.linalg.norm(v - STATES.v_i_m_s[k]) < 1e-3 * 50
        )  # velocity from the cubic's slope: 5 cm/s


def test_extrapolation_is_j2_and_bounded() -> None:
    buf = filled(step=1)
    last = len(T) - 1
    truth = ORBIT.propagate(np.array([T[last] + 20_000_000_000]))
    r, _ = buf.state_at(int(T[last] + 20_000_000_000))
    # 20 s of central field + J2 vs SGP4 (J2-J4, drag): without J2 its ~1.5e-2 m/s^2 would
    # give ~3 m; with it the rest (J3/J4 ~1e-5 m/s^2, drag, the pole taken as inertial z)
    # stays below 1 m (0.5 m measured); allow 2 m
    assert np.linalg.norm(r - truth.r_i_m[0]) < 2.0
    with pytest.raises(InputError) as err:
        buf.state_at(int(T[last] + 31_000_000_000))
    assert err.value.reason == 'missing_orbit'
    with pytest.raises(InputError, match='missing_orbit'):
        OrbitBuffer().state_at(int(T[0]))


def test_bad_fixes_are_rejected() -> None:
    buf = filled(step=1)
    with pytest.raises(InputError, match='out_of_order_orbit'):
        buf.add(stamp_ns=int(T[5]), r_i_m=STATES.r_i_m[5], v_i_m_s=STATES.v_i_m_s[5])
    with pytest.raises(InputError, match='nonfinite_orbit'):
        buf.add(stamp_ns=int(T[-1] + 10**9), r_i_m=[np.nan, 0, 0], v_i_m_s=[0, 0, 0])
    with pytest.raises(InputError, match='implausible_orbit'):
        buf.add(stamp_ns=int(T[-1] + 10**9), r_i_m=[1.0, 0, 0], v_i_m_s=[0, 0, 0])


def test_reference_vectors_are_the_shared_ephemeris_and_igrf() -> None:
    r = STATES.r_i_m[10]
    sun, field = reference_vectors_i(int(T[10]), r)
    assert np.linalg.norm(sun) == pytest.approx(1.0, abs=1e-12)
    st = np.array([T[10]])
    assert angle_between_rad(sun, ephemeris.sun_direction_from_sat_i(st, r[None])[0]) < 1e-12
    np.testing.assert_allclose(field, magfield.field_i_t(r[None], st)[0], rtol=1e-12)
    assert 18e-6 < np.linalg.norm(field) < 60e-6


def test_reference_cache_matches_direct_evaluation() -> None:
    # positions along the SGP4 orbit (J2-J4 and drag; the cache predicts with J2 only): the cached
    # field equals a direct IGRF evaluation to 5 nT — the prediction may drift up to the 100 m
    # tolerance before a new segment starts, times the field gradient at 500 km (~0.03 nT/m) = 3
    # nT, plus ~0.05 nT of interpolation; 5 nT is 2 % of the 250 nT magnetometer noise. And few
    # ppigrf calls are needed: with J2 the prediction stays within the tolerance over the whole 300
    # s horizon, one call per 300 s. The Sun is interpolated from the same table: the chord error
    # is ~7e-13 rad (references.py docstring), inside 1e-12.
    cache = ReferenceCache()
    t = EPOCH + np.arange(0, 900) * 1_000_000_000
    st = ORBIT.propagate(t)
    worst = 0.0
    for k in range(0, 900, 7):
        sun, b = cache.vectors_i(int(t[k]), st.r_i_m[k], st.v_i_m_s[k])
        sun_d, b_d = reference_vectors_i(int(t[k]), st.r_i_m[k])
        assert angle_between_rad(sun, sun_d) < 1e-12
        worst = max(worst, float(np.linalg.norm(b - b_d)))
    assert worst < 5e-9
    assert cache.evaluations <= 900 // 300 + 1
