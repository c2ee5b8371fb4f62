"""Every mock device on one bus, sharing one world: `MockCell(bus, clock, geometry, rules)`."""

from __future__ import annotations

from cellctl.bus import Bus
from cellctl.controller.clock import Clock
from cellctl.controller.config import CellGeometry
from cellctl.mocks.camera import MockCamera
from cellctl.mocks.gantry import MockGantry
from cellctl.mocks.gripper import MockGripper
from cellctl.mocks.planner import MockPlanner
from cellctl.mocks.scale import MockScale
from cellctl.mocks.script import Rule
from cellctl.mocks.world import MockWorld


class MockCell:
    def __init__(self, bus: Bus, clock: Clock, geometry: CellGeometry,
                 rules: list[Rule] | None = None, **world: float) -> None:
        self.world = MockWorld(geometry, rules, start=clock.monotonic(), **world)
        self.scale_a = MockScale(bus, clock, self.world, "a")
        self.scale_b = MockScale(bus, clock, self.world, "b")
        self.gripper = MockGripper(bus, clock, self.world)
        self.gantry = MockGantry(bus, clock, self.world)
        self.camera = MockCamera(bus, clock, self.world)
        self.planner = MockPlanner(bus, clock, self.world)
        self.devices = [self.scale_a, self.scale_b, self.gripper, self.gantry, self.camera,
                        self.planner]

    def tick(self) -> None:
        for device in self.devices:
            device.tick()
