"""What every in-process device shares: the bus, the plant, a steady status period, the
time of its next event (so the loop can jump there instead of ticking), and the bridges'
command gate.

The gate is the bridges' own (firmware_bridge/authority.py): with a site key a command must
carry the controller's signature, and with or without one it must be fresh and new (on the
simulated clock), so what the bridges refuse the in-process devices refuse too, with the
same reason on the bus's rejection log. Stops pass without it, as at the bridges.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from cellctl.bus import Bus
from cellctl.bus.signing import Signable
from cellctl.sim.devices.plant import Plant
from firmware_bridge.authority import CommandGate
from firmware_bridge.freshness import FreshCommands


class SimDevice:
    name = ""
    period_s = 0.05          # the bridge's steady status period

    def __init__(self, bus: Bus, plant: Plant, key: str = "") -> None:
        self.bus, self.plant = bus, plant
        self.clock = plant.clock
        self.faults = plant.faults
        self.gate = CommandGate(self.name, key, FreshCommands(wall=self.clock.wall),
                                announce=False)
        self.refused = 0
        self.seq = 0
        self._next_status = self.clock.monotonic()
        self._publish_now = False

    def admit(self, channel: str, msg: Signable, words: Mapping[int, str] | None = None,
              what: str = "") -> bool:
        """Whether `msg` passes the bridges' gate; a refusal goes to the bus with its reason,
        naming the command by `words` (the bridge's command names, as its
        limits.COMMAND_WORDS) or, for a message without a command code, as `what`."""
        reason = self.gate.admit(msg)
        if reason:
            self.refused += 1
            if not what:
                code = msg.command  # type: ignore[attr-defined]
                what = (words or {}).get(code, f"command {code}")
            self.bus.reject(channel, f"refused {what} seq {msg.seq}: "  # type: ignore[attr-defined]
                                     f"{reason}")
        return not reason

    def due(self) -> float:
        """Monotonic time of this device's next event (a status, a move that ends)."""
        if self._publish_now:
            return -math.inf        # at once (whatever the clock says by the time it is read)
        change = self.next_change()
        return change if change < self._next_status else self._next_status

    def next_change(self) -> float:
        """When the device's own state next changes by itself (inf: never)."""
        return math.inf

    def tick(self) -> None:
        now = self.clock.monotonic()
        self.step(now)
        if self._publish_now or now >= self._next_status:
            self._publish_now = False
            if now >= self._next_status:
                # keep the phase of the steady period; never fall behind by more than one
                self._next_status = max(self._next_status + self.period_s, now)
                if self._next_status <= now:
                    self._next_status = now + self.period_s
            if self.faults.time_fault_is(self.name, "silent", now):
                return
            self.seq += 1
            self.publish_status(now)

    def publish_soon(self) -> None:
        """A command accepted or finished: the bridge tells the controller at once."""
        self._publish_now = True

    def step(self, now: float) -> None:
        pass

    def publish_status(self, now: float) -> None:
        pass
