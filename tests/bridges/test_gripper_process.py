"""`cellctl bridge gripper` as its own OS process over the TCP hub: faults never kill it."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cellctl.bus import Bus
from cellctl.bus.channels import GRIPPER_COMMAND, GRIPPER_STATUS, health
from cellctl.bus.health import utime_now
from cellctl.msgs import device_health_t, gripper_command_t, gripper_status_t
from cellctl.sim.emulators.dynamixel import DynamixelEmulator

pytestmark = pytest.mark.hub
S = gripper_status_t


def wait_for(bus: Bus, proc: subprocess.Popen, what: str, predicate, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"the bridge died (exit {proc.returncode}) waiting for {what}"
        bus.drain(0.05)
        if predicate():
            return
    raise AssertionError(f"timed out waiting for {what}")


def command(bus: Bus, seq: int, kind: int) -> int:
    msg = gripper_command_t()
    msg.utime = utime_now()
    msg.seq = seq
    msg.command = kind
    msg.goal_position_deg = math.nan
    msg.goal_current_ma = math.nan
    bus.publish(GRIPPER_COMMAND, msg)
    return seq


def test_bridge_process_survives_crc_noise_overload_and_a_pulled_cable(hub, tmp_path: Path,
                                                                       ) -> None:
    emu = DynamixelEmulator(tmp_path / "gripper", speedup=10.0, seed=2).start()
    bus = Bus(hub.url)
    status: list[gripper_status_t] = []
    beats: list[device_health_t] = []
    bus.subscribe(GRIPPER_STATUS, gripper_status_t, lambda _c, m: status.append(m))
    bus.subscribe(health("gripper"), device_health_t, lambda _c, m: beats.append(m))
    env = dict(os.environ, LCM_DEFAULT_URL=hub.url, PYTHONUNBUFFERED="1")
    log_path = tmp_path / "bridge.log"
    log_file = log_path.open("wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "cellctl.cli", "bridge", "gripper", "--port", emu.path],
        env=env, stdout=subprocess.DEVNULL, stderr=log_file)

    def last(pred) -> bool:
        return bool(status) and pred(status[-1])
    try:
        wait_for(bus, proc, "the gripper open", lambda: last(lambda m: m.state == S.OPEN), 20.0)
        seq = command(bus, 1, gripper_command_t.CLOSE)
        wait_for(bus, proc, "the gripper closed", lambda: last(
            lambda m: m.command_seq == seq and m.state == S.CLOSED), 5.0)

        emu.corrupt(6)
        emu.pty.write(b"\xff\xff\xfd\x00\x01\xff\x03" + bytes(range(256)) * 4)  # line noise
        bus.publish_raw(GRIPPER_COMMAND, b"\x01\x02garbage")
        emu.overload()
        wait_for(bus, proc, "FAULT", lambda: last(lambda m: m.state == S.FAULT), 5.0)
        seq = command(bus, 2, gripper_command_t.REBOOT)
        wait_for(bus, proc, "recovery after the reboot", lambda: last(
            lambda m: m.command_seq == seq and m.state in (S.OPEN, S.CLOSED)), 5.0)

        emu.unplug(vanish=True)
        wait_for(bus, proc, "NO_LINK", lambda: last(lambda m: m.state == S.NO_LINK), 5.0)
        emu.plug()
        seq = 3
        wait_for(bus, proc, "the link back", lambda: last(lambda m: m.state != S.NO_LINK), 10.0)
        command(bus, seq, gripper_command_t.OPEN)
        wait_for(bus, proc, "the gripper open again", lambda: last(
            lambda m: m.command_seq == seq and m.state == S.OPEN), 5.0)
        wait_for(bus, proc, "health that counts it all", lambda: bool(beats)
                 and beats[-1].rx_errors >= 1 and beats[-1].reconnects >= 1
                 and beats[-1].rejected_messages >= 1, 5.0)
        assert beats[-1].status == device_health_t.OK
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=10)
        log_file.close()
        stderr = log_path.read_text(errors="replace")
        emu.close()
    assert code == 0, stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-2000:]
