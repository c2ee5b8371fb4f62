"""Granular flow: relaxation reaches the angle of repose and conserves the volume exactly."""

from __future__ import annotations

import numpy as np

from cellctl.sim.avalanche import (
    collapse,
    deposit_cone,
    lower_envelope,
    max_slope,
    relax_iterative,
)

TAN = 0.6
CELL = 2.0


def _rough(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return 30.0 + rng.uniform(0, 25, (60, 80))


def test_lower_envelope_is_stable_and_below():
    h = _rough()
    low = lower_envelope(h, TAN, CELL, CELL)
    assert np.all(low <= h + 1e-12)
    assert max_slope(low, CELL) <= TAN * (1 + 1e-9)
    # already stable fields are left as they are
    again = lower_envelope(low, TAN, CELL, CELL)
    np.testing.assert_allclose(again, low, atol=1e-12)


def test_collapse_of_a_hole_conserves_volume_and_reaches_repose():
    h = np.full((80, 100), 40.0)
    h[30:50, 35:70] -= 20.0  # a grasp hole with vertical walls
    before = h.sum()
    basin = np.zeros(h.shape, dtype=bool)
    basin[30:50, 35:70] = True
    collapse(h, TAN, CELL, CELL, basin)
    assert abs(h.sum() - before) / before < 1e-12
    assert max_slope(h, CELL) <= TAN * (1 + 1e-6)
    assert h.min() >= 0.0
    # the hole is partly filled from its rims: shallower than dug, rims lowered
    assert 20.0 < h[40, 52] < 40.0
    assert h[28, 52] < 40.0


def test_cone_deposit_volume_and_slope():
    h = np.full((100, 100), 10.0)
    before = h.sum()
    lost = deposit_cone(h, 30_000.0, 50.0, 50.0, TAN, CELL, CELL, max_height=145.0)
    assert lost == 0.0
    assert abs((h.sum() - before) * CELL * CELL - 30_000.0) < 1e-6
    assert max_slope(h, CELL) <= TAN * (1 + 1e-3)
    assert h[50, 50] == h.max()  # the apex is where it landed


def test_cone_against_a_wall_stays_in_the_tray():
    h = np.zeros((50, 60))
    lost = deposit_cone(h, 20_000.0, 0.0, 25.0, TAN, CELL, CELL, max_height=145.0)
    assert lost == 0.0
    assert abs(h.sum() * CELL * CELL - 20_000.0) < 1e-6
    assert h[25, 0] == h.max()


def test_local_toppling_rule_agrees_on_stability():
    # the classic iterative rule (reference) conserves and creeps towards the same slope
    h = _rough(1)
    before = h.sum()
    relax_iterative(h, TAN, CELL, sweeps=400)
    assert abs(h.sum() - before) / before < 1e-12
    assert max_slope(h, CELL) < TAN * 1.3
