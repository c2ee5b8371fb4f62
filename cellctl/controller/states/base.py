"""The shape of a state's work, and a sequence of device requests for the motion states."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from cellctl.controller.context import Cell
from cellctl.controller.devices import DONE, FAILED, Request


@dataclass(frozen=True)
class Step:
    """What a tick decided: fire `trigger`, with the reason in words."""

    trigger: str
    reason: str


class StateWork:
    """A state's work. run() is one tick: it must return quickly, never block."""

    name = ""

    def on_enter(self, cell: Cell) -> None:
        pass

    def run(self, cell: Cell) -> Step | None:
        return None

    def on_exit(self, cell: Cell) -> None:
        pass


def scales_settled(cell: Cell, since: float, moment: str) -> tuple[bool, Step | None]:
    """Whether both scales have settled; if not, the fault to raise (or None to keep waiting).

    `moment` says when in words ("before the pick", "after the place") for the fault reason.
    """
    scales = cell.devices.scales
    fault = scales.fault()
    if fault:
        return False, Step("fault", fault)
    if scales.settled(cell.config.stable_readings):
        return True, None
    limit = cell.config.timeouts.scale_settle_s
    if cell.clock.monotonic() - since >= limit:
        return False, Step("fault", f"scales not stable within {limit:g} s {moment}: "
                                    f"{scales.describe()}")
    return False, None


class RequestSequence:
    """Device requests one after the other; the first failure fails the sequence."""

    def __init__(self, steps: list[tuple[str, Callable[[], Request]]]) -> None:
        self.steps = steps
        self.index = 0
        self.current: Request | None = None
        self.completed: list[str] = []

    def poll(self) -> tuple[str, str]:
        """(DONE | FAILED | 'pending', reason)."""
        while self.index < len(self.steps):
            if self.current is None:
                self.current = self.steps[self.index][1]()
            outcome = self.current.poll()
            if outcome == FAILED:
                return FAILED, self.current.reason
            if outcome != DONE:
                return "pending", ""
            self.completed.append(self.steps[self.index][0])
            self.index += 1
            self.current = None
        return DONE, ""

    @property
    def step_name(self) -> str:
        return self.steps[self.index][0] if self.index < len(self.steps) else "done"
