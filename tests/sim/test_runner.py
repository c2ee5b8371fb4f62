"""`cellctl sim run`: the simulated cell behind its wires, reached by the real bridges."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.health import utime_now
from cellctl.msgs import (
    gantry_command_t,
    gantry_status_t,
    gripper_command_t,
    gripper_status_t,
    oracle_request_t,
    oracle_response_t,
    scale_reading_t,
    sim_fault_t,
    sim_truth_t,
)
from cellctl.sim.cell import SimCell
from cellctl.sim.faults import FaultFileError, ScheduledFault, load_fault_file
from cellctl.sim.food import load_food
from cellctl.sim.runner import SimRunner
from firmware_bridge.gantry.driver import GantryDriver
from firmware_bridge.gantry.process import GantryBridge
from firmware_bridge.gripper.driver import GripperDriver
from firmware_bridge.gripper.process import GripperBridge
from firmware_bridge.scale.driver import ScaleDriver
from firmware_bridge.scale.process import ScaleBridge

TRAY_A_CENTRE = (361.0, 258.0)
TRAY_B_CENTRE = (1071.0, 258.0)


class Cell:
    """The runner and one of each real bridge on one in-process bus, stepped together."""

    def __init__(self, tmp_path: Path) -> None:
        self.bus = Bus("memq://")
        self.runner = SimRunner(SimCell(load_food("rice"), seed=3), self.bus,
                                tmp_path / "sim.json", speedup=40.0, seed=3)
        self.info = self.runner.start()
        ports = self.info["ports"]
        self.scales = [ScaleBridge(self.bus, ScaleDriver(ports[f"scale_{s}"]), s)
                       for s in ("a", "b")]
        self.gripper = GripperBridge(self.bus, GripperDriver(ports["gripper"]))
        cfg = self.runner.cfg
        self.gantry = GantryBridge(self.bus, GantryDriver(ports["gantry"], cfg), cfg)
        self.last: dict[str, object] = {}
        for channel, kind in ((ch.GANTRY_STATUS, gantry_status_t),
                              (ch.GRIPPER_STATUS, gripper_status_t),
                              (ch.SCALE_READING["a"], scale_reading_t),
                              (ch.SCALE_READING["b"], scale_reading_t),
                              (ch.SIM_TRUTH, sim_truth_t),
                              (ch.SIM_ORACLE_RESPONSE, oracle_response_t)):
            self.bus.subscribe(channel, kind, self._keep)
        self.seq = 100

    def _keep(self, channel: str, msg: object) -> None:
        self.last[channel] = msg

    def spin(self, until, timeout_s: float = 8.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.bus.drain()
            self.runner.step()
            for bridge in (*self.scales, self.gripper, self.gantry):
                bridge.step()
            self.bus.drain()
            if until():
                return True
            time.sleep(0.003)
        return False

    def get(self, channel: str):
        return self.last.get(channel)

    def move(self, x: float, y: float, z: float) -> None:
        self.seq += 1
        seq = self.seq
        msg = gantry_command_t()
        msg.utime = utime_now()
        msg.seq, msg.command, msg.x_mm, msg.y_mm, msg.z_mm = seq, gantry_command_t.MOVE, x, y, z
        msg.speed_mm_s = float("nan")
        self.bus.publish(ch.GANTRY_COMMAND, msg)

        def done() -> bool:
            s = self.get(ch.GANTRY_STATUS)
            return bool(s and s.command_seq == seq and s.target_reached
                        and s.state == gantry_status_t.IDLE)
        assert self.spin(done), self.get(ch.GANTRY_STATUS)

    def gripper_command(self, command: int) -> None:
        self.seq += 1
        seq = self.seq
        msg = gripper_command_t()
        msg.utime = utime_now()
        msg.seq, msg.command = seq, command
        msg.goal_position_deg = msg.goal_current_ma = float("nan")
        self.bus.publish(ch.GRIPPER_COMMAND, msg)
        want = gripper_status_t.CLOSED if command == gripper_command_t.CLOSE else \
            gripper_status_t.OPEN

        def done() -> bool:
            s = self.get(ch.GRIPPER_STATUS)
            return bool(s and s.command_seq == seq and s.state == want and not s.moving)
        assert self.spin(done), self.get(ch.GRIPPER_STATUS)

    def stable(self, tray: str) -> float:
        channel = ch.SCALE_READING[tray]
        assert self.spin(lambda: (r := self.get(channel)) is not None
                         and r.status == scale_reading_t.STABLE), self.get(channel)
        return self.get(channel).mass_g

    def close(self) -> None:
        self.gantry.shutdown()
        for bridge in (*self.scales, self.gripper):
            bridge.driver.close(reason="test over")
        self.runner.stop()


@pytest.fixture
def cell(tmp_path):
    c = Cell(tmp_path)
    yield c
    c.close()


def test_run_file_names_every_device_and_goes_away_on_stop(tmp_path):
    bus = Bus("memq://")
    runner = SimRunner(SimCell(load_food("coffee"), seed=1), bus, tmp_path / "run.json")
    info = runner.start()
    try:
        on_disk = json.loads((tmp_path / "run.json").read_text())
        assert on_disk["pid"] == os.getpid() and on_disk["lcm_url"] == "memq://"
        assert on_disk["ports"] == info["ports"]
        for name in ("scale_a", "scale_b", "gripper"):
            assert Path(on_disk["ports"][name]).resolve().is_char_device()
        assert on_disk["ports"]["gantry"].startswith("slcan:")
        assert Path(on_disk["ports"]["gantry"][6:]).resolve().is_char_device()
    finally:
        runner.stop()
    assert not (tmp_path / "run.json").exists()
    assert not any(Path(p).is_symlink() for k, p in info["ports"].items()
                   if k in ("scale_a", "scale_b", "gripper"))


def test_a_grasp_through_every_wire_is_weighed_by_both_scales(cell):
    assert cell.spin(lambda: (s := cell.get(ch.GANTRY_STATUS)) is not None
                     and s.state == gantry_status_t.IDLE), cell.gantry.link_problem
    assert cell.spin(lambda: (s := cell.get(ch.GRIPPER_STATUS)) is not None
                     and s.state == gripper_status_t.OPEN), cell.get(ch.GRIPPER_STATUS)
    a0, b0 = cell.stable("a"), cell.stable("b")
    # where is the surface? ask the oracle over its debug channel
    req = oracle_request_t()
    req.request_id, req.pick_tray, req.n = 5, 0, 1
    req.x_mm, req.y_mm = [TRAY_A_CENTRE[0]], [TRAY_A_CENTRE[1]]
    cell.bus.publish(ch.SIM_ORACLE_REQUEST, req)
    assert cell.spin(lambda: cell.get(ch.SIM_ORACLE_RESPONSE) is not None)
    oracle = cell.get(ch.SIM_ORACLE_RESPONSE)
    assert oracle.request_id == 5 and oracle.expected_g[0] > 0
    surface = oracle.surface_z_mm[0]

    cell.gripper_command(gripper_command_t.OPEN)
    cell.move(*TRAY_A_CENTRE, surface - 20.0)
    cell.gripper_command(gripper_command_t.CLOSE)
    # the runner's loop turns the close into a grasp on its next pass
    assert cell.spin(lambda: cell.get(ch.SIM_TRUTH).grasps == 1, timeout_s=1.0)
    truth = cell.get(ch.SIM_TRUTH)
    assert truth.last_grasp_g > 0
    grasped = truth.last_grasp_g
    cell.move(*TRAY_B_CENTRE, 190.0)
    tray_b = truth.tray_mass_g[1]
    cell.gripper_command(gripper_command_t.OPEN)
    assert cell.spin(lambda: cell.get(ch.SIM_TRUTH).tray_mass_g[1] != tray_b, timeout_s=1.0)
    cell.spin(lambda: False, timeout_s=0.3)          # 12 simulated seconds: both scales settle
    a1, b1 = cell.stable("a"), cell.stable("b")
    assert a0 - a1 == pytest.approx(grasped, abs=1.5)
    assert b1 - b0 == pytest.approx(grasped, abs=1.5 + 0.3 * grasped)   # transit spill
    assert b1 - b0 <= a0 - a1 + 1.0


def test_faults_by_command_and_bad_input_rejected(cell):
    assert cell.spin(lambda: (s := cell.get(ch.GANTRY_STATUS)) is not None
                     and s.state == gantry_status_t.IDLE)
    fault = sim_fault_t()
    fault.device, fault.fault = "gantry", "drive_fault:x"
    cell.bus.publish(ch.SIM_FAULT, fault)
    assert cell.spin(lambda: cell.get(ch.GANTRY_STATUS).state == gantry_status_t.FAULT)
    assert "drive 1" in cell.get(ch.GANTRY_STATUS).fault
    before = cell.bus.rejected
    for device, word in (("toaster", "unplug"), ("gantry", "melt"), ("camera", "unplug")):
        fault.device, fault.fault = device, word
        cell.bus.publish(ch.SIM_FAULT, fault)
    cell.bus.publish_raw(ch.SIM_FAULT, b"\x00garbage")
    req = oracle_request_t()
    req.request_id, req.pick_tray, req.n, req.x_mm, req.y_mm = 1, 0, 0, [], []
    cell.bus.publish(ch.SIM_ORACLE_REQUEST, req)
    req.n, req.pick_tray, req.x_mm, req.y_mm = 1, 7, [1.0], [1.0]
    cell.bus.publish(ch.SIM_ORACLE_REQUEST, req)
    cell.spin(lambda: False, timeout_s=0.2)
    assert cell.bus.rejected - before == 6
    assert cell.runner.faults_injected == 1
    fault.device, fault.fault, fault.duration_s = "scale_a", "unplug", 1.5
    cell.bus.publish(ch.SIM_FAULT, fault)
    assert cell.spin(lambda: cell.get(ch.SCALE_READING["a"]).status == scale_reading_t.NO_LINK)
    assert cell.spin(lambda: cell.get(ch.SCALE_READING["a"]).status == scale_reading_t.STABLE)


def test_camera_frames_through_the_camera_bridge(cell):
    from cellctl.msgs import camera_trigger_t, rgbd_frame_t
    from cellctl.vision.frames import decode_frame
    from firmware_bridge.camera.process import CameraBridge
    from firmware_bridge.camera.sim_backend import SimCameraBackend

    frames: list[rgbd_frame_t] = []
    cell.bus.subscribe(ch.CAMERA_FRAME, rgbd_frame_t, lambda _c, m: frames.append(m))
    # the sim backend waits on the bus for the simulator's answer: let the runner serve it
    original = cell.bus.handle

    def handle(timeout_s: float) -> bool:
        got = original(timeout_s)
        cell.runner.camera.serve_pending()
        return got

    cell.bus.handle = handle  # type: ignore[method-assign]
    camera = CameraBridge(cell.bus, SimCameraBackend(cell.bus), timeout_s=5.0)
    trigger = camera_trigger_t()
    trigger.request_id, trigger.rgb_compression = 9, rgbd_frame_t.COMPRESSION_PNG
    trigger.utime, trigger.seq = utime_now(), 1
    cell.bus.publish(ch.CAMERA_TRIGGER, trigger)
    cell.bus.drain()
    for _ in range(3):
        camera.step()
        cell.bus.drain()
    assert [f.frame_id for f in frames] == [9]
    frame = decode_frame(frames[0])
    assert frame.rgb.shape[2] == 3 and np.isfinite(frame.depth_mm).mean() > 0.5


def test_scheduled_faults_fire_and_expire(tmp_path):
    bus = Bus("memq://")
    runner = SimRunner(SimCell(load_food("coffee"), seed=1), bus, tmp_path / "run.json",
                       faults=[ScheduledFault(0.0, "camera", "nan_storm", 0.2),
                               ScheduledFault(0.0, "gantry", "silence", 0.2),
                               ScheduledFault(0.0, "gantry", "bogus")])
    runner.start()
    try:
        runner.step()
        assert runner.camera.fault == "nan_storm" and runner.slcan.silenced
        assert runner.faults_injected == 2 and not runner.schedule
        time.sleep(0.25)
        runner.step()
        runner.camera.serve_pending()
        assert runner.camera.fault == "" and not runner.slcan.silenced
    finally:
        runner.stop()


def test_fault_file_loads_and_names_bad_fields(tmp_path):
    good = tmp_path / "faults.toml"
    good.write_text('[[fault]]\nat_s = 2\ndevice = "scale_a"\nfault = "unplug"\n'
                    'duration_s = 1.5\n[[fault]]\nat_s = 1\ndevice = "camera"\n'
                    'fault = "nan_storm"\n')
    faults = load_fault_file(good)
    assert [(f.at_s, f.device) for f in faults] == [(1.0, "camera"), (2.0, "scale_a")]
    bad = tmp_path / "bad.toml"
    bad.write_text('[[fault]]\nat_s = -1\ndevice = "scale_a"\nfault = "unplug"\n')
    with pytest.raises(FaultFileError, match="at_s"):
        load_fault_file(bad)
    bad.write_text('[[fault]]\nat_s = 1\ndevice = "fridge"\nfault = "unplug"\n')
    with pytest.raises(FaultFileError, match="fridge"):
        load_fault_file(bad)


def test_sim_run_process_serves_a_bridge_and_stops_cleanly_on_sigterm(tmp_path):
    run_file = tmp_path / "sim.json"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "cellctl.cli", "sim", "run", "--food", "rice",
                             "--seed", "2", "--speedup", "40", "--run-file", str(run_file),
                             "--lcm-url", "memq://"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not run_file.exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no run file"
            time.sleep(0.05)
        info = json.loads(run_file.read_text())
        assert info["pid"] == proc.pid
        bus = Bus("memq://")
        from firmware_bridge.gantry.config import load_gantry_config

        cfg = load_gantry_config()
        bridge = GantryBridge(bus, GantryDriver(info["ports"]["gantry"], cfg), cfg)
        statuses: list[gantry_status_t] = []
        bus.subscribe(ch.GANTRY_STATUS, gantry_status_t, lambda _c, m: statuses.append(m))
        deadline = time.monotonic() + 10
        while not (statuses and statuses[-1].state == gantry_status_t.IDLE):
            assert time.monotonic() < deadline, bridge.link_problem
            bridge.step()
            bus.drain()
            time.sleep(0.005)
        bridge.shutdown()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=15)
    assert proc.returncode == 0, err
    assert not run_file.exists()
