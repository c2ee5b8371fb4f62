"""HOME: the gantry out of the camera's view; the boundary between cycles.

Here a run ends (cycles done, orders served, STOP asked) or pauses (PAUSE asked).
"""

from __future__ import annotations

from cellctl.controller.context import Cell
from cellctl.controller.devices import DONE, FAILED
from cellctl.controller.states import motion
from cellctl.controller.states.base import RequestSequence, StateWork, Step


class Home(StateWork):
    name = "HOME"

    def on_enter(self, cell: Cell) -> None:
        g = cell.geometry
        steps = []
        if not cell.devices.gantry.homed:
            steps.append(("homing", lambda: motion.home(cell)))
        steps.append(("out of view", lambda: motion.move(cell, "going home", g.home_x_mm,
                                                         g.home_y_mm, g.home_z_mm)))
        self.sequence = RequestSequence(steps)

    def run(self, cell: Cell) -> Step | None:
        outcome, reason = self.sequence.poll()
        if outcome == FAILED:
            return Step("fault", reason)
        if outcome != DONE:
            return None
        run = cell.run
        assert run is not None
        if run.finished(cell.orders):
            if run.stop_requested:
                why = "stopped as asked"
            elif run.mode == "collect":
                why = f"collect run finished: {run.done} cycle(s) done"
            else:
                why = "every order served"
            return Step("finish", why)
        if run.pause_requested:
            return Step("pause", "paused as asked, at home between cycles")
        return Step("homed", "gantry home and out of view")
