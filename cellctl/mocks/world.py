"""The little physics the mocks share: food in two trays, the gripper's load, the gantry.

Not the simulator: just enough that masses move consistently with the mock gripper's
grasps, so the controller's scale deltas are real, and the camera shows the same surface.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from cellctl.controller.config import CellGeometry
from cellctl.mocks.script import Rule

BULK_DENSITY_G_MM3 = 0.0004      # coffee beans, about 0.4 g/cm3


class MockWorld:
    def __init__(self, geometry: CellGeometry, rules: list[Rule] | None = None,
                 tray_a_g: float = 5000.0, tray_b_g: float = 1000.0, grasp_mean_g: float = 22.0,
                 settle_s: float = 0.3, seed: int = 0, start: float = 0.0) -> None:
        self.geometry = geometry
        self.rules = list(rules or [])
        self.mass = {"a": float(tray_a_g), "b": float(tray_b_g)}
        self.held_g = 0.0
        self.lost_g = 0.0
        self.grasp_mean_g = grasp_mean_g
        self.settle_s = settle_s
        self.changed_at = {"a": -math.inf, "b": -math.inf}
        self.xyz = (geometry.home_x_mm, geometry.home_y_mm, geometry.home_z_mm)
        self.rng = np.random.default_rng(seed)
        self.start = start
        self.events: dict[str, list[float]] = defaultdict(list)
        self.op_counts: dict[str, int] = defaultdict(int)
        self.grasps: list[float] = []

    # ---------------------------------------------------------------- rules

    def count_op(self, device: str, op: str) -> int:
        self.op_counts[f"{device}.{op}"] += 1
        return self.op_counts[f"{device}.{op}"]

    def event(self, device: str, op: str, now: float) -> None:
        self.events[f"{device}.{op}"].append(now)

    def op_fault(self, device: str, op: str, count: int) -> Rule | None:
        for rule in self.rules:
            if rule.device == device and rule.op == op and rule.active_for_op(count):
                return rule
        return None

    def time_fault(self, device: str, now: float) -> Rule | None:
        for rule in self.rules:
            if rule.device == device and rule.active_at(now, self.start, self.events):
                return rule
        return None

    # ---------------------------------------------------------------- food

    def tray_at(self, x: float, y: float) -> str | None:
        for name, tray in self.geometry.trays.items():
            x0, y0, x1, y1 = tray.inner_rect_mm
            if x0 <= x <= x1 and y0 <= y <= y1:
                return name
        return None

    def level_mm(self, tray: str) -> float:
        t = self.geometry.trays[tray]
        return self.mass[tray] / (BULK_DENSITY_G_MM3 * t.length_mm * t.width_mm)

    @staticmethod
    def bump(x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray | float:
        """A smooth relief in -1..1: the food is not flat."""
        return 0.6 * np.sin(x / 53.0) * np.cos(y / 41.0) + 0.4 * np.sin((x + 2 * y) / 97.0)

    def surface_mm(self, tray: str, x: np.ndarray | float, y: np.ndarray | float):
        level = self.level_mm(tray)
        return np.maximum(level + min(4.0, level) * self.bump(x, y), 0.0)

    def grasp(self, now: float) -> float:
        """The gripper closes where the gantry is: food under it leaves the tray."""
        x, y, z = self.xyz
        tray = self.tray_at(x, y)
        if tray is None or z > float(self.surface_mm(tray, x, y)):
            return 0.0
        mean = self.grasp_mean_g * (1.0 + 0.3 * float(self.bump(x, y)))
        mass = float(np.clip(mean + self.rng.normal(0.0, 0.05 * self.grasp_mean_g), 0.0,
                             self.mass[tray]))
        self.mass[tray] -= mass
        self.held_g += mass
        self.changed_at[tray] = now
        self.grasps.append(mass)
        return mass

    def release(self, now: float, spill_fraction: float = 0.0) -> None:
        if self.held_g <= 0:
            return
        x, y, _ = self.xyz
        tray = self.tray_at(x, y)
        spilled = self.held_g * spill_fraction
        self.lost_g += spilled
        if tray is None:
            self.lost_g += self.held_g - spilled
        else:
            self.mass[tray] += self.held_g - spilled
            self.changed_at[tray] = now
        self.held_g = 0.0
