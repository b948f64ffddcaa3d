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
Stamp gates of the input streams (pure Python, no numpy needed).

Every node input carries a ``builtin_interfaces/Time`` stamp (``int32 sec``, ``uint32
nanosec``). A gate judges each stamp on its own and against the stream's history:

* ``invalid_stamp``: ``nanosec`` ≥ 10⁹ (:func:`checked_stamp_ns`);
* ``zero_stamp``: exactly zero (an unset header);
* ``negative_stamp``: before 1970 — what a time after 2038-01-19 becomes once it is wrapped
  into the signed 32-bit ``sec`` (year 2100 → −1 780 000 000 s or so);
* ``future_stamp``: more than ``max_future_ns`` ahead of the node's clock (wall time, or
  ``/clock`` with ``use_sim_time``); not judged while the clock is unknown (0, no ``/clock``
  yet). Such a stamp is rejected and never becomes the stream's reference;
* ``duplicate_stamp`` / ``out_of_order_stamp``: not after the last accepted stamp.

A gate can never be moved by one message so that good data is refused afterwards:
besides the clock check, :data:`REANCHOR_AFTER` consecutive stamps that are all older
than the last accepted one but strictly increasing among themselves show that the last
accepted stamp was the outlier (accepted while the clock was unknown, or the source's time
went back: a replayed bag looping, a satellite clock reset); the gate then takes the newest
of them as its reference (counted in :attr:`StampGate.reanchors`). A single stray old
stamp is still dropped.
"""

from __future__ import annotations

from ipss_ros.core.errors import ConfigError, InputError

NS_PER_S = 1_000_000_000

#: Consecutive, increasing, older-than-the-reference stamps that move the reference back.
REANCHOR_AFTER = 3

#: Every reason a stamp gate rejects a stamp with, in diagnostics order.
STAMP_REASONS = (
    'invalid_stamp',
    'zero_stamp',
    'negative_stamp',
    'future_stamp',
    'duplicate_stamp',
    'out_of_order_stamp',
)


def checked_stamp_ns(sec: int, nanosec: int) -> int:
    """
    ``sec`` and ``nanosec`` of a ``builtin_interfaces/Time`` → integer ns since the epoch.

    :raises InputError: ``invalid_stamp`` if ``nanosec`` is not in 0..999 999 999.
    """
    if not 0 <= nanosec < NS_PER_S:
        raise InputError(
            'invalid_stamp', f'header.stamp.nanosec = {nanosec} is not in 0..999999999'
        )
    return sec * NS_PER_S + nanosec


def check_stamp_value(
    stamp_ns: int, *, now_ns: int = 0, max_future_ns: int | None = None, what: str = 'header.stamp'
) -> None:
    """
    Return the checks of one stamp on its own: zero, negative, too far ahead of the clock.

    :param now_ns: the node clock [ns since the epoch]; 0 = unknown (no future check).
    :param max_future_ns: largest accepted lead over ``now_ns`` [ns]; None = no future check.
    :param what: names the stream in the message.
    :raises InputError: ``zero_stamp``, ``negative_stamp`` or ``future_stamp``.
    """
    if stamp_ns == 0:
        raise InputError('zero_stamp', f'{what} is zero (unset header?)')
    if stamp_ns < 0:
        raise InputError(
            'negative_stamp',
            f'{what} is {stamp_ns / NS_PER_S:.0f} s, before 1970 (a time after 2038 '
            'wrapped into the int32 seconds?)',
        )
    if max_future_ns is not None and now_ns > 0 and stamp_ns > now_ns + max_future_ns:
        raise InputError(
            'future_stamp',
            f'{what} is {(stamp_ns - now_ns) / NS_PER_S:.3f} s ahead of the node clock '
            f'(at most {max_future_ns / NS_PER_S:g} s accepted)',
        )


class StampGate:
    """
    Accepts strictly increasing, positive stamps [ns] that are not too far ahead of the clock.

    (module docstring); :meth:`check` raises :class:`InputError` otherwise.

    :param max_future_ns: largest accepted lead over the node clock [ns]; None = not checked.
    :param reanchor_after: see :data:`REANCHOR_AFTER` (>= 2).
    :param out_of_order_reason: the reason of a stamp before the last accepted one.
    :param duplicate_reason: the reason of a stamp equal to the last accepted one.
    :param what: names the stream in the messages.
    """

    def __init__(
        self,
        *,
        max_future_ns: int | None = None,
        reanchor_after: int = REANCHOR_AFTER,
        out_of_order_reason: str = 'out_of_order_stamp',
        duplicate_reason: str = 'duplicate_stamp',
        what: str = 'header.stamp',
    ) -> None:
        if reanchor_after < 2:
            raise ConfigError(
                'reanchor_after',
                f'must be >= 2 (one message may not move the gate), got {reanchor_after}',
            )
        if max_future_ns is not None and max_future_ns < 0:
            raise ConfigError('max_future_s', f'must be >= 0, got {max_future_ns / NS_PER_S:g}')
        self.max_future_ns = max_future_ns
        self.reanchor_after = reanchor_after
        self.out_of_order_reason = out_of_order_reason
        self.duplicate_reason = duplicate_reason
        self.what = what
        self.last_ns: int | None = None
        #: how many times the reference was moved back (module docstring)
        self.reanchors = 0
        self._run: list[int] = []  # consecutive rejected older stamps, increasing
        self._reanchor_pending = False

    def check(self, stamp_ns: int, now_ns: int = 0) -> None:
        """
        Raise if ``stamp_ns`` may not follow the last accepted stamp (does not accept it).

        :param now_ns: the node clock [ns]; 0 = unknown.
        :raises InputError: a reason of :data:`STAMP_REASONS` (or the gate's own names).
        """
        self._reanchor_pending = False
        check_stamp_value(
            stamp_ns, now_ns=now_ns, max_future_ns=self.max_future_ns, what=self.what
        )
        last = self.last_ns
        if last is None:
            return
        if stamp_ns == last:
            raise InputError(
                self.duplicate_reason, f'{self.what} {stamp_ns} ns repeats the previous one'
            )
        if stamp_ns < last:
            run = self._run
            if run and stamp_ns <= run[-1]:
                run.clear()
            if len(run) + 1 >= self.reanchor_after:
                self._reanchor_pending = True  # accept() moves the reference back
                return
            run.append(stamp_ns)
            raise InputError(
                self.out_of_order_reason,
                f'{self.what} {stamp_ns} ns is {(last - stamp_ns) / NS_PER_S:.6f} s '
                'older than the previous one',
            )

    @property
    def reanchoring(self) -> bool:
        """Return True if the stamp the last :meth:`check` passed moves the reference back."""
        return self._reanchor_pending

    def accept(self, stamp_ns: int) -> None:
        """Record ``stamp_ns`` (checked) as the last accepted stamp."""
        if self._reanchor_pending:
            self.reanchors += 1
            self._reanchor_pending = False
        self._run.clear()
        self.last_ns = stamp_ns
