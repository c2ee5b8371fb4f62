"""Every mock device on one bus, sharing one world: `MockCell(bus, clock, geometry, rules)`.

`only=[...]` builds just some of them, so mocks can stand in for the devices a cell lacks
while the others are real or simulated.
"""

from __future__ import annotations

from cellctl.bus import Bus
from cellctl.controller.clock import Clock
from cellctl.controller.config import CellGeometry
from cellctl.mocks.base import MockDevice
from cellctl.mocks.camera import MockCamera
from cellctl.mocks.gantry import MockGantry
from cellctl.mocks.gripper import MockGripper
from cellctl.mocks.planner import MockPlanner
from cellctl.mocks.scale import MockScale
from cellctl.mocks.script import Rule
from cellctl.mocks.world import MockWorld

NAMES = ("scale_a", "scale_b", "gripper", "gantry", "camera", "planner")


class MockCell:
    def __init__(self, bus: Bus, clock: Clock, geometry: CellGeometry,
                 rules: list[Rule] | None = None, only: list[str] | None = None,
                 **world: object) -> None:
        wanted = list(NAMES if only is None else only)
        unknown = set(wanted) - set(NAMES)
        if unknown:
            raise ValueError(f"unknown mock device(s) {sorted(unknown)}: choose from "
                             + ", ".join(NAMES))
        self.world = MockWorld(geometry, rules, start=clock.monotonic(),
                               **world)  # type: ignore[arg-type]

        def make(name: str, build):
            return build() if name in wanted else None

        w = self.world
        self.scale_a = make("scale_a", lambda: MockScale(bus, clock, w, "a"))
        self.scale_b = make("scale_b", lambda: MockScale(bus, clock, w, "b"))
        self.gripper = make("gripper", lambda: MockGripper(bus, clock, w))
        self.gantry = make("gantry", lambda: MockGantry(bus, clock, w))
        self.camera = make("camera", lambda: MockCamera(bus, clock, w))
        self.planner = make("planner", lambda: MockPlanner(bus, clock, w))
        self.devices: list[MockDevice] = [d for d in (self.scale_a, self.scale_b, self.gripper,
                                                      self.gantry, self.camera, self.planner)
                                          if d is not None]

    def tick(self) -> None:
        for device in self.devices:
            device.tick()
