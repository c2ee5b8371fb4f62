"""Fault scripts for the in-process devices: what goes wrong, on which device, and when.

The devices (cellctl/sim/devices, backed by the simulator's plant) consult a `FaultScript`
before they answer a command or publish a status: the rules are a layer over the plant,
never a physics of their own.

A script is a TOML file of `[[rule]]` tables (or a list of the same in Python):

    [[rule]]                      # scale B unstable for 2 s after the first release
    device = "scale_b"
    fault = "unstable"
    after = "gripper.open#2"      # the 2nd open is the first release of cycle 1
    duration_s = 2.0

    [[rule]]                      # the gripper reports overload on the 3rd close
    device = "gripper"
    fault = "overload"
    nth = 3

    [[rule]]                      # the camera returns NaN holes twice
    device = "camera"
    fault = "nan_holes"
    nth = 1
    times = 2

    [[rule]]                      # the planner does not answer
    device = "planner"
    fault = "silent"
    times = 0                     # 0: every operation from nth on

A rule with `nth` counts the device's operations (gripper: close unless `op` says
open, gantry: move, camera: trigger, planner: request). Without `nth` it is a time
window: from `at_s` seconds after the mock started, or after the event `after`
("device.op#n"), lasting `duration_s` (0: for ever).
"""

from __future__ import annotations

import math
import tomllib
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

FAULTS: dict[str, tuple[str, ...]] = {
    "scale_a": ("unstable", "silent", "error", "no_link", "overload"),
    "scale_b": ("unstable", "silent", "error", "no_link", "overload"),
    "gripper": ("overload", "ignore", "silent", "no_link", "spill"),
    "gantry": ("drive_fault", "ignore", "silent", "no_link"),
    "camera": ("nan_holes", "nan_storm", "silent", "garbage", "no_markers"),
    # out_of_reach: the plan for tray a has no candidate within the window of the target
    "planner": ("silent", "error", "garbage", "outside", "out_of_reach"),
}
DEFAULT_OP = {"scale_a": "reading", "scale_b": "reading", "gripper": "close", "gantry": "move",
              "camera": "trigger", "planner": "request"}


class ScriptError(ValueError):
    """A fault script that does not say something the mocks understand."""


@dataclass
class Rule:
    device: str
    fault: str
    nth: int = 0
    times: int = 1
    op: str = ""
    at_s: float = 0.0
    duration_s: float = 0.0
    after: str = ""
    value: float = math.nan

    def __post_init__(self) -> None:
        if self.device not in FAULTS:
            raise ScriptError(f"rule device {self.device!r}: one of {', '.join(FAULTS)}")
        if self.fault not in FAULTS[self.device]:
            raise ScriptError(f"rule fault {self.fault!r} for {self.device}: one of "
                              f"{', '.join(FAULTS[self.device])}")
        if self.nth < 0 or self.times < 0 or self.duration_s < 0:
            raise ScriptError(f"rule {self.device}/{self.fault}: nth, times and duration_s "
                              "must not be negative")
        self.op = self.op or DEFAULT_OP[self.device]
        if self.after:
            parse_event(self.after)

    def active_for_op(self, count: int) -> bool:
        """Does the rule apply to operation number `count` (1-based) of its op?"""
        if self.nth <= 0:
            return False
        return count >= self.nth and (self.times == 0 or count < self.nth + self.times)

    def active_at(self, now: float, start: float, events: dict[str, list[float]]) -> bool:
        if self.nth > 0:
            return False
        if self.after:
            times = events.get(parse_event(self.after)[0], [])
            n = parse_event(self.after)[1]
            if len(times) < n:
                return False
            start = times[n - 1]
        t0 = start + self.at_s
        return now >= t0 and (self.duration_s == 0 or now < t0 + self.duration_s)


class FaultScript:
    """The rules of a script and the counts and events they are judged by.

    `count_op` numbers a device's operations (the 3rd close, the 2nd trigger), `event`
    records when an operation finished (for `after = "gripper.open#2"`), `op_fault` and
    `time_fault` say which rule, if any, applies now.
    """

    def __init__(self, rules: list[Rule] | None = None, start: float = 0.0) -> None:
        self.rules = list(rules or [])
        self.start = start
        self.events: dict[str, list[float]] = defaultdict(list)
        self.op_counts: dict[str, int] = defaultdict(int)

    def count_op(self, device: str, op: str) -> int:
        self.op_counts[f"{device}.{op}"] += 1
        return self.op_counts[f"{device}.{op}"]

    def event(self, device: str, op: str, now: float) -> None:
        self.events[f"{device}.{op}"].append(now)

    def op_fault(self, device: str, op: str, count: int) -> Rule | None:
        for rule in self.rules:
            if rule.device == device and rule.op == op and rule.active_for_op(count):
                return rule
        return None

    def time_fault(self, device: str, now: float) -> Rule | None:
        for rule in self.rules:
            if rule.device == device and rule.active_at(now, self.start, self.events):
                return rule
        return None

    def time_fault_is(self, device: str, fault: str, now: float) -> bool:
        rule = self.time_fault(device, now)
        return rule is not None and rule.fault == fault


def parse_event(text: str) -> tuple[str, int]:
    name, _, n = text.partition("#")
    if "." not in name:
        raise ScriptError(f"after {text!r}: write it as device.op#n, e.g. gripper.open#1")
    try:
        count = int(n or "1")
    except ValueError as exc:
        raise ScriptError(f"after {text!r}: {n!r} is not a whole number") from exc
    if count < 1:
        raise ScriptError(f"after {text!r}: n must be 1 or more")
    return name, count


def rules_from_data(items: list[dict[str, Any]], source: str = "script") -> list[Rule]:
    rules = []
    fields = set(Rule.__dataclass_fields__)
    for i, item in enumerate(items, 1):
        if not isinstance(item, dict):
            raise ScriptError(f"{source}: rule {i} must be a table")
        unknown = set(item) - fields
        if unknown:
            raise ScriptError(f"{source}: rule {i} has unknown field(s) {sorted(unknown)}")
        try:
            rules.append(Rule(**item))
        except TypeError as exc:
            raise ScriptError(f"{source}: rule {i}: {exc}") from exc
        except ScriptError as exc:
            raise ScriptError(f"{source}: rule {i}: {exc}") from exc
    return rules


def load_script(path: str | Path) -> list[Rule]:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ScriptError(f"{path}: cannot read the script ({exc})") from exc
    unknown = set(data) - {"rule", "world"}
    if unknown:
        raise ScriptError(f"{path.name}: unknown table(s) {sorted(unknown)}; use [[rule]]")
    return rules_from_data(data.get("rule", []), path.name)


def load_world(path: str | Path) -> dict[str, Any]:
    """The optional [world] table of a script (food, tray_a_g, tray_b_g, seed)."""
    data = tomllib.loads(Path(path).read_text())
    world = data.get("world", {})
    if not isinstance(world, dict):
        raise ScriptError(f"{path}: [world] must be a table")
    return world
