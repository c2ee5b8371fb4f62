"""Scripted FSM runs against the in-process cell (devices over the simulator's plant): full
cycles, direction switching, serve, stop, pause."""

from __future__ import annotations

import copy
import math

import numpy as np

from cellctl.controller.config import load_controller
from cellctl.controller.table import CYCLE
from cellctl.data.store import SampleStore
from cellctl.mocks.rig import with_config
from cellctl.mocks.script import Rule
from cellctl.msgs import cell_command_t


def test_full_cycle_exact_sequence_and_a_stored_sample(make_rig):
    rig = make_rig()
    plant = rig.plant
    before = {t: plant.tray_mass_g(t) for t in "ab"}
    untouched = copy.deepcopy(plant.sim)                    # the trays before the grasp
    rig.start("collect", 1)
    assert rig.run_until(lambda: rig.state == "IDLE" and rig.results, 60)
    assert rig.transitions() == ["IDLE", *CYCLE, "HOME", "IDLE"]
    reasons = dict(rig.published())
    assert "picking from the heavier tray a" in rig.reasons("CAPTURE")[0]
    assert "collect run finished: 1 cycle(s) done" in reasons["IDLE"]

    result = rig.results[0]
    (grasped,) = plant.grasps
    pick = "ab"[result.pick_tray]
    assert before[pick] >= before["ab"[1 - result.pick_tray]]    # the heavier tray
    assert not result.spill
    # the scales read whole grams of what left the pick tray (it may also have lost a
    # little that fell beside the place tray: SimCell's transit spill)
    assert abs(result.pick_delta_g - (before[pick] - plant.tray_mass_g(pick))) <= 1.0
    assert abs(result.measured_g - grasped) <= 1.5
    assert math.isnan(result.target_g)
    # the gripper went in grasp_depth below the surface the camera saw (clamp at the floor)
    surface = float(untouched.surface_height(result.pick_tray, result.x_mm, result.y_mm))
    expected_z = max(surface - rig.geometry.grasp_depth_mm, rig.config.min_grasp_z_mm)
    assert abs(result.z_mm - expected_z) < 1.5

    store = SampleStore(rig.tmp / "samples.db")
    (sample,) = store.load()
    assert sample.id == result.sample_id and sample.mass_g == result.measured_g
    assert sample.patch_rgb.shape == (150, 150, 3)
    assert np.all(np.isfinite(sample.patch_height))
    centre = sample.patch_height[75, 75]
    assert abs(centre - surface) < 1.0                      # absolute surface height, mm
    assert store.integrity_check() == "ok"
    assert rig.states[-1].samples_stored == 1


def test_five_cycles_store_five_samples_and_gantry_homes_between(make_rig):
    rig = make_rig()
    rig.start("collect", 5)
    assert rig.run_until(lambda: rig.state == "IDLE" and len(rig.results) == 5, 120)
    assert rig.transitions() == ["IDLE", *(CYCLE * 5), "HOME", "IDLE"]
    assert [r.cycle for r in rig.results] == [1, 2, 3, 4, 5]
    assert SampleStore(rig.tmp / "samples.db").count() == 5
    sim = rig.plant.sim
    # food is conserved: both trays and what fell outside them make up the pour
    assert abs(sim.total_food_g() + sim.spilled_g - sim.food.fill_total_g) < 1e-6 * \
        sim.food.fill_total_g


def test_direction_switches_when_the_pick_tray_runs_low(make_rig):
    config = with_config(load_controller(), switch_below_g=1150.0)
    rig = make_rig(config=config, tray_a_g=1200.0, tray_b_g=1160.0)
    rig.start("collect", 6)
    assert rig.run_until(lambda: rig.state == "IDLE" and len(rig.results) == 6, 120)
    trays = [r.pick_tray for r in rig.results]
    assert trays[0] == 0 and 1 in trays
    first_b = trays.index(1)
    assert all(t == 0 for t in trays[:first_b]) and all(t == 1 for t in trays[first_b:])
    switch = [r for r in rig.reasons("CAPTURE") if "switching direction" in r]
    assert len(switch) == 1 and "tray a is down to" in switch[0]
    # it switched on the first cycle after tray a fell below the threshold, not before
    picked_from_a = sum(r.pick_delta_g for r in rig.results[:first_b])
    assert 1200.0 - picked_from_a < 1150.0
    assert 1200.0 - (picked_from_a - rig.results[first_b - 1].pick_delta_g) >= 1150.0


def _serve(rig, count: int) -> None:
    rig.order(target_g=22.0, count=count, rule="baseline", order_id="heavy")
    rig.run_for(0.1)
    rig.start("serve")
    assert rig.run_until(lambda: rig.state == "IDLE" and len(rig.results) == count, 60)


def test_serve_switches_direction_when_the_pick_tray_cannot_give_the_target(make_rig):
    # the plan for tray a has no candidate within the window; tray b holds enough food: the
    # controller asks for tray b too, grasps there, and keeps picking from b
    rig = make_rig([Rule("planner", "out_of_reach", nth=1, times=0)], tray_a_g=2400.0,
                   tray_b_g=2200.0)
    _serve(rig, 2)
    assert [r.pick_tray for r in rig.results] == [1, 1]
    assert [q.pick_tray for q in rig.mocks.planner.requests] == [0, 1, 1]
    planned = [r for r in rig.reasons("PICK") if "switching direction" in r]
    assert len(planned) == 1 and "tray a has no grasp predicted within 0.5 g" in planned[0]
    assert "picking from tray b" in planned[0]


def test_serve_keeps_the_pick_tray_when_the_other_holds_too_little(make_rig):
    config = with_config(load_controller(), switch_below_g=1150.0)
    rig = make_rig([Rule("planner", "out_of_reach", nth=1, times=0)], config=config,
                   tray_a_g=1300.0, tray_b_g=1000.0)
    _serve(rig, 1)
    assert [q.pick_tray for q in rig.mocks.planner.requests] == [0]
    assert rig.results[0].pick_tray == 0


def test_serve_direction_switch_can_be_turned_off(make_rig):
    config = with_config(load_controller(), switch_out_of_reach=False)
    rig = make_rig([Rule("planner", "out_of_reach", nth=1, times=0)], config=config,
                   tray_a_g=2400.0, tray_b_g=2200.0)
    _serve(rig, 1)
    assert [q.pick_tray for q in rig.mocks.planner.requests] == [0]


def test_scale_unstable_for_two_seconds_only_delays_the_weighing(make_rig):
    rig = make_rig([Rule("scale_b", "unstable", after="gripper.open#2", duration_s=2.0)])
    rig.start("collect", 1)
    assert rig.run_until(lambda: rig.state == "WEIGH", 60)
    entered = rig.clock.monotonic()
    assert rig.run_until(lambda: rig.state != "WEIGH", 30)
    assert rig.state == "HOME"
    assert rig.clock.monotonic() - entered >= 1.9
    assert rig.run_until(lambda: rig.state == "IDLE", 30)
    assert "FAULT" not in rig.transitions()


def test_serve_mode_asks_the_planner_and_judges_by_the_scales(make_rig):
    rig = make_rig()
    rig.order(target_g=22.0, count=2, rule="ee", order_id="bento-7")
    rig.run_for(0.1)
    rig.start("serve")
    assert rig.run_until(lambda: rig.state == "IDLE" and len(rig.results) == 2, 60)
    assert rig.transitions() == ["IDLE", *(CYCLE * 2), "HOME", "IDLE"]
    reqs = rig.mocks.planner.requests
    assert len(reqs) == 2 and reqs[0].target_g == 22.0 and reqs[0].rule == "ee"
    assert reqs[0].pick_tray == 0
    assert np.allclose(np.array(reqs[0].tray_corners_px)[0], [60.0, 70.0], atol=1.0)
    for r in rig.results:
        assert r.order_id == "bento-7" and r.target_g == 22.0 and r.rule == "ee"
        assert r.success_10 == (abs(r.measured_g - 22.0) <= 2.2)
        assert r.success_5 == (abs(r.measured_g - 22.0) <= 1.1)
    assert "every order served" in rig.reasons("IDLE")[-1]
    assert [s.order_id for s in SampleStore(rig.tmp / "samples.db").load()] == ["bento-7"] * 2


def test_stop_finishes_the_cycle_in_flight(make_rig):
    rig = make_rig()
    rig.start("collect", 0)                       # until stopped
    assert rig.run_until(lambda: rig.state == "PICK", 60)
    rig.command(cell_command_t.STOP)
    assert rig.run_until(lambda: rig.state == "IDLE", 60)
    assert len(rig.results) == 1
    assert rig.transitions()[-2:] == ["HOME", "IDLE"]
    assert "stopped as asked" in rig.reasons("IDLE")[-1]


def test_pause_holds_at_home_and_resume_continues(make_rig):
    rig = make_rig()
    rig.start("collect", 2)
    assert rig.run_until(lambda: rig.state == "PLAN", 60)
    rig.command(cell_command_t.PAUSE)
    assert rig.run_until(lambda: rig.state == "PAUSED", 60)
    rig.run_for(2.0)
    assert rig.state == "PAUSED" and len(rig.results) == 1
    rig.command(cell_command_t.RESUME)
    assert rig.run_until(lambda: rig.state == "IDLE", 60)
    assert rig.transitions() == ["IDLE", *CYCLE, "HOME", "PAUSED", *CYCLE, "HOME", "IDLE"]


def test_compressed_frames_give_the_same_grasp_decisions(make_rig):
    plain = make_rig(seed=3)
    packed = make_rig(seed=3, config=with_config(
        load_controller(), camera_rgb_compression="png", camera_depth_compression="zlib",
        plan_rgb_compression="png", plan_depth_compression="png"))
    for rig in (plain, packed):
        rig.order(count=1)
        rig.run_for(0.05)
        rig.start("serve")
        assert rig.run_until(lambda r=rig: r.state == "IDLE" and r.results, 60)
    assert packed.mocks.planner.requests[0].frame.rgb_compression == 1
    assert len(packed.mocks.planner.requests[0].frame.rgb) < \
        len(plain.mocks.planner.requests[0].frame.rgb) / 2
    a, b = plain.results[0], packed.results[0]
    assert (a.x_mm, a.y_mm, a.z_mm) == (b.x_mm, b.y_mm, b.z_mm)
