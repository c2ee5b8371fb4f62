"""PLACE: travel to a random point of the place tray, release at place_z, lift."""

from __future__ import annotations

from cellctl.controller.context import Cell
from cellctl.controller.decisions import other_tray, random_grasp_point
from cellctl.controller.devices import DONE, FAILED
from cellctl.controller.states import motion
from cellctl.controller.states.base import RequestSequence, StateWork, Step


class Place(StateWork):
    name = "PLACE"

    def on_enter(self, cell: Cell) -> None:
        c = cell.cycle
        assert c is not None and c.pick_tray is not None
        region = c.regions[other_tray(c.pick_tray)]
        x, y = random_grasp_point(cell.rng, region, cell.geometry.edge_margin_mm)
        c.place_xy = (x, y)
        g = cell.geometry

        def release():
            return motion.gripper_open(cell, "releasing the food")

        self.sequence = RequestSequence([
            ("travel", lambda: motion.move(cell, "travel above the place tray", x, y,
                                           g.safe_z_mm)),
            ("lower", lambda: motion.move(cell, "lower to the place height", x, y,
                                          g.place_z_mm)),
            ("release", release),
            ("lift", lambda: motion.move(cell, "lift after the place", x, y, g.safe_z_mm)),
        ])
        self.marked = False

    def run(self, cell: Cell) -> Step | None:
        outcome, reason = self.sequence.poll()
        if outcome == FAILED:
            return Step("fault", reason)
        if not self.marked and "release" in self.sequence.completed:
            # WEIGH counts only readings from settle_min_s after the release
            cell.devices.scales.mark(cell.config.settle_min_s)
            self.marked = True
        if outcome == DONE:
            c = cell.cycle
            assert c is not None and c.place_xy is not None
            return Step("placed", f"released over tray {other_tray(c.pick_tray or 'a')} at "
                                  f"({c.place_xy[0]:.0f}, {c.place_xy[1]:.0f}) mm")
        return None
