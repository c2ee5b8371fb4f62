"""Talking to a running cell over its bus: commands, orders, states and weighed grasps.

This is what a line script does: send signed commands and orders, watch CELL_STATE,
count GRASP_RESULT. `cellctl collect`, the serve step of the demo and the benchmarks
drive the cell through it and nothing else.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from cellctl.bus import Bus, channels
from cellctl.msgs import cell_command_t, cell_state_t, grasp_result_t
from cellctl.ops.send import make_command, make_order, operator_key

log = logging.getLogger("session")

RUNNING_STATES = ("HOME", "SELECT_TRAY", "CAPTURE", "FILL", "PLAN", "PICK", "PLACE", "WEIGH")


class SessionError(RuntimeError):
    """The cell did not do what was asked; the message says what it did instead."""


@dataclass
class CellSession:
    bus: Bus
    sender: str = "cellctl-session"
    key: str = field(default_factory=operator_key)
    state: cell_state_t | None = None
    grasps: list[grasp_result_t] = field(default_factory=list)
    on_grasp: Callable[[grasp_result_t], None] | None = None
    transitions: list[str] = field(default_factory=list)
    _sample_ids: set[int] = field(default_factory=set)

    def __post_init__(self) -> None:
        self.bus.subscribe(channels.CELL_STATE, cell_state_t, self._on_state)
        self.bus.subscribe(channels.GRASP_RESULT, grasp_result_t, self._on_grasp)

    def _on_state(self, _ch: str, msg: cell_state_t) -> None:
        if self.state is None or msg.state != self.state.state:
            self.transitions.append(msg.state)
            if msg.state == "FAULT":
                log.warning("cell went to FAULT in cycle %d: %s", msg.cycle, msg.reason)
        self.state = msg

    def _on_grasp(self, _ch: str, msg: grasp_result_t) -> None:
        if msg.sample_id >= 0 and msg.sample_id in self._sample_ids:
            return  # the same weighed grasp announced again
        self._sample_ids.add(msg.sample_id)
        self.grasps.append(msg)
        if self.on_grasp is not None:
            self.on_grasp(msg)

    @property
    def state_name(self) -> str:
        return self.state.state if self.state is not None else ""

    def command(self, name: str, mode: str = "", cycles: int = 0) -> None:
        self.bus.publish(channels.CELL_COMMAND,
                         make_command(name, mode, cycles, self.sender, self.key))

    def order(self, target_g: float, count: int, food: str, rule: str,
              tolerance_pct: float = 0.0, order_id: str | None = None) -> str:
        msg = make_order(target_g, count, food, rule, tolerance_pct, order_id, self.sender,
                         self.key)
        self.bus.publish(channels.ORDER, msg)
        return msg.order_id

    def wait_state(self, states: tuple[str, ...], timeout_s: float) -> bool:
        return self.bus.spin_until(lambda: self.state_name in states, timeout_s)

    def wait_for_controller(self, timeout_s: float = 30.0) -> None:
        if not self.bus.spin_until(lambda: self.state is not None, timeout_s):
            raise SessionError(f"no CELL_STATE from the controller within {timeout_s:.0f} s")

    def start(self, mode: str, cycles: int = 0, timeout_s: float = 15.0) -> None:
        """From IDLE (resetting a FAULT first), START and wait until the cycle runs."""
        self.wait_for_controller()
        if self.state_name in ("FAULT", "ESTOP"):
            log.info("controller in %s (%s): sending RESET", self.state_name,
                     self.state.reason if self.state else "")
            self.command("reset")
            if not self.wait_state(("IDLE",), timeout_s):
                raise SessionError(f"RESET did not bring the cell to IDLE: {self.describe()}")
        self.command("start", mode, cycles)
        if not self.wait_state(RUNNING_STATES, timeout_s):
            raise SessionError(f"START {mode} did not start a cycle: {self.describe()}")

    def serve(self, target_g: float, count: int, food: str, rule: str,
              tolerance_pct: float = 0.0, max_faults: int = 3,
              stall_s: float = 120.0) -> list[grasp_result_t]:
        """One order of `count` grasps, served from IDLE: its weighed grasps, in order.

        A FAULT is reset and the order carries on (it stays queued in the controller),
        at most `max_faults` times; no grasp for `stall_s` is an error."""
        order_id = self.order(target_g, count, food, rule, tolerance_pct)
        first = len(self.grasps)
        self.spin(0.2)      # the controller has the order before START
        self.start("serve")
        faults, last, seen = 0, time.monotonic(), 0

        def served() -> list[grasp_result_t]:
            return [g for g in self.grasps[first:] if g.order_id == order_id]

        while len(served()) < count:
            self.spin(0.2)
            if len(served()) > seen:
                seen, last = len(served()), time.monotonic()
            if self.state_name in ("FAULT", "ESTOP"):
                faults += 1
                if faults > max_faults:
                    raise SessionError(f"order {order_id}: {faults} faults, the last: "
                                       f"{self.describe()}")
                log.warning("order %s: %s; resetting and serving on", order_id,
                            self.describe())
                self.start("serve")
            elif self.state_name == "IDLE" and len(served()) < count:
                self.spin(1.0)
                if self.state_name == "IDLE" and len(served()) < count:
                    raise SessionError(f"order {order_id} ended after {len(served())} of "
                                       f"{count} grasps: {self.describe()}")
            elif time.monotonic() - last > stall_s:
                raise SessionError(f"order {order_id}: no grasp for {stall_s:.0f} s: "
                                   f"{self.describe()}")
        self.wait_state(("IDLE",), 30.0)
        return served()

    def stop(self, timeout_s: float = 60.0) -> None:
        self.command("stop")
        self.wait_state(("IDLE", "FAULT", "ESTOP"), timeout_s)

    def describe(self) -> str:
        if self.state is None:
            return "no state from the controller"
        return f"state {self.state.state} in cycle {self.state.cycle}: {self.state.reason}"

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.bus.handle(min(0.05, max(0.0, deadline - time.monotonic())))


__all__ = ["CellSession", "SessionError", "RUNNING_STATES", "cell_command_t"]
