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

"""The stamp gates of :mod:`ipss_ros.core.stamps` and the orbit buffer's use of them."""

from __future__ import annotations

from ipss_ros.core.attitude.references import OrbitBuffer
from ipss_ros.core.errors import InputError
from ipss_ros.core.stamps import check_stamp_value, checked_stamp_ns, REANCHOR_AFTER, StampGate
import numpy as np
import pytest

S = 1_000_000_000
T0 = 1_616_641_485 * S  # 2021-03-25 03:04:45 UTC


def _feed(gate: StampGate, stamps: list[int], now_ns: int = 0) -> list[str]:
    """Run stamps through the gate as a node does; 'ok' or the reason of each."""
    out = []
    for s in stamps:
        try:
            gate.check(s, now_ns)
        except InputError as err:
            out.append(err.reason)
            continue
        gate.accept(s)
        out.append('ok')
    return out


def test_int32_wrap_and_nanosec() -> None:
    # year 2100 in a builtin_interfaces/Time: 4_102_444_800 s does not fit int32 and wraps
    sec_2100 = 4_102_444_800 - 2**32
    with pytest.raises(InputError) as e:
        check_stamp_value(checked_stamp_ns(sec_2100, 0))
    assert e.value.reason == 'negative_stamp'
    with pytest.raises(InputError) as e:
        checked_stamp_ns(1, 1_000_000_000)
    assert e.value.reason == 'invalid_stamp'
    assert checked_stamp_ns(1, 999_999_999) == 1_999_999_999


def test_future_stamp_never_becomes_the_reference() -> None:
    # the case: one frame stamped sec = 2**31 - 1 among frames at the clock's time
    gate = StampGate(max_future_ns=5 * S)
    now = T0 + 25 * S  # the clock is a little after the last frame
    stamps = (
        [T0 + k * S for k in range(3)] + [(2**31 - 1) * S] + [T0 + k * S for k in range(3, 23)]
    )
    got = _feed(gate, stamps, now_ns=now)
    assert got[3] == 'future_stamp'
    assert got[:3] == ['ok'] * 3 and got[4:] == ['ok'] * 20  # 20 of 20 answered after it
    assert gate.reanchors == 0
    # exactly at the tolerance is accepted, 1 ns beyond is not
    assert _feed(StampGate(max_future_ns=5 * S), [now + 5 * S], now_ns=now) == ['ok']
    assert _feed(StampGate(max_future_ns=5 * S), [now + 5 * S + 1], now_ns=now) == ['future_stamp']


def test_unknown_clock_recovers_after_a_run() -> None:
    # without a clock (use_sim_time before /clock) the outlier is accepted; REANCHOR_AFTER
    # increasing stamps before it show it was the outlier, the rest flow again
    gate = StampGate(max_future_ns=5 * S)
    stamps = [T0, T0 + S, (2**31 - 1) * S] + [T0 + k * S for k in range(2, 22)]
    got = _feed(gate, stamps, now_ns=0)
    assert got[:3] == ['ok'] * 3
    assert got[3: 3 + REANCHOR_AFTER - 1] == ['out_of_order_stamp'] * (REANCHOR_AFTER - 1)
    assert got[3 + REANCHOR_AFTER - 1:] == ['ok'] * (20 - REANCHOR_AFTER + 1)
    assert gate.reanchors == 1


def test_single_old_stamp_is_still_dropped() -> None:
    # one stray old frame (or repeated copies of one) never moves the gate
    gate = StampGate()
    got = _feed(gate, [T0 + S, T0 + 2 * S, T0, T0, T0, T0, T0 + 3 * S, T0 + S // 2, T0 + 4 * S])
    assert got == [
        'ok',
        'ok',
        'out_of_order_stamp',
        'out_of_order_stamp',
        'out_of_order_stamp',
        'out_of_order_stamp',
        'ok',
        'out_of_order_stamp',
        'ok',
    ]
    assert gate.reanchors == 0 and gate.last_ns == T0 + 4 * S


R = np.array([6.871e6, 0.0, 0.0])
V = np.array([0.0, 7616.0, 0.0])


def test_orbit_buffer_velocity_is_checked() -> None:
    buf = OrbitBuffer()
    buf.add(stamp_ns=T0, r_i_m=R, v_i_m_s=V)
    # 1e9 m/s (the issue), and just above the escape speed at 6871 km (10.77 km/s)
    for speed in (1e9, 10_900.0):
        with pytest.raises(InputError) as e:
            buf.add(stamp_ns=T0 + S, r_i_m=R, v_i_m_s=np.array([0.0, speed, 0.0]))
        assert e.value.reason == 'implausible_orbit'
    assert len(buf) == 1


def test_orbit_buffer_future_fix_replaced_by_a_run() -> None:
    # a fix stamped +3600 s accepted while no clock judged it: the next fixes are refused only
    # until REANCHOR_AFTER of them agree, then the outlier is gone and the state is known again
    buf = OrbitBuffer()
    for k in range(3):
        buf.add(stamp_ns=T0 + k * S, r_i_m=R, v_i_m_s=V)
    buf.add(stamp_ns=T0 + 3600 * S, r_i_m=R, v_i_m_s=V)
    reasons = []
    for k in range(3, 3 + REANCHOR_AFTER + 2):
        try:
            buf.add(stamp_ns=T0 + k * S, r_i_m=R, v_i_m_s=V)
            reasons.append('ok')
        except InputError as err:
            reasons.append(err.reason)
    assert reasons == ['out_of_order_orbit'] * (REANCHOR_AFTER - 1) + ['ok'] * 3
    assert buf.reanchors == 1
    with pytest.raises(InputError, match='missing_orbit'):
        buf.state_at(T0 + 3600 * S)  # the outlier no longer extends the orbit
    buf.state_at(T0 + (REANCHOR_AFTER + 4) * S)
