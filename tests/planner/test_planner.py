"""Planner in-process: every rule answers, requests it cannot serve raise PlanError."""

from __future__ import annotations

import numpy as np
import pytest
from planner_fixtures import TRAY_A

from cellctl.planner import PlanError, Planner
from cellctl.planner.candidates import paper_grid


def oracle(tray, x, y):
    # a made-up plant: mass grows to the right, noise is lowest at the top
    return 10.0 + 0.05 * (x - 60.0), 0.1 + 0.01 * (y - 70.0)


@pytest.mark.parametrize("rule", ["random", "baseline", "ee", "ee-oof", "rnd"])
def test_model_rules_plan_inside_the_tray(frame, bundle, rule):
    lo, hi = bundle.mass_range
    plan = Planner({"coffee": bundle}).plan(frame, TRAY_A, 22.0, rule, food="coffee")
    assert 95 <= plan.u_px <= 628 and 105 <= plan.v_px <= 412
    assert (plan.x_mm, plan.y_mm) == (plan.u_px, plan.v_px)   # 1 mm/px, origin 0
    assert plan.n_candidates == 900 and plan.model_version == "coffee-test"
    assert np.isfinite(plan.predicted_g)
    if rule in ("ee", "ee-oof", "rnd"):
        assert plan.uncertainty_kind == rule and np.isfinite(plan.uncertainty)
        if not plan.outside_window:
            assert abs(plan.predicted_g - 22.0) <= 0.5


def test_two_stage_on_the_model_picks_the_least_uncertain_in_the_window(frame, bundle):
    plan = Planner({"coffee": bundle}).plan(frame, TRAY_A, 22.0, "rnd", window_g=2.0,
                                            keep_scores=True)
    s = plan.scores.values
    window = np.abs(s["mass"] - 22.0) <= 2.0
    assert plan.n_in_window == window.sum() > 0
    assert plan.uncertainty == pytest.approx(s["rnd"][window].min())


def test_oracle_rules_use_the_oracle_not_the_model(frame):
    planner = Planner(oracle=oracle)
    plan = planner.plan(frame, TRAY_A, 25.0, "oracle")
    assert abs(10.0 + 0.05 * (plan.x_mm - 60.0) - 25.0) < 0.5 and plan.model_version == ""
    plan_u = planner.plan(frame, TRAY_A, 25.0, "oracle-u")
    assert plan_u.uncertainty_kind == "oracle"
    assert plan_u.v_px == paper_grid(TRAY_A, 35).v.min()     # the lowest-noise row


def test_dense_and_per_patch_planners_choose_the_same_point(frame, bundle):
    dense = Planner({"coffee": bundle}).plan(frame, TRAY_A, 22.0, "ee", stride_px=40)
    patch = Planner({"coffee": bundle}, dense=False).plan(frame, TRAY_A, 22.0, "ee",
                                                          stride_px=40)
    assert (dense.u_px, dense.v_px) == (patch.u_px, patch.v_px)
    assert dense.predicted_g == pytest.approx(patch.predicted_g, abs=1e-4)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"rule": "greedy"}, "unknown rule"),
    ({"food": "rice"}, "no model bundle for food 'rice'"),
    ({"target_g": 80.0}, "outside 5.0-40.0 g"),
    ({"target_g": float("nan")}, "not a positive number"),
    ({"rule": "oracle"}, "needs the simulator's oracle"),
    ({"tray_region": np.zeros((3, 2))}, "4 finite"),
    ({"tray_region": TRAY_A + 2000}, "outside the"),
])
def test_requests_it_cannot_serve_get_a_reason(frame, bundle, kwargs, message):
    args = {"tray_region": TRAY_A, "target_g": 22.0, "rule": "ee", "food": "coffee", **kwargs}
    with pytest.raises(PlanError, match=message):
        Planner({"coffee": bundle}).plan(frame, **args)


def test_a_frame_without_depth_is_refused(frame, bundle):
    blind = frame.with_depth(np.full_like(frame.depth_mm, np.nan))
    with pytest.raises(PlanError, match="holes"):
        Planner({"coffee": bundle}).plan(blind, TRAY_A, 22.0, "ee")
