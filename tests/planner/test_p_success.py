"""Rule p-success: the candidate most likely to land within the order's tolerance, ties to
the least uncertain, and a named fallback when the model cannot tell candidates apart."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from planner_fixtures import TRAY_A, make_bundle

from cellctl.planner.planner import PlanError, Planner
from cellctl.planner.process import response_from_plan
from cellctl.planner.selection import PSuccessRule
from cellctl.training.synthetic import synthetic_frame
from models.bundle import Bundle
from models.physics import PhysicsModel, p_within
from models.prior import GripperGeometry, PriorParams


def _bundle(bulk: float = 0.4, food: str = "coffee", gate: float = 1.0) -> Bundle:
    ms, meta = make_bundle(food=food)
    ms.physics = PhysicsModel(ms.cfg, GripperGeometry(), PriorParams(bulk, 1.0),
                              [PriorParams(bulk * 0.97, 1.0), PriorParams(bulk * 1.03, 1.0)],
                              gate=gate)
    with torch.no_grad():
        for head in ms.physics.modules():
            for p in head.parameters():
                p.add_(0.02 * torch.randn_like(p))
    return Bundle(ms.eval(), meta)


@pytest.fixture(scope="module")
def frame():
    return synthetic_frame(seed=1)


def test_p_success_takes_the_most_likely_candidate(frame):
    bundle = _bundle()
    plan = Planner({"coffee": bundle}).plan(frame, TRAY_A, 30.0, "p-success",
                                            keep_scores=True, tolerance_pct=5.0)
    v = plan.scores.values
    p = p_within(v["pred_mean"], v["pred_std"], 30.0 * 0.95, 30.0 * 1.05)
    assert plan.p_success == pytest.approx(p.max(), abs=1e-9) and plan.p_success > 0.2
    assert plan.fallback == "" and plan.tolerance_pct == 5.0
    assert plan.predicted_std_g > 0 and plan.uncertainty_kind == "p-success"
    msg = response_from_plan(1, plan, 5.0)
    assert msg.p_success == plan.p_success and msg.predicted_std_g == plan.predicted_std_g


def test_ties_go_to_the_least_uncertain():
    rng = np.random.default_rng(0)
    mean = np.array([10.0, 10.0, 10.0, 30.0])
    std = np.array([0.2, 0.1, 0.3, 0.1])
    choice = PSuccessRule().choose(mean, std, 10.0, 0.5, rng, tolerance_pct=10.0)
    assert choice.index == 1 and choice.fallback == ""


def test_a_near_tie_goes_to_the_higher_p_not_to_the_lighter_surer_grasp():
    # the std grows with the mass, so the least uncertain of near-best candidates is the
    # lightest: a near tie is no tie, the higher P(success) wins
    mean, std = np.array([10.0, 9.9, 30.0]), np.array([0.5, 0.49, 0.1])
    p = p_within(mean, std, 9.5, 10.5)
    assert 0 < p[0] - p[1] < 1e-3                 # a near tie, the lighter one surer
    choice = PSuccessRule().choose(mean, std, 10.0, 0.5, np.random.default_rng(0),
                                   tolerance_pct=5.0)
    assert choice.index == 0 and choice.p_success == p[0]


def test_a_wider_tolerance_is_easier(frame):
    bundle = _bundle()
    planner = Planner({"coffee": bundle})
    tight = planner.plan(frame, TRAY_A, 30.0, "p-success", tolerance_pct=2.0)
    wide = planner.plan(frame, TRAY_A, 30.0, "p-success", tolerance_pct=20.0)
    assert wide.p_success > tight.p_success


def test_a_constant_model_falls_back_to_a_random_grasp_and_says_so(frame):
    bundle = _bundle(bulk=0.0, gate=0.0)           # predicts 0 g everywhere
    planner = Planner({"coffee": bundle}, seed=3)
    plans = [planner.plan(frame, TRAY_A, 22.0, "p-success") for _ in range(5)]
    assert all("nearly constant" in p.fallback and "random" in p.fallback for p in plans)
    assert len({(p.u_px, p.v_px) for p in plans}) > 1      # random, not one fixed point
    assert response_from_plan(2, plans[0], 1.0).fallback == plans[0].fallback


def test_an_unreachable_target_widens_the_search_then_falls_back(frame):
    plan = Planner({"coffee": _bundle()}).plan(frame, TRAY_A, 900.0, "p-success")
    assert "widened the search" in plan.fallback and "random" in plan.fallback
    assert plan.n_candidates > 900                  # the 5 px search


def test_a_bundle_without_the_prior_model_is_refused(frame):
    ms, meta = make_bundle()
    with pytest.raises(PlanError, match="prior"):
        Planner({"coffee": Bundle(ms, meta)}).plan(frame, TRAY_A, 22.0, "p-success")


def test_the_papers_rules_ignore_the_prior_model(frame):
    with_prior, without = _bundle(), Bundle(*make_bundle())
    a = Planner({"coffee": with_prior}).plan(frame, TRAY_A, 22.0, "rnd")
    b = Planner({"coffee": without}).plan(frame, TRAY_A, 22.0, "rnd")
    assert (a.u_px, a.v_px, a.predicted_g) == (b.u_px, b.v_px, b.predicted_g)
