"""`cellctl bench sim`: median time of one simulated pick-and-place step and one render.

Wall-clock medians are the figures (`step_ms_median`, `render_ms_median`); the thread's CPU
time and the load average are printed beside them, since on a shared machine the wall
clock mostly measures the other users."""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from cellctl.sim.cell import SimCell
from cellctl.sim.collect import Direction, random_point
from cellctl.sim.food import load_food


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--food", default="rice", help="built-in food name or path to a .toml")
    parser.add_argument("--steps", type=int, default=300, help="pick-and-place steps to time")
    parser.add_argument("--renders", type=int, default=30, help="camera renders to time")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON here")


def measure(food_name: str, steps: int, renders: int, seed: int = 0) -> dict:
    cell = SimCell(load_food(food_name), seed=seed)
    rng = np.random.default_rng(seed)
    direction = Direction(cell)
    step_ms, step_cpu = [], []
    for i in range(steps):
        t0 = time.perf_counter()
        c0 = time.process_time()
        pick = direction.select()
        x, y = random_point(cell, pick, rng)
        z = float(cell.surface_height(pick, x, y)) - cell.geometry.grasp_depth_mm
        cell.grasp(x, y, z, sim_time_s=i * 12.5)
        px, py = random_point(cell, 1 - pick, rng)
        cell.release(px, py, sim_time_s=i * 12.5 + 6.0)
        cell.scale_reading(0, i * 12.5 + 8.0)
        cell.scale_reading(1, i * 12.5 + 8.0)
        step_ms.append((time.perf_counter() - t0) * 1000.0)
        step_cpu.append((time.process_time() - c0) * 1000.0)
    cell.render()  # first render builds the static background
    render_ms, render_cpu = [], []
    for _ in range(renders):
        t0 = time.perf_counter()
        c0 = time.process_time()
        cell.render()
        render_ms.append((time.perf_counter() - t0) * 1000.0)
        render_cpu.append((time.process_time() - c0) * 1000.0)
    return {
        "step_ms_median": float(np.median(step_ms)),
        "render_ms_median": float(np.median(render_ms)),
        "step_ms_p95": float(np.percentile(step_ms, 95)),
        "render_ms_p95": float(np.percentile(render_ms, 95)),
        # CPU time of the process (all threads): what the work costs when cores are shared
        "step_cpu_ms_median": float(np.median(step_cpu)),
        "render_cpu_ms_median": float(np.median(render_cpu)),
        "load_average_1min": float(os.getloadavg()[0]),
        "food": food_name,
        "steps": steps,
        "renders": renders,
    }


def run(args: argparse.Namespace) -> int:
    figures = measure(args.food, args.steps, args.renders, args.seed)
    print(f"simulated pick-and-place step: median {figures['step_ms_median']:.2f} ms "
          f"(p95 {figures['step_ms_p95']:.2f} ms) over {args.steps} steps, {args.food}")
    print(f"camera render: median {figures['render_ms_median']:.2f} ms "
          f"(p95 {figures['render_ms_p95']:.2f} ms) over {args.renders} renders")
    print(f"CPU time (process): step {figures['step_cpu_ms_median']:.2f} ms, render "
          f"{figures['render_cpu_ms_median']:.2f} ms; load average "
          f"{figures['load_average_1min']:.1f} on {os.cpu_count()} cores")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(figures, fh, indent=2)
    return 0
