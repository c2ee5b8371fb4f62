"""Where a profiled run's time goes, by part of the product (`cellctl bench sim --profile`).

cProfile charges a C function (an OpenCV call, a numpy kernel, an LCM encode) to itself;
here each one's time is handed to the Python functions that called it, in proportion to
the time it spent for each, so that a render's `cv2.remap` counts as the plant's and the
depth fill's `cv2.inpaint` as vision's. Each Python function then counts for the part of
the tree its file is in (`PARTS`, first match wins). pstats has no such grouping; it is the
one hand-written piece.
"""

from __future__ import annotations

import cProfile
import pstats
from collections import defaultdict

# (path fragment, part): the first fragment found in a function's file names its part
PARTS: tuple[tuple[str, str], ...] = (
    ("cellctl/sim/devices/", "in-process devices and the event clock"),
    ("cellctl/sim/", "simulated plant (tray, grasp, scales, camera render)"),
    ("cellctl/vision/", "vision (depth fill, tray markers, patches)"),
    ("cellctl/controller/", "controller FSM, decisions and device proxies"),
    ("/transitions/", "controller FSM, decisions and device proxies"),
    ("cellctl/planner/", "planner"),
    ("/models/", "planner"),
    ("/torch/", "planner"),               # only the planner's networks use torch
    ("cellctl/data/", "sample store"),
    ("cellctl/bus/", "LCM bus and messages"),
    ("cellctl/msgs/", "LCM bus and messages"),
    ("/lcm/", "LCM bus and messages"),
)
OTHER = "other Python (stdlib, numpy's wrappers, logging, waits on locks)"


def part_of(filename: str) -> str:
    path = filename.replace("\\", "/")
    for fragment, part in PARTS:
        if fragment in path:
            return part
    return OTHER


def shares(profile: cProfile.Profile) -> list[tuple[str, float]]:
    """(part, share of the profiled time) from the largest, the shares summing to 1."""
    stats = pstats.Stats(profile).stats          # func -> (cc, nc, tt, ct, callers)
    seconds: dict[str, float] = defaultdict(float)
    for (filename, _line, _name), (_cc, _nc, tt, _ct, callers) in stats.items():
        if filename != "~":                       # a Python function: its own time
            seconds[part_of(filename)] += tt
            continue
        from_python = {c: v[2] for c, v in callers.items() if c[0] != "~"}
        total = sum(from_python.values())
        if total <= 0:                            # called only from C (or the profiler)
            seconds[OTHER] += tt
            continue
        for caller, caller_tt in from_python.items():
            seconds[part_of(caller[0])] += tt * caller_tt / total
    whole = sum(seconds.values())
    if whole <= 0:
        return []
    return sorted(((part, s / whole) for part, s in seconds.items()), key=lambda p: -p[1])
