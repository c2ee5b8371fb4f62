"""The controller and the scripted cell in one process on memq, driven by a fake clock.

The devices are the in-process devices over the simulator's plant (`cellctl.sim.devices`,
coffee by default), the fault script their layer, the planner the scripted double
(`MockPlanner`); the camera's stereo holes are filled (`perfect_depth`, default on) so that
a cycle captures once unless the script says otherwise. Time jumps from event to event
(`EventLoop`). Scripted tests use it to run minutes of cell time in a fraction of a second
and to read what the controller published, exactly as another process would see it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.controller.auth import sign
from cellctl.controller.clock import FakeClock
from cellctl.controller.config import ControllerConfig, load_cell, load_controller
from cellctl.controller.controller import Controller
from cellctl.mocks.cell import MockCell
from cellctl.mocks.script import Rule
from cellctl.msgs import cell_command_t, cell_state_t, grasp_result_t, order_t
from cellctl.ops.send import make_command, make_order
from cellctl.sim.devices.loop import EventLoop


class Rig:
    def __init__(self, tmp: str | Path, rules: list[Rule] | None = None,
                 config: ControllerConfig | None = None, key: str = "", dt_s: float = 0.1,
                 seed: int = 1, state_dir: str | Path | None = None,
                 perfect_depth: bool = True, **world: float | str) -> None:
        self.tmp = Path(tmp)
        self.bus = Bus("memq://")
        self.clock = FakeClock()
        self.dt_s = dt_s
        self.geometry = load_cell()
        self.config = config or load_controller()
        self.mocks = MockCell(self.bus, self.clock, self.geometry, rules, seed=seed,
                              perfect_depth=perfect_depth, **world)  # type: ignore[arg-type]
        self.controller = Controller(self.bus, self.config, self.geometry, self.clock,
                                     store_path=self.tmp / "samples.db",
                                     state_dir=state_dir or self.tmp / "state", key=key, seed=seed)
        self.states: list[cell_state_t] = []
        self.results: list[grasp_result_t] = []
        self.bus.subscribe(ch.CELL_STATE, cell_state_t, lambda _c, m: self.states.append(m))
        self.bus.subscribe(ch.GRASP_RESULT, grasp_result_t, lambda _c, m: self.results.append(m))
        self.key = key
        self._seq = int(time.time() * 1e6)
        self.loop = EventLoop(self.bus, self.clock, self.mocks, self.controller,
                              max_step_s=dt_s)

    # ---------------------------------------------------------------- time

    def step(self) -> None:
        """One event: what is due happens, the controller ticks, time jumps to the next."""
        self.loop.step()

    def run_until(self, done: Callable[[], bool], max_s: float = 120.0) -> bool:
        return self.loop.run_until(done, max_s)

    def run_for(self, seconds: float) -> None:
        self.loop.run_for(seconds)

    @property
    def plant(self):
        """The plant behind the devices (SimCell and the tool tip): for checks, never used
        by a decision."""
        return self.mocks.plant

    # ---------------------------------------------------------------- what happened

    @property
    def state(self) -> str:
        return self.controller.state

    def published(self) -> list[tuple[str, str]]:
        """(state, reason) of every transition, as read back from CELL_STATE (the steady 5 Hz
        repeats of the same state and reason collapse into one)."""
        out: list[tuple[str, str]] = []
        for msg in self.states:
            if not out or out[-1] != (msg.state, msg.reason):
                out.append((msg.state, msg.reason))
        return out

    def transitions(self) -> list[str]:
        return [state for state, _ in self.published()]

    def history(self) -> list[str]:
        return [state for state, _ in self.controller.history]

    def reasons(self, state: str | None = None) -> list[str]:
        return [r for s, r in self.controller.history if state is None or s == state]

    # ---------------------------------------------------------------- commands

    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def command(self, command: int, mode: str = "", cycles: int = 0, sender: str = "test",
                **overrides: object) -> cell_command_t:
        msg = make_command(command, mode, cycles, sender, utime=self.clock.utime(),
                           seq=self.next_seq())
        msg.sender_id = sender        # as given, even empty: tests send bad ones on purpose
        self._finish(msg, overrides)
        self.bus.publish(ch.CELL_COMMAND, msg)
        return msg

    def _finish(self, msg: cell_command_t | order_t, overrides: dict[str, object]) -> None:
        """Apply field overrides, then sign with the rig's key unless a signature is given."""
        msg.signature = ""
        for name, value in overrides.items():
            setattr(msg, name, value)
        if self.key and "signature" not in overrides:
            msg.signature = sign(msg, self.key)

    def start(self, mode: str = "collect", cycles: int = 1) -> None:
        self.command(cell_command_t.START, mode, cycles)

    def order(self, target_g: float = 22.0, count: int = 1, rule: str = "baseline",
              order_id: str = "o1", food: str = "coffee", tolerance_pct: float = 10.0,
              **overrides: object) -> order_t:
        msg = make_order(target_g, count, food, rule, tolerance_pct, order_id, "test",
                         utime=self.clock.utime(), seq=self.next_seq())
        msg.order_id = order_id       # as given, even empty: tests send bad ones on purpose
        self._finish(msg, overrides)
        self.bus.publish(ch.ORDER, msg)
        return msg


def with_config(config: ControllerConfig, **changes: object) -> ControllerConfig:
    """A copy of config with some fields changed; nested ones as timeouts__camera_s=1.0."""
    top: dict[str, object] = {}
    nested: dict[str, dict[str, object]] = {}
    for name, value in changes.items():
        if "__" in name:
            group, field = name.split("__", 1)
            nested.setdefault(group, {})[field] = value
        else:
            top[name] = value
    for group, fields in nested.items():
        top[group] = dataclasses.replace(getattr(config, group), **fields)
    return dataclasses.replace(config, **top)
