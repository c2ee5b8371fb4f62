"""The Dynamixel gripper as the gripper bridge publishes it: `gripper_status_t` at 20 Hz and at
once after a command and when the fingers stop; closing grasps the plant's food at the
gantry's tool tip, opening releases it there."""

from __future__ import annotations

import math

from cellctl.bus import channels as ch
from cellctl.msgs import gripper_command_t, gripper_status_t
from cellctl.sim.devices.base import SimDevice
from cellctl.sim.devices.plant import Plant
from firmware_bridge.estop import EstopLatch
from firmware_bridge.gripper.limits import COMMAND_WORDS

OVERLOAD_BIT = 0x20
OPEN_DEG, CLOSED_DEG = 0.0, 40.0
SPEED_DPS = 270.0        # the servo's profile speed (the Dynamixel emulator's default)


class SimGripper(SimDevice):
    name = "gripper"
    period_s = 0.05
    op_s = (CLOSED_DEG - OPEN_DEG) / SPEED_DPS

    def __init__(self, bus, plant: Plant, key: str = "") -> None:
        super().__init__(bus, plant, key)
        self.state = gripper_status_t.OPEN
        self.command_seq = 0
        self.hardware_error = 0
        self.fault = ""
        self.pending: tuple[float, int, int, float] | None = None   # done_at, command, seq, spill
        self.commands: list[int] = []
        # the bridge's own e-stop latch: ESTOP (or CELL_COMMAND ESTOP) stops the fingers
        # where they are and latches, RESET releases
        self.latch = EstopLatch(bus, "gripper", self._trip, "RESET",
                                clock=self.clock.monotonic)
        bus.subscribe(ch.GRIPPER_COMMAND, gripper_command_t, self._on_command)

    def _trip(self, why: str) -> None:
        if self.pending is not None:
            self.pending = None
            self.state = gripper_status_t.CLOSED if self.commands and \
                self.commands[-1] == gripper_command_t.CLOSE else gripper_status_t.OPEN
        self.publish_soon()

    def _on_command(self, channel: str, msg: gripper_command_t) -> None:
        now = self.clock.monotonic()
        self.commands.append(msg.command)
        self.publish_soon()
        if msg.command == gripper_command_t.ESTOP:      # from anyone
            self.command_seq = msg.seq
            self.latch.trip("ESTOP command")
            return
        if not self.admit(channel, msg, COMMAND_WORDS):
            return
        if msg.command == gripper_command_t.REBOOT:
            self.hardware_error, self.fault = 0, ""
            self.state, self.command_seq, self.pending = gripper_status_t.OPEN, msg.seq, None
            return
        if msg.command == gripper_command_t.RESET:
            self.command_seq = msg.seq
            self.latch.release("RESET")
            return
        if self.latch.latched:
            return
        if msg.command == gripper_command_t.TORQUE_OFF:
            self.command_seq = msg.seq
            return
        if msg.command not in (gripper_command_t.OPEN, gripper_command_t.CLOSE):
            return
        op = "close" if msg.command == gripper_command_t.CLOSE else "open"
        count = self.faults.count_op(self.name, op)
        rule = self.faults.op_fault(self.name, op, count)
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
        want = gripper_status_t.CLOSED if op == "close" else gripper_status_t.OPEN
        if self.state == want and self.pending is None:
            # already there: done at once, and nothing happens to the food (the fingers do
            # not move: an OPEN while open releases nothing)
            self.command_seq = msg.seq
            self.faults.event(self.name, op, now)
            return
        self.state = gripper_status_t.MOVING
        self.pending = (now + self.op_s, msg.command, msg.seq, spill)

    def next_change(self) -> float:
        return self.pending[0] if self.pending is not None else math.inf

    def step(self, now: float) -> None:
        if self.pending is None or now < self.pending[0]:
            return
        _, command, seq, spill = self.pending
        self.pending = None
        if command == gripper_command_t.CLOSE:
            self.plant.grasp()
            self.state = gripper_status_t.CLOSED
            self.faults.event(self.name, "close", now)
        else:
            self.plant.release(spill)
            self.state = gripper_status_t.OPEN
            self.faults.event(self.name, "open", now)
        self.command_seq = seq
        self.publish_soon()

    def publish_status(self, now: float) -> None:
        msg = gripper_status_t()
        msg.utime = self.clock.utime()
        msg.seq = self.seq
        msg.command_seq = self.command_seq
        if self.faults.time_fault_is(self.name, "no_link", now):
            msg.state, msg.fault = gripper_status_t.NO_LINK, "no status packet from servo id 1"
        elif self.latch.latched and not self.hardware_error:
            msg.state, msg.fault = gripper_status_t.FAULT, self.latch.text()
        else:
            msg.state, msg.fault = self.state, self.fault
        msg.torque_enabled = True
        msg.moving = self.state == gripper_status_t.MOVING
        msg.present_position_deg = OPEN_DEG if self.state == gripper_status_t.OPEN \
            else CLOSED_DEG
        msg.present_current_ma = 120.0 if self.state == gripper_status_t.CLOSED else 0.0
        msg.goal_position_deg = msg.present_position_deg
        msg.hardware_error = self.hardware_error
        self.bus.publish(ch.GRIPPER_STATUS, msg)
