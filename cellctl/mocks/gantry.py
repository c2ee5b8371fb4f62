"""A mock X/Y/Z gantry: moves take time in proportion to the distance."""

from __future__ import annotations

import math

from cellctl.bus import channels as ch
from cellctl.mocks.base import MockDevice
from cellctl.msgs import gantry_command_t, gantry_status_t


class MockGantry(MockDevice):
    name = "gantry"
    speed_mm_s = 2000.0
    min_move_s = 0.05

    def __init__(self, bus, clock, world) -> None:
        super().__init__(bus, clock, world)
        self.state = gantry_status_t.IDLE
        self.command_seq = 0
        self.target_reached = True
        self.homed = False
        self.fault = ""
        self.move: tuple[float, float, tuple[float, float, float], tuple[float, float, float],
                         int] | None = None
        self.commands: list[gantry_command_t] = []
        bus.subscribe(ch.GANTRY_COMMAND, gantry_command_t, self._on_command)

    def _on_command(self, _channel: str, msg: gantry_command_t) -> None:
        now = self.clock.monotonic()
        self.commands.append(msg)
        if msg.command == gantry_command_t.STOP:
            self.move = None
            if self.state != gantry_status_t.FAULT:
                self.state = gantry_status_t.IDLE
            self.target_reached, self.command_seq = False, msg.seq
            return
        if msg.command == gantry_command_t.FAULT_RESET:
            self.fault, self.state, self.command_seq = "", gantry_status_t.IDLE, msg.seq
            self.target_reached = True
            return
        if self.state == gantry_status_t.FAULT:
            return
        if msg.command == gantry_command_t.HOME:
            g = self.world.geometry
            target = (g.home_x_mm, g.home_y_mm, g.home_z_mm)
        elif msg.command == gantry_command_t.MOVE:
            target = (msg.x_mm, msg.y_mm, msg.z_mm)
            if not all(math.isfinite(v) for v in target):
                return
        else:
            return
        count = self.world.count_op(self.name, "move")
        rule = self.world.op_fault(self.name, "move", count)
        if rule is not None and rule.fault == "ignore":
            return
        if rule is not None and rule.fault == "drive_fault":
            self.state = gantry_status_t.FAULT
            self.fault = "drive Z: following error too large (error code 0x8611)"
            self.command_seq, self.move = msg.seq, None
            return
        start = self.world.xyz
        dist = math.dist(start, target)
        duration = max(self.min_move_s, dist / self.speed_mm_s)
        self.move = (now, now + duration, start, target, msg.seq)
        self.state, self.target_reached = gantry_status_t.MOVING, False
        if msg.command == gantry_command_t.HOME:
            self.homed = True

    def step(self, now: float) -> None:
        if self.move is None:
            return
        t0, t1, start, target, seq = self.move
        f = min(1.0, (now - t0) / (t1 - t0))
        self.world.xyz = tuple(s + f * (t - s) for s, t in zip(start, target, strict=True))
        if f >= 1.0:
            self.move = None
            self.state, self.target_reached, self.command_seq = gantry_status_t.IDLE, True, seq
            self.world.event(self.name, "move", now)

    def publish_status(self, now: float) -> None:
        msg = gantry_status_t()
        msg.utime = self.clock.utime()
        msg.seq = self.seq
        msg.command_seq = self.command_seq
        if self.time_fault_is("no_link", now):
            msg.state, msg.fault = gantry_status_t.NO_LINK, "CAN bus: no heartbeat from node 3"
        else:
            msg.state, msg.fault = self.state, self.fault
        msg.x_mm, msg.y_mm, msg.z_mm = self.world.xyz
        msg.target_reached = self.target_reached
        msg.homed = self.homed
        msg.statusword = [0x1237 if self.state != gantry_status_t.FAULT else 0x0218] * 3
        msg.following_error = [0, 0, 0]
        self.bus.publish(ch.GANTRY_STATUS, msg)
