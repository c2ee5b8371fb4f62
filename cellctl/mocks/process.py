"""`cellctl mock`: the in-process devices (scales, gripper, gantry, camera over the simulator's
plant) and the scripted planner as one process on the bus, in real time, optionally
following a fault script (see cellctl.mocks.script)."""

from __future__ import annotations

import argparse
import logging

from cellctl.bus import Bus
from cellctl.bus.health import Heartbeat
from cellctl.controller.clock import Clock
from cellctl.controller.config import ConfigError, load_cell
from cellctl.mocks.cell import MockCell
from cellctl.mocks.script import ScriptError, load_script, load_world
from cellctl.msgs import device_health_t
from cellctl.notify import stop_on_signals

log = logging.getLogger("mock")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL)")
    parser.add_argument("--script", default=None, help="fault script (TOML, [[rule]] tables)")
    parser.add_argument("--cell", default=None, help="cell.toml geometry (default: packaged)")
    parser.add_argument("--tray-a-g", type=float, default=None, help="food in tray a at start")
    parser.add_argument("--tray-b-g", type=float, default=None, help="food in tray b at start")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--food", default=None, help="the plant's food (default coffee)")
    parser.add_argument("--camera-holes", action="store_true",
                        help="send the plant camera's stereo holes (default: filled, so that "
                             "only the script makes holes)")
    parser.add_argument("--only", default="",
                        help="comma-separated mocks to run (scale_a, scale_b, gripper, gantry, "
                             "camera, planner); default: all")


def run(args: argparse.Namespace) -> int:
    try:
        geometry = load_cell(args.cell)
        rules = load_script(args.script) if args.script else []
        world = load_world(args.script) if args.script else {}
    except (ConfigError, ScriptError) as exc:
        log.error("%s", exc)
        return 2
    if args.tray_a_g is not None:
        world["tray_a_g"] = args.tray_a_g
    if args.tray_b_g is not None:
        world["tray_b_g"] = args.tray_b_g
    world.setdefault("seed", args.seed)
    if args.food:
        world["food"] = args.food
    bus = Bus(args.url)
    clock = Clock()
    only = [name.strip() for name in args.only.split(",") if name.strip()] or None
    try:
        cell = MockCell(bus, clock, geometry, rules, only=only,
                        perfect_depth=not args.camera_holes, **world)
    except (TypeError, OSError) as exc:
        log.error("script [world] table: %s", exc)
        return 2
    except ValueError as exc:
        log.error("--only: %s", exc)
        return 2
    heartbeat = Heartbeat(bus, "mock", "all mock devices")
    heartbeat.set(device_health_t.OK, f"{len(rules)} fault rule(s)")
    stop = stop_on_signals("mock devices")
    log.info("mock %s on %s with %d fault rule(s); tray a %.0f g, tray b %.0f g",
             ", ".join(d.name for d in cell.devices), bus.url or "the LCM default URL",
             len(rules), cell.plant.tray_mass_g("a"), cell.plant.tray_mass_g("b"))
    while not stop.is_set():
        bus.drain(0.005)
        cell.tick()
        heartbeat.tick()
    return 0
