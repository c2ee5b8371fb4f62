"""`cellctl bridge gripper`: the Dynamixel XM430-W350 gripper on LCM.

Publishes `gripper_status_t` on GRIPPER_STATUS at `--rate` Hz (20 by default; at once after a
command, and at `--moving-rate` Hz, 100 by default, while the fingers move): state OPEN /
CLOSED / MOVING, FAULT (a latched hardware error, in words) or NO_LINK (port missing, servo
silent), with present position and current. Accepts `gripper_command_t` on GRIPPER_COMMAND:
OPEN and CLOSE (goal position and current limit, NaN = the configured ones; CLOSE uses the
gentle `--close-current`), REBOOT (clears a hardware error), TORQUE_OFF, ESTOP and RESET.
`command_seq` is the seq of the last command carried out; a command that cannot be
carried out is rejected with its reason and does not change it: with a site key one not
signed by the controller, stale or replayed (firmware_bridge/authority.py), one outside
the configured position and current range (firmware_bridge/gripper/limits.py: checked
before anything is written to the servo), any motion while the e-stop is latched, and any
command without a link or during a hardware error. ESTOP (here or on CELL_COMMAND, from
anyone) stops the fingers where they are with torque kept and latches until a RESET that
passes the gate (firmware_bridge/estop.py). Health on HEALTH_GRIPPER once a second.

    cellctl bridge gripper --port /dev/ttyUSB0 --baud 57600 --id 1
    cellctl bridge gripper --run-file runs/sim.json           # against `cellctl sim run`
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time

from cellctl.bus import Bus
from cellctl.bus.channels import GRIPPER_COMMAND, GRIPPER_STATUS
from cellctl.bus.health import Heartbeat, utime_now
from cellctl.msgs import device_health_t, gripper_command_t, gripper_status_t
from cellctl.notify import SystemdNotifier, stop_on_signals
from firmware_bridge import add_port_arguments, port_resolver
from firmware_bridge.authority import CommandGate, add_key_argument, key_from_args
from firmware_bridge.estop import EstopLatch
from firmware_bridge.freshness import FreshCommands, add_window_argument
from firmware_bridge.gripper import protocol as p
from firmware_bridge.gripper.driver import GripperDriver, GripperReading
from firmware_bridge.gripper.limits import COMMAND_WORDS, GripperLimits, LimitsError, validate

log = logging.getLogger("bridge.gripper")

STATE_WORDS = {gripper_status_t.OPEN: "open", gripper_status_t.CLOSED: "closed",
               gripper_status_t.MOVING: "moving", gripper_status_t.FAULT: "fault",
               gripper_status_t.NO_LINK: "no link"}


class GripperBridge:
    """Maps one GripperDriver onto LCM; `step()` does one pass, `run()` loops until stopped."""

    def __init__(self, bus: Bus, driver: GripperDriver, *, rate_hz: float = 20.0,
                 open_deg: float = 90.0, closed_deg: float = 0.0,
                 close_current_ma: float = 150.0, open_current_ma: float = 400.0,
                 auto_reboot: bool = False, fresh: FreshCommands | None = None,
                 moving_rate_hz: float = 100.0, max_current_ma: float = 500.0,
                 key: str = "") -> None:
        self.bus = bus
        self.limits = GripperLimits(open_deg, closed_deg, open_current_ma, close_current_ma,
                                    max_current_ma)
        self.gate = CommandGate("gripper", key, fresh)
        self.fresh = self.gate.fresh
        self.driver = driver
        self.period_s = 1.0 / rate_hz
        self.moving_period_s = 1.0 / max(rate_hz, moving_rate_hz)
        self.open_deg = open_deg
        self.closed_deg = closed_deg
        self.auto_reboot = auto_reboot
        self.seq = 0
        self.command_seq = -1
        self.intent: int | None = None      # OPEN or CLOSE, the last motion commanded
        self.goal_deg = math.nan
        self.reading = GripperReading()
        self._awaiting_read = False         # a command went out since the last good read
        self._next_publish = 0.0
        self._seq_read_back = self.command_seq   # command_seq at the last read and publish
        self._last_auto_reboot = -math.inf
        self.heartbeat = Heartbeat(bus, "gripper", device="Dynamixel XM430-W350")
        self.estop = EstopLatch(bus, "gripper", self._on_estop, "RESET")
        bus.subscribe(GRIPPER_COMMAND, gripper_command_t, self.on_command)

    # --- commands -----------------------------------------------------------------------------

    def on_command(self, channel: str, msg: gripper_command_t) -> None:
        if msg.command == gripper_command_t.ESTOP:   # anyone may stop the gripper
            self.estop.trip(f"ESTOP seq {msg.seq} on {channel}")
            return
        words = COMMAND_WORDS.get(msg.command, f"command {msg.command}")
        order = self.gate.check(msg, lambda m: validate(m, self.limits))
        if isinstance(order, str):
            self.bus.reject(channel, f"gripper {words} (seq {msg.seq}) refused: {order}")
            return
        if order.command == gripper_command_t.RESET:
            self.estop.release(f"RESET seq {msg.seq}")
            self.command_seq = msg.seq
            self._awaiting_read = True
            return
        if self.estop.latched:
            self.bus.reject(channel, f"gripper {words} (seq {msg.seq}) refused: "
                                     f"{self.estop.text()}")
            return
        if not self.driver.ensure_link():
            self.bus.reject(channel, f"gripper {words} (seq {msg.seq}) refused: no link "
                                     f"({self.driver.link_reason})")
            return
        if order.command == gripper_command_t.REBOOT:
            ok = self.driver.reboot()
            after = self.driver.read() if ok else GripperReading()
            if after.ok:
                self.reading = after
            self.intent = None  # the servo holds where it is; its state follows its position
        elif order.command == gripper_command_t.TORQUE_OFF:
            ok = self.driver.torque_off()
        else:
            if self.reading.hardware_error:
                bits = p.hardware_error_words(self.reading.hardware_error)
                self.bus.reject(channel, f"gripper {words} (seq {msg.seq}) refused: hardware "
                                         f"error ({bits}), send REBOOT first")
                return
            ok = self.driver.move(order.goal_deg, order.current_ma)
            if ok:
                self.intent, self.goal_deg = order.command, order.goal_deg
        if not ok:
            self.bus.reject(channel, f"gripper {words} (seq {msg.seq}) failed: "
                                     f"{self.driver.last_servo_error or self.driver.link_reason}")
            return
        self.command_seq = msg.seq
        self._awaiting_read = True
        log.info("gripper %s (seq %d) carried out", words, msg.seq)

    def _on_estop(self, why: str) -> None:
        """Stop the fingers where they are, torque kept: food held over a tray stays held.

        Fingers that stand still (a grip on food included) are left as they are, since
        a goal at the present position would take the force off a grip; fingers that
        move get their present position as the goal."""
        self._awaiting_read = True
        if not self.driver.ensure_link():
            return
        reading = self.driver.read()
        if not reading.ok:
            return
        self.reading = reading
        moving = reading.moving or reading.profile_ongoing
        if (moving and math.isfinite(reading.position_deg)
                and self.driver.write("goal_position", p.deg_to_ticks(reading.position_deg))):
            self.goal_deg = reading.position_deg
            log.warning("gripper stopped at %.1f deg, torque kept", reading.position_deg)

    # --- status --------------------------------------------------------------------------------

    def step(self, now: float | None = None) -> None:
        """Read the servo and publish: at once after a command was carried out, every
        moving period (`moving_rate_hz`) while it moves, every period otherwise."""
        now = time.monotonic() if now is None else now
        commanded = self.command_seq != self._seq_read_back
        if now < self._next_publish and not commanded:
            return
        self._seq_read_back = self.command_seq
        if self.driver.ensure_link(now):
            reading = self.driver.read()
            if reading.ok:
                self.reading = reading
                self._awaiting_read = False
                self._maybe_auto_reboot(now)
        self.publish()
        period = (self.moving_period_s if self._awaiting_read or self.reading.moving
                  or self.reading.profile_ongoing else self.period_s)
        nominal = self._next_publish + period
        self._next_publish = nominal if now - period < nominal <= now + period else now + period
        self._health()
        self.heartbeat.tick()

    def state_and_fault(self) -> tuple[int, str]:
        d, r = self.driver, self.reading
        if not d.connected:
            return gripper_status_t.NO_LINK, f"no link to the gripper servo: {d.link_reason}"
        if self.estop.latched:
            return gripper_status_t.FAULT, self.estop.text()
        if r.hardware_error:
            return gripper_status_t.FAULT, (f"servo hardware error: "
                                            f"{p.hardware_error_words(r.hardware_error)}; "
                                            "send REBOOT to clear it")
        if r.alert:
            return gripper_status_t.FAULT, "servo reports a hardware alert"
        # A read right after a goal write can come before the fingers pick up speed (Moving
        # 0); the profile-ongoing bit is set from the write on, so it bridges that gap.
        if self._awaiting_read or r.moving or r.profile_ongoing:
            return gripper_status_t.MOVING, ""
        if self.intent == gripper_command_t.CLOSE:
            return gripper_status_t.CLOSED, ""
        if self.intent == gripper_command_t.OPEN:
            return gripper_status_t.OPEN, ""
        near_open = abs(r.position_deg - self.open_deg) < abs(r.position_deg - self.closed_deg)
        return (gripper_status_t.OPEN if near_open else gripper_status_t.CLOSED), ""

    def publish(self) -> gripper_status_t:
        state, fault = self.state_and_fault()
        r = self.reading if self.driver.connected else GripperReading()
        msg = gripper_status_t()
        msg.utime = utime_now()
        msg.seq = self.seq
        msg.command_seq = self.command_seq
        msg.state = state
        msg.torque_enabled = r.torque_enabled
        msg.moving = r.moving
        msg.present_position_deg = r.position_deg
        msg.present_current_ma = r.current_ma
        msg.goal_position_deg = self.goal_deg
        msg.hardware_error = r.hardware_error & 0x7F
        msg.fault = fault
        self.seq += 1
        self.bus.publish(GRIPPER_STATUS, msg)
        return msg

    def _maybe_auto_reboot(self, now: float) -> None:
        if self.auto_reboot and self.reading.hardware_error and now - self._last_auto_reboot > 5:
            self._last_auto_reboot = now
            log.warning("gripper hardware error (%s): rebooting the servo by policy",
                        p.hardware_error_words(self.reading.hardware_error))
            self.driver.reboot()

    def _health(self) -> None:
        c = self.driver.counters
        hb = self.heartbeat
        hb.rx_ok, hb.rx_errors, hb.reconnects = c.ok, c.errors, c.reconnects
        state, fault = self.state_and_fault()
        comm = (f"{c.timeouts} timeouts, {c.corrupt} corrupt packets, {c.other} other errors"
                if c.errors else "no communication errors")
        if state == gripper_status_t.NO_LINK:
            hb.set(device_health_t.NO_LINK, f"{fault} ({comm})")
        elif state == gripper_status_t.FAULT:
            hb.set(device_health_t.FAULT, f"{fault} ({comm})")
        else:
            hb.set(device_health_t.OK, f"{STATE_WORDS[state]} at "
                                       f"{self.reading.position_deg:.1f} deg ({comm})")

    def run(self, stop: threading.Event, notifier: SystemdNotifier | None = None) -> None:
        """Serve until `stop` is set, pinging a systemd watchdog; a failing pass is logged."""
        while not stop.is_set():
            try:
                wait = max(0.0, min(0.05, self._next_publish - time.monotonic()))
                self.bus.drain(wait)
                self.step()
                if notifier is not None:
                    notifier.watchdog()
            except Exception:  # a bridge never dies of one bad pass
                log.exception("gripper bridge step failed; carrying on")
                time.sleep(0.05)


def configure(parser: argparse.ArgumentParser) -> None:
    add_port_arguments(parser, default_key="gripper")
    parser.add_argument("--baud", type=int, default=57600)
    parser.add_argument("--id", dest="dxl_id", type=int, default=1, help="Dynamixel ID")
    parser.add_argument("--rate", type=float, default=20.0, help="status rate, Hz")
    parser.add_argument("--moving-rate", type=float, default=100.0,
                        help="status rate while the fingers move, Hz (a read takes about "
                             "13 ms of wire time at 57600 baud: there reads go back to back, "
                             "about 75 Hz)")
    parser.add_argument("--open-deg", type=float, default=90.0)
    parser.add_argument("--closed-deg", type=float, default=0.0)
    parser.add_argument("--close-current", type=float, default=150.0,
                        help="current limit of a gentle close, mA")
    parser.add_argument("--open-current", type=float, default=400.0, help="mA")
    parser.add_argument("--max-current", type=float, default=500.0,
                        help="the highest goal current a command may ask for, mA "
                             "(a command above it is refused)")
    parser.add_argument("--timeout-ms", type=float, default=100.0,
                        help="how long to wait for a status packet")
    parser.add_argument("--auto-reboot", action="store_true",
                        help="reboot the servo by itself on a hardware error")
    add_window_argument(parser)
    add_key_argument(parser)
    parser.add_argument("--lcm-url", default=None, help="LCM URL (default: LCM_DEFAULT_URL)")


def run(args: argparse.Namespace) -> int:
    driver = GripperDriver(port_resolver(args), baud=args.baud, dxl_id=args.dxl_id,
                           timeout_ms=args.timeout_ms, goal_current_ma=args.close_current)
    bus = Bus(args.lcm_url)
    try:
        bridge = GripperBridge(bus, driver, rate_hz=args.rate, open_deg=args.open_deg,
                               closed_deg=args.closed_deg, close_current_ma=args.close_current,
                               open_current_ma=args.open_current, auto_reboot=args.auto_reboot,
                               fresh=FreshCommands(args.command_window_s),
                               moving_rate_hz=args.moving_rate,
                               max_current_ma=args.max_current, key=key_from_args(args))
    except LimitsError as exc:
        raise SystemExit(f"gripper bridge: {exc}") from exc
    stop = stop_on_signals("gripper bridge")
    notifier = SystemdNotifier()
    notifier.ready("gripper bridge running")
    log.info("gripper bridge publishing on %s at %.0f Hz", GRIPPER_STATUS, args.rate)
    bridge.run(stop, notifier)
    notifier.stopping()
    driver.close(reason="bridge stopped")
    log.info("gripper bridge stopped")
    return 0


def main(argv: list[str] | None = None) -> int:
    from cellctl.logs import setup_logging

    parser = argparse.ArgumentParser(prog="cellctl bridge gripper", description=__doc__)
    configure(parser)
    args = parser.parse_args(argv)
    setup_logging("gripper")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
