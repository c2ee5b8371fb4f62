"""`cellctl bridge gantry`: the X/Y/Z gantry on LCM.

Accepts `gantry_command_t` on GANTRY_COMMAND, publishes `gantry_status_t` on
GANTRY_STATUS at 20 Hz and `device_health_t` once a second. Safety lives here, not in
the controller: with a site key only a command signed by the controller, fresh and not
a replay, is acted on (firmware_bridge/authority.py); every command is checked against
the travel and speed limits before anything goes to the drives (firmware_bridge/gantry/
limits.py); a refusal is counted as a rejected message with its reason and nothing
moves; travel between points goes up to the safe height first. STOP and ESTOP are
obeyed from anyone; an e-stop (ESTOP here or on CELL_COMMAND) quick-stops the drives and
latches (firmware_bridge/estop.py) until a FAULT_RESET that passes the gate. A drive
fault, a lost heartbeat or a lost adapter stops the move in flight and latches a fault
that only FAULT_RESET clears; the bridge reconnects to a vanished adapter by itself and
never exits on bad input.
"""

from __future__ import annotations

import argparse
import collections
import logging
import select
import time
from collections.abc import Callable

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.health import Heartbeat, utime_now
from cellctl.msgs import device_health_t, gantry_command_t, gantry_status_t
from cellctl.notify import SystemdNotifier, stop_on_signals
from firmware_bridge.authority import CommandGate, add_key_argument, key_from_args
from firmware_bridge.estop import EstopLatch
from firmware_bridge.freshness import FreshCommands, add_window_argument
from firmware_bridge.gantry import cia402 as c
from firmware_bridge.gantry.config import GantryConfig, load_gantry_config
from firmware_bridge.gantry.driver import DriverError, GantryDriver
from firmware_bridge.gantry.limits import COMMAND_WORDS, validate
from firmware_bridge.gantry.motion import (
    Homing,
    MoveRefused,
    Step,
    at_waypoint,
    axis_moves,
    next_step,
    plan_command,
)

log = logging.getLogger("gantry")

STATUS_PERIOD_S = 0.05


class GantryBridge:
    """The bridge's logic, stepped by the main loop (tests call `step()` directly)."""

    def __init__(self, bus: Bus, driver: GantryDriver, cfg: GantryConfig,
                 process: str = "gantry",
                 channel_source: Callable[[], str | None] | None = None,
                 fresh: FreshCommands | None = None, key: str = "") -> None:
        self.bus = bus
        self.gate = CommandGate("gantry", key, fresh)
        self.fresh = self.gate.fresh
        if channel_source is not None:
            driver.channel_source = channel_source   # read again before every connection
        self.driver = driver
        self.cfg = cfg
        self.health = Heartbeat(bus, process, device=driver.channel)
        self.commands: collections.deque[gantry_command_t] = collections.deque(maxlen=32)
        self.command_seq = -1
        self.status_seq = 0
        self.homed = False
        self.path: list[Step] = []
        self.waypoint: Step | None = None
        self._homing_left: set[int] = set()
        self.speed_mm_s = cfg.speed_mm_s
        self.active_command = -1
        self.latched_fault = ""
        self.link_problem = "not connected yet"
        self.refused = 0
        self.last_refusal = ""
        self._last_status = 0.0
        self._publish_now = False
        self.estop = EstopLatch(bus, "gantry", self._on_estop, "FAULT_RESET")
        bus.subscribe(ch.GANTRY_COMMAND, gantry_command_t, self._on_command)

    # --- commands -------------------------------------------------------------------
    def _on_command(self, channel: str, msg: gantry_command_t) -> None:
        self.commands.append(msg)

    def refuse(self, msg: gantry_command_t, reason: str) -> None:
        self.refused += 1
        name = COMMAND_WORDS.get(msg.command, f"command {msg.command}")
        self.last_refusal = f"refused {name} seq {msg.seq}: {reason}"
        self.bus.reject(ch.GANTRY_COMMAND, self.last_refusal)

    def handle_command(self, msg: gantry_command_t) -> None:
        # Anyone may stop the gantry, with any timestamp: stopping is always safe,
        # refusing a stop never is.
        if msg.command == gantry_command_t.ESTOP:
            self.estop.trip(f"ESTOP seq {msg.seq} on {ch.GANTRY_COMMAND}")
            return
        if msg.command == gantry_command_t.STOP:
            if not self.driver.is_open or self.link_problem:
                self.refuse(msg, f"no link to the drives ({self.link_problem or 'not connected'})")
                return
            self.command_seq = msg.seq
            self.quick_stop(f"quick stop seq {msg.seq}")
            return
        order = self.gate.check(msg, lambda m: validate(m, self.cfg))
        if isinstance(order, str):
            self.refuse(msg, order)
            return
        if order.command == gantry_command_t.FAULT_RESET:
            self.fault_reset(msg)
            return
        if self.estop.latched:
            self.refuse(msg, self.estop.text())
            return
        if not self.driver.is_open or self.link_problem:
            self.refuse(msg, f"no link to the drives ({self.link_problem or 'not connected'})")
            return
        fault = self.fault_text()
        if fault:
            self.refuse(msg, f"gantry in fault ({fault}); send FAULT_RESET first")
            return
        assert order.target is not None   # MOVE and HOME carry one (limits.validate)
        try:
            path = plan_command(msg.command == gantry_command_t.HOME,
                                self.driver.position_mm(), order.target, self.cfg)
        except MoveRefused as exc:
            self.refuse(msg, str(exc))
            return
        self.speed_mm_s = order.speed_mm_s
        self.command_seq = msg.seq
        self.active_command = msg.command
        self.path = path
        self.waypoint = None
        log.info("%s seq %d to x=%.1f y=%.1f z=%.1f mm via %d waypoint(s)",
                 order.words, msg.seq, *order.target, len(path))
        self._advance()

    def _on_estop(self, why: str) -> None:
        self.active_command = -1
        if self.driver.is_open and not self.link_problem:
            self.quick_stop(why)
        else:
            self._publish_now = True
            self.path, self.waypoint = [], None

    def quick_stop(self, what: str) -> None:
        """Quick stop on every axis, then operation enabled standing still (holding)."""
        self._publish_now = True
        self.path, self.waypoint = [], None
        try:
            for axis in range(3):
                self.driver.quick_stop(axis)
            self.driver.enable_all()   # quick stop active -> operation enabled, standing still
            self.driver.read_positions()   # report where it stopped, not the last PDO
            log.info("%s: stopped where it was", what)
        except DriverError as exc:
            self.latched_fault = f"quick stop failed: {exc}"
            log.error("%s", self.latched_fault)

    def fault_reset(self, msg: gantry_command_t) -> None:
        self._publish_now = True
        self.command_seq = msg.seq
        self.path, self.waypoint = [], None
        self.estop.release(f"FAULT_RESET seq {msg.seq}")
        if self.driver.is_open and self.link_problem:
            # the drives do not answer on this link: reopen it rather than ask them in vain
            log.info("fault reset seq %d: reopening the CAN link (%s)", msg.seq,
                     self.link_problem)
            self.driver.reopen_soon()
        if not self.driver.is_open:
            self.driver.reopen_soon()
            self.latched_fault = ""
            return
        try:
            self.driver.enable_all()
            for fb in self.driver.feedback:
                fb.emcy_text = ""
            self.latched_fault = ""
            log.info("fault reset seq %d: drives operation enabled", msg.seq)
        except DriverError as exc:
            self.latched_fault = f"fault reset failed: {exc}"
            log.error("%s", self.latched_fault)

    # --- motion -----------------------------------------------------------------------
    def _advance(self) -> None:
        """Start the next step of the command in hand (motion.next_step), or finish it."""
        self._publish_now = True   # a command accepted or finished: tell the controller now
        step = next_step(self.path, self.driver.position_mm(), self.cfg)
        self.waypoint = step
        if step is None:
            if self.active_command == gantry_command_t.HOME:
                self.homed = True
            self.active_command = -1
            return
        try:
            if isinstance(step, Homing):
                self._homing_left = set(step.axes)
                for axis in step.axes:
                    self.driver.start_homing(axis)
                log.info("homing %s (method %s)", "+".join("xyz"[a] for a in step.axes),
                         "/".join(str(self.cfg.homing_method[a]) for a in step.axes))
                return
            for axis, counts, velocity in axis_moves(self.driver.position_mm(), step,
                                                     self.speed_mm_s, self.cfg):
                self.driver.set_target(axis, counts, velocity)
        except DriverError as exc:
            self.abort(f"move failed: {exc}")

    def at_waypoint(self) -> bool:
        step = self.waypoint
        if step is None:
            return True
        if isinstance(step, Homing):
            return self._homing_done()
        fb = self.driver.feedback
        return at_waypoint([f.statusword for f in fb], [f.position for f in fb], step, self.cfg)

    def _homing_done(self) -> bool:
        """True once every axis of the homing step reports homing attained (then each is
        back in profile position mode); a homing error aborts the command."""
        try:
            for axis in sorted(self._homing_left):
                result = self.driver.homing_result(axis)
                if result is None:
                    continue
                if result:
                    self.abort(f"homing failed: {result}")
                    return False
                self.driver.finish_homing(axis)
                self._homing_left.discard(axis)
                log.info("%s homed", "xyz"[axis])
        except DriverError as exc:
            self.abort(f"homing failed: {exc}")
            return False
        return not self._homing_left

    def abort(self, reason: str) -> None:
        if self.path or self.waypoint is not None:
            self._publish_now = True
            log.error("move seq %d aborted: %s", self.command_seq, reason)
        self.path, self.waypoint = [], None
        self.active_command = -1
        if not self.latched_fault:
            self.latched_fault = reason

    # --- link -------------------------------------------------------------------------
    def check_link(self, now: float) -> None:
        """The driver keeps the link up (driver.supervise); the bridge stops and latches."""
        report = self.driver.supervise(now)
        self.link_problem = report.problem
        self.health.device = self.driver.channel
        if report.reconnected:
            self.health.reconnects += 1
        if report.lost:
            self.abort(report.lost)
        if report.restarted:
            self.homed = False
            self.abort(report.restarted)

    def fault_text(self) -> str:
        if self.estop.latched:
            return self.estop.text()
        if self.latched_fault:
            return self.latched_fault
        for axis, fb in enumerate(self.driver.feedback):
            state = c.state_from_statusword(fb.statusword)
            if state in (c.State.FAULT, c.State.FAULT_REACTION_ACTIVE):
                return fb.emcy_text or (f"drive {self.cfg.node_ids[axis]}: "
                                        f"{c.describe_statusword(fb.statusword)}")
        return ""

    def state(self) -> int:
        if not self.driver.is_open or self.link_problem:
            return gantry_status_t.NO_LINK
        if self.fault_text():
            return gantry_status_t.FAULT
        if any(c.state_from_statusword(fb.statusword) is not c.State.OPERATION_ENABLED
               for fb in self.driver.feedback):
            return gantry_status_t.DISABLED
        if self.waypoint is not None or self.path:
            return gantry_status_t.MOVING
        return gantry_status_t.IDLE

    # --- the loop body ----------------------------------------------------------------
    def step(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        self.check_link(now)
        while self.commands:
            self.handle_command(self.commands.popleft())
        if self.driver.is_open and not self.link_problem:
            fault = self.fault_text()
            if fault and (self.path or self.waypoint is not None):
                self.abort(fault)
            elif self.waypoint is not None and self.at_waypoint():
                self._advance()
        if self._publish_now or now - self._last_status >= STATUS_PERIOD_S:
            self._last_status = now
            self._publish_now = False
            self.publish_status()
        self.update_health()
        self.health.tick()

    def status(self) -> gantry_status_t:
        msg = gantry_status_t()
        msg.utime = utime_now()
        self.status_seq += 1
        msg.seq = self.status_seq
        msg.command_seq = self.command_seq
        msg.state = self.state()
        msg.x_mm, msg.y_mm, msg.z_mm = self.driver.position_mm()
        fb = self.driver.feedback
        msg.target_reached = bool(self.waypoint is None and not self.path and
                                  all(f.statusword & c.SW_TARGET_REACHED for f in fb))
        msg.homed = self.homed
        msg.statusword = [f.statusword - 0x10000 if f.statusword >= 0x8000 else f.statusword
                          for f in fb]
        msg.following_error = [max(-(2**31), min(2**31 - 1, f.following_error)) for f in fb]
        if msg.state == gantry_status_t.NO_LINK:
            msg.fault = self.link_problem or "not connected"
        else:
            msg.fault = self.fault_text()
        return msg

    def publish_status(self) -> None:
        self.bus.publish(ch.GANTRY_STATUS, self.status())

    def update_health(self) -> None:
        k = self.driver.counters
        self.health.rx_ok = k.frames
        self.health.rx_errors = (k.unexpected_frames + k.error_frames + k.sdo_errors
                                 + self.driver.garbage_lines())
        state = self.state()
        problems = []
        if k.emcy:
            problems.append(f"{k.emcy} EMCY")
        if k.unexpected_frames:
            problems.append(f"{k.unexpected_frames} unexpected frames")
        if k.garbage_lines:
            problems.append(f"{k.garbage_lines} garbled slcan lines")
        if self.refused:
            problems.append(f"{self.refused} refused commands (last: {self.last_refusal})")
        if state == gantry_status_t.NO_LINK:
            self.health.set(device_health_t.NO_LINK, self.link_problem or "not connected")
        elif state == gantry_status_t.FAULT:
            self.health.set(device_health_t.FAULT, self.fault_text())
        elif problems:
            self.health.set(device_health_t.DEGRADED, "running; " + ", ".join(problems))
        else:
            self.health.set(device_health_t.OK, "drives operation enabled")

    def shutdown(self) -> None:
        if self.driver.is_open and not self.link_problem:
            for axis in range(3):
                try:
                    self.driver.write_controlword(axis, c.DISABLE_OPERATION)
                except DriverError as exc:
                    log.warning("could not disable drive %d: %s", self.cfg.node_ids[axis], exc)
        self.driver.close()


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--channel", default="",
                        help="CAN channel: slcan:/dev/ttyACM0, socketcan:can0, ... "
                             "(default: the gantry of --run-file)")
    parser.add_argument("--run-file", default="",
                        help="a simulated cell's run file to take the channel from "
                             "(re-read before every connection attempt)")
    parser.add_argument("--bitrate", type=int, default=1_000_000)
    parser.add_argument("--nodes", default="", help="node ids of X,Y,Z (default: cell file)")
    parser.add_argument("--cell-file", default="", help="cell file (default: the built-in cell)")
    add_window_argument(parser)
    add_key_argument(parser)
    parser.add_argument("--lcm-url", default=None, help="LCM URL (default: LCM_DEFAULT_URL)")


def build(args: argparse.Namespace) -> tuple[Bus, GantryBridge]:
    from dataclasses import replace

    from cellctl.deploy.runfile import find_port

    cfg = load_gantry_config(args.cell_file or None)
    if args.nodes:
        nodes = tuple(int(n) for n in args.nodes.split(","))
        if len(nodes) != 3:
            raise SystemExit("--nodes takes three node ids: X,Y,Z")
        cfg = replace(cfg, node_ids=nodes)
    channel = args.channel
    source = None
    if args.run_file and not channel:
        def source() -> str | None:
            return find_port(args.run_file, "gantry")
        channel = source() or "slcan:(from the run file)"
    if not channel:
        raise SystemExit("no CAN channel: give --channel or --run-file")
    bus = Bus(args.lcm_url)
    return bus, GantryBridge(bus, GantryDriver(channel, cfg, args.bitrate), cfg,
                             channel_source=source,
                             fresh=FreshCommands(args.command_window_s), key=key_from_args(args))


def run(args: argparse.Namespace) -> int:
    logging.getLogger("canopen").setLevel(logging.WARNING)
    bus, bridge = build(args)
    stop = stop_on_signals("gantry bridge")
    notifier = SystemdNotifier()
    bridge.step()
    notifier.ready(f"gantry bridge on {bridge.driver.channel}")
    log.info("gantry bridge on %s, LCM %s", bridge.driver.channel, bus.url or "default")
    try:
        wake = bridge.driver.wake.fileno()
        while not stop.is_set():
            try:
                # wake on a command or on changed drive feedback (target reached, EMCY),
                # and at least every 10 ms for the status period and the link checks
                ready, _, _ = select.select([bus.fileno(), wake], [], [], 0.01)
                if wake in ready:
                    bridge.driver.wake.clear()
                bus.drain(0.0)
                bridge.step()
            except Exception:  # a bridge never dies of one bad pass
                log.exception("gantry bridge step failed; carrying on")
                time.sleep(0.05)
            notifier.watchdog()
    finally:
        notifier.stopping()
        bridge.shutdown()
    return 0
