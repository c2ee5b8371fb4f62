"""The in-process devices over the plant speak their channels as the bridges do, the event
loop jumps from event to event, and the one oracle scores the controller's own grasp."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.signing import sign
from cellctl.controller.clock import FakeClock
from cellctl.controller.decisions import grasp_height, insertion_z
from cellctl.msgs import (
    camera_trigger_t,
    gantry_command_t,
    gantry_status_t,
    gripper_command_t,
    gripper_status_t,
    rgbd_frame_t,
    scale_reading_t,
)
from cellctl.sim import oracle
from cellctl.sim.devices.cell import DeviceCell
from cellctl.sim.devices.gantry import move_time_s
from cellctl.sim.devices.inprocess import InProcessCell
from cellctl.sim.devices.plant import Plant
from cellctl.vision.frames import decode_frame

HOME = (716.0, 600.0, 300.0)


class Bench:
    def __init__(self, key: str = "") -> None:
        self.bus = Bus("memq://")
        self.clock = FakeClock()
        self.plant = Plant.for_food("coffee", 5, self.clock, home_xyz=HOME)
        self.cell = DeviceCell(self.bus, self.plant, home_xyz=HOME, key=key)
        self.key = key
        self.heard: dict[str, list] = {}
        for channel, kind in ((ch.SCALE_READING["a"], scale_reading_t),
                              (ch.SCALE_READING["b"], scale_reading_t),
                              (ch.GANTRY_STATUS, gantry_status_t),
                              (ch.GRIPPER_STATUS, gripper_status_t),
                              (ch.CAMERA_FRAME, rgbd_frame_t)):
            self.heard[channel] = []
            self.bus.subscribe(channel, kind, lambda c, m: self.heard[c].append(
                (self.clock.monotonic(), m)))
        self.seq = 0

    def run(self, seconds: float) -> None:
        end = self.clock.monotonic() + seconds
        while True:
            self.bus.drain()
            self.cell.tick()
            self.bus.drain()
            nxt = min(self.cell.due(), end)
            if nxt >= end:
                self.clock.advance(end - self.clock.monotonic())
                self.cell.tick()
                self.bus.drain()
                return
            self.clock.advance(max(nxt - self.clock.monotonic(), 1e-4))

    def gantry(self, command: int, xyz=(math.nan,) * 3, key: str | None = None) -> int:
        self.seq += 1
        msg = gantry_command_t()
        msg.utime, msg.seq, msg.command = self.clock.utime(), self.seq, command
        msg.x_mm, msg.y_mm, msg.z_mm = xyz
        msg.speed_mm_s = math.nan
        self.bus.publish(ch.GANTRY_COMMAND, sign(msg, self.key if key is None else key))
        return self.seq

    def trigger(self, request_id: int, key: str | None = None) -> None:
        self.seq += 1
        msg = camera_trigger_t()
        msg.utime, msg.seq, msg.request_id = self.clock.utime(), self.seq, request_id
        self.bus.publish(ch.CAMERA_TRIGGER, sign(msg, self.key if key is None else key))

    def gripper(self, command: int, key: str | None = None) -> int:
        self.seq += 1
        msg = gripper_command_t()
        msg.utime, msg.seq, msg.command = self.clock.utime(), self.seq, command
        msg.goal_position_deg = msg.goal_current_ma = math.nan
        self.bus.publish(ch.GRIPPER_COMMAND, sign(msg, self.key if key is None else key))
        return self.seq


def test_scales_report_the_plants_settling_at_ten_hertz():
    b = Bench()
    b.run(1.0)
    readings = b.heard[ch.SCALE_READING["a"]]
    assert 10 <= len(readings) <= 11                          # the bridge's 10 Hz
    _, last = readings[-1]
    assert last.status == scale_reading_t.STABLE and last.raw_line.startswith("ST,")
    assert last.mass_g == round(b.plant.tray_mass_g("a"))
    # a grasp takes food off tray a: unstable while it settles, then the new whole grams
    b.gantry(gantry_command_t.MOVE, (361.0, 258.0, 5.0))
    b.run(2.0)
    b.gripper(gripper_command_t.CLOSE)
    b.run(0.3)
    held = b.plant.sim.held_g
    assert held > 1.0
    statuses = [m.status for _, m in b.heard[ch.SCALE_READING["a"]][-3:]]
    assert scale_reading_t.UNSTABLE in statuses
    b.run(3.0)
    _, settled = b.heard[ch.SCALE_READING["a"]][-1]
    assert settled.status == scale_reading_t.STABLE
    assert settled.mass_g == round(b.plant.tray_mass_g("a"))


def test_gantry_moves_in_the_drives_time_and_says_so_at_once():
    b = Bench()
    b.run(0.2)
    target = (361.0, 258.0, 220.0)
    seq = b.gantry(gantry_command_t.MOVE, target)
    t0 = b.clock.monotonic()
    b.run(3.0)
    done = [(t, m) for t, m in b.heard[ch.GANTRY_STATUS]
            if m.command_seq == seq and m.target_reached and m.state == gantry_status_t.IDLE]
    expected = move_time_s(math.dist(HOME, target), 800.0, 4000.0)
    assert done and done[0][0] - t0 == pytest.approx(expected, abs=1e-6)
    assert (done[0][1].x_mm, done[0][1].y_mm, done[0][1].z_mm) == pytest.approx(target)
    moving = [m for t, m in b.heard[ch.GANTRY_STATUS] if t0 < t < done[0][0]]
    assert moving and all(m.state == gantry_status_t.MOVING for m in moving)


def test_gripper_grasps_at_the_tool_tip_and_releases_over_the_other_tray():
    b = Bench()
    b.gantry(gantry_command_t.MOVE, (361.0, 258.0, 10.0))
    b.run(2.0)
    a0, b0 = b.plant.tray_mass_g("a"), b.plant.tray_mass_g("b")
    seq = b.gripper(gripper_command_t.CLOSE)
    b.run(0.5)
    _, st = b.heard[ch.GRIPPER_STATUS][-1]
    assert st.state == gripper_status_t.CLOSED and st.command_seq == seq and not st.moving
    (outcome,) = b.plant.outcomes
    assert a0 - b.plant.tray_mass_g("a") == pytest.approx(outcome.mass_g)
    b.gantry(gantry_command_t.MOVE, (1071.0, 258.0, 200.0))
    b.run(2.0)
    b.gripper(gripper_command_t.OPEN)
    b.run(0.5)
    assert b.plant.sim.held_g == 0.0
    assert b.plant.tray_mass_g("b") - b0 + b.plant.sim.spilled_g == \
        pytest.approx(outcome.mass_g)


def test_camera_answers_a_trigger_with_the_plants_frame():
    b = Bench()
    b.trigger(42)
    b.run(0.2)
    ((_, msg),) = b.heard[ch.CAMERA_FRAME]
    frame = decode_frame(msg)
    assert msg.frame_id == 42 and frame.shape == b.plant.sim.render().shape


def test_with_a_key_the_camera_captures_only_for_signed_fresh_triggers():
    b = Bench(key="site-secret")
    b.trigger(1, key="")                       # unsigned: anyone on the bus
    b.trigger(2, key="guessed")                # signed with another key
    b.trigger(3)                               # the controller's
    b.run(0.2)
    assert [m.frame_id for _, m in b.heard[ch.CAMERA_FRAME]] == [3]
    assert b.cell.camera.refused == 2
    # the bridge's words, with the reason
    assert b.bus.last_rejection.startswith("CAMERA_TRIGGER: refused trigger 2 seq 2: bad sign")


def test_the_loop_jumps_from_event_to_event():
    cell = InProcessCell(11, "coffee")
    try:
        t0, steps0 = cell.clock.monotonic(), cell.loop.steps
        (rec,) = cell.collect(1)
        cell_s = cell.clock.monotonic() - t0
        # every status of the bridges' rates is an event, nothing in between
        assert cell.loop.steps - steps0 < cell_s / 0.02
        assert rec.measured_g > 0 and not rec.refused
    finally:
        cell.close()


def test_the_oracle_scores_the_grasp_the_controller_makes():
    cell = InProcessCell(12, "coffee")
    try:
        (rec,) = cell.serve(22.0, 1, "oracle")
        frame = cell.truth.frames.frame(rec.pick_tray)
        assert frame is not None
        depth, floor = cell.geometry.grasp_depth_mm, cell.config.min_grasp_z_mm
        # the chosen point's tip is the controller's insertion height, clamp included
        z = insertion_z(grasp_height(frame, rec.x_mm, rec.y_mm), depth, floor)
        assert rec.z_mm == pytest.approx(z, abs=1e-3)         # grasp_result_t: float32
        xs, ys = np.array([rec.x_mm]), np.array([rec.y_mm])
        tips = oracle.insertion_tips(frame, xs, ys, depth, floor)
        assert tips[0] == pytest.approx(z)
        # a point on a shallow heap: the floor clamp, not surface - depth
        shallow = oracle.insertion_tips(frame, xs, ys, 1e3, floor)
        assert shallow[0] == floor
    finally:
        cell.close()


def test_a_point_without_depth_is_never_the_oracles_choice():
    cell = InProcessCell(13, "coffee")
    try:
        sim = cell.plant.sim
        xs, ys = np.array([361.0, 362.0]), np.array([258.0, 258.0])
        expected, noise = oracle.expected_at_insertion(sim, 0, xs, ys,
                                                       np.array([10.0, math.nan]))
        assert expected[0] > 0 and expected[1] == -1e9 and noise[1] == math.inf
    finally:
        cell.close()


def test_with_a_site_key_only_the_controllers_commands_move_the_devices_and_anyone_stops():
    bench = Bench(key="site-key")
    bench.run(0.2)
    start = bench.plant.xyz
    target = (start[0] - 50.0, start[1], start[2])
    bench.gantry(gantry_command_t.MOVE, target, key="")            # unsigned
    bench.gantry(gantry_command_t.MOVE, target, key="another-key")  # forged
    bench.gripper(gripper_command_t.CLOSE, key="")
    bench.run(2.0)
    assert bench.plant.xyz == start and bench.cell.gripper.state == gripper_status_t.OPEN
    assert bench.cell.gantry.refused == 2 and bench.cell.gripper.refused == 1
    assert "requires a signature" in bench.bus.last_rejection
    # the holder of the key moves it; the same command once more is a replay
    bench.gantry(gantry_command_t.MOVE, target)
    bench.run(2.0)
    again = bench.cell.gantry.commands[-1]
    assert bench.plant.xyz == pytest.approx(target, abs=0.01)
    bench.bus.publish(ch.GANTRY_COMMAND, again)
    bench.bus.drain()
    assert bench.cell.gantry.refused == 3 and "replayed" in bench.bus.last_rejection
    # an e-stop needs no key, and latches
    bench.gantry(gantry_command_t.ESTOP, key="")
    bench.gantry(gantry_command_t.MOVE, start)
    bench.run(2.0)
    assert bench.cell.gantry.latch.latched and bench.plant.xyz == pytest.approx(target, abs=0.01)


def test_a_signed_in_process_cell_runs_its_cycle():
    cell = InProcessCell(seed=3, key="site-key")
    try:
        records = cell.collect(2)
        assert len(records) == 2 and all(not r.refused and r.measured_g >= 0 for r in records)
        assert cell.devices.gantry.refused == 0 and cell.devices.gripper.refused == 0
    finally:
        cell.close()


def test_a_closed_in_process_cell_is_freed():
    """An evaluation worker runs thousands of cells one after another: a closed cell (its
    plant, frames and planner) must not stay behind in memory."""
    import gc
    import weakref

    cell = InProcessCell(seed=4)
    cell.collect(1)
    cell.close()
    ref = weakref.ref(cell)
    del cell
    gc.collect()
    assert ref() is None
