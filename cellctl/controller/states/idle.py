"""IDLE: nothing moves; waiting for START. Every process starts here."""

from __future__ import annotations

from cellctl.controller.context import Cell
from cellctl.controller.states.base import StateWork


class Idle(StateWork):
    name = "IDLE"

    def on_enter(self, cell: Cell) -> None:
        cell.run = None
        cell.cycle = None
