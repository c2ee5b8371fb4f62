"""`cellctl bridge scale`: one A&D scale on LCM.

Publishes `scale_reading_t` on SCALE_<ID> for every line the scale sends, as it arrives,
and at `--rate` Hz (10 by default) whatever the scale does when no line has come for a
period: the latest reading, or ERROR (a bad line since the last publish, with the reason
in words) or NO_LINK (port closed or silent). Accepts `scale_command_t` on
SCALE_<ID>_COMMAND (zero, tare, request stable, stream on = stream mode, stream off =
poll mode): with a site key only when signed by the controller, fresh and not a replay
(firmware_bridge/authority.py), and only as one of the A&D commands the bridge knows
(firmware_bridge/scale/limits.py); anything else is refused with its reason and nothing
is sent. A scale moves nothing, so it has no e-stop latch. Publishes `device_health_t`
on HEALTH_SCALE_<ID> once a second.

    cellctl bridge scale --id a --port /dev/ttyUSB0            # on the line
    cellctl bridge scale --id a --run-file runs/sim.json      # against `cellctl sim run`
"""

from __future__ import annotations

import argparse
import logging
import select
import sys
import threading
import time

from cellctl.bus import Bus
from cellctl.bus.channels import SCALE_COMMAND, SCALE_READING
from cellctl.bus.health import Heartbeat, utime_now
from cellctl.msgs import device_health_t, scale_command_t, scale_reading_t
from cellctl.notify import SystemdNotifier, stop_on_signals
from firmware_bridge import add_port_arguments, port_resolver
from firmware_bridge.authority import CommandGate, add_key_argument, key_from_args
from firmware_bridge.freshness import FreshCommands, add_window_argument
from firmware_bridge.scale.driver import (
    ERROR,
    NO_LINK,
    OVERLOAD,
    STATUS_WORDS,
    Observation,
    ScaleDriver,
    SerialSettings,
)
from firmware_bridge.scale.limits import COMMAND_WORDS, validate

log = logging.getLogger("bridge.scale")

class ScaleBridge:
    """Maps one ScaleDriver onto LCM; `step()` does one pass, `run()` loops until stopped."""

    def __init__(self, bus: Bus, driver: ScaleDriver, scale_id: str, rate_hz: float = 10.0,
                 fresh: FreshCommands | None = None, key: str = "") -> None:
        if scale_id not in SCALE_READING:
            raise ValueError(f"scale id must be one of {sorted(SCALE_READING)}, got {scale_id!r}")
        self.bus = bus
        self.gate = CommandGate(f"scale {scale_id}", key, fresh)
        self.fresh = self.gate.fresh
        self.driver = driver
        self.scale_id = scale_id
        self.period_s = 1.0 / rate_hz
        self.channel = SCALE_READING[scale_id]
        self.seq = 0
        self.commands_done = 0
        self._next_publish = 0.0
        self.heartbeat = Heartbeat(bus, f"scale_{scale_id}", device=f"A&D scale {scale_id}")
        bus.subscribe(SCALE_COMMAND[scale_id], scale_command_t, self.on_command)

    def on_command(self, channel: str, msg: scale_command_t) -> None:
        words = COMMAND_WORDS.get(msg.command, f"command {msg.command}")
        what = f"scale {self.scale_id} {words} (seq {msg.seq})"
        order = self.gate.check(msg, lambda m: validate(m, self.scale_id))
        if isinstance(order, str):
            self.bus.reject(channel, f"{what} refused: {order}")
            return
        if order.command == scale_command_t.STREAM_ON:
            self.driver.set_mode("stream")
        elif order.command == scale_command_t.STREAM_OFF:
            self.driver.set_mode("poll")
        elif not self.driver.send(order.line):
            self.bus.reject(channel, f"{what} refused: the scale link is down, nothing sent")
            return
        self.commands_done += 1
        log.info("%s: %s sent", what, order.line)

    def step(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        lines = self.driver.service(now)
        if lines:
            # every line as it arrives: a reading is not held back for the next period,
            # and one line is one reading (the controller counts stable readings)
            self.driver.take_errors()
            for obs in lines:
                self.publish_observation(obs)
            self._next_publish = now + self.period_s
        elif now >= self._next_publish:
            self._next_publish = max(self._next_publish + self.period_s, now - self.period_s)
            self.publish(now)
        self._health()
        self.heartbeat.tick()

    def publish(self, now: float) -> scale_reading_t:
        errors = self.driver.take_errors()
        obs: Observation = errors[-1] if errors else self.driver.observation(now)
        return self.publish_observation(obs)

    def publish_observation(self, obs: Observation) -> scale_reading_t:
        msg = scale_reading_t()
        msg.utime = utime_now()
        msg.scale_id = self.scale_id
        msg.seq = self.seq
        msg.status = obs.status
        msg.mass_g = obs.mass_g
        msg.unit = obs.unit
        msg.raw_line = obs.raw_line
        msg.error = obs.error
        self.seq += 1
        self.bus.publish(self.channel, msg)
        return msg

    def _health(self) -> None:
        d = self.driver
        hb = self.heartbeat
        hb.rx_ok, hb.rx_errors, hb.reconnects = d.rx_ok, d.rx_errors, d.reconnects
        obs = d.observation()
        if obs.status == NO_LINK:
            hb.set(device_health_t.NO_LINK, obs.error)
        elif obs.status == ERROR:
            hb.set(device_health_t.DEGRADED, f"last line was bad: {obs.error}")
        elif obs.status == OVERLOAD:
            hb.set(device_health_t.DEGRADED, "scale overloaded")
        else:
            hb.set(device_health_t.OK, f"{STATUS_WORDS[obs.status]}, {obs.mass_g:g} g on "
                                       f"{d.port_name}")

    def run(self, stop: threading.Event, notifier: SystemdNotifier | None = None) -> None:
        """Serve until `stop` is set, pinging a systemd watchdog; a failing step is logged."""
        while not stop.is_set():
            fds = [self.bus.fileno()]
            port_fd = self.driver.fileno()
            if port_fd is not None:
                fds.append(port_fd)
            wait = max(0.0, min(0.05, self._next_publish - time.monotonic()))
            try:
                select.select(fds, [], [], wait)
                self.bus.drain(0.0)
                self.step()
                if notifier is not None:
                    notifier.watchdog()
            except Exception:  # a bridge never dies of one bad pass
                log.exception("scale %s bridge step failed; carrying on", self.scale_id)
                time.sleep(0.05)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--id", dest="scale_id", choices=sorted(SCALE_READING), required=True,
                        help="which tray's scale")
    add_port_arguments(parser, default_key="")
    parser.add_argument("--baud", type=int, default=2400)
    parser.add_argument("--bytesize", type=int, choices=(7, 8), default=7)
    parser.add_argument("--parity", choices=("N", "E", "O"), default="E")
    parser.add_argument("--stopbits", type=int, choices=(1, 2), default=1)
    parser.add_argument("--mode", choices=("stream", "poll"), default="stream")
    parser.add_argument("--rate", type=float, default=10.0, help="publish rate, Hz")
    parser.add_argument("--silence-timeout", type=float, default=1.0,
                        help="seconds without a line before the link counts as lost")
    add_window_argument(parser)
    add_key_argument(parser)
    parser.add_argument("--lcm-url", default=None, help="LCM URL (default: LCM_DEFAULT_URL)")


def run(args: argparse.Namespace) -> int:
    if not args.run_key:
        args.run_key = f"scale_{args.scale_id}"
    settings = SerialSettings(args.baud, args.bytesize, args.parity, args.stopbits)
    driver = ScaleDriver(port_resolver(args), settings=settings, mode=args.mode,
                         poll_hz=args.rate, silence_timeout_s=args.silence_timeout)
    bus = Bus(args.lcm_url)
    bridge = ScaleBridge(bus, driver, args.scale_id, rate_hz=args.rate,
                         fresh=FreshCommands(args.command_window_s), key=key_from_args(args))
    stop = stop_on_signals(f"scale {args.scale_id} bridge")
    notifier = SystemdNotifier()
    notifier.ready(f"scale {args.scale_id} bridge running")
    log.info("scale %s bridge publishing on %s at %.0f Hz", args.scale_id, bridge.channel,
             args.rate)
    bridge.run(stop, notifier)
    notifier.stopping()
    driver.close(reason="bridge stopped")
    log.info("scale %s bridge stopped", args.scale_id)
    return 0


def main(argv: list[str] | None = None) -> int:
    from cellctl.logs import setup_logging

    parser = argparse.ArgumentParser(prog="cellctl bridge scale", description=__doc__)
    configure(parser)
    args = parser.parse_args(argv)
    setup_logging(f"scale_{args.scale_id}")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
