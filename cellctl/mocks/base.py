"""What every mock device shares: the bus, the clock, the world and a steady status rate."""

from __future__ import annotations

import math

from cellctl.bus import Bus
from cellctl.controller.clock import Clock
from cellctl.mocks.world import MockWorld


class MockDevice:
    name = ""
    period_s = 0.05

    def __init__(self, bus: Bus, clock: Clock, world: MockWorld) -> None:
        self.bus, self.clock, self.world = bus, clock, world
        self._last_status = -math.inf
        self.seq = 0

    def tick(self) -> None:
        now = self.clock.monotonic()
        self.step(now)
        if now - self._last_status >= self.period_s:
            self._last_status = now
            if self.time_fault_is("silent", now):
                return
            self.seq += 1
            self.publish_status(now)

    def time_fault_is(self, fault: str, now: float) -> bool:
        rule = self.world.time_fault(self.name, now)
        return rule is not None and rule.fault == fault

    def step(self, now: float) -> None:
        pass

    def publish_status(self, now: float) -> None:
        pass
