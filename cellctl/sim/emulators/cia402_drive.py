"""The gantry's three CiA 402 drives as CANopen nodes, for the simulated cell.

Each drive is a `canopen.LocalNode` with the object dictionary of
`firmware_bridge.gantry.cia402` (the same one the bridge uses): canopen's SDO server
answers reads and writes, its NMT slave follows start/stop/reset and produces the
heartbeat (0x1017), the drive's own logic implements the CiA 402 state machine
(`firmware_bridge.gantry.cia402`, device side) and profile position mode: a rising
edge of controlword bit 4 takes 0x607A as the new target; the axis moves with the
profile velocity 0x6081 and acceleration 0x6083 in *simulated* time (`tick(dt)`,
driven by the runner's clock with its speed-up), reports target reached (statusword
bit 10), following error 0x60F4 (the lag of the position loop) and position actual
0x6064. A following error beyond the window 0x6065, or an injected fault, puts the
drive into FAULT and sends an EMCY; fault reset (bit 7 rising edge) clears it.

The drives transmit TPDO1 (statusword, position actual) and TPDO2 (following error,
velocity actual) every `pdo_period_s` while OPERATIONAL (the event timer), and TPDO1 at
once whenever a drive's statusword changes (set-point acknowledged, target reached,
fault): event-driven transmission (transmission type 255) as a CiA 402 drive does it, so
the host hears "target reached" when it happens, not up to a period later.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
import uuid
from collections.abc import Callable

import can
import canopen
from canopen.sdo import SdoAbortedError

from cellctl.bus.wake import WakePipe
from firmware_bridge.gantry import cia402 as c
from firmware_bridge.gantry.config import GantryConfig

log = logging.getLogger("sim.drive")

SDO_ABORT_VALUE_RANGE = 0x06090030
SDO_ABORT_STATE = 0x08000022      # data cannot be transferred because of the device state
LOOP_LAG_S = 0.004                # following error = velocity x lag of the position loop


class Cia402Drive:
    """One axis: a LocalNode plus the motion of its carriage."""

    def __init__(self, node_id: int, start_counts: int, heartbeat_ms: int = 100) -> None:
        self.node_id = node_id
        od = c.object_dictionary()
        od[c.PRODUCER_HEARTBEAT_TIME].default = heartbeat_ms
        self.node = canopen.LocalNode(node_id, od)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        self._lock = threading.RLock()
        self.state = c.State.NOT_READY_TO_SWITCH_ON
        self.controlword = 0
        self.mode = 0
        self.position = float(start_counts)   # counts
        self.velocity = 0.0                   # counts/s, signed
        self.demand = float(start_counts)     # where the profile generator is heading
        self.target_reached = True
        self.set_point_ack = False
        self.following_error = 0.0
        self.extra_following_error = 0.0      # injected (a jammed axis)
        self.error_code = 0
        self.faults = 0
        self.on_set_point: Callable[[], None] | None = None   # a new target was taken

    @property
    def moving(self) -> bool:
        return not self.target_reached and self.state is c.State.OPERATION_ENABLED

    # --- object dictionary callbacks (SDO server thread) --------------------------------
    def _value(self, index: int, default: int) -> int:
        try:
            return int(self.node.sdo[index].raw)
        except Exception:  # not written yet: the default
            return default

    def _on_read(self, index: int, subindex: int, od: object) -> int | None:
        with self._lock:
            self.state = c.settle(self.state)   # power-up and fault reaction take no time here
            if index == c.STATUSWORD:
                return self.statusword()
            if index == c.POSITION_ACTUAL:
                return int(round(self.position))
            if index == c.FOLLOWING_ERROR_ACTUAL:
                return int(round(self.following_error))
            if index == c.VELOCITY_ACTUAL:
                return int(round(self.velocity))
            if index == c.MODES_OF_OPERATION_DISPLAY:
                return self.mode
            if index == c.ERROR_CODE:
                return self.error_code
            if index == c.ERROR_REGISTER:
                return 0x01 if self.state is c.State.FAULT else 0
        return None

    def _on_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        with self._lock:
            if index == c.CONTROLWORD:
                (cw,) = struct.unpack("<H", data)
                self.apply_controlword(cw)
            elif index == c.MODES_OF_OPERATION:
                (mode,) = struct.unpack("<b", data)
                if mode not in (0, c.PROFILE_POSITION_MODE):
                    raise SdoAbortedError(SDO_ABORT_VALUE_RANGE)
                self.mode = mode
            elif index == c.PROFILE_VELOCITY:
                (v,) = struct.unpack("<I", data)
                if v == 0:
                    raise SdoAbortedError(SDO_ABORT_VALUE_RANGE)

    # --- CiA 402 ------------------------------------------------------------------------
    def statusword(self) -> int:
        fe_bit = abs(self.following_error) > self._value(c.FOLLOWING_ERROR_WINDOW, 20_000)
        return c.statusword_for(self.state, target_reached=self.target_reached,
                                set_point_ack=self.set_point_ack, following_error=fe_bit)

    def apply_controlword(self, cw: int) -> None:
        self.state = c.settle(self.state)
        previous, self.controlword = self.controlword, cw & 0xFFFF
        command = c.decode_command(cw, previous)
        before = self.state
        self.state = c.next_state(self.state, command)
        if self.state is not before:
            log.debug("drive %d: %s -> %s (%s)", self.node_id, before.value, self.state.value,
                      command.value)
        if before is c.State.FAULT and self.state is not c.State.FAULT:
            self.error_code = 0
            self.extra_following_error = 0.0
            self.following_error = 0.0
            self._emcy(c.EMCY_NO_ERROR)
        enabled = c.State.OPERATION_ENABLED
        if (self.state is enabled) != (before is enabled):
            self._stop_here()   # disabling stops; enabling never jumps to an old target
        if self.state is c.State.OPERATION_ENABLED and self.mode == c.PROFILE_POSITION_MODE:
            rising = cw & c.CW_NEW_SET_POINT and not previous & c.CW_NEW_SET_POINT
            if rising:
                target = float(self._value(c.TARGET_POSITION, 0))
                self.demand = self.position + target if cw & c.CW_RELATIVE else target
                self.target_reached = False
                self.set_point_ack = True
                if self.on_set_point is not None:
                    self.on_set_point()
        if not cw & c.CW_NEW_SET_POINT:
            self.set_point_ack = False

    def _stop_here(self) -> None:
        self.demand = self.position
        self.velocity = 0.0
        self.target_reached = True

    def _emcy(self, code: int) -> None:
        try:
            if code:
                self.node.emcy.send(code, 0x01)
            else:
                self.node.emcy.reset()
        except Exception as exc:  # no network yet, or the bus is gone: the fault still stands
            log.debug("drive %d could not send EMCY: %s", self.node_id, exc)

    def inject_fault(self, code: int = c.EMCY_OVERCURRENT) -> None:
        with self._lock:
            if self.state is c.State.FAULT:
                return
            self.faults += 1
            self.state = c.State.FAULT_REACTION_ACTIVE
            self.error_code = code
            self._stop_here()
            log.info("drive %d: fault 0x%04X", self.node_id, code)
        self._emcy(code)

    # --- motion in simulated time --------------------------------------------------------
    def tick(self, dt: float) -> None:
        with self._lock:
            self.state = c.settle(self.state)
            moving = (self.state is c.State.OPERATION_ENABLED
                      and self.mode == c.PROFILE_POSITION_MODE
                      and not self.controlword & c.CW_HALT)
            if moving and dt > 0 and not self.target_reached:
                self._step(dt)
            elif self.controlword & c.CW_HALT and self.state is c.State.OPERATION_ENABLED:
                self._stop_here()
            self.following_error = self.velocity * LOOP_LAG_S + self.extra_following_error
            window = self._value(c.FOLLOWING_ERROR_WINDOW, 20_000)
            trip = (self.state is c.State.OPERATION_ENABLED
                    and abs(self.following_error) > window)
        if trip:
            self.inject_fault(c.EMCY_FOLLOWING_ERROR)

    def _step(self, dt: float) -> None:
        vmax = float(max(1, self._value(c.PROFILE_VELOCITY, 100_000)))
        acc = float(max(1, self._value(c.PROFILE_ACCELERATION, 2_000_000)))
        remaining = self.demand - self.position
        distance = abs(remaining)
        if distance < 0.5:
            self.position = self.demand
            self.velocity = 0.0
            self.target_reached = True
            return
        direction = math.copysign(1.0, remaining)
        speed = abs(self.velocity) if self.velocity * direction >= 0 else 0.0
        braking = math.sqrt(2 * acc * distance)     # fastest speed that can still stop in time
        speed = min(vmax, speed + acc * dt, braking)
        step = speed * dt
        if step >= distance:
            self.position = self.demand
            self.velocity = 0.0
            self.target_reached = True
        else:
            self.position += direction * step
            self.velocity = direction * speed

    def pdo_frames(self) -> list[tuple[int, bytes]]:
        with self._lock:
            sw = self.statusword()
            pos = int(round(self.position))
            fe = int(round(self.following_error))
            vel = int(round(self.velocity))
        clamp = lambda v: max(-(2**31), min(2**31 - 1, v))  # noqa: E731
        return [(c.TPDO1_BASE + self.node_id, struct.pack("<Hi", sw, clamp(pos))),
                (c.TPDO2_BASE + self.node_id, struct.pack("<ii", clamp(fe), clamp(vel)))]


class GantryDrives:
    """The X, Y and Z drives on one simulated CAN bus (a python-can `virtual` bus).

    `wire_bus()` opens another end of that bus, for the slcan adapter emulator.
    """

    def __init__(self, cfg: GantryConfig, pdo_period_s: float = 0.02) -> None:
        self.cfg = cfg
        self.pdo_period_s = pdo_period_s
        self.channel = f"cellctl-sim-can-{uuid.uuid4().hex[:8]}"
        self.network = canopen.Network(can.Bus(interface="virtual", channel=self.channel,
                                               receive_own_messages=False))
        self.network.NOTIFIER_CYCLE = 0.1
        self.network.connect()
        self.drives = [Cia402Drive(node_id, cfg.mm_to_counts(i, cfg.start_mm[i]),
                                   cfg.heartbeat_ms)
                       for i, node_id in enumerate(cfg.node_ids)]
        for drive in self.drives:
            self.network.add_node(drive.node)    # associates the node: SDO server, NMT slave
            self.network.subscribe(0, self._make_nmt_follow_up(drive))
            self._boot(drive)
        self._last_pdo = 0.0
        self._last_statusword: list[int | None] = [None] * len(self.drives)
        # readable when a drive took a new set-point: the runner's loop wakes and ticks
        # the drives at once instead of at its next idle poll
        self.wake = WakePipe()
        for drive in self.drives:
            drive.on_set_point = self.wake.set

    def _boot(self, drive: Cia402Drive) -> None:
        """Boot-up message, then PRE-OPERATIONAL with the heartbeat producer running."""
        try:
            self.network.send_message(c.HEARTBEAT_BASE + drive.node_id, bytes([0]))
        except can.CanError as exc:
            log.debug("boot-up message failed: %s", exc)
        drive.node.nmt.state = "PRE-OPERATIONAL"

    def _make_nmt_follow_up(self, drive: Cia402Drive):
        def follow_up(can_id: int, data: bytes, timestamp: float) -> None:
            # After a reset command the node boots again and enters PRE-OPERATIONAL by itself.
            if drive.node.nmt.state == "INITIALISING":
                self._boot(drive)
        return follow_up

    @property
    def moving(self) -> bool:
        """True while any axis travels towards a target (the runner then ticks often)."""
        return any(d.moving for d in self.drives)

    def wire_bus(self) -> can.BusABC:
        return can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)

    def tick(self, dt_sim: float) -> None:
        for drive in self.drives:
            drive.tick(dt_sim)
        now = time.monotonic()
        cyclic = now - self._last_pdo >= self.pdo_period_s
        if cyclic:
            self._last_pdo = now
        for i, drive in enumerate(self.drives):
            if drive.node.nmt.state != "OPERATIONAL":
                self._last_statusword[i] = None
                continue
            frames = drive.pdo_frames()
            statusword = int.from_bytes(frames[0][1][:2], "little")
            changed = statusword != self._last_statusword[i]
            if not (cyclic or changed):
                continue
            self._last_statusword[i] = statusword
            for cob_id, data in (frames if cyclic else frames[:1]):
                try:
                    self.network.send_message(cob_id, data)
                except can.CanError as exc:
                    log.debug("PDO send failed: %s", exc)

    def position_mm(self) -> tuple[float, float, float]:
        return tuple(self.cfg.counts_to_mm(i, d.position)  # type: ignore[return-value]
                     for i, d in enumerate(self.drives))

    def inject_fault(self, axis: int | None = None, code: int = c.EMCY_OVERCURRENT) -> None:
        for i, drive in enumerate(self.drives):
            if axis is None or axis == i:
                drive.inject_fault(code)

    def jam(self, axis: int, counts: float) -> None:
        """An axis that lags its demand (a jammed carriage): following error grows."""
        with self.drives[axis]._lock:
            self.drives[axis].extra_following_error = counts

    def close(self) -> None:
        for drive in self.drives:
            drive.node.nmt.stop_heartbeat()
        self.network.disconnect()
        self.wake.close()
