"""`cellctl bench sim`: the in-process controller cycle (the one cycle of the product, on the
simulated plant) and one camera render, timed.

The cycle is a collect cycle of the real controller against the in-process devices on the
event-driven clock (`cellctl.sim.devices.InProcessCell`): HOME, SELECT_TRAY, CAPTURE/FILL,
PLAN, PICK, PLACE, WEIGH with the frame encoded and decoded, the scales settling, the
sample stored. A step is one such cycle; with `--bundle`, a served cycle instead (one grasp
of an order for `--target` grams by `--rule`, the planner's dense pass on the bundle). On
each timed render the tray markers are found twice, in their search windows and in the
whole frame (`cellctl.vision.aruco`). Wall-clock medians are the figures
(`step_ms_median`, `render_ms_median`, `markers_window_ms_median`,
`markers_whole_ms_median`); the process's CPU time and the load average are printed beside
them, since on a shared machine the wall clock mostly measures the other users.
`--profile` then runs as many cycles again under cProfile and prints where their time goes,
by part of the product (`cellctl.bench.parts`; not in the timed figures)."""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cellctl.config.food import load_food


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--food", default="rice", help="built-in food name or path to a .toml")
    parser.add_argument("--steps", type=int, default=100, help="controller cycles to time")
    parser.add_argument("--renders", type=int, default=30, help="camera renders to time")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON here")
    parser.add_argument("--bundle", metavar="DIR", default=None,
                        help="time served cycles with this bundle (of --food) instead of "
                             "collect cycles")
    parser.add_argument("--rule", default="p-success", help="the served order's rule")
    parser.add_argument("--target", type=float, default=None,
                        help="the served order's grams (default: the bundle's mean mass)")
    parser.add_argument("--tolerance", type=float, default=10.0,
                        help="the served order's tolerance in %%")
    parser.add_argument("--profile", action="store_true",
                        help="then as many cycles again under cProfile: the share of each "
                             "part of the product")


@dataclass(frozen=True)
class Served:
    """Served cycles: one grasp of an order each, from this bundle."""

    bundle: str
    rule: str
    target_g: float
    tolerance_pct: float


def _served(args: argparse.Namespace) -> Served | None:
    if not args.bundle:
        return None
    from models.bundle import load_bundle

    bundle = load_bundle(args.bundle)           # refused here, in one line, if unusable
    food = load_food(args.food).name
    if bundle.food != food:
        raise ValueError(f"the bundle {args.bundle} is for {bundle.food}, not {food} (--food)")
    target = args.target if args.target is not None else round(bundle.models.mass_mean)
    return Served(args.bundle, args.rule, float(target), args.tolerance)


def measure(food_name: str, steps: int, renders: int, seed: int = 0,
            profile: bool = False, served: Served | None = None) -> dict:
    from cellctl.sim.devices.inprocess import InProcessCell
    from cellctl.vision.aruco import detect_expected, detect_markers

    food = load_food(food_name)
    cell = InProcessCell(seed, food, food_name=food.name)

    def step(n: int) -> None:
        if served is None:
            cell.collect(n)
            return
        records = cell.serve(served.target_g, n, served.rule, served.tolerance_pct)
        if len(records) < n:
            raise ValueError(f"the cell served {len(records)} of {n} grasps of "
                             f"{served.target_g:g} g by {served.rule}: {cell.state}")

    try:
        cell.collect(2)                        # warm-up: first render, first store write
        if served is not None:
            cell.load_bundle(served.bundle)
            step(1)                            # warm-up: the planner's first dense pass
        step_ms, step_cpu, sim_s = [], [], []
        for _ in range(steps):
            t0, c0, s0 = time.perf_counter(), time.process_time(), cell.clock.monotonic()
            step(1)
            step_ms.append((time.perf_counter() - t0) * 1000.0)
            step_cpu.append((time.process_time() - c0) * 1000.0)
            sim_s.append(cell.clock.monotonic() - s0)
        sim = cell.plant.sim
        render_ms, render_cpu, window_ms, whole_ms = [], [], [], []
        for _ in range(renders):
            t0, c0 = time.perf_counter(), time.process_time()
            frame = sim.render()
            render_ms.append((time.perf_counter() - t0) * 1000.0)
            render_cpu.append((time.process_time() - c0) * 1000.0)
            t0 = time.perf_counter()
            detect_expected(frame, cell.geometry)
            window_ms.append((time.perf_counter() - t0) * 1000.0)
            t0 = time.perf_counter()
            detect_markers(frame.rgb, cell.geometry.aruco_dictionary)
            whole_ms.append((time.perf_counter() - t0) * 1000.0)
        parts = _profiled(step, steps) if profile else []
    finally:
        cell.close()
    return {
        "profile_shares": dict(parts),
        "step_ms_median": float(np.median(step_ms)),
        "render_ms_median": float(np.median(render_ms)),
        "step_ms_p95": float(np.percentile(step_ms, 95)),
        "render_ms_p95": float(np.percentile(render_ms, 95)),
        "markers_window_ms_median": float(np.median(window_ms)),
        "markers_whole_ms_median": float(np.median(whole_ms)),
        "cycles_per_s": float(1000.0 / np.mean(step_ms)),
        "cell_s_per_cycle": float(np.median(sim_s)),
        # CPU time of the process (all threads): what the work costs when cores are shared
        "step_cpu_ms_median": float(np.median(step_cpu)),
        "render_cpu_ms_median": float(np.median(render_cpu)),
        "load_average_1min": float(os.getloadavg()[0]),
        "food": food_name,
        "cycle": ("collect" if served is None else
                  f"serve {served.rule} {served.target_g:g} g at {served.tolerance_pct:g} %"),
        "steps": steps,
        "renders": renders,
    }


def _profiled(step: Callable[[int], None], steps: int) -> list[tuple[str, float]]:
    """Shares of `steps` more cycles' time (main thread, cProfile's wall clock)."""
    import cProfile

    from cellctl.bench.parts import shares

    profile = cProfile.Profile()
    profile.enable()
    try:
        step(steps)
    finally:
        profile.disable()
    return shares(profile)


def run(args: argparse.Namespace) -> int:
    figures = measure(args.food, args.steps, args.renders, args.seed, args.profile,
                      _served(args))
    print(f"controller {figures['cycle']} cycle in process: median "
          f"{figures['step_ms_median']:.1f} ms "
          f"(p95 {figures['step_ms_p95']:.1f} ms, {figures['cycles_per_s']:.2f} cycles/s, "
          f"{figures['cell_s_per_cycle']:.1f} s of cell time each) over {args.steps} "
          f"cycles, {args.food}")
    print(f"camera render: median {figures['render_ms_median']:.2f} ms "
          f"(p95 {figures['render_ms_p95']:.2f} ms) over {args.renders} renders")
    print(f"tray markers on those renders: median {figures['markers_window_ms_median']:.1f} ms "
          f"in their search windows, {figures['markers_whole_ms_median']:.1f} ms searching "
          "the whole frame")
    print(f"CPU time (process): cycle {figures['step_cpu_ms_median']:.1f} ms, render "
          f"{figures['render_cpu_ms_median']:.2f} ms; load average "
          f"{figures['load_average_1min']:.1f} on {os.cpu_count()} cores")
    if figures["profile_shares"]:
        print(f"where {args.steps} more cycles' time goes (cProfile on the loop's thread, "
              "so not the sample writer's commits; a C function counts for its Python "
              "callers):")
        for part, share in figures["profile_shares"].items():
            if share >= 0.0005:
                print(f"  {share * 100:5.1f} %  {part}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(figures, fh, indent=2)
    return 0
