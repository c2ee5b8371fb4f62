"""SELECT_TRAY: both scales stable, then pick from the heavier tray or switch direction."""

from __future__ import annotations

from cellctl.controller.context import Cell
from cellctl.controller.decisions import select_pick_tray
from cellctl.controller.states.base import StateWork, Step, scales_settled


class SelectTray(StateWork):
    name = "SELECT_TRAY"

    def on_enter(self, cell: Cell) -> None:
        cell.new_cycle()
        cell.devices.scales.mark()
        self.since = cell.clock.monotonic()

    def run(self, cell: Cell) -> Step | None:
        ready, step = scales_settled(cell, self.since, "before the pick")
        if not ready:
            return step
        masses = cell.devices.scales.masses()
        choice = select_pick_tray(masses, cell.current_tray, cell.config.switch_below_g,
                                  cell.config.switch_below_fraction)
        if choice.tray is None:
            return Step("fault", choice.reason)
        cycle = cell.cycle
        assert cycle is not None
        cycle.pick_tray = choice.tray
        cycle.masses_before = masses
        cell.current_tray = choice.tray
        return Step("selected", choice.reason)
