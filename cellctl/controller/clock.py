"""Time for the controller and the mocks: the real clocks, or a fake one a test advances."""

from __future__ import annotations

import time


class Clock:
    """Monotonic seconds for timeouts, wall seconds for message timestamps."""

    def monotonic(self) -> float:
        return time.monotonic()

    def wall(self) -> float:
        return time.time()

    def utime(self) -> int:
        return int(self.wall() * 1e6)


class FakeClock(Clock):
    """A clock that moves only when told to: scripted tests run minutes of cell time in ms."""

    def __init__(self, start_wall: float | None = None) -> None:
        self._t = 1000.0
        self._wall0 = time.time() if start_wall is None else start_wall

    def monotonic(self) -> float:
        return self._t

    def wall(self) -> float:
        return self._wall0 + (self._t - 1000.0)

    def advance(self, dt_s: float) -> None:
        self._t += dt_s
