"""The controller: the cell, its FSM, the command handler and the cell_state_t publisher,
wired onto one bus. `tick()` is one pass of the main loop after the bus is drained."""

from __future__ import annotations

import logging
import math
from pathlib import Path

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.signing import key_from_env
from cellctl.controller.auth import ReplayGuard
from cellctl.controller.clock import Clock, FakeClock
from cellctl.controller.commands import CommandHandler
from cellctl.controller.config import CellGeometry, ControllerConfig
from cellctl.controller.context import Cell
from cellctl.controller.decisions import TRAYS
from cellctl.controller.machine import ControlFSM
from cellctl.controller.orders import OrderFile
from cellctl.msgs import cell_state_t

log = logging.getLogger("controller")


class Controller:
    def __init__(self, bus: Bus, config: ControllerConfig, geometry: CellGeometry,
                 clock: Clock | None = None, store_path: str | Path | None = None,
                 state_dir: str | Path | None = None, key: str | None = None,
                 seed: int | None = None) -> None:
        self.bus = bus
        self.clock = clock or Clock()
        # one key source: the variable named by security.key_env, read once, signs the
        # device commands and checks CELL_COMMAND and ORDER
        key = key if key is not None else key_from_env(config.key_env)
        self.cell = Cell(bus, self.clock, config, geometry,
                         str(store_path) if store_path else None, seed, key=key)
        self.cell.sync_commits = isinstance(self.clock, FakeClock)
        self.fsm = ControlFSM(self.cell, listener=self._on_transition)
        replay_file = Path(state_dir) / "replay.json" if state_dir else None
        self.guard = ReplayGuard(replay_file, config.window_s, key,
                                 started_wall_s=self.clock.wall())
        self.commands = CommandHandler(bus, self.fsm, self.guard)
        self.order_file = OrderFile(Path(state_dir) / "orders.json") if state_dir else None
        if self.order_file is not None:
            order_file = self.order_file
            self.commands.on_queued = lambda: order_file.note(self.cell.orders)
            restored = order_file.load()
            if restored:
                self.cell.orders.extend(restored)
                log.info("restored %d queued order%s (%s); waiting for START", len(restored),
                         "" if len(restored) == 1 else "s",
                         ", ".join(o.order_id for o in restored[:5])
                         + (" ..." if len(restored) > 5 else ""))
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
        msg.refusals = self.bus.refusals.summary()
        msg.samples_stored = cell.samples_stored
        self.bus.publish(ch.CELL_STATE, msg)
        self.last_publish = self.clock.monotonic()
        return msg

    def tick(self) -> None:
        self.fsm.tick()
        if self.order_file is not None:
            self.order_file.note(self.cell.orders)     # a background write when it changed
        if self.clock.monotonic() - self.last_publish >= self.period_s:
            self.publish_state()

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until the replay state and the order queue are on disk."""
        ok = self.guard.flush(timeout_s)
        return (self.order_file.flush(timeout_s) if self.order_file else True) and ok

    def close(self) -> None:
        self.guard.close()
        if self.order_file is not None:
            self.order_file.close()

    @property
    def state(self) -> str:
        return self.fsm.state
