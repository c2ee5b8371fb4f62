"""CELL_COMMAND and ORDER: checked (replay protection, ranges, known words), then acted on.

Anything refused is logged with its reason and counted (cell_state_t.rejected_messages);
it never crashes the controller and never causes a transition.
"""

from __future__ import annotations

import logging
import math
import re
import uuid

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.controller.auth import ReplayGuard
from cellctl.controller.context import Order, Run
from cellctl.controller.machine import ControlFSM
from cellctl.controller.table import RUNNING
from cellctl.msgs import cell_command_t, order_t

log = logging.getLogger("controller.commands")

COMMAND_NAMES = {cell_command_t.START: "START", cell_command_t.STOP: "STOP",
                 cell_command_t.PAUSE: "PAUSE", cell_command_t.RESUME: "RESUME",
                 cell_command_t.RESET: "RESET", cell_command_t.ESTOP: "ESTOP"}
MODES = ("collect", "serve")
ORDER_ID = re.compile(r"^[A-Za-z0-9_.:\-]{1,64}$")


class CommandHandler:
    def __init__(self, bus: Bus, fsm: ControlFSM, guard: ReplayGuard) -> None:
        self.bus, self.fsm, self.guard = bus, fsm, guard
        self.cell = fsm.cell
        bus.subscribe(ch.CELL_COMMAND, cell_command_t, self.on_command)
        bus.subscribe(ch.ORDER, order_t, self.on_order)

    def _reject(self, channel: str, reason: str) -> None:
        self.bus.reject(channel, reason)

    # ------------------------------------------------------------ commands

    def on_command(self, channel: str, msg: cell_command_t) -> None:
        name = COMMAND_NAMES.get(msg.command)
        if name is None:
            self._reject(channel, f"unknown command code {msg.command}")
            return
        refused = self.guard.check(msg, self.cell.clock.wall())
        if refused:
            if name == "ESTOP":
                # An e-stop is always obeyed: a replayed one stops the cell, which is safe.
                log.warning("ESTOP from %r obeyed although %s", msg.sender_id, refused)
            else:
                self._reject(channel, f"{name} from {msg.sender_id!r} refused: {refused}")
                return
        getattr(self, f"_{name.lower()}")(channel, msg)

    def _start(self, channel: str, msg: cell_command_t) -> None:
        state = self.fsm.state
        if state != "IDLE":
            self._reject(channel, f"START refused: the cell is in {state}, not IDLE")
            return
        if self.cell.estop_reason:
            self._reject(channel, "START refused: an e-stop is being handled")
            return
        if msg.mode not in MODES:
            self._reject(channel, f"START refused: unknown mode {msg.mode!r} "
                                  f"(collect or serve)")
            return
        if msg.mode == "collect" and msg.cycles < 0:
            self._reject(channel, f"START refused: cycles must be >= 0, got {msg.cycles}")
            return
        if msg.mode == "serve" and not self.cell.orders:
            self._reject(channel, "START serve refused: no order is queued")
            return
        self.start(msg.mode, int(msg.cycles), f"START {msg.mode} from {msg.sender_id!r}")

    def start(self, mode: str, cycles: int, why: str) -> None:
        run_id = f"{self.cell.clock.utime():x}-{uuid.uuid4().hex[:8]}"
        self.cell.run = Run(run_id, mode, cycles if mode == "collect" else 0, self.cell.config.food)
        what = (f"{cycles} cycle(s)" if cycles else "until stopped") if mode == "collect" \
            else f"{len(self.cell.orders)} order(s)"
        self.fsm.fire("start", f"{why}: {mode} run {run_id}, {what}")

    def _stop(self, channel: str, msg: cell_command_t) -> None:
        state = self.fsm.state
        if state == "PAUSED":
            self.fsm.fire("stop", f"STOP from {msg.sender_id!r} while paused")
        elif state in RUNNING and self.cell.run is not None:
            self.cell.run.stop_requested = True
            log.info("STOP from %r: finishing the cycle in flight, then IDLE", msg.sender_id)
        else:
            log.info("STOP from %r: nothing to stop in %s", msg.sender_id, state)

    def _pause(self, channel: str, msg: cell_command_t) -> None:
        if self.fsm.state in RUNNING and self.cell.run is not None:
            self.cell.run.pause_requested = True
            log.info("PAUSE from %r: pausing at home after the cycle in flight", msg.sender_id)
        else:
            self._reject(channel, f"PAUSE refused: the cell is in {self.fsm.state}, not running")

    def _resume(self, channel: str, msg: cell_command_t) -> None:
        if self.fsm.state == "PAUSED":
            self.fsm.fire("resume", f"RESUME from {msg.sender_id!r}")
        elif self.cell.run is not None and self.cell.run.pause_requested:
            self.cell.run.pause_requested = False
            log.info("RESUME from %r: pause cancelled", msg.sender_id)
        else:
            self._reject(channel, f"RESUME refused: the cell is in {self.fsm.state}, not PAUSED")

    def _reset(self, channel: str, msg: cell_command_t) -> None:
        if self.fsm.state in ("FAULT", "ESTOP"):
            self.fsm.fire("reset", f"RESET from {msg.sender_id!r}: leaving {self.fsm.state}")
        else:
            self._reject(channel, f"RESET refused: the cell is in {self.fsm.state}; RESET only "
                                  "leaves FAULT or ESTOP")

    def _estop(self, channel: str, msg: cell_command_t) -> None:
        if not self.cell.estop_reason:
            self.cell.estop_reason = f"ESTOP from {msg.sender_id or 'an unnamed sender'!r}"

    # ------------------------------------------------------------ orders

    def on_order(self, channel: str, msg: order_t) -> None:
        problem = self.order_problem(msg)
        if problem:
            self._reject(channel, f"order {msg.order_id!r} refused: {problem}")
            return
        refused = self.guard.check(msg, self.cell.clock.wall())
        if refused:
            self._reject(channel, f"order {msg.order_id!r} from {msg.sender_id!r} refused: "
                                  f"{refused}")
            return
        order = Order.from_msg(msg, self.cell.config.default_tolerance_pct)
        self.cell.orders.append(order)
        log.info("order %s queued: %d x %g g of %s (%s, tolerance %g %%)", order.order_id,
                 order.count, order.target_g, order.food, order.rule, order.tolerance_pct)

    def order_problem(self, msg: order_t) -> str:
        cfg = self.cell.config
        if not ORDER_ID.match(msg.order_id or ""):
            return "order_id must be 1 to 64 letters, digits or ._:-"
        if any(o.order_id == msg.order_id for o in self.cell.orders):
            return "an order with this id is already queued"
        if not math.isfinite(msg.target_g) or msg.target_g <= 0:
            return f"target {msg.target_g} g must be above 0 g"
        if msg.target_g > cfg.max_target_g:
            return (f"target {msg.target_g:g} g is more than one grasp can hold "
                    f"(at most {cfg.max_target_g:g} g)")
        if msg.count < 1 or msg.count > cfg.max_count:
            return f"count {msg.count} must be 1 to {cfg.max_count}"
        if not math.isfinite(msg.tolerance_pct) or msg.tolerance_pct < 0 \
                or msg.tolerance_pct > 100:
            return f"tolerance {msg.tolerance_pct} % must be 0 (default) to 100 %"
        if msg.rule not in cfg.rules:
            return f"unknown rule {msg.rule!r} (known: {', '.join(cfg.rules)})"
        if not msg.food or not re.match(r"^[a-z0-9_\-]{1,40}$", msg.food):
            return f"food name {msg.food!r} is not a food profile name"
        return ""
