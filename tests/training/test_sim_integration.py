"""On the simulated cell: collect, train, and the trained baseline beats random grasping.

Judged by what the simulated plant actually delivers, never by the predictions.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cellctl.planner import Planner  # noqa: E402
from cellctl.sim.cell import SimCell  # noqa: E402
from cellctl.sim.collect import Direction, random_point  # noqa: E402
from cellctl.sim.food import load_food  # noqa: E402
from cellctl.training.fit import FitOptions
from cellctl.training.pipeline import TrainConfig, train_models
from cellctl.vision.fill import inpaint_depth  # noqa: E402
from cellctl.vision.patches import crop  # noqa: E402
from models.bundle import Bundle  # noqa: E402

torch.set_num_threads(1)
pytestmark = pytest.mark.slow


def _height_patch(frame, u, v):
    # fill the holes of the patch only (the controller fills the whole frame; same idea)
    return frame.camera_z_mm - inpaint_depth(crop(frame.depth_mm, u, v))


def _corners(cell: SimCell, tray: int, frame) -> np.ndarray:
    g, t = cell.geometry, cell.trays[tray]
    xs = [t.inner_x_mm, t.inner_x_mm + g.inner_length_mm]
    ys = [t.inner_y_mm, t.inner_y_mm + g.inner_width_mm]
    pts = [(xs[0], ys[0]), (xs[1], ys[0]), (xs[1], ys[1]), (xs[0], ys[1])]
    return np.array([frame.mm_to_px(x, y) for x, y in pts], np.float64)


def _grasp(cell: SimCell, direction: Direction, rng, choose) -> tuple:
    pick = direction.select()
    frame = cell.render()
    x, y = choose(pick, frame)
    z = float(cell.surface_height(pick, x, y)) - cell.geometry.grasp_depth_mm
    out = cell.grasp(x, y, z)
    cell.release(*random_point(cell, 1 - pick, rng))
    cell.advance(12.5)
    return out.mass_g, frame, pick, x, y


def test_trained_baseline_beats_random_on_the_simulated_plant():
    cell = SimCell(load_food("coffee"), seed=3)
    direction = Direction(cell)
    rng = np.random.default_rng(0)
    rgbs, heights, masses = [], [], []
    for _ in range(160):
        mass, frame, pick, x, y = _grasp(cell, direction, rng,
                                         lambda tray, f: random_point(cell, tray, rng))
        u, v = frame.mm_to_px(x, y)
        rgbs.append(crop(frame.rgb, u, v))
        heights.append(_height_patch(frame, u, v))
        masses.append(mass)
    masses = np.array(masses)
    cfg = TrainConfig(seed=0, k_folds=2, progress=False,
                      fit=FitOptions(max_steps=300, patience=15),
                      oof_fit=FitOptions(max_steps=20), rnd_fit=FitOptions(max_steps=20),
                      head_fit=FitOptions(batch_size=64, max_steps=40))
    result = train_models(np.stack(rgbs), np.stack(heights).astype(np.float32), masses, cfg)
    train_mass = masses[result.train_index]
    bundle = Bundle(result.models, {"food": "coffee", "version": "integration",
                                    "mass_range_g": [train_mass.min(), train_mass.max()]})
    planner = Planner({"coffee": bundle})
    # the paper's outer targets (mean -+ one std of the random grasps): random grasping misses
    # them by about a std; a model that learned anything from the surface must do better
    targets = [float(np.mean(masses) - np.std(masses)), float(np.mean(masses) + np.std(masses))]

    def planned(rule, target):
        def choose(tray, frame):
            plan = planner.plan(frame, _corners(cell, tray, frame), target, rule,
                                pick_tray=tray, rng=rng)
            return plan.x_mm, plan.y_mm
        return choose

    errors = {"baseline": [], "random": []}
    for i in range(24):
        target = targets[i % 2]
        for rule in errors:
            got = _grasp(cell, direction, rng, planned(rule, target))[0]
            errors[rule].append(abs(got - target))
    base, rand = np.mean(errors["baseline"]), np.mean(errors["random"])
    print(f"mean |error| at {targets[0]:.1f} and {targets[1]:.1f} g: baseline {base:.2f} g, "
          f"random {rand:.2f} g")
    assert base < rand, f"baseline mean error {base:.2f} g vs random {rand:.2f} g"
