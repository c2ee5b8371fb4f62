"""Every in-process device on one bus, sharing one plant: `DeviceCell(bus, plant)`.

`only=[...]` builds just some of them, so they can stand in for the devices a cell lacks
while the others are real or emulated. `key` is the site key the gantry and gripper
require, as the bridges do ('': development, unsigned commands accepted). `due()` is the
time of the next event of any of them; `tick()` lets each do what is due now.
"""

from __future__ import annotations

import math

from cellctl.bus import Bus
from cellctl.sim.devices.base import SimDevice
from cellctl.sim.devices.camera import SimCamera
from cellctl.sim.devices.gantry import SimGantry
from cellctl.sim.devices.gripper import SimGripper
from cellctl.sim.devices.plant import Plant
from cellctl.sim.devices.scale import SimScale

DEVICES = ("scale_a", "scale_b", "gripper", "gantry", "camera")


class DeviceCell:
    def __init__(self, bus: Bus, plant: Plant, only: list[str] | None = None,
                 home_xyz: tuple[float, float, float] | None = None,
                 perfect_depth: bool = False, key: str = "") -> None:
        wanted = list(DEVICES if only is None else only)
        unknown = set(wanted) - set(DEVICES)
        if unknown:
            raise ValueError(f"unknown device(s) {sorted(unknown)}: choose from "
                             + ", ".join(DEVICES))
        self.plant = plant
        self.scale_a = SimScale(bus, plant, "a") if "scale_a" in wanted else None
        self.scale_b = SimScale(bus, plant, "b") if "scale_b" in wanted else None
        self.gripper = SimGripper(bus, plant, key) if "gripper" in wanted else None
        self.gantry = SimGantry(bus, plant, home_xyz=home_xyz, key=key) \
            if "gantry" in wanted else None
        self.camera = (SimCamera(bus, plant, perfect_depth, key) if "camera" in wanted
                       else None)
        self.devices: list[SimDevice] = [d for d in (self.scale_a, self.scale_b, self.gripper,
                                                     self.gantry, self.camera) if d is not None]

    def add(self, device: SimDevice) -> None:
        self.devices.append(device)

    def due(self) -> float:
        first = math.inf
        for device in self.devices:
            t = device.due()
            if t < first:
                first = t
        return first

    def tick(self) -> None:
        """Let every device whose event is due do it (the others have nothing to do)."""
        now = self.plant.clock.monotonic()
        for device in self.devices:
            if device.due() <= now:
                device.tick()
