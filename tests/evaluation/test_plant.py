"""The fast path: the controller's decisions on the in-process plant, measured by the scales."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from cellctl.controller import decisions  # noqa: E402
from cellctl.evaluation.harness import make_sim  # noqa: E402
from cellctl.evaluation.plant import FastCell  # noqa: E402


@pytest.fixture(scope="module")
def cycled():
    cell = FastCell(make_sim("coffee", 3), seed=3)
    outs = [cell.run_cycle(cell.random_point)[0] for _ in range(4)]
    return cell, outs


def test_grasped_mass_comes_from_whole_gram_scale_readings(cycled) -> None:
    cell, outs = cycled
    for out in outs:
        assert out.pick_delta_g == round(out.pick_delta_g)
        assert out.place_delta_g == round(out.place_delta_g)
        w = decisions.grasped_mass(out.pick_delta_g, out.place_delta_g,
                                   cell.settings.spill_threshold_g)
        assert out.mass_g == w.mass_g
        # the scales see what the gripper took, to within their resolution and a spill
        assert abs(out.pick_delta_g - out.true_g) <= 1.0 + 1e-6


def test_points_are_the_controllers_random_points_inside_the_pick_tray(cycled) -> None:
    cell, outs = cycled
    for out in outs:
        region = cell._regions[out.pick_tray]
        assert region.contains(out.x_mm, out.y_mm, cell.geometry.edge_margin_mm - 1e-6)
        surface = float(cell.sim.surface_height(out.pick_tray, out.x_mm, out.y_mm))
        # the tip went about grasp_depth below the surface the camera saw (before the grasp)
        assert out.z_mm < surface


def test_the_same_seed_gives_the_same_cycles() -> None:
    a = FastCell(make_sim("coffee", 9), seed=9)
    b = FastCell(make_sim("coffee", 9), seed=9)
    for _ in range(2):
        oa, ob = a.run_cycle(a.random_point)[0], b.run_cycle(b.random_point)[0]
        assert (oa.x_mm, oa.y_mm, oa.mass_g) == (ob.x_mm, ob.y_mm, ob.mass_g)


def test_a_restored_plant_continues_identically(cycled) -> None:
    cell, _ = cycled
    copy = pickle.loads(pickle.dumps(cell))
    oa = cell.run_cycle(cell.random_point)[0]
    ob = copy.run_cycle(copy.random_point)[0]
    assert (oa.x_mm, oa.y_mm, oa.true_g, oa.mass_g) == (ob.x_mm, ob.y_mm, ob.true_g, ob.mass_g)
    assert np.isfinite(oa.true_g)


def test_direction_switch_threshold_scales_with_the_food_in_the_cell() -> None:
    from cellctl.evaluation.harness import SWITCH_FRACTION, make_cell

    sim = make_sim("coffee", 2)
    total = sim.tray_mass_g(0) + sim.tray_mass_g(1)
    cell = make_cell(sim, 2, None)
    assert cell.settings.switch_below_g == pytest.approx(SWITCH_FRACTION * total)
    assert make_cell(sim, 2, 123.0).settings.switch_below_g == 123.0
    # everything else is the controller's own configuration
    assert cell.settings.spill_threshold_g == FastCell(sim, 2).settings.spill_threshold_g
