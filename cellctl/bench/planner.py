"""`cellctl bench planner`: dense vs per-patch plan latency over the same candidates, and RSS.

End to end as the planner process does it: decode the rgbd_frame_t, fill what holes remain,
score mass + EE + EE-OOF + RND and the prior + correction model (swept volume, surface
features, correction and noise heads) for every candidate, select. The per-patch run crops every
candidate and scores the patches in batches (the paper's way). Figures only, no assertions.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np
import torch

from cellctl.planner.planner import Planner
from cellctl.vision.frames import decode_frame, encode_frame

TRAY_A = np.array([[60, 70], [663, 70], [663, 447], [60, 447]], float)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bundle", default=None, help="model bundle (default: untrained nets "
                        "of the default size: speed does not depend on the weights)")
    parser.add_argument("--repeats", type=int, default=30, help="dense plans to time")
    parser.add_argument("--patch-repeats", type=int, default=3, help="per-patch plans to time")
    parser.add_argument("--stride", type=int, default=0, help="0: the paper's 45 x 20 grid")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--json", default=None, help="write the figures to this file")


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def bench_frame():
    """A frame from the simulated camera when the simulator has one, else a synthetic one;
    its depth filled as the controller fills it before it asks for a plan (FILL state)."""
    try:
        from cellctl.config.food import load_food
        from cellctl.controller.config import load_cell
        from cellctl.sim.cell import SimCell
        from cellctl.vision.aruco import find_trays
        from cellctl.vision.fill import inpaint_depth

        frame = SimCell(load_food("coffee"), seed=0).render()
        corners = [r.corners_px for r in find_trays(frame, load_cell()).values()]
        return (frame.with_depth(inpaint_depth(frame.depth_mm, 3, corners)),
                "simulated coffee cell")
    except Exception:  # the simulator's camera is optional for this figure
        from cellctl.training.synthetic import synthetic_frame

        return synthetic_frame(seed=0, hole_fraction=0.0005), "synthetic trays"


def _bundle(path: str | None):
    from dataclasses import replace

    from cellctl.vision.inputs import InputNorm
    from models.bundle import Bundle, load_bundle
    from models.estimator import ModelSet
    from models.fcn import NetConfig

    if path:
        return load_bundle(path)
    from models.physics import PhysicsModel, SurfaceNoise
    from models.prior import SURFACE_FEATURES, GripperGeometry, PriorParams

    norm = InputNorm(height_std=8.0)
    models = ModelSet(NetConfig(), norm, replace(norm, clip=5.0), 22.0, 5.0)
    # with the prior + correction model as trained by default: its two heads, the swept
    # volume, the slope term and the surface features are scored too
    prior = PriorParams(0.4, 1.0, slope_loss=0.5, slope_max=0.6)
    models.physics = PhysicsModel(models.cfg, GripperGeometry(), prior, [prior] * 5)
    k = len(SURFACE_FEATURES)
    models.physics.surface = SurfaceNoise((-3.0,) + (0.1,) * k, (0.0,) * k, (1.0,) * k,
                                          (-1e3,) * k, (1e3,) * k)
    models.eval()
    return Bundle(models, {"food": "coffee", "version": "untrained", "mass_range_g": [0, 1e3]})


def time_plans(planner: Planner, msg, repeats: int, stride: int, target: float,
               rule: str = "rnd") -> tuple:
    """Wall times (ms), CPU times (ms) and the last plan."""
    times, cpu, plan = [], [], None
    for _ in range(repeats):
        start, cpu_start = time.perf_counter(), time.process_time()
        frame = decode_frame(msg)
        plan = planner.plan(frame, TRAY_A, target, rule, stride_px=stride)
        times.append((time.perf_counter() - start) * 1e3)
        cpu.append((time.process_time() - cpu_start) * 1e3)
    return times, cpu, plan


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(max(1, args.threads))
    frame, source = bench_frame()
    msg = encode_frame(frame)
    bundle = _bundle(args.bundle)
    target = float(np.mean(bundle.mass_range)) if args.bundle else 22.0
    dense = Planner({bundle.food: bundle}, dense=True)
    time_plans(dense, msg, 3, args.stride, target)           # warm-up
    dense_ms, dense_cpu, plan = time_plans(dense, msg, args.repeats, args.stride, target)
    p_ms, p_cpu, _ = time_plans(dense, msg, args.repeats, args.stride, target, "p-success")
    rss = rss_mb()
    patch = Planner({bundle.food: bundle}, dense=False)
    patch_ms, patch_cpu, _ = time_plans(patch, msg, args.patch_repeats, args.stride, target)
    figures = {
        "candidates": int(plan.n_candidates),
        "dense_ms_median": statistics.median(dense_ms),
        "p_success_ms_median": statistics.median(p_ms),
        "patch_ms_median": statistics.median(patch_ms),
        "ratio": statistics.median(patch_ms) / statistics.median(dense_ms),
        "rss_mb": rss,
    }
    load = os.getloadavg()
    print(f"planner benchmark on {source}, {frame.shape[1]} x {frame.shape[0]} px frame, "
          f"torch threads {torch.get_num_threads()}, {os.cpu_count()} CPUs, load average "
          f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(f"  candidates               {figures['candidates']}")
    print(f"  dense end to end         {figures['dense_ms_median']:.1f} ms median "
          f"(min {min(dense_ms):.1f}, max {max(dense_ms):.1f}, {len(dense_ms)} plans; "
          f"CPU time {statistics.median(dense_cpu):.1f} ms median)")
    print(f"  dense, rule p-success    {figures['p_success_ms_median']:.1f} ms median "
          f"(CPU time {statistics.median(p_cpu):.1f} ms median)")
    print(f"  per-patch end to end     {figures['patch_ms_median']:.0f} ms median "
          f"({len(patch_ms)} plans; CPU time {statistics.median(patch_cpu):.0f} ms)")
    print(f"  dense is                 {figures['ratio']:.0f} x faster")
    print(f"  planner RSS              {figures['rss_mb']:.0f} MB (after the dense plans)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(figures, fh, indent=1)
    return 0
