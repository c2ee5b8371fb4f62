"""A mock Dynamixel gripper: open/close take a moment; close grasps, open releases."""

from __future__ import annotations

import math

from cellctl.bus import channels as ch
from cellctl.mocks.base import MockDevice
from cellctl.msgs import gripper_command_t, gripper_status_t

OVERLOAD_BIT = 0x20


class MockGripper(MockDevice):
    name = "gripper"
    op_s = 0.1

    def __init__(self, bus, clock, world) -> None:
        super().__init__(bus, clock, world)
        self.state = gripper_status_t.OPEN
        self.command_seq = 0
        self.hardware_error = 0
        self.fault = ""
        self.pending: tuple[float, int, int, float] | None = None   # done_at, command, seq, spill
        self.commands: list[int] = []
        bus.subscribe(ch.GRIPPER_COMMAND, gripper_command_t, self._on_command)

    def _on_command(self, _channel: str, msg: gripper_command_t) -> None:
        now = self.clock.monotonic()
        self.commands.append(msg.command)
        if msg.command == gripper_command_t.REBOOT:
            self.hardware_error, self.fault = 0, ""
            self.state, self.command_seq, self.pending = gripper_status_t.OPEN, msg.seq, None
            return
        if msg.command == gripper_command_t.TORQUE_OFF:
            self.command_seq = msg.seq
            return
        if msg.command not in (gripper_command_t.OPEN, gripper_command_t.CLOSE):
            return
        op = "close" if msg.command == gripper_command_t.CLOSE else "open"
        count = self.world.count_op(self.name, op)
        rule = self.world.op_fault(self.name, op, count)
        if self.hardware_error:
            return  # a servo in hardware error ignores goal changes until rebooted
        if rule is not None and rule.fault == "ignore":
            return
        if rule is not None and rule.fault == "overload":
            self.hardware_error = OVERLOAD_BIT
            self.state = gripper_status_t.FAULT
            self.fault = "overload: the load exceeded the servo's limit (hardware error 0x20)"
            self.command_seq = msg.seq
            return
        spill = 0.0
        if rule is not None and rule.fault == "spill":
            spill = rule.value if math.isfinite(rule.value) else 0.4
        self.state = gripper_status_t.MOVING
        self.pending = (now + self.op_s, msg.command, msg.seq, spill)

    def step(self, now: float) -> None:
        if self.pending is None or now < self.pending[0]:
            return
        _, command, seq, spill = self.pending
        self.pending = None
        if command == gripper_command_t.CLOSE:
            self.world.grasp(now)
            self.state = gripper_status_t.CLOSED
            self.world.event(self.name, "close", now)
        else:
            self.world.release(now, spill)
            self.state = gripper_status_t.OPEN
            self.world.event(self.name, "open", now)
        self.command_seq = seq

    def publish_status(self, now: float) -> None:
        msg = gripper_status_t()
        msg.utime = self.clock.utime()
        msg.seq = self.seq
        msg.command_seq = self.command_seq
        if self.time_fault_is("no_link", now):
            msg.state, msg.fault = gripper_status_t.NO_LINK, "no status packet from servo id 1"
        else:
            msg.state, msg.fault = self.state, self.fault
        msg.torque_enabled = True
        msg.moving = self.state == gripper_status_t.MOVING
        msg.present_position_deg = 0.0 if self.state == gripper_status_t.OPEN else 40.0
        msg.present_current_ma = 120.0 if self.state == gripper_status_t.CLOSED else 0.0
        msg.goal_position_deg = msg.present_position_deg
        msg.hardware_error = self.hardware_error
        self.bus.publish(ch.GRIPPER_STATUS, msg)
