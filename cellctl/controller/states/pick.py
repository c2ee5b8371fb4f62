"""PICK: open, travel at safe height, descend to surface - grasp_depth, close gently, lift."""

from __future__ import annotations

from cellctl.controller.context import Cell
from cellctl.controller.devices import DONE, FAILED
from cellctl.controller.states import motion
from cellctl.controller.states.base import RequestSequence, StateWork, Step


class Pick(StateWork):
    name = "PICK"

    def on_enter(self, cell: Cell) -> None:
        c = cell.cycle
        assert c is not None
        safe = cell.geometry.safe_z_mm
        self.sequence = RequestSequence([
            ("open", lambda: motion.gripper_open(cell, "opening the gripper before the pick")),
            ("above", lambda: motion.move(cell, "travel above the grasp point", c.x_mm, c.y_mm,
                                          safe)),
            ("descend", lambda: motion.move(cell, "descend into the food", c.x_mm, c.y_mm,
                                            c.z_mm)),
            ("close", lambda: motion.gripper_close(cell, "closing the gripper on the food")),
            ("lift", lambda: motion.move(cell, "lift out of the food", c.x_mm, c.y_mm, safe)),
        ])

    def run(self, cell: Cell) -> Step | None:
        outcome, reason = self.sequence.poll()
        if outcome == FAILED:
            return Step("fault", reason)
        if outcome == DONE:
            return Step("picked", "grasped and lifted to safe height")
        return None
