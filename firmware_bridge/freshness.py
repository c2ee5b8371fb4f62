"""Device commands are acted on only while fresh, and only once (issue 7.3).

The controller's replay guard (cellctl/controller/auth.py) protects orders and operator
commands. The device command channels need their own, because a stock `lcm-logplayer`
replaying yesterday's log onto the live bus would otherwise move the gantry and the
gripper directly, bypassing the controller. A bridge therefore refuses a command whose
timestamp is outside a window around its own wall clock (a replayed log is old), and one
it has already accepted (a replay within the window: same utime and seq).

Without a site key the bridges take commands from more than one sender (the controller; an
engineer's tool) and device commands carry no sender id, so a strictly rising seq cannot
be required; the (utime, seq) pair of each accepted command is remembered for one window
instead. With a key only commands signed by the controller get this far: the signature is
checked first (firmware_bridge/authority.py), and since it covers utime and seq, a
recorded signed command replayed later is refused here. The
controller and the bridges run on the same PC, so a window of a few seconds is generous;
on a split deployment the hosts' clocks must agree to within it (NTP).

The remembered pairs live in memory, so a restarted bridge would accept, once more, a
command recorded in the seconds before its restart. It therefore also refuses every command
timestamped before it started: no sender can have meant a command for this process before
the process existed. A controller whose clock lags the bridge's has its commands refused
only for the first lag-seconds after the bridge starts; its retries carry later stamps.
"""

from __future__ import annotations

import argparse
import collections
import math
import time
from collections.abc import Callable

DEFAULT_WINDOW_S = 5.0


class FreshCommands:
    """`check(utime, seq)` gives '' for a command to act on, else why it is refused."""

    def __init__(self, window_s: float = DEFAULT_WINDOW_S,
                 wall: Callable[[], float] = time.time) -> None:
        if not math.isfinite(window_s) or window_s <= 0:
            raise ValueError(f"command window must be a positive number of seconds, "
                             f"got {window_s}")
        self.window_s = window_s
        self.wall = wall
        self.started = wall()
        self._started_us = math.floor(self.started * 1e6)   # utimes are whole microseconds
        self._accepted: collections.deque[tuple[float, tuple[int, int]]] = collections.deque()
        self._keys: set[tuple[int, int]] = set()
        self.refused = 0

    def check(self, utime: int, seq: int) -> str:
        now = self.wall()
        self._forget_before(now - 2 * self.window_s)
        age = now - utime / 1e6
        if not math.isfinite(age) or abs(age) > self.window_s:
            self.refused += 1
            when = (f"{age:.1f} s old" if age >= 0 else f"{-age:.1f} s in the future") \
                if math.isfinite(age) else "not a time"
            return (f"its timestamp ({when}) is outside the {self.window_s:g} s window "
                    "(stale or replayed)")
        if utime < self._started_us:
            self.refused += 1
            return (f"its timestamp is {self.started - utime / 1e6:.3f} s before this "
                    "bridge started (sent to an earlier run of it: replayed after a restart)")
        key = (int(utime), int(seq))
        if key in self._keys:
            self.refused += 1
            return f"seq {seq} at utime {utime} was already accepted (replayed)"
        self._keys.add(key)
        self._accepted.append((now, key))
        return ""

    def _forget_before(self, t: float) -> None:
        while self._accepted and self._accepted[0][0] < t:
            _, key = self._accepted.popleft()
            self._keys.discard(key)


def add_window_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--command-window-s", type=float, default=DEFAULT_WINDOW_S,
                        help="refuse commands timestamped further than this from now "
                             "(replay protection; default %(default)s s)")
