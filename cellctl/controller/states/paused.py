"""PAUSED: held at home between cycles until RESUME (or STOP)."""

from __future__ import annotations

from cellctl.controller.context import Cell
from cellctl.controller.states.base import StateWork


class Paused(StateWork):
    name = "PAUSED"

    def on_exit(self, cell: Cell) -> None:
        if cell.run is not None:
            cell.run.pause_requested = False
