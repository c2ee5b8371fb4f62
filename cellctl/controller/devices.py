"""Device proxies: each device's status as last heard, and requests with a timeout and retry.

A request is sent, then polled every tick: it is done when the device's status says so
(the contract in docs/architecture.md), failed at once when the device reports a fault,
re-sent with a new sequence number when a try times out, and failed with a reason in
words when its last try times out.

Every gantry and gripper command is signed with the site key (the one the controller
loaded via controller.toml's security.key_env, handed down by the Controller; the bridges
check it: cellctl/bus/signing.py); without a key nothing is signed. On an
e-stop the controller sends ESTOP to both (anyone may), and on leaving ESTOP the signed
FAULT_RESET / RESET that releases the bridges' e-stop latches.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from cellctl.bus import Bus, signing
from cellctl.bus import channels as ch
from cellctl.controller.clock import Clock
from cellctl.msgs import (
    camera_trigger_t,
    gantry_command_t,
    gantry_status_t,
    gripper_command_t,
    gripper_status_t,
    plan_request_t,
    plan_response_t,
    rgbd_frame_t,
    scale_reading_t,
)
from cellctl.vision.frames import Frame, FrameError, decode_frame
from firmware_bridge.estop import LATCHED

log = logging.getLogger("controller.devices")

PENDING, DONE, FAILED = "pending", "done", "failed"

# The words of a plan request the planner refused (it answered, with a reason).
PLANNER_REFUSED = "the planner answered with an error"

GRIPPER_ERRORS = {0x01: "input voltage error", 0x04: "overheating", 0x08: "motor encoder error",
                  0x10: "electrical shock", 0x20: "overload"}


def gripper_error_words(bits: int) -> str:
    words = [name for bit, name in GRIPPER_ERRORS.items() if bits & bit]
    return ", ".join(words) if words else f"hardware error 0x{bits & 0xFF:02x}"


class SeqCounter:
    """Sequence numbers for commands; they start from the wall clock in microseconds so a
    restarted controller never reuses a number a bridge has already seen."""

    def __init__(self, clock: Clock) -> None:
        self._next = clock.utime()

    def __call__(self) -> int:
        self._next += 1
        return self._next


@dataclass
class Request:
    """One device request with a per-try timeout and a bounded number of re-sends."""

    what: str
    send: Callable[[], None]
    check: Callable[[], tuple[str, str]]       # (PENDING | DONE | FAILED, reason)
    timeout_s: float
    retries: int
    clock: Clock
    tries: int = 0
    sent_at: float = 0.0
    outcome: str = PENDING
    reason: str = ""
    log_retry: Callable[[str], None] = field(default=lambda msg: log.warning("%s", msg))

    def start(self) -> Request:
        self._send()
        return self

    def _send(self) -> None:
        self.tries += 1
        self.sent_at = self.clock.monotonic()
        self.send()

    def poll(self) -> str:
        if self.outcome != PENDING:
            return self.outcome
        state, reason = self.check()
        if state == DONE:
            self.outcome = DONE
            return DONE
        if state == FAILED:
            self.outcome, self.reason = FAILED, reason
            return FAILED
        if self.clock.monotonic() - self.sent_at >= self.timeout_s:
            if self.tries <= self.retries:
                self.log_retry(f"{self.what}: no answer within {self.timeout_s:g} s, "
                               f"trying again ({self.tries + 1} of {self.retries + 1})")
                self._send()
            else:
                self.outcome = FAILED
                self.reason = (f"{self.what}: no answer within {self.timeout_s:g} s "
                               f"after {self.tries} tr{'y' if self.tries == 1 else 'ies'}"
                               + (f" ({reason})" if reason else ""))
        return self.outcome


RELEASE_GRACE_S = 1.0   # how long a sent latch release may take to show in the status


class _Heard:
    """The last status message of one device and when it arrived."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.last = None
        self.at = -math.inf
        self._release: tuple[int, float] | None = None   # (seq, sent at) of a latch release

    def _released(self, seq: int) -> None:
        self._release = (seq, self.clock.monotonic())

    @property
    def estop_latched(self) -> bool:
        """The bridge reports its e-stop latch set, and no release sent in the last
        RELEASE_GRACE_S is still on its way (a status older than the release is not
        taken as the answer to it: START right after RESET must not see a stale latch)."""
        st = self.last
        if st is None or not st.fault.startswith(LATCHED):
            return False
        if self._release is not None:
            seq, sent_at = self._release
            if st.command_seq < seq and self.clock.monotonic() - sent_at < RELEASE_GRACE_S:
                return False
        return True

    def note(self, msg) -> None:
        self.last = msg
        self.at = self.clock.monotonic()

    def age(self) -> float:
        return self.clock.monotonic() - self.at


class Gantry(_Heard):
    def __init__(self, bus: Bus, clock: Clock, seq: SeqCounter, key: str = "") -> None:
        super().__init__(clock)
        self.bus, self.seq, self.key = bus, seq, key
        bus.subscribe(ch.GANTRY_STATUS, gantry_status_t, lambda _c, m: self.note(m))

    def fault(self) -> str:
        st: gantry_status_t | None = self.last
        if st is None:
            return ""
        if st.fault.startswith(LATCHED):
            return f"gantry is e-stopped: {st.fault}" if self.estop_latched else ""
        if st.state == gantry_status_t.FAULT:
            return f"gantry reports a drive fault: {st.fault or 'no details'}"
        if st.state == gantry_status_t.NO_LINK:
            return f"gantry bridge has no link to the drives: {st.fault or 'no details'}"
        return ""

    def _command(self, command: int, x: float = math.nan, y: float = math.nan,
                 z: float = math.nan) -> int:
        msg = gantry_command_t()
        msg.utime = self.clock.utime()
        msg.seq = self.seq()
        msg.command = command
        msg.x_mm, msg.y_mm, msg.z_mm = x, y, z
        msg.speed_mm_s = math.nan
        self.bus.publish(ch.GANTRY_COMMAND, signing.sign(msg, self.key))
        return msg.seq

    def stop(self) -> None:
        self._command(gantry_command_t.STOP)

    def estop(self) -> None:
        """Quick stop, latched in the bridge until `fault_reset`."""
        self._command(gantry_command_t.ESTOP)

    def fault_reset(self) -> None:
        """Clears a drive fault and releases the bridge's e-stop latch."""
        self._released(self._command(gantry_command_t.FAULT_RESET))

    def request(self, what: str, command: int, xyz: tuple[float, float, float],
                timeout_s: float, retries: int) -> Request:
        sent = {"seq": -1}

        def send() -> None:
            sent["seq"] = self._command(command, *xyz)

        def check() -> tuple[str, str]:
            fault = self.fault()
            if fault:
                return FAILED, f"{what}: {fault}"
            st: gantry_status_t | None = self.last
            if (st is not None and st.command_seq == sent["seq"] and st.target_reached
                    and st.state == gantry_status_t.IDLE):
                return DONE, ""
            return PENDING, ""

        return Request(what, send, check, timeout_s, retries, self.clock).start()

    @property
    def homed(self) -> bool:
        return bool(self.last is not None and self.last.homed)


class Gripper(_Heard):
    def __init__(self, bus: Bus, clock: Clock, seq: SeqCounter, key: str = "") -> None:
        super().__init__(clock)
        self.bus, self.seq, self.key = bus, seq, key
        bus.subscribe(ch.GRIPPER_STATUS, gripper_status_t, lambda _c, m: self.note(m))

    @property
    def hardware_error(self) -> int:
        return int(self.last.hardware_error) if self.last is not None else 0

    def fault(self) -> str:
        st: gripper_status_t | None = self.last
        if st is None:
            return ""
        if st.fault.startswith(LATCHED) and not st.hardware_error:
            return f"gripper is e-stopped: {st.fault}" if self.estop_latched else ""
        if st.state == gripper_status_t.FAULT or st.hardware_error:
            words = gripper_error_words(st.hardware_error) if st.hardware_error else ""
            detail = st.fault or words or "no details"
            return f"gripper reports a fault: {detail}"
        if st.state == gripper_status_t.NO_LINK:
            return f"gripper bridge has no link to the servo: {st.fault or 'no details'}"
        return ""

    def _command(self, command: int, current_ma: float = math.nan) -> int:
        msg = gripper_command_t()
        msg.utime = self.clock.utime()
        msg.seq = self.seq()
        msg.command = command
        msg.goal_position_deg = math.nan
        msg.goal_current_ma = current_ma
        self.bus.publish(ch.GRIPPER_COMMAND, signing.sign(msg, self.key))
        return msg.seq

    def reboot(self) -> None:
        self._command(gripper_command_t.REBOOT)

    def estop(self) -> None:
        """Stop where it is, torque kept, latched in the bridge until `release`."""
        self._command(gripper_command_t.ESTOP)

    def release(self) -> None:
        """Release the bridge's e-stop latch (the fingers stay where they are)."""
        self._released(self._command(gripper_command_t.RESET))

    def request(self, what: str, command: int, timeout_s: float, retries: int,
                current_ma: float = math.nan) -> Request:
        want = gripper_status_t.OPEN if command == gripper_command_t.OPEN \
            else gripper_status_t.CLOSED
        sent = {"seq": -1}

        def send() -> None:
            sent["seq"] = self._command(command, current_ma)

        def check() -> tuple[str, str]:
            fault = self.fault()
            if fault:
                return FAILED, f"{what}: {fault}"
            st: gripper_status_t | None = self.last
            if (st is not None and st.command_seq == sent["seq"] and st.state == want
                    and not st.moving):
                return DONE, ""
            return PENDING, ""

        return Request(what, send, check, timeout_s, retries, self.clock).start()


class Camera:
    def __init__(self, bus: Bus, clock: Clock, seq: SeqCounter, key: str = "") -> None:
        self.bus, self.clock, self.seq, self.key = bus, clock, seq, key
        self.frames: dict[int, Frame] = {}
        bus.subscribe(ch.CAMERA_FRAME, rgbd_frame_t, self._on_frame)
        self._wanted: set[int] = set()

    def _on_frame(self, channel: str, msg: rgbd_frame_t) -> None:
        if msg.frame_id not in self._wanted:
            return  # another client's frame, or a late answer to an old try
        try:
            self.frames[msg.frame_id] = decode_frame(msg)
        except FrameError as exc:
            self.bus.reject(channel, f"frame {msg.frame_id} is malformed: {exc}")

    def request(self, what: str, timeout_s: float, retries: int, rgb_compression: int = 0,
                depth_compression: int = 0) -> tuple[Request, list[int]]:
        ids: list[int] = []

        def send() -> None:
            msg = camera_trigger_t()
            msg.utime = self.clock.utime()
            msg.seq = msg.request_id = self.seq()
            msg.rgb_compression = rgb_compression
            msg.depth_compression = depth_compression
            self.frames.clear()
            self._wanted = {msg.request_id}
            ids.append(msg.request_id)
            self.bus.publish(ch.CAMERA_TRIGGER, signing.sign(msg, self.key))

        def check() -> tuple[str, str]:
            if ids and ids[-1] in self.frames:
                return DONE, ""
            return PENDING, ""

        return Request(what, send, check, timeout_s, retries, self.clock).start(), ids

    def take(self, request_id: int) -> Frame:
        frame = self.frames.pop(request_id)
        self._wanted.discard(request_id)
        return frame


class Planner:
    def __init__(self, bus: Bus, clock: Clock, seq: SeqCounter) -> None:
        self.bus, self.clock, self.seq = bus, clock, seq
        self.responses: dict[int, plan_response_t] = {}
        self._wanted: set[int] = set()
        bus.subscribe(ch.PLAN_RESPONSE, plan_response_t, self._on_response)

    def _on_response(self, channel: str, msg: plan_response_t) -> None:
        if msg.request_id in self._wanted:
            self.responses[msg.request_id] = msg

    def request(self, what: str, build: Callable[[int], plan_request_t], timeout_s: float,
                retries: int) -> tuple[Request, list[int]]:
        ids: list[int] = []

        def send() -> None:
            request_id = self.seq()
            msg = build(request_id)
            self.responses.clear()
            self._wanted = {request_id}
            ids.append(request_id)
            self.bus.publish(ch.PLAN_REQUEST, msg)

        def check() -> tuple[str, str]:
            if ids and ids[-1] in self.responses:
                resp = self.responses[ids[-1]]
                if not resp.ok:
                    return FAILED, f"{what}: {PLANNER_REFUSED}: {resp.error or 'no details'}"
                return DONE, ""
            return PENDING, ""

        return Request(what, send, check, timeout_s, retries, self.clock).start(), ids


@dataclass
class ScaleReading:
    mass_g: float
    status: int
    at: float
    raw: str
    error: str


STATUS_WORDS = {scale_reading_t.STABLE: "stable", scale_reading_t.UNSTABLE: "unstable",
                scale_reading_t.OVERLOAD: "overloaded", scale_reading_t.COUNTING: "counting",
                scale_reading_t.ERROR: "in error", scale_reading_t.NO_LINK: "without link"}


class Scales:
    """Both tray scales: the last reading of each and a run of stable readings since a mark."""

    def __init__(self, bus: Bus, clock: Clock) -> None:
        self.clock = clock
        self.last: dict[str, ScaleReading | None] = {"a": None, "b": None}
        self.stable_run: dict[str, int] = {"a": 0, "b": 0}
        self.mark_at = -math.inf
        for tray in ch.TRAYS:
            bus.subscribe(ch.SCALE_READING[tray], scale_reading_t,
                          lambda _c, m, t=tray: self._on_reading(t, m))

    def _on_reading(self, tray: str, msg: scale_reading_t) -> None:
        now = self.clock.monotonic()
        self.last[tray] = ScaleReading(float(msg.mass_g), int(msg.status), now,
                                       str(msg.raw_line), str(msg.error))
        if now <= self.mark_at:
            return
        if msg.status == scale_reading_t.STABLE and math.isfinite(msg.mass_g):
            self.stable_run[tray] += 1
        else:
            self.stable_run[tray] = 0

    def mark(self, delay_s: float = 0.0) -> None:
        """Count only readings that arrive from delay_s after now (food still falling or
        a reading already in flight must not count as the settled mass)."""
        self.mark_at = self.clock.monotonic() + delay_s
        self.stable_run = {"a": 0, "b": 0}

    def fault(self) -> str:
        for tray in ch.TRAYS:
            r = self.last[tray]
            if r is not None and r.status in (scale_reading_t.ERROR, scale_reading_t.NO_LINK):
                return (f"scale {tray} is {STATUS_WORDS[r.status]}: "
                        f"{r.error or r.raw or 'no details'}")
            if r is not None and r.status == scale_reading_t.OVERLOAD:
                return f"scale {tray} is overloaded ({r.raw or 'OL'})"
        return ""

    def settled(self, readings: int) -> bool:
        return all(self.stable_run[t] >= readings for t in ch.TRAYS)

    def masses(self) -> dict[str, float]:
        return {t: (r.mass_g if r is not None else math.nan) for t, r in self.last.items()}

    def describe(self) -> str:
        parts = []
        for tray in ch.TRAYS:
            r = self.last[tray]
            if r is None:
                parts.append(f"scale {tray} silent")
            else:
                age = self.clock.monotonic() - r.at
                parts.append(f"scale {tray} {STATUS_WORDS.get(r.status, '?')} "
                             f"{r.mass_g:.0f} g ({age:.1f} s ago)")
        return ", ".join(parts)


class Devices:
    """Every device the controller talks to, on one bus."""

    def __init__(self, bus: Bus, clock: Clock, key: str | None = None) -> None:
        key = signing.key_from_env() if key is None else key
        self.seq = SeqCounter(clock)
        self.gantry = Gantry(bus, clock, self.seq, key)
        self.gripper = Gripper(bus, clock, self.seq, key)
        self.camera = Camera(bus, clock, self.seq, key)
        self.planner = Planner(bus, clock, self.seq)
        self.scales = Scales(bus, clock)
