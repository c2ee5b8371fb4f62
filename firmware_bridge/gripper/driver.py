"""The gripper servo's port: dynamixel-sdk (PortHandler + Protocol 2.0 PacketHandler).

`GripperDriver` never raises out of its public methods. Every SDK exchange goes through
`_txrx`, which counts the outcome (ok / timeout / corrupt (CRC) / other), turns exceptions
of a vanished port into a lost link, and after `max_failures` failed exchanges in a row
closes the port and reconnects with a growing back-off. On (re)connect it pings the servo,
checks the model, and sets it up: torque off, Operating Mode 5 (current-based position),
goal current, goal position = present position, torque on (unless a hardware error is
latched: then it stays off until a REBOOT). A servo that reports torque off while the
driver keeps it on, with no hardware error, was power-cycled (or switched off by someone
else): it is set up again at once, holding where the fingers are (`Counters.restarts`).

Reads come back from the SDK unsigned; `protocol.from_le(..., signed=True)` gives the
control table's two's-complement values (present current and position go negative).
"""

from __future__ import annotations

import contextlib
import logging
import math
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    PacketHandler,
    PortHandler,
)

from firmware_bridge.gripper import protocol as p

log = logging.getLogger("bridge.gripper")

MAX_CORRUPT_RUN = 10


def _failed_result(what: str) -> tuple:
    """What the SDK call would have returned had it failed to get a status packet."""
    if what.startswith("read"):
        return ([], -1, 0)
    if what.startswith("ping"):
        return (0, -1, 0)
    return (-1, 0)


class QuietPortHandler(PortHandler):
    """The SDK's PortHandler with a configurable reply timeout and without a busy spin.

    The SDK polls a non-blocking port in a tight loop until its timeout (about 34 ms at
    57600 baud); on a shared factory PC that burns a core per bridge. This waits on the
    descriptor for up to 1 ms when nothing is there, and lets the timeout be raised for
    slow USB adapters (the SDK's LATENCY_TIMER is a module constant).
    """

    def __init__(self, port_name: str, timeout_ms: float) -> None:
        super().__init__(port_name)
        self.min_timeout_ms = timeout_ms

    def readPort(self, length: int) -> bytes:  # noqa: N802 - the SDK's method name
        if self.ser is not None and not self.ser.in_waiting:
            select.select([self.ser.fileno()], [], [], 0.001)
        return super().readPort(length)

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802
        super().setPacketTimeout(packet_length)
        self.packet_timeout = max(self.packet_timeout, self.min_timeout_ms)


@dataclass
class GripperReading:
    """One poll of the servo."""

    ok: bool = False
    torque_enabled: bool = False
    moving: bool = False
    profile_ongoing: bool = False       # Moving Status bit 1: the goal's profile still runs
    position_deg: float = math.nan
    current_ma: float = math.nan
    goal_position_deg: float = math.nan
    goal_current_ma: float = math.nan
    hardware_error: int = 0
    alert: bool = False


@dataclass
class Counters:
    ok: int = 0
    timeouts: int = 0
    corrupt: int = 0        # CRC or layout errors on received status packets
    other: int = 0
    servo_errors: int = 0   # status packets with an error code (access, range, ...)
    reconnects: int = 0
    reboots: int = 0
    restarts: int = 0       # the servo lost its set-up (power cycle) and was set up again
    by_result: dict[str, int] = field(default_factory=dict)

    @property
    def errors(self) -> int:
        return self.timeouts + self.corrupt + self.other


class GripperDriver:
    def __init__(self, port: str | Callable[[], str | None], *, baud: int = 57600,
                 dxl_id: int = 1, timeout_ms: float = 100.0, max_failures: int = 3,
                 backoff_s: float = 0.2, max_backoff_s: float = 5.0,
                 goal_current_ma: float = 300.0) -> None:
        self._resolve = port if callable(port) else (lambda: port)
        self.baud = baud
        self.dxl_id = dxl_id
        self.timeout_ms = timeout_ms
        self.max_failures = max_failures
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.default_goal_current_ma = goal_current_ma
        self.packet = PacketHandler(2.0)
        self.port: QuietPortHandler | None = None
        self.port_name = ""
        self.counters = Counters()
        self.link_reason = "port not opened yet"
        self.last_servo_error = ""
        self._failures = 0
        self._corrupt_run = 0
        self._backoff = backoff_s
        self._next_attempt = 0.0
        self._connects = 0
        self._torque_wanted = False   # torque on as far as the driver knows

    # --- link -----------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self.port is not None

    def ensure_link(self, now: float | None = None) -> bool:
        """Connected and set up, or trying again once the back-off has passed."""
        now = time.monotonic() if now is None else now
        if self.port is not None:
            return True
        if now < self._next_attempt:
            return False
        self._connect(now)
        return self.port is not None

    def _connect(self, now: float) -> None:
        name = self._resolve()
        if not name:
            self._fail(now, "no port configured yet (the run file has no entry)")
            return
        port = QuietPortHandler(name, self.timeout_ms)
        try:
            opened = port.openPort() and port.setBaudRate(self.baud)
        except Exception as exc:  # pyserial raises SerialException/OSError on a missing port
            self._fail(now, f"cannot open {name}: {exc}")
            return
        if not opened:
            self._fail(now, f"cannot open {name} at {self.baud} baud")
            return
        self.port, self.port_name = port, name
        model, result, _ = self._txrx("ping", self.packet.ping, retries=2)
        if result != COMM_SUCCESS:
            self.close(now, f"servo id {self.dxl_id} does not answer a ping on {name}")
            return
        if model != p.MODEL_XM430_W350:
            log.warning("servo id %d on %s is model %d, expected XM430-W350 (%d)",
                        self.dxl_id, name, model, p.MODEL_XM430_W350)
        self._connects += 1
        if self._connects > 1:
            self.counters.reconnects += 1
        self._backoff = self.backoff_s
        self.link_reason = ""
        log.info("gripper servo id %d found on %s (model %d, %d baud)", self.dxl_id, name,
                 model, self.baud)
        self.setup()

    def _fail(self, now: float, reason: str) -> None:
        if reason != self.link_reason:
            log.warning("gripper link: %s; retrying in %.1f s", reason, self._backoff)
        self.link_reason = reason
        self._next_attempt = now + self._backoff
        self._backoff = min(self._backoff * 2, self.max_backoff_s)

    def close(self, now: float | None = None, reason: str = "port closed") -> None:
        if self.port is not None:
            with contextlib.suppress(Exception):  # closing a port that already vanished
                self.port.closePort()
            self.port = None
        self._failures = self._corrupt_run = 0
        self._fail(time.monotonic() if now is None else now, reason)

    # --- exchanges --------------------------------------------------------------------------

    def _txrx(self, what: str, fn: Callable[..., tuple], *args: object,
              retries: int = 1) -> tuple:
        """One SDK call `fn(port, id, *args)`, counted; returns its tuple, result in the middle.

        The SDK returns (value, result, error) for reads and ping, (result, error) for
        writes and reboot; exceptions (a vanished port, a short packet) count as failures.
        """
        for attempt in range(retries + 1):
            if self.port is None:
                return _failed_result(what)
            try:
                out = fn(self.port, self.dxl_id, *args)
            except Exception as exc:  # the port went away under the SDK, or a malformed reply
                self.port.is_using = False
                self.counters.other += 1
                self._failed(f"{what}: {type(exc).__name__}: {exc}", port_error=True)
                return _failed_result(what)
            result, error = (out[1], out[2]) if len(out) == 3 else (out[0], out[1])
            if result == COMM_SUCCESS:
                self.counters.ok += 1
                self._failures = self._corrupt_run = 0
                if error & 0x7F:
                    self.counters.servo_errors += 1
                    self.last_servo_error = f"{what}: {p.status_error_words(error)}"
                    log.warning("gripper servo refused %s: %s", what, p.status_error_words(error))
                return out
            words = self.packet.getTxRxResult(result)
            self.counters.by_result[words] = self.counters.by_result.get(words, 0) + 1
            if result == COMM_RX_TIMEOUT:
                self.counters.timeouts += 1
            elif result == COMM_RX_CORRUPT:
                self.counters.corrupt += 1
            else:
                self.counters.other += 1
            if self.counters.errors <= 20 or self.counters.errors % 100 == 0:
                log.warning("gripper %s failed (attempt %d): %s", what, attempt + 1, words)
            if not self._failed(f"{what}: {words}", corrupt=result == COMM_RX_CORRUPT):
                return out
        return out

    def _failed(self, reason: str, port_error: bool = False, corrupt: bool = False) -> bool:
        """Count a failed exchange; False when the link was closed because of it.

        A corrupt status packet proves the servo is there (noise on the line), so only a
        long run of them (MAX_CORRUPT_RUN) drops the link; timeouts drop it after
        `max_failures` in a row, an exception of the port at once.
        """
        if corrupt:
            self._corrupt_run += 1
        else:
            self._failures += 1
        if (port_error or self._failures >= self.max_failures
                or self._corrupt_run >= MAX_CORRUPT_RUN):
            self.close(reason=f"lost the servo on {self.port_name}: {reason}")
            return False
        return True

    def write(self, name: str, value: int, retries: int = 2) -> bool:
        f = p.TABLE[name]
        fn = {1: self.packet.write1ByteTxRx, 2: self.packet.write2ByteTxRx,
              4: self.packet.write4ByteTxRx}[f.size]
        result, error = self._txrx(f"write {name}", fn, f.address, p.to_unsigned(value, f.size),
                                   retries=retries)
        return result == COMM_SUCCESS and not error & 0x7F

    def read_block(self, start: int, length: int) -> tuple[list[int] | None, int]:
        data, result, error = self._txrx(f"read {start}+{length}", self.packet.readTxRx,
                                         start, length)
        if result != COMM_SUCCESS or len(data) != length:
            return None, error
        return list(data), error

    # --- the servo ----------------------------------------------------------------------------

    def setup(self) -> bool:
        """Torque off, current-based position mode, hold where it is, torque on."""
        ok = self.write("torque_enable", 0)
        ok = self.write("operating_mode", p.CURRENT_BASED_POSITION_MODE) and ok
        ok = self.write("goal_current", p.ma_to_units(self.default_goal_current_ma)) and ok
        block, _ = self.read_block(p.STATUS_BLOCK_START, p.STATUS_BLOCK_LEN)
        if block is not None:
            ok = self.write("goal_position", p.from_le(block, 132 - p.STATUS_BLOCK_START, 4,
                                                      signed=True)) and ok
        health, _ = self.read_block(p.HEALTH_BLOCK_START, p.HEALTH_BLOCK_LEN)
        hw_error = health[70 - p.HEALTH_BLOCK_START] if health is not None else 0
        if hw_error:
            log.warning("gripper servo has a latched hardware error (%s): torque stays off "
                        "until a reboot", p.hardware_error_words(hw_error))
            self._torque_wanted = False
            return False
        ok = self.write("torque_enable", 1) and ok
        self._torque_wanted = ok
        return ok

    def read(self) -> GripperReading:
        """Poll the servo: two block reads (motion block 122..135, health block 64..70)."""
        if self.port is None:
            return GripperReading()
        block, error = self.read_block(p.STATUS_BLOCK_START, p.STATUS_BLOCK_LEN)
        if block is None:
            return GripperReading()
        health, error2 = self.read_block(p.HEALTH_BLOCK_START, p.HEALTH_BLOCK_LEN)
        if health is None:
            return GripperReading()
        base = p.STATUS_BLOCK_START
        hw_error = health[70 - p.HEALTH_BLOCK_START]
        if self._torque_wanted and not health[0] and not hw_error:
            self.counters.restarts += 1
            log.warning("gripper servo reports torque off without being told (power cycle?): "
                        "setting it up again")
            self.setup()
            return GripperReading()   # read afresh next period
        return GripperReading(
            ok=True,
            torque_enabled=bool(health[0]),
            moving=bool(block[0]),
            profile_ongoing=bool(block[123 - base] & p.MOVING_STATUS_PROFILE_ONGOING),
            position_deg=p.ticks_to_deg(p.from_le(block, 132 - base, 4, signed=True)),
            current_ma=p.units_to_ma(p.from_le(block, 126 - base, 2, signed=True)),
            hardware_error=hw_error,
            alert=bool((error | error2) & p.ERR_ALERT),
        )

    def move(self, goal_deg: float, current_ma: float) -> bool:
        """Go to goal_deg with current_ma as the force limit (enables torque if it was off).

        The bridge has checked the command against the configured limits
        (`limits.validate`); this checks again against what the servo itself can take, so
        that no other caller puts a NaN or an out-of-range value on the wire."""
        from firmware_bridge.gripper.limits import SERVO_MAX_CURRENT_MA, SERVO_MAX_DEG

        if not (math.isfinite(goal_deg) and abs(goal_deg) <= SERVO_MAX_DEG
                and math.isfinite(current_ma) and 0 <= current_ma <= SERVO_MAX_CURRENT_MA):
            log.error("gripper move refused before the wire: goal %r deg, current %r mA is "
                      "outside what the servo takes (|goal| <= %.0f deg, 0..%.0f mA)",
                      goal_deg, current_ma, SERVO_MAX_DEG, SERVO_MAX_CURRENT_MA)
            return False
        limit = self.write("goal_current", p.ma_to_units(current_ma))
        block, _ = self.read_block(p.HEALTH_BLOCK_START, 1)
        if block is not None and not block[0] and not self.write("torque_enable", 1):
            return False
        self._torque_wanted = True
        return self.write("goal_position", p.deg_to_ticks(goal_deg)) and limit

    def torque_off(self) -> bool:
        self._torque_wanted = False
        return self.write("torque_enable", 0)

    def reboot(self, settle_s: float = 0.3) -> bool:
        """Protocol 2.0 REBOOT (clears a latched hardware error), then set the servo up again."""
        if self.port is None:
            return False
        result, _ = self._txrx("reboot", self.packet.reboot, retries=1)
        if result != COMM_SUCCESS:
            return False
        self.counters.reboots += 1
        deadline = time.monotonic() + settle_s
        while time.monotonic() < deadline:  # the servo is deaf while it restarts
            time.sleep(0.02)
            if self.port is None:
                return False
            try:
                _, result, _ = self.packet.ping(self.port, self.dxl_id)
            except Exception:  # the port went away during the reboot: the next poll reconnects
                self.port.is_using = False
                continue
            if result == COMM_SUCCESS:
                break
        log.info("gripper servo rebooted; setting it up again")
        return self.setup()
