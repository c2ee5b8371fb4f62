"""The gripper bridge (dynamixel-sdk on a real pty) against the XM430 emulator, in-process bus."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import pytest

from cellctl.bus import Bus
from cellctl.bus.channels import GRIPPER_COMMAND, GRIPPER_STATUS, health
from cellctl.bus.health import utime_now
from cellctl.msgs import device_health_t, gripper_command_t, gripper_status_t
from cellctl.sim.emulators.dynamixel import DynamixelEmulator
from firmware_bridge.gripper import protocol as p
from firmware_bridge.gripper.driver import GripperDriver
from firmware_bridge.gripper.process import GripperBridge

S = gripper_status_t


@dataclass
class Rig:
    emu: DynamixelEmulator
    bridge: GripperBridge
    bus: Bus
    status: list[gripper_status_t] = field(default_factory=list)
    health: list[device_health_t] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    contact_deg: float | None = None
    seq: int = 0

    def spin(self, seconds: float, until: Callable[[gripper_status_t], bool] | None = None,
             ) -> gripper_status_t:
        deadline = time.monotonic() + seconds
        seen = len(self.status)
        while time.monotonic() < deadline:
            self.bus.drain(0.005)
            self.bridge.step()
            if until is not None and len(self.status) > seen and until(self.status[-1]):
                return self.status[-1]
        if until is not None:
            last = self.status[-1] if self.status else None
            raise AssertionError(f"condition not met in {seconds} s; last status: state "
                                 f"{last.state if last else None}, fault "
                                 f"{last.fault if last else ''!r}")
        return self.status[-1]

    def command(self, command: int, goal_deg: float = math.nan,
                current_ma: float = math.nan) -> int:
        self.seq += 1
        msg = gripper_command_t()
        msg.utime = utime_now()
        msg.seq = self.seq
        msg.command = command
        msg.goal_position_deg = goal_deg
        msg.goal_current_ma = current_ma
        self.bus.publish(GRIPPER_COMMAND, msg)
        return self.seq

    def done(self, seq: int, state: int) -> Callable[[gripper_status_t], bool]:
        return lambda m: m.command_seq == seq and m.state == state and not m.moving


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    holder: dict[str, Rig] = {}
    emu = DynamixelEmulator(tmp_path / "gripper", on_close=lambda: holder["r"].events.append(
        "close"), on_open=lambda: holder["r"].events.append("open"), speedup=10.0,
        resistance_deg=lambda: holder["r"].contact_deg).start()
    bus = Bus("memq://")
    driver = GripperDriver(emu.path, timeout_ms=100, backoff_s=0.05, max_backoff_s=0.2)
    bridge = GripperBridge(bus, driver, rate_hz=40.0)
    bridge.heartbeat.period_s = 0.2
    r = Rig(emu, bridge, bus)
    holder["r"] = r
    bus.subscribe(GRIPPER_STATUS, gripper_status_t, lambda _c, m: r.status.append(m))
    bus.subscribe(health("gripper"), device_health_t, lambda _c, m: r.health.append(m))
    try:
        yield r
    finally:
        driver.close()
        emu.close()


def test_starts_open_with_torque_in_current_based_position_mode(rig: Rig) -> None:
    first = rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    assert first.torque_enabled and first.present_position_deg == pytest.approx(90.0)
    assert rig.emu.read("operating_mode") == p.CURRENT_BASED_POSITION_MODE == 5
    assert rig.emu.read("torque_enable") == 1


def test_close_and_open_with_positions_currents_and_signed_reads(rig: Rig) -> None:
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    # a gripper configured to close past zero (the signed reads below)
    rig.bridge.limits = replace(rig.bridge.limits, closed_deg=-10.0)
    seq = rig.command(gripper_command_t.CLOSE, goal_deg=-5.0)
    closed = rig.spin(2.0, until=rig.done(seq, S.CLOSED))
    assert closed.present_position_deg == pytest.approx(-5.0, abs=0.1)  # signed 4-byte read
    assert closed.present_current_ma < 0                                # signed 2-byte read
    assert closed.goal_position_deg == -5.0
    assert rig.emu.read("goal_current") == p.ma_to_units(150.0)          # the gentle close
    assert rig.events == ["close"]
    seq = rig.command(gripper_command_t.OPEN)
    opened = rig.spin(2.0, until=rig.done(seq, S.OPEN))
    assert opened.present_position_deg == pytest.approx(90.0, abs=0.1)
    assert rig.events == ["close", "open"]
    moving = [m for m in rig.status if m.command_seq == seq and m.state == S.MOVING]
    assert moving, "the opening was never reported as MOVING"


def test_close_on_food_stalls_on_the_current_limit(rig: Rig) -> None:
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    rig.contact_deg = 25.0
    seq = rig.command(gripper_command_t.CLOSE, current_ma=200.0)
    closed = rig.spin(2.0, until=rig.done(seq, S.CLOSED))
    assert closed.present_position_deg == pytest.approx(25.0, abs=0.1)
    assert closed.present_current_ma == pytest.approx(-200.0, abs=3.0)


def test_overload_fault_refuses_motion_until_reboot(rig: Rig) -> None:
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    seq = rig.command(gripper_command_t.CLOSE)
    rig.spin(2.0, until=rig.done(seq, S.CLOSED))
    rig.emu.overload()
    fault = rig.spin(2.0, until=lambda m: m.state == S.FAULT)
    assert fault.hardware_error == p.HW_OVERLOAD and "overload" in fault.fault
    assert "REBOOT" in fault.fault and not fault.torque_enabled
    refused = rig.command(gripper_command_t.OPEN)
    rig.spin(0.2)
    assert rig.status[-1].command_seq == seq != refused
    assert "hardware error" in rig.bus.last_rejection
    rig.spin(0.3)
    assert rig.health[-1].status == device_health_t.FAULT
    reboot = rig.command(gripper_command_t.REBOOT)
    ok = rig.spin(2.0, until=lambda m: m.command_seq == reboot and m.state != S.FAULT
                  and m.state != S.MOVING)
    assert ok.hardware_error == 0 and ok.torque_enabled and ok.fault == ""
    seq = rig.command(gripper_command_t.OPEN)
    rig.spin(2.0, until=rig.done(seq, S.OPEN))
    assert rig.bridge.driver.counters.reboots == 1


def test_auto_reboot_policy(rig: Rig) -> None:
    rig.bridge.auto_reboot = True
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    rig.emu.overload()
    rig.spin(3.0, until=lambda m: m.state != S.FAULT and m.torque_enabled
             and rig.bridge.driver.counters.reboots == 1)


def test_crc_errors_are_counted_and_survived(rig: Rig) -> None:
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    rig.emu.corrupt(4)
    rig.spin(0.5)
    counters = rig.bridge.driver.counters
    assert counters.corrupt == 4
    assert rig.bridge.driver.connected and counters.reconnects == 0
    assert all(m.state == S.OPEN for m in rig.status[-5:])
    rig.spin(0.3)
    assert rig.health[-1].rx_errors >= 4 and "4 corrupt packets" in rig.health[-1].message
    seq = rig.command(gripper_command_t.CLOSE)
    rig.spin(2.0, until=rig.done(seq, S.CLOSED))


def test_silent_servo_goes_no_link_and_recovers(rig: Rig) -> None:
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    rig.emu.unplug()
    lost = rig.spin(3.0, until=lambda m: m.state == S.NO_LINK)
    assert "no link" in lost.fault and math.isnan(lost.present_position_deg)
    refused = rig.command(gripper_command_t.CLOSE)
    rig.spin(0.1)
    assert "no link" in rig.bus.last_rejection and rig.status[-1].command_seq != refused
    rig.emu.plug()
    rig.spin(3.0, until=lambda m: m.state == S.OPEN)
    assert rig.bridge.driver.counters.reconnects >= 1
    assert rig.bridge.driver.counters.timeouts >= 1


def test_vanished_port_reconnects(rig: Rig) -> None:
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    rig.emu.unplug(vanish=True)
    rig.spin(3.0, until=lambda m: m.state == S.NO_LINK)
    rig.emu.plug()
    back = rig.spin(3.0, until=lambda m: m.state == S.OPEN)
    assert back.torque_enabled  # set up again after the reconnect
    seq = rig.command(gripper_command_t.CLOSE)
    rig.spin(2.0, until=rig.done(seq, S.CLOSED))


def test_power_cycled_servo_is_set_up_again_without_a_restart(rig: Rig) -> None:
    seq = rig.command(gripper_command_t.CLOSE)
    rig.spin(2.0, until=rig.done(seq, S.CLOSED))
    rig.emu.power_cycle(off_s=0.05)          # shorter than the three timeouts of a lost link
    rig.spin(2.0, until=lambda m: m.torque_enabled and m.state == S.CLOSED
             and rig.bridge.driver.counters.restarts == 1)
    assert rig.emu.read("torque_enable") == 1
    assert rig.emu.read("operating_mode") == p.CURRENT_BASED_POSITION_MODE
    seq = rig.command(gripper_command_t.OPEN)
    rig.spin(2.0, until=rig.done(seq, S.OPEN))


def test_a_port_closed_under_the_bridge_is_reopened(rig: Rig) -> None:
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    port = rig.bridge.driver.port
    assert port is not None
    port.ser.close()                         # closed behind the bridge's back
    rig.spin(3.0, until=lambda m: m.state == S.NO_LINK)
    back = rig.spin(3.0, until=lambda m: m.state == S.OPEN and m.torque_enabled)
    assert back.present_position_deg == pytest.approx(90.0, abs=0.5)
    assert rig.bridge.driver.counters.reconnects >= 1
    seq = rig.command(gripper_command_t.CLOSE)
    rig.spin(2.0, until=rig.done(seq, S.CLOSED))


def test_torque_off_and_unknown_command(rig: Rig) -> None:
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    seq = rig.command(gripper_command_t.TORQUE_OFF)
    off = rig.spin(2.0, until=lambda m: m.command_seq == seq and not m.torque_enabled)
    assert off.state == S.OPEN
    rig.command(42)
    rig.spin(0.1)
    assert "unknown gripper command code 42" in rig.bus.last_rejection
    seq = rig.command(gripper_command_t.CLOSE)  # enables torque again by itself
    assert rig.spin(2.0, until=rig.done(seq, S.CLOSED)).torque_enabled


def test_stale_and_replayed_commands_are_refused(rig: Rig) -> None:
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    stale = gripper_command_t()
    stale.utime, stale.seq, stale.command = utime_now() - 3_600_000_000, 7, gripper_command_t.CLOSE
    stale.goal_position_deg = stale.goal_current_ma = math.nan
    rig.bus.publish(GRIPPER_COMMAND, stale)
    rig.spin(0.3)
    assert rig.events == [] and "outside the 5 s window" in rig.bus.last_rejection

    recorded: list[bytes] = []
    rig.bus.subscribe_raw(GRIPPER_COMMAND, lambda _c, data: recorded.append(bytes(data)))
    seq = rig.command(gripper_command_t.CLOSE)
    rig.spin(2.0, until=rig.done(seq, S.CLOSED))
    seq = rig.command(gripper_command_t.OPEN)
    rig.spin(2.0, until=rig.done(seq, S.OPEN))
    assert rig.events == ["close", "open"]
    rig.bus.publish_raw(GRIPPER_COMMAND, recorded[0])      # the CLOSE again, within the window
    rig.spin(0.3)
    assert rig.events == ["close", "open"] and "replayed" in rig.bus.last_rejection


def test_status_at_once_after_a_command_and_fast_while_moving(rig: Rig) -> None:
    """The command is read back and published at once (not at the next period), and the
    status comes at the moving rate while the fingers travel, so the end of the motion is
    heard within a moving period."""
    rig.bridge.period_s = 1.0                # a slow steady rate: only the fast paths remain
    rig.bridge.moving_period_s = 0.01
    rig.spin(3.0, until=lambda m: m.state == S.OPEN)
    rig.spin(1.1)                            # the bridge is now in its slow rhythm
    sent = time.monotonic()
    seq = rig.command(gripper_command_t.CLOSE)
    rig.spin(0.5, until=lambda m: m.command_seq == seq)
    assert time.monotonic() - sent < 0.2, "the command was not read back at once"
    rig.spin(1.0, until=rig.done(seq, S.CLOSED))
    assert time.monotonic() - sent < 0.5, "the end of the motion waited for the slow period"
    moving = [m for m in rig.status if m.command_seq == seq and m.moving]
    assert moving, "no MOVING status while the fingers travelled"


def test_a_goal_write_reads_back_as_moving_before_the_fingers_pick_up_speed(rig: Rig) -> None:
    """A real XM430 may still report Moving 0 on the first read after a goal write; the
    profile-ongoing bit of Moving Status keeps the status MOVING until the profile ends."""
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    rig.emu.speedup = 1e-4                   # the fingers barely move while we look
    seq = rig.command(gripper_command_t.CLOSE)
    rig.spin(2.0, until=lambda m: m.command_seq == seq and not rig.bridge._awaiting_read)
    with rig.emu._lock:
        rig.emu._set("moving", 0)            # as if the servo had not picked up speed yet
    rig.bridge.step(now=rig.bridge._next_publish)
    assert rig.status[-1].command_seq == seq and rig.status[-1].state == S.MOVING
    rig.emu.speedup = 10.0
    rig.spin(2.0, until=rig.done(seq, S.CLOSED))
    assert rig.emu.read("moving_status") == p.MOVING_STATUS_IN_POSITION


def test_the_driver_itself_puts_nothing_out_of_range_on_the_wire(rig: Rig, caplog) -> None:
    # the bridge validates every command first; the driver checks again against what the
    # servo takes, so that no other caller writes a NaN goal or a current beyond the limit
    rig.spin(2.0, until=lambda m: m.state == S.OPEN)
    before = rig.emu.packets_received
    goal, current = rig.emu.read("goal_position"), rig.emu.read("goal_current")
    for bad in ((math.nan, 100.0), (45.0, math.inf), (45.0, -50.0), (1e9, 100.0),
                (45.0, 1e6)):
        assert rig.bridge.driver.move(*bad) is False
    assert rig.emu.packets_received == before        # not one packet
    assert (rig.emu.read("goal_position"), rig.emu.read("goal_current")) == (goal, current)
    assert "refused before the wire" in caplog.text
    assert rig.bridge.driver.move(45.0, 100.0) is True
    assert rig.emu.read("goal_current") == p.ma_to_units(100.0)
