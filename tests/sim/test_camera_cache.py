"""The camera's per-surface cache changes no pixel: repeated captures of an unchanged tray
only redraw holes and noise, and a grasp (a changed surface) is re-rendered in full."""

from __future__ import annotations

import numpy as np

from cellctl.sim.cell import SimCell
from cellctl.sim.food import load_food


def _frames(clear_cache: bool) -> list:
    sim = SimCell(load_food("coffee"), seed=11)
    frames = []
    for step in range(2):
        for _ in range(3):
            if clear_cache and sim._camera is not None:
                for view in sim._camera.views:
                    view.surface_cache = None
            frames.append(sim.render())
        if step == 0:
            t = sim.trays[0]
            x, y = t.inner_x_mm + 200.0, t.inner_y_mm + 150.0
            sim.grasp(x, y, float(sim.surface_height(0, x, y)) - 20.0)
            sim.advance(2.0)
            sim.release(sim.trays[1].inner_x_mm + 300.0, sim.trays[1].inner_y_mm + 180.0)
    return frames


def test_cached_renders_are_bit_identical_to_full_renders() -> None:
    cached, full = _frames(False), _frames(True)
    for a, b in zip(cached, full, strict=True):
        assert np.array_equal(a.rgb, b.rgb)
        assert np.array_equal(a.depth_mm, b.depth_mm, equal_nan=True)
    # the captures of one surface differ only in their holes and noise
    assert np.array_equal(cached[0].rgb, cached[1].rgb)
    assert not np.array_equal(cached[0].depth_mm, cached[1].depth_mm, equal_nan=True)
    assert not np.array_equal(cached[2].rgb, cached[3].rgb)     # the grasp changed the tray
