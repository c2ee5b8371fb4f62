"""The X/Y/Z gantry as the gantry bridge publishes it: `gantry_status_t` at 20 Hz and at once
when a command is accepted or a move ends; moves take the time of the drives' trapezoidal
profile (the bridge's default speed and acceleration) in simulated time."""

from __future__ import annotations

import math

from cellctl.bus import channels as ch
from cellctl.msgs import gantry_command_t, gantry_status_t
from cellctl.sim.devices.base import SimDevice
from cellctl.sim.devices.plant import Plant
from firmware_bridge.estop import EstopLatch
from firmware_bridge.gantry.config import GantryConfig
from firmware_bridge.gantry.limits import COMMAND_WORDS

DRIVE_FAULT = "drive Z: following error too large (error code 0x8611)"


def move_time_s(distance_mm: float, speed_mm_s: float, accel_mm_s2: float) -> float:
    """Time of a straight-line move with a trapezoidal (or triangular) speed profile."""
    if distance_mm <= 0:
        return 0.0
    if distance_mm >= speed_mm_s ** 2 / accel_mm_s2:
        return distance_mm / speed_mm_s + speed_mm_s / accel_mm_s2
    return 2.0 * math.sqrt(distance_mm / accel_mm_s2)


def cfg_round(cfg: GantryConfig, axis: int, mm: float) -> float:
    """A position as the drive reaches it: the nearest whole encoder count."""
    return cfg.counts_to_mm(axis, cfg.mm_to_counts(axis, mm))


class SimGantry(SimDevice):
    name = "gantry"
    period_s = 0.05          # the gantry bridge's STATUS_PERIOD_S

    def __init__(self, bus, plant: Plant, config: GantryConfig | None = None,
                 home_xyz: tuple[float, float, float] | None = None, key: str = "") -> None:
        super().__init__(bus, plant, key)
        cfg = config or GantryConfig()
        self.cfg = cfg
        self.speed_mm_s, self.max_speed_mm_s = cfg.speed_mm_s, cfg.max_speed_mm_s
        self.accel_mm_s2 = cfg.acceleration_mm_s2
        self.home_xyz = tuple(home_xyz) if home_xyz is not None else plant.xyz
        self.state = gantry_status_t.IDLE
        self.command_seq = 0
        self.target_reached = True
        self.homed = False
        self.fault = ""
        self.move: tuple[float, float, tuple, tuple, int] | None = None
        self.commands: list[gantry_command_t] = []
        # the bridge's own e-stop latch: ESTOP (or CELL_COMMAND ESTOP) stops and latches,
        # FAULT_RESET releases
        self.latch = EstopLatch(bus, "gantry", self._trip, "FAULT_RESET",
                                clock=self.clock.monotonic)
        bus.subscribe(ch.GANTRY_COMMAND, gantry_command_t, self._on_command)

    def _trip(self, why: str) -> None:
        self.step(self.clock.monotonic())
        self.move = None
        self.target_reached = False
        self.publish_soon()

    def _on_command(self, channel: str, msg: gantry_command_t) -> None:
        now = self.clock.monotonic()
        self.commands.append(msg)
        self.publish_soon()
        if msg.command == gantry_command_t.STOP:     # STOP and ESTOP: from anyone
            self.step(now)
            self.move = None
            if self.state != gantry_status_t.FAULT:
                self.state = gantry_status_t.IDLE
            self.target_reached, self.command_seq = False, msg.seq
            return
        if msg.command == gantry_command_t.ESTOP:
            self.command_seq = msg.seq
            self.latch.trip("ESTOP command")
            return
        if not self.admit(channel, msg, COMMAND_WORDS):
            return
        if msg.command == gantry_command_t.FAULT_RESET:
            self.latch.release("FAULT_RESET")
            self.fault, self.state, self.command_seq = "", gantry_status_t.IDLE, msg.seq
            self.target_reached = True
            return
        if self.state == gantry_status_t.FAULT or self.latch.latched:
            return
        if msg.command == gantry_command_t.HOME:
            target = self.home_xyz
        elif msg.command == gantry_command_t.MOVE:
            target = (msg.x_mm, msg.y_mm, msg.z_mm)
            if not all(math.isfinite(v) for v in target):
                return
        else:
            return
        count = self.faults.count_op(self.name, "move")
        rule = self.faults.op_fault(self.name, "move", count)
        if rule is not None and rule.fault == "ignore":
            return
        if rule is not None and rule.fault == "drive_fault":
            self.state, self.fault = gantry_status_t.FAULT, DRIVE_FAULT
            self.command_seq, self.move = msg.seq, None
            return
        self.step(now)
        start = self.plant.xyz
        speed = self.speed_mm_s if math.isnan(msg.speed_mm_s) or msg.speed_mm_s <= 0 \
            else min(msg.speed_mm_s, self.max_speed_mm_s)
        duration = move_time_s(math.dist(start, target), speed, self.accel_mm_s2)
        # the drives stop at whole encoder counts, as the bridge's position reads back
        target = tuple(cfg_round(self.cfg, axis, float(v)) for axis, v in enumerate(target))
        self.move = (now, now + duration, start, target, msg.seq)
        self.state, self.target_reached, self.command_seq = gantry_status_t.MOVING, False, \
            msg.seq
        if msg.command == gantry_command_t.HOME:
            self.homed = True

    def next_change(self) -> float:
        return self.move[1] if self.move is not None else math.inf

    def step(self, now: float) -> None:
        if self.move is None:
            return
        t0, t1, start, target, seq = self.move
        f = 1.0 if t1 <= t0 else min(1.0, max(0.0, (now - t0) / (t1 - t0)))
        # At the end of a move the tip is exactly at the target (whole encoder counts), not
        # start + 1.0 * (target - start), which can miss it by 1e-14 mm.
        self.plant.xyz = target if f >= 1.0 else tuple(
            s + f * (t - s) for s, t in zip(start, target, strict=True))
        if f >= 1.0:
            self.move = None
            self.state, self.target_reached, self.command_seq = gantry_status_t.IDLE, True, seq
            self.faults.event(self.name, "move", now)
            self.publish_soon()

    def publish_status(self, now: float) -> None:
        msg = gantry_status_t()
        msg.utime = self.clock.utime()
        msg.seq = self.seq
        msg.command_seq = self.command_seq
        if self.faults.time_fault_is(self.name, "no_link", now):
            msg.state, msg.fault = gantry_status_t.NO_LINK, "CAN bus: no heartbeat from node 3"
        elif self.latch.latched:
            msg.state, msg.fault = gantry_status_t.FAULT, self.latch.text()
        else:
            msg.state, msg.fault = self.state, self.fault
        msg.x_mm, msg.y_mm, msg.z_mm = self.plant.xyz
        msg.target_reached = self.target_reached
        msg.homed = self.homed
        msg.statusword = [0x1237 if self.state != gantry_status_t.FAULT else 0x0218] * 3
        msg.following_error = [0, 0, 0]
        self.bus.publish(ch.GANTRY_STATUS, msg)
