"""`cellctl sim run`: the simulated cell behind its wires, in one process.

    cellctl sim run --food rice --seed 1 --speedup 20 --run-file runs/sim.json [--faults F]

Holds the plant (`cellctl.sim.cell.SimCell`) and every device emulator:

- scale a and b: A&D emulators, each on its own pty (`AdScaleEmulator`)
- gripper: the Dynamixel XM430 emulator on a pty (`DynamixelEmulator`); closing the
  fingers grasps at the gantry's tool tip (`cell.grasp(x, y, z)`), opening releases
  (`cell.release(x, y)`)
- gantry: three CiA 402 drives as canopen LocalNodes (`GantryDrives`) behind an slcan
  adapter on a pty (`SlcanPty`)
- camera: renders on SIM_CAMERA_TRIGGER, answers on SIM_CAMERA_FRAME (`CameraServer`),
  forwarded by the camera bridge's sim backend

and a simulated clock: `speedup` simulated seconds pass per wall second (gantry motion,
scale settling, finger travel). Every device path is a stable symlink in the run
directory, written with the LCM URL and this pid to the run file the bridges read.

Debug channels: SIM_TRUTH (ground truth, 2 Hz and after each grasp and release) and
SIM_ORACLE_REQUEST -> SIM_ORACLE_RESPONSE (noise-free expected masses), in
`cellctl.sim.truth`; SIM_FAULT (fault injection; the same faults can be scheduled from a
`--faults` TOML file), in `cellctl.sim.faults`. Bad input on any of them is rejected with
a reason and counted; SIGTERM shuts the cell down cleanly, removing its ptys, links and
run file.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import logging
import math
import os
import select
import threading
import time
from pathlib import Path

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.health import Heartbeat, utime_now
from cellctl.config.cell import load_cell
from cellctl.deploy.runfile import write_run_file
from cellctl.msgs import device_health_t
from cellctl.sim.cell import SimCell
from cellctl.sim.faults import FaultInjector, ScheduledFault, load_fault_file
from cellctl.sim.truth import TruthChannels
from firmware_bridge.gantry.config import GantryConfig, gantry_config

log = logging.getLogger("sim")

# The simulated scales stream 10 lines per *simulated* second (an A&D EK-i/EW-i in stream
# mode), so with the motion sped up they stream faster in wall time, as everything else in
# the plant does; capped at 100 lines per wall second (2 per simulated second at a
# speed-up of 50, slower than the real scale) to bound the bus and CPU load.
IDLE_PERIOD_S = 0.005      # the loop's period when nothing moves
MOVING_PERIOD_S = 0.001    # ... and while a gantry axis moves
SCALE_STREAM_HZ = 10.0
SCALE_MAX_WALL_HZ = 100.0


class SimClock:
    """Simulated time: `speedup` simulated seconds per wall second, from 0 at start."""

    def __init__(self, speedup: float) -> None:
        if not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speed-up must be a positive number, got {speedup}")
        self.speedup = float(speedup)
        self._last = time.monotonic()
        self.now_s = 0.0

    def tick(self) -> float:
        """Advance to now; return the simulated seconds that passed."""
        wall = time.monotonic()
        dt = (wall - self._last) * self.speedup
        self._last = wall
        self.now_s += dt
        return dt


class SimRunner:
    """The whole simulated cell; `start()`, then `step()` from a loop, then `stop()`."""

    def __init__(self, cell: SimCell, bus: Bus, run_file: str | Path, speedup: float = 1.0,
                 gantry_cfg: GantryConfig | None = None, grasp_depth_mm: float | None = None,
                 faults: list[ScheduledFault] | None = None, seed: int = 0) -> None:
        self.cell = cell
        self.bus = bus
        self.run_file = Path(run_file).resolve()
        self.run_dir = self.run_file.with_name(self.run_file.stem + ".dev")
        self.clock = SimClock(speedup)
        geometry = cell.geometry    # the cell file the plant was built from
        self.cfg = gantry_cfg or gantry_config(geometry)
        self.seed = seed
        self.lock = threading.RLock()   # the plant: emulator threads and the main loop share it
        self.faults = FaultInjector(list(faults or []))
        self.truth = TruthChannels(bus, cell, self.lock, grasp_depth_mm=geometry.grasp_depth_mm
                                   if grasp_depth_mm is None else grasp_depth_mm)
        self.health = Heartbeat(bus, "sim", device="simulated cell")
        self.grasp_events = 0
        self.release_events = 0
        self.events: collections.deque[tuple[str, tuple[float, float, float]]] = \
            collections.deque()
        self._started = 0.0
        self.scales: list = []
        self.gripper = None
        self.drives = None
        self.slcan = None
        self.camera = None

    # --- life cycle -------------------------------------------------------------------
    def start(self) -> dict:
        from cellctl.sim.emulators.ad_scale import AdScaleEmulator
        from cellctl.sim.emulators.camera_server import CameraServer
        from cellctl.sim.emulators.cia402_drive import GantryDrives
        from cellctl.sim.emulators.dynamixel import DynamixelEmulator
        from cellctl.sim.emulators.slcan_pty import SlcanPty

        self.run_dir.mkdir(parents=True, exist_ok=True)
        for tray, name in enumerate(("scale_a", "scale_b")):
            emu = AdScaleEmulator(self.run_dir / name, read_state=self._scale_reader(tray),
                                  stream_hz=self.scale_stream_hz(), seed=self.seed + tray,
                                  name=name)
            self.scales.append(emu.start())
        self.gripper = DynamixelEmulator(self.run_dir / "gripper", on_close=self._on_close,
                                         on_open=self._on_open, speedup=self.clock.speedup,
                                         seed=self.seed).start()
        self.drives = GantryDrives(self.cfg)
        self.slcan = SlcanPty(self.drives.wire_bus(), link=self.run_dir / "gantry")
        self.slcan.start()
        self.camera = CameraServer(self.bus, self._render, seed=self.seed)
        self.faults.attach(self.scales, self.gripper, self.drives, self.slcan, self.camera)
        self.faults.subscribe(self.bus, ch.SIM_FAULT)
        self.truth.subscribe()
        info = {
            "pid": os.getpid(),
            "lcm_url": self.bus.url,
            "food": getattr(getattr(self.cell, "food", None), "name", ""),
            "seed": self.seed,
            "speedup": self.clock.speedup,
            "started_utime": utime_now(),
            "ports": {
                "scale_a": str(self.run_dir / "scale_a"),
                "scale_b": str(self.run_dir / "scale_b"),
                "gripper": str(self.run_dir / "gripper"),
                "gantry": f"slcan:{self.run_dir / 'gantry'}",
                "camera": "sim",
            },
        }
        write_run_file(self.run_file, info)
        self._started = time.monotonic()
        self.health.set(device_health_t.OK, "simulated cell running")
        log.info("simulated cell up: run file %s, devices in %s, speed-up %.1f",
                 self.run_file, self.run_dir, self.clock.speedup)
        return info

    def stop(self) -> None:
        for emu in self.scales:
            with contextlib.suppress(Exception):
                emu.close()
        if self.gripper is not None:
            with contextlib.suppress(Exception):
                self.gripper.close()
        if self.slcan is not None:
            with contextlib.suppress(Exception):
                self.slcan.stop()
        if self.drives is not None:
            with contextlib.suppress(Exception):
                self.drives.close()
        with contextlib.suppress(FileNotFoundError):
            self.run_file.unlink()
        with contextlib.suppress(OSError):
            for leftover in self.run_dir.iterdir():
                if leftover.is_symlink():
                    leftover.unlink()
            self.run_dir.rmdir()
        log.info("simulated cell stopped; run file and device links removed")

    @property
    def schedule(self) -> list[ScheduledFault]:
        """The scheduled faults still to fire."""
        return self.faults.schedule

    @property
    def faults_injected(self) -> int:
        return self.faults.injected

    def inject(self, device: str, fault: str, duration_s: float = 0.0) -> None:
        """Inject a fault by the words of `sim_fault_t`; ValueError says what is unknown."""
        self.faults.inject(device, fault, duration_s)

    def scale_stream_hz(self) -> float:
        """Lines per wall second of the simulated scales in stream mode."""
        return max(SCALE_STREAM_HZ, min(SCALE_STREAM_HZ * self.clock.speedup, SCALE_MAX_WALL_HZ))

    # --- the plant behind the wires -----------------------------------------------------
    def _scale_reader(self, tray: int):
        from cellctl.sim.emulators.ad_scale import ScaleState

        def read() -> ScaleState:
            with self.lock:
                s = self.cell.scale_reading(tray)
            return ScaleState(int(round(s.displayed_g)), bool(s.stable), bool(s.overload))
        return read

    # The gripper emulator calls these from its own thread, in the middle of answering a
    # packet: they only note the event and where the tool is; step() does the physics, so
    # the status packet goes out at once however long a release's avalanche takes.
    def _on_close(self) -> None:
        self.events.append(("close", self.drives.position_mm()))

    def _on_open(self) -> None:
        self.events.append(("open", self.drives.position_mm()))

    def _do_events(self) -> None:
        while self.events:
            kind, (x, y, z) = self.events.popleft()
            with self.lock:
                if kind == "close":
                    self._grasp(x, y, z)
                else:
                    self._release(x, y)
                self.truth.publish_truth()

    def _grasp(self, x: float, y: float, z: float) -> None:
        try:
            outcome = self.cell.grasp(x, y, z)
        except ValueError as exc:   # SimInputError: closed on air, outside a tray, ...
            log.info("gripper closed at x=%.1f y=%.1f z=%.1f mm without a grasp: %s",
                     x, y, z, exc)
            return
        self.grasp_events += 1
        log.info("grasp %d at x=%.1f y=%.1f z=%.1f mm: %.1f g (expected %.1f g)",
                 self.grasp_events, x, y, z, outcome.mass_g, outcome.expected_g)

    def _release(self, x: float, y: float) -> None:
        try:
            placed = self.cell.release(x, y)
        except ValueError as exc:
            log.info("gripper opened without a release: %s", exc)
            return
        self.release_events += 1
        if placed:
            log.info("released %.1f g at x=%.1f y=%.1f mm", placed, x, y)

    def _render(self, frame_id: int, utime: int):
        with self.lock:
            return self.cell.render(frame_id=frame_id, utime=utime)

    # --- the loop body ----------------------------------------------------------------
    def wait(self, bus: Bus) -> None:
        """Until the next step: a message, a drive taking a new set-point, or a period
        (IDLE_PERIOD_S; MOVING_PERIOD_S while an axis moves, so that the simulated motion
        ends, and is reported, within a millisecond of when it should)."""
        fds = [bus.fileno()]
        if self.drives is not None:
            fds.append(self.drives.wake.fileno())
        moving = self.drives is not None and self.drives.moving
        try:
            ready, _, _ = select.select(fds, [], [], MOVING_PERIOD_S if moving else IDLE_PERIOD_S)
        except (OSError, ValueError):
            ready = []
        if self.drives is not None and self.drives.wake.fileno() in ready:
            self.drives.wake.clear()
        bus.drain(0.0)

    def step(self) -> None:
        now = time.monotonic()
        dt = self.clock.tick()
        with self.lock:
            self.cell.advance(dt)
        self.drives.tick(dt)
        self._do_events()
        self.faults.step(now, now - self._started)
        try:
            self.camera.serve_pending()
        except Exception:  # a render failure must not take the whole cell down
            log.exception("camera render failed; the request gets no frame")
        self.truth.tick(now)
        self.health.rx_ok = self.grasp_events
        self.health.tick()


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--food", default="rice", help="built-in food name or profile path")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--speedup", type=float, default=10.0,
                        help="simulated seconds per wall second")
    parser.add_argument("--run-file", default="runs/sim.json",
                        help="where to write device paths, LCM URL and pid for the bridges")
    parser.add_argument("--faults", default="", help="TOML schedule of faults ([[fault]] tables)")
    parser.add_argument("--lcm-url", default=None, help="LCM URL (default: LCM_DEFAULT_URL)")
    parser.add_argument("--cell-file", default="",
                        help="cell file: geometry, gantry and gripper (default: the built-in cell)")
    parser.add_argument("--tray-a-g", type=float, default=None,
                        help="food poured into tray a (g; default: the food profile's fill)")
    parser.add_argument("--tray-b-g", type=float, default=None,
                        help="food poured into tray b (g; default: the food profile's fill)")


def run(args: argparse.Namespace) -> int:
    from cellctl.notify import SystemdNotifier, stop_on_signals
    from cellctl.sim.food import load_food

    logging.getLogger("canopen").setLevel(logging.WARNING)
    faults = load_fault_file(args.faults) if args.faults else []
    geometry = load_cell(args.cell_file or None)
    from cellctl.sim.devices.plant import food_with_fill

    food = food_with_fill(load_food(args.food), args.tray_a_g, args.tray_b_g)
    cell = SimCell(food, seed=args.seed, geometry=geometry)
    bus = Bus(args.lcm_url)
    runner = SimRunner(cell, bus, args.run_file, speedup=args.speedup,
                       gantry_cfg=gantry_config(geometry), faults=faults, seed=args.seed,
                       grasp_depth_mm=geometry.grasp_depth_mm)
    stop = stop_on_signals("simulated cell")
    notifier = SystemdNotifier()
    try:
        runner.start()
        notifier.ready(f"simulated cell, run file {runner.run_file}")
        print(f"simulated cell running: run file {runner.run_file}", flush=True)
        while not stop.is_set():
            try:
                runner.wait(bus)
                runner.step()
            except Exception:  # the simulated cell outlives any one bad step
                log.exception("simulator step failed; carrying on")
                time.sleep(0.05)
            notifier.watchdog()
    finally:
        notifier.stopping()
        runner.stop()
    return 0
