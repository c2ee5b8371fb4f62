"""Scale feedback: the weighed masses of the planner's own served grasps correct its next
p-success plans on that tray; anything else on GRASP_RESULT is ignored."""

from __future__ import annotations

import math

import numpy as np
import pytest
from planner_fixtures import TRAY_A
from test_p_success import _bundle

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.msgs import grasp_result_t
from cellctl.planner.feedback import MAX_LOG, MAX_PENDING, ScaleFeedback
from cellctl.planner.planner import Planner
from cellctl.training.synthetic import synthetic_frame
from models.physics import M0_G


def test_the_correction_is_the_shrunk_mean_log_residual_per_tray():
    fb = ScaleFeedback(grasps=4, n0=2.0)
    for i, measured in enumerate([11.0, 12.0, 11.5]):
        fb.planned("coffee", 0, 100.0 + i, 50.0, 10.0)
        assert fb.observe("coffee", 0, 100.0 + i, 50.0, measured, False)
    r = np.log((np.array([11.0, 12.0, 11.5]) + M0_G) / (10.0 + M0_G))
    corr = fb.correction("coffee", 0)
    assert corr.n == 3 and corr.log_factor == pytest.approx(r.sum() / 5.0)
    assert corr.se == pytest.approx(r.std() / math.sqrt(5.0))
    mean, std = corr.apply(np.array([10.0, 20.0]), np.array([1.0, 1.0]))
    assert mean == pytest.approx((np.array([10.0, 20.0]) + M0_G) * math.exp(corr.log_factor)
                                 - M0_G)
    assert np.all(std > 1.0)
    # the other tray and the other food have their own (none yet)
    assert fb.correction("coffee", 1).n == 0 and fb.correction("rice", 0).n == 0
    assert "tray a" in corr.words(0) and "3 grasp(s)" in corr.words(0)
    # only the last `grasps` residuals count
    for i in range(6):
        fb.planned("coffee", 0, 200.0 + i, 50.0, 10.0)
        fb.observe("coffee", 0, 200.0 + i, 50.0, 10.0, False)
    assert fb.correction("coffee", 0).n == 4
    assert fb.correction("coffee", 0).log_factor == pytest.approx(0.0)


def test_results_it_did_not_plan_spills_and_garbage_are_ignored_and_bounded():
    fb = ScaleFeedback(grasps=20, n0=0.0)
    assert not fb.observe("coffee", 0, 10.0, 10.0, 99.0, False)       # not our plan
    fb.planned("coffee", 0, 10.0, 10.0, 10.0)
    assert not fb.observe("coffee", 1, 10.0, 10.0, 12.0, False)       # another tray
    assert not fb.observe("coffee", 0, 10.0, 10.0, 12.0, True)        # a spill
    fb.planned("coffee", 0, 10.0, 10.0, 10.0)
    assert not fb.observe("coffee", 0, 10.0, 10.0, float("nan"), False)
    assert not fb.observe("coffee", 7, float("inf"), 10.0, 12.0, False)
    assert fb.correction("coffee", 0).n == 0 and fb.ignored == 5
    # a wild mass is clamped
    fb.planned("coffee", 0, 10.0, 10.0, 10.0)
    assert fb.observe("coffee", 0, 10.0, 10.0, 500.0, False)
    assert fb.correction("coffee", 0).log_factor == pytest.approx(MAX_LOG)
    for i in range(3 * MAX_PENDING):
        fb.planned("coffee", 0, float(i), 0.0, 10.0)
    assert len(fb._pending) == MAX_PENDING
    fb.forget("coffee")
    assert fb.correction("coffee", 0).n == 0 and not fb._pending


def test_the_planner_serves_p_success_with_the_feedback_and_names_it():
    frame = synthetic_frame(seed=1)
    fb = ScaleFeedback(grasps=20, n0=0.0)
    planner = Planner({"coffee": _bundle()}, feedback=fb)
    first = planner.plan(frame, TRAY_A, 25.0, "p-success", keep_scores=True,
                         tolerance_pct=5.0)
    assert first.feedback == ""
    raw = first.scores.values["pred_mean"]
    # the scales weighed that grasp at 20 % more than predicted: the next plan knows it
    assert fb.observe("coffee", 0, first.x_mm, first.y_mm, first.predicted_g * 1.2 + 0.2,
                      False)
    second = planner.plan(frame, TRAY_A, 25.0, "p-success", keep_scores=True,
                          tolerance_pct=5.0)
    np.testing.assert_allclose(second.scores.values["pred_mean"], (raw + M0_G) * 1.2 - M0_G,
                               rtol=1e-6)
    assert "x1.200 from 1 grasp(s) of tray a" in second.feedback
    # the paper's rules never read it
    ee = planner.plan(frame, TRAY_A, 25.0, "baseline", keep_scores=True)
    assert ee.feedback == ""
    # a new bundle for the food starts afresh
    planner.set_bundle(_bundle())
    assert planner.plan(frame, TRAY_A, 25.0, "p-success", tolerance_pct=5.0).feedback == ""


def test_the_planner_process_learns_from_grasp_results_on_the_bus(tmp_path):
    from test_process import Replies, ask, request

    from cellctl.planner.process import PlannerService
    from cellctl.vision.frames import encode_frame
    from models.bundle import save_bundle

    b = _bundle()
    save_bundle(tmp_path / "coffee-1", b.models, b.meta)
    bus = Bus("memq://")
    service = PlannerService(bus, tmp_path)
    off = PlannerService(Bus("memq://"), tmp_path, feedback_grasps=0)
    assert off.planner.feedback is None
    replies = Replies(bus)
    encoded = encode_frame(synthetic_frame(seed=1))
    plan = ask(bus, service, replies, request(encoded, 1, rule="p-success", target=25.0))
    result = grasp_result_t()
    result.food, result.mode, result.rule, result.pick_tray = "coffee", "serve", "p-success", 0
    result.x_mm, result.y_mm, result.measured_g = plan.x_mm, plan.y_mm, plan.predicted_g + 3
    bus.publish(ch.GRASP_RESULT, result)
    bus.drain()
    service.step(0.01)
    assert service.planner.feedback.used == 1
    assert service.planner.feedback.correction("coffee", 0).log_factor > 0
