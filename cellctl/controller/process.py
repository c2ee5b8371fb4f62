"""`cellctl controller`: the cell controller process.

The main loop: drain LCM, tick the FSM, publish cell_state_t (5 Hz and on every
transition), heartbeat, systemd READY / WATCHDOG / STATUS. The process always starts in
IDLE; `--mode` on the command line is an operator's explicit START at launch (the systemd
unit does not pass it, so a restarted controller never moves by itself).
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
from pathlib import Path

from cellctl.bus import Bus
from cellctl.bus.health import Heartbeat
from cellctl.controller.config import ConfigError, load_cell, load_controller
from cellctl.controller.controller import Controller
from cellctl.msgs import device_health_t
from cellctl.notify import SystemdNotifier, stop_on_signals

log = logging.getLogger("controller")

MAX_RUSHED_TICKS = 8     # ticks in a row without waiting, each after a transition
MAX_MESSAGES_PER_TICK = 256   # a flood waits in the socket for the next tick, never stalls one


def default_state_dir() -> Path:
    if os.environ.get("CELLCTL_STATE_DIR"):
        return Path(os.environ["CELLCTL_STATE_DIR"])
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "cellctl"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL)")
    parser.add_argument("--config", default=None, help="controller.toml (default: packaged)")
    parser.add_argument("--overlay", default=None,
                        help="a TOML file whose keys override the config's (default: "
                             "$CELLCTL_CONTROLLER_OVERLAY; the simulated cell's settings)")
    parser.add_argument("--cell", default=None, help="cell.toml geometry (default: packaged)")
    parser.add_argument("--store", default=None,
                        help="sample store (default: $CELLCTL_DATA_DIR/samples.db or the state "
                             "directory)")
    parser.add_argument("--state-dir", default=None,
                        help="where the replay-protection state lives "
                             "(default: $CELLCTL_STATE_DIR or ~/.local/state/cellctl)")
    parser.add_argument("--food", default=None, help="food of a collect run (default: config)")
    parser.add_argument("--mode", choices=("collect", "serve"), default=None,
                        help="start this run at launch (an explicit operator START)")
    parser.add_argument("--cycles", type=int, default=0,
                        help="with --mode collect: cycles to run (0: until stopped)")
    parser.add_argument("--exit-when-idle", action="store_true",
                        help="with --mode: exit once the run has finished (for scripts, demos)")
    parser.add_argument("--seed", type=int, default=None, help="random seed of grasp points")


class ControllerProcess:
    def __init__(self, args: argparse.Namespace) -> None:
        overlay = (getattr(args, "overlay", None) or os.environ.get("CELLCTL_CONTROLLER_OVERLAY")
                   or None)
        config = load_controller(args.config, overlay)
        if overlay:
            log.info("controller settings overridden by %s", overlay)
        if args.food:
            import dataclasses

            food = args.food
            if food.endswith(".toml"):   # a profile file: its samples are filed by its name
                from cellctl.config.food import FoodProfileError, load_food

                try:
                    food = load_food(food).name
                except FoodProfileError as exc:
                    raise ConfigError(f"--food {food}: {exc}") from exc
            config = dataclasses.replace(config, food=food)
        geometry = load_cell(args.cell)
        state_dir = Path(args.state_dir) if args.state_dir else default_state_dir()
        if args.store:
            store = Path(args.store)
        elif os.environ.get("CELLCTL_DATA_DIR"):
            store = Path(os.environ["CELLCTL_DATA_DIR"]) / "samples.db"
        else:
            store = state_dir / "samples.db"
        self.bus = Bus(args.url)
        self.controller = Controller(self.bus, config, geometry, store_path=store,
                                     state_dir=state_dir, seed=args.seed)
        self.heartbeat = Heartbeat(self.bus, "controller", "fsm")
        self.notifier = SystemdNotifier()
        self.tick_s = 1.0 / config.tick_hz
        self.stop = threading.Event()    # set by a signal (`run`) or a test
        self.args = args
        log.info("controller on %s, samples to %s, replay state in %s",
                 self.bus.url or "the LCM default URL", store, state_dir)

    def status_line(self) -> str:
        c = self.controller
        return (f"{c.state} cycle {c.cell.cycle_count}, {c.cell.samples_stored} samples, "
                f"{c.cell.faults} faults: {c.fsm.reason}")[:200]

    def loop(self) -> int:
        c = self.controller
        self.notifier.ready(self.status_line())
        self.heartbeat.set(device_health_t.OK, "running")
        c.publish_state()
        if self.args.mode:
            if self.args.mode == "serve" and not c.cell.orders:
                log.error("--mode serve needs orders: send them with `cellctl order serve`")
                return 2
            c.commands.start(self.args.mode, self.args.cycles, "started from the command line")
        last_status = ""
        wait, rushed = self.tick_s, 0
        while not self.stop.is_set():
            # Wake on the next message (a device's status, a frame, a command) or after a
            # tick. After a transition the next tick comes at once, once whatever has
            # arrived meanwhile is handled (an ESTOP included): a state that can decide at
            # once (FILL after CAPTURE, PICK after PLAN) does not wait for the next message.
            # At most MAX_RUSHED_TICKS in a row, so a machine that kept on transitioning
            # could not spin the CPU.
            self.bus.drain(wait, MAX_MESSAGES_PER_TICK)
            before = c.fsm.transitions
            c.tick()
            rushed = rushed + 1 if c.fsm.transitions != before else 0
            wait = 0.0 if 0 < rushed <= MAX_RUSHED_TICKS else self.tick_s
            health = device_health_t.FAULT if c.state in ("FAULT", "ESTOP") else device_health_t.OK
            self.heartbeat.set(health, f"{c.state}: {c.fsm.reason}"[:200])
            self.heartbeat.tick()
            self.notifier.watchdog()
            line = self.status_line()
            if line != last_status:
                self.notifier.status(line)
                last_status = line
            if self.args.exit_when_idle and self.args.mode and c.state == "IDLE":
                log.info("run finished, exiting as asked (--exit-when-idle)")
                c.publish_state()
                break
        self.notifier.stopping()
        c.close()                 # the replay state and the order queue written out
        return 0


def run(args: argparse.Namespace) -> int:
    try:
        proc = ControllerProcess(args)
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    proc.stop = stop_on_signals("controller")
    return proc.loop()
