"""The controller: the cell, its FSM, the command handler and the cell_state_t publisher,
wired onto one bus. `tick()` is one pass of the main loop after the bus is drained."""

from __future__ import annotations

import math
from pathlib import Path

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.controller.auth import ReplayGuard, key_from_env
from cellctl.controller.clock import Clock
from cellctl.controller.commands import CommandHandler
from cellctl.controller.config import CellGeometry, ControllerConfig
from cellctl.controller.context import Cell
from cellctl.controller.decisions import TRAYS
from cellctl.controller.machine import ControlFSM
from cellctl.msgs import cell_state_t


class Controller:
    def __init__(self, bus: Bus, config: ControllerConfig, geometry: CellGeometry,
                 clock: Clock | None = None, store_path: str | Path | None = None,
                 state_dir: str | Path | None = None, key: str | None = None,
                 seed: int | None = None) -> None:
        self.bus = bus
        self.clock = clock or Clock()
        self.cell = Cell(bus, self.clock, config, geometry,
                         str(store_path) if store_path else None, seed)
        self.fsm = ControlFSM(self.cell, listener=self._on_transition)
        replay_file = Path(state_dir) / "replay.json" if state_dir else None
        self.guard = ReplayGuard(replay_file, config.window_s,
                                 key if key is not None else key_from_env(config.key_env))
        self.commands = CommandHandler(bus, self.fsm, self.guard)
        self.state_seq = 0
        self.last_publish = -math.inf
        self.period_s = 1.0 / config.state_hz
        self.history: list[tuple[str, str]] = []

    def _on_transition(self, previous: str, state: str, trigger: str, reason: str) -> None:
        self.history.append((state, reason))
        self.publish_state()

    def publish_state(self) -> cell_state_t:
        cell = self.cell
        msg = cell_state_t()
        msg.utime = self.clock.utime()
        self.state_seq += 1
        msg.seq = self.state_seq
        msg.state = self.fsm.state
        msg.previous_state = self.fsm.previous
        msg.mode = cell.run.mode if cell.run else ""
        msg.cycle = cell.cycle.number if cell.cycle else cell.cycle_count
        tray = cell.cycle.pick_tray if cell.cycle and cell.cycle.pick_tray else cell.current_tray
        msg.pick_tray = TRAYS.index(tray) if tray else 0
        msg.reason = self.fsm.reason
        order = cell.order
        msg.order_id = order.order_id if order else ""
        msg.order_remaining = order.remaining if order else 0
        msg.faults = cell.faults
        msg.rejected_messages = self.bus.rejected
        msg.samples_stored = cell.samples_stored
        self.bus.publish(ch.CELL_STATE, msg)
        self.last_publish = self.clock.monotonic()
        return msg

    def tick(self) -> None:
        self.fsm.tick()
        if self.clock.monotonic() - self.last_publish >= self.period_s:
            self.publish_state()

    @property
    def state(self) -> str:
        return self.fsm.state
