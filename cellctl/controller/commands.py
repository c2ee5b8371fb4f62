"""CELL_COMMAND and ORDER: checked (replay protection, ranges, known words), then acted on.

Anything refused is logged with its reason (cellctl/bus/refusals.py: the first of each
kind at once, a flood summarised) and counted (cell_state_t.rejected_messages and
.refusals); it never crashes the controller and never causes a transition. What an order
must be is in cellctl/controller/orders.py.
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.bus import reason_kind
from cellctl.bus.refusals import clip
from cellctl.controller.auth import ReplayGuard
from cellctl.controller.context import Order, Run
from cellctl.controller.machine import ControlFSM
from cellctl.controller.orders import ORDER_ID, OrderRules
from cellctl.controller.table import RUNNING
from cellctl.msgs import cell_command_t, device_health_t, order_t

log = logging.getLogger("controller.commands")

COMMAND_NAMES = {cell_command_t.START: "START", cell_command_t.STOP: "STOP",
                 cell_command_t.PAUSE: "PAUSE", cell_command_t.RESUME: "RESUME",
                 cell_command_t.RESET: "RESET", cell_command_t.ESTOP: "ESTOP",
                 cell_command_t.CANCEL: "CANCEL"}
MODES = ("collect", "serve")


def _kind(refused: str) -> str:
    """The short kind of a replay-guard refusal, for the refusal counts."""
    for kind in ("outside the", "bad signature", "unsigned", "replayed", "sender_id",
                 "before this controller started", "not remembered"):
        if kind in refused:
            return {"outside the": "stale timestamp", "replayed": "replayed seq",
                    "sender_id": "bad sender id", "unsigned": "unsigned",
                    "before this controller started": "sent before the start",
                    "not remembered": "unknown sender after a flood"}.get(kind, kind)
    return refused[:64]


class CommandHandler:
    def __init__(self, bus: Bus, fsm: ControlFSM, guard: ReplayGuard,
                 rules: OrderRules | None = None) -> None:
        self.bus, self.fsm, self.guard = bus, fsm, guard
        self.cell = fsm.cell
        self.on_queued: Callable[[], None] | None = None   # the controller's order file
        capacity = getattr(getattr(getattr(self.cell.geometry, "gripper", None), "fingers",
                                   None), "capacity_cm3", None)
        self.rules = rules or OrderRules(self.cell.config, capacity)
        bus.subscribe(ch.CELL_COMMAND, cell_command_t, self.on_command)
        bus.subscribe(ch.ORDER, order_t, self.on_order)
        bus.subscribe(ch.health("planner"), device_health_t, self.on_planner_health)

    def _reject(self, channel: str, reason: str, sender: str = "", kind: str = "") -> None:
        self.bus.reject(channel, reason, sender=clip(sender), kind=kind)

    def on_planner_health(self, channel: str, msg: device_health_t) -> None:
        foods = {f for f in msg.foods[:256] if len(f) <= 40}
        if foods != self.rules.planner_foods:
            log.info("the planner has model bundles for %s", ", ".join(sorted(foods)) or "no food")
        self.rules.planner_foods = foods

    # ------------------------------------------------------------ commands

    def on_command(self, channel: str, msg: cell_command_t) -> None:
        name = COMMAND_NAMES.get(msg.command)
        sender = clip(msg.sender_id)
        if name is None:
            self._reject(channel, f"unknown command code {msg.command}", msg.sender_id,
                         "unknown command")
            return
        refused = self.guard.check(msg, self.cell.clock.wall())
        if refused:
            if name == "ESTOP":
                # An e-stop is always obeyed: a replayed one stops the cell, which is safe.
                log.warning("ESTOP from %r obeyed although %s", sender, refused)
            else:
                self._reject(channel, f"{name} from {sender!r} refused: {refused}",
                             msg.sender_id, _kind(refused))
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
        self.start(msg.mode, int(msg.cycles), f"START {msg.mode} from {clip(msg.sender_id)!r}")

    def start(self, mode: str, cycles: int, why: str) -> None:
        run_id = f"{self.cell.clock.utime():x}-{uuid.uuid4().hex[:8]}"
        self.cell.run = Run(run_id, mode, cycles if mode == "collect" else 0, self.cell.config.food)
        what = (f"{cycles} cycle(s)" if cycles else "until stopped") if mode == "collect" \
            else f"{len(self.cell.orders)} order(s)"
        self.fsm.fire("start", f"{why}: {mode} run {run_id}, {what}")

    def _stop(self, channel: str, msg: cell_command_t) -> None:
        state = self.fsm.state
        if state == "PAUSED":
            self.fsm.fire("stop", f"STOP from {clip(msg.sender_id)!r} while paused")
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
            self.fsm.fire("resume", f"RESUME from {clip(msg.sender_id)!r}")
        elif self.cell.run is not None and self.cell.run.pause_requested:
            self.cell.run.pause_requested = False
            log.info("RESUME from %r: pause cancelled", msg.sender_id)
        else:
            self._reject(channel, f"RESUME refused: the cell is in {self.fsm.state}, not PAUSED")

    def _reset(self, channel: str, msg: cell_command_t) -> None:
        if self.fsm.state in ("FAULT", "ESTOP"):
            self.fsm.fire("reset", f"RESET from {clip(msg.sender_id)!r}: leaving {self.fsm.state}")
        else:
            self._reject(channel, f"RESET refused: the cell is in {self.fsm.state}; RESET only "
                                  "leaves FAULT or ESTOP")

    def _estop(self, channel: str, msg: cell_command_t) -> None:
        if not self.cell.estop_reason:
            self.cell.estop_reason = f"ESTOP from {clip(msg.sender_id) or 'an unnamed sender'!r}"

    def _cancel(self, channel: str, msg: cell_command_t) -> None:
        order_id = msg.order_id
        if not ORDER_ID.fullmatch(order_id or ""):
            self._reject(channel, f"CANCEL refused: {clip(order_id)!r} is not an order id",
                         msg.sender_id, "cancel: bad order id")
            return
        orders = self.cell.orders
        order = next((o for o in orders if o.order_id == order_id), None)
        if order is None:
            self._reject(channel, f"CANCEL refused: no order {order_id!r} is queued",
                         msg.sender_id, "cancel: no such order")
            return
        serving = (self.fsm.state in RUNNING and self.cell.run is not None
                   and self.cell.run.mode == "serve" and orders[0] is order)
        who = clip(msg.sender_id)
        if serving:
            # the grasp in flight finishes and is counted; it is the order's last
            order.remaining = min(order.remaining, 1)
            log.info("CANCEL from %r: order %s ends after the grasp in flight (%d done)",
                     who, order_id, order.done)
        else:
            orders.remove(order)
            log.info("CANCEL from %r: order %s dropped from the queue (%d of %d grasps done)",
                     who, order_id, order.done, order.count)

    # ------------------------------------------------------------ orders

    def on_order(self, channel: str, msg: order_t) -> None:
        label = clip(msg.order_id)
        problem = self.order_problem(msg)
        if problem:
            self._reject(channel, f"order {label!r} refused: {problem}", msg.sender_id,
                         reason_kind(problem.split(":")[0]))
            return
        refused = self.guard.check(msg, self.cell.clock.wall())
        if refused:
            self._reject(channel, f"order {label!r} from {clip(msg.sender_id)!r} refused: "
                                  f"{refused}", msg.sender_id, _kind(refused))
            return
        order = Order.from_msg(msg, self.cell.config.default_tolerance_pct)
        self.cell.orders.append(order)
        if self.on_queued is not None:
            self.on_queued()            # on its way to disk before the next tick
        log.info("order %s queued: %d x %g g of %s (%s, tolerance %g %%)", order.order_id,
                 order.count, order.target_g, order.food, order.rule, order.tolerance_pct)
        if self.rules.planner_foods is None and order.rule in self.cell.config.model_rules:
            log.info("order %s: the planner has not reported its model bundles yet; it checks "
                     "the %s bundle when it plans", order.order_id, order.food)

    def order_problem(self, msg: order_t) -> str:
        return self.rules.problem(msg, self.cell.orders)
