"""A mock A&D scale under one tray: whole grams, unstable while the food settles."""

from __future__ import annotations

import math

from cellctl.bus import channels as ch
from cellctl.mocks.base import MockDevice
from cellctl.msgs import scale_reading_t


class MockScale(MockDevice):
    period_s = 0.1

    def __init__(self, bus, clock, world, tray: str) -> None:
        super().__init__(bus, clock, world)
        self.tray = tray
        self.name = f"scale_{tray}"

    def publish_status(self, now: float) -> None:
        msg = scale_reading_t()
        msg.utime = self.clock.utime()
        msg.scale_id = self.tray
        msg.seq = self.seq
        mass = round(self.world.mass[self.tray])
        settling = now - self.world.changed_at[self.tray] < self.world.settle_s
        rule = self.world.time_fault(self.name, now)
        fault = rule.fault if rule else ""
        msg.unit = "  g"
        msg.error = ""
        if fault == "error":
            msg.status, msg.mass_g, msg.raw_line, msg.error = scale_reading_t.ERROR, math.nan, \
                "EC,E11", "E11: stability could not be attained"
        elif fault == "no_link":
            msg.status, msg.mass_g, msg.raw_line, msg.error = scale_reading_t.NO_LINK, \
                math.nan, "", "serial port closed"
        elif fault == "overload":
            msg.status, msg.mass_g, msg.raw_line = scale_reading_t.OVERLOAD, math.nan, \
                "OL,+9999999  g"
        else:
            unstable = settling or fault == "unstable"
            msg.status = scale_reading_t.UNSTABLE if unstable else scale_reading_t.STABLE
            msg.mass_g = float(mass + (1 if fault == "unstable" and self.seq % 2 else 0))
            msg.raw_line = f"{'US' if unstable else 'ST'},{msg.mass_g:+09.2f}  g"
        self.bus.publish(ch.SCALE_READING[self.tray], msg)
