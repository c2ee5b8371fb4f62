"""The fast path's vectorised grasp height equals the controller's own function."""

from __future__ import annotations

import numpy as np

from cellctl.controller import decisions
from cellctl.controller.config import load_cell, load_controller
from cellctl.evaluation import controller_api
from cellctl.vision.frames import Frame


def test_vectorised_grasp_height_equals_the_controllers() -> None:
    geometry, settings = load_cell(), load_controller()
    rng = np.random.default_rng(0)
    depth = (900.0 - rng.uniform(0.0, 60.0, (120, 200))).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = np.nan          # stereo holes
    depth[50:60, 50:60] = np.nan                              # one window all holes but one
    depth[55, 55] = 880.0
    depth[0:3, 0:3] = np.nan
    depth[2, 2] = 870.0
    frame = Frame(np.zeros((120, 200, 3), np.uint8), depth, 1.0, 10.0, 20.0, 900.0)
    xs = rng.uniform(10.0, 209.0, 400)
    ys = rng.uniform(20.0, 139.0, 400)
    xs[:3], ys[:3] = [10.0, 209.0, 65.0], [20.0, 139.0, 75.0]   # corners, the holey window
    fast = controller_api.grasp_heights(frame, xs, ys, geometry, settings)
    refused = 0
    for x, y, z in zip(xs, ys, fast, strict=True):
        try:
            surface = decisions.grasp_height(frame, x, y)
        except ValueError:          # no depth in the window: the controller refuses
            assert np.isnan(z)
            refused += 1
            continue
        ref = decisions.insertion_z(surface, geometry.grasp_depth_mm, settings.min_grasp_z_mm)
        assert z == ref
    assert refused < 5
