"""The pure decisions the controller and the evaluation harness share."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cellctl.controller.decisions import (
    grasp_height,
    grasped_mass,
    insertion_z,
    random_grasp_point,
    select_pick_tray,
    success,
)
from cellctl.vision.aruco import TrayRegion
from cellctl.vision.frames import Frame


def test_first_pick_is_from_the_heavier_tray():
    assert select_pick_tray({"a": 100.0, "b": 900.0}, None, 50.0).tray == "b"
    assert select_pick_tray({"a": 900.0, "b": 100.0}, None, 50.0).tray == "a"


def test_keeps_the_tray_until_below_threshold_then_switches():
    keep = select_pick_tray({"a": 250.0, "b": 900.0}, "a", 200.0)
    assert keep.tray == "a" and not keep.switched
    switch = select_pick_tray({"a": 199.0, "b": 900.0}, "a", 200.0)
    assert switch.tray == "b" and switch.switched
    assert "switching direction" in switch.reason


def test_both_trays_empty_is_no_choice():
    assert select_pick_tray({"a": 10.0, "b": 20.0}, "a", 200.0).tray is None
    assert select_pick_tray({"a": 10.0, "b": 20.0}, None, 200.0).tray is None


def test_grasped_mass_agreeing_scales_give_their_mean():
    w = grasped_mass(22.0, 21.0, 3.0)
    assert w.mass_g == pytest.approx(21.5) and not w.spill


def test_grasped_mass_disagreeing_scales_flag_a_spill():
    w = grasped_mass(30.0, 20.0, 3.0)
    assert w.spill and w.mass_g == 20.0 and "spill" in w.reason


def test_success_by_tolerance():
    assert success(21.0, 22.0, 5.0) and not success(20.0, 22.0, 5.0)
    assert success(20.0, 22.0, 10.0) and not success(math.nan, 22.0, 10.0)


REGION = TrayRegion("a", np.zeros((4, 2), np.float32), (60.0, 70.0, 663.0, 447.0))


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31), st.floats(0.0, 150.0))
def test_random_point_stays_inside_the_margin(seed, margin):
    x, y = random_grasp_point(np.random.default_rng(seed), REGION, margin)
    assert REGION.contains(x, y, margin)


def test_random_point_refuses_a_margin_wider_than_the_tray():
    with pytest.raises(ValueError, match="too small"):
        random_grasp_point(np.random.default_rng(0), REGION, 200.0)


def test_grasp_height_reads_the_surface_and_insertion_goes_below_it():
    depth = np.full((100, 200), 850.0, np.float32)
    depth[40:60, 90:110] = 830.0
    frame = Frame(np.zeros((100, 200, 3), np.uint8), depth, 1.0, 0.0, 0.0, 900.0)
    assert grasp_height(frame, 100.0, 50.0) == pytest.approx(70.0)
    assert grasp_height(frame, 10.0, 10.0) == pytest.approx(50.0)
    assert insertion_z(70.0, 20.0, 3.0) == 50.0
    assert insertion_z(10.0, 20.0, 3.0) == 3.0
    with pytest.raises(ValueError, match="outside"):
        grasp_height(frame, 500.0, 50.0)


def test_direction_switches_at_a_share_of_the_food_in_the_cell():
    from cellctl.controller.decisions import select_pick_tray

    keep = select_pick_tray({"a": 1000.0, "b": 2000.0}, "a", 200.0, 0.3)
    assert keep.tray == "a" and not keep.switched
    switch = select_pick_tray({"a": 800.0, "b": 2200.0}, "a", 200.0, 0.3)  # 800 < 900 g
    assert switch.tray == "b" and switch.switched and "below 900 g" in switch.reason
    grams_only = select_pick_tray({"a": 800.0, "b": 2200.0}, "a", 200.0)
    assert grams_only.tray == "a" and not grams_only.switched
