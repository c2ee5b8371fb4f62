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

Debug channels: SIM_TRUTH (ground truth, 2 Hz and after each grasp and release),
SIM_ORACLE_REQUEST -> SIM_ORACLE_RESPONSE (noise-free expected masses), SIM_FAULT
(fault injection; the same faults can be scheduled from a `--faults` TOML file).
Bad input on any of them is rejected with a reason and counted; SIGTERM shuts the cell
down cleanly, removing its ptys, links and run file.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import logging
import math
import os
import select
import signal
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.health import Heartbeat, utime_now
from cellctl.msgs import device_health_t, oracle_request_t, oracle_response_t, sim_fault_t
from cellctl.sim.runfile import write_run_file
from firmware_bridge.gantry.config import GantryConfig, load_gantry_config

log = logging.getLogger("sim")

TRUTH_PERIOD_S = 0.5
# The simulated scales stream 10 lines per *simulated* second (an A&D EK-i/EW-i in stream
# mode), so with the motion sped up they stream faster in wall time, as everything else in
# the plant does; capped at 100 lines per wall second (2 per simulated second at a
# speed-up of 50, slower than the real scale) to bound the bus and CPU load.
IDLE_PERIOD_S = 0.005      # the loop's period when nothing moves
MOVING_PERIOD_S = 0.001    # ... and while a gantry axis moves
SCALE_STREAM_HZ = 10.0
SCALE_MAX_WALL_HZ = 100.0
MAX_ORACLE_POINTS = 200_000
DEVICES = ("scale_a", "scale_b", "gripper", "gantry", "camera")
AXES = {"x": 0, "y": 1, "z": 2}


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


@dataclass(frozen=True)
class ScheduledFault:
    at_s: float
    device: str
    fault: str
    duration_s: float = 0.0


class FaultFileError(ValueError):
    """A fault schedule that does not load; the message names the entry and field."""


def load_fault_file(path: str | Path) -> list[ScheduledFault]:
    """A TOML schedule: `[[fault]]` tables with at_s, device, fault, duration_s (wall seconds)."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise FaultFileError(f"fault file {path}: {exc}") from exc
    entries = data.get("fault", [])
    if not isinstance(entries, list):
        raise FaultFileError(f"fault file {path}: 'fault' must be an array of tables [[fault]]")
    out = []
    for i, e in enumerate(entries):
        where = f"fault file {path}, entry {i + 1}"
        if not isinstance(e, dict):
            raise FaultFileError(f"{where}: must be a table")
        for key in ("at_s", "device", "fault"):
            if key not in e:
                raise FaultFileError(f"{where}: missing field '{key}'")
        at, dur = e["at_s"], e.get("duration_s", 0.0)
        for key, v in (("at_s", at), ("duration_s", dur)):
            if not isinstance(v, int | float) or isinstance(v, bool) or not v >= 0:
                raise FaultFileError(f"{where}: '{key}' must be a number >= 0, got {v!r}")
        if e["device"] not in DEVICES:
            raise FaultFileError(f"{where}: device {e['device']!r} is not one of "
                                 f"{', '.join(DEVICES)}")
        if not isinstance(e["fault"], str) or not e["fault"]:
            raise FaultFileError(f"{where}: 'fault' must be a word such as unplug")
        out.append(ScheduledFault(float(at), e["device"], e["fault"], float(dur)))
    return sorted(out, key=lambda f: f.at_s)


class SimRunner:
    """The whole simulated cell; `start()`, then `step()` from a loop, then `stop()`."""

    def __init__(self, cell: object, bus: Bus, run_file: str | Path, speedup: float = 1.0,
                 gantry_cfg: GantryConfig | None = None, grasp_depth_mm: float = 20.0,
                 faults: list[ScheduledFault] | None = None, seed: int = 0) -> None:
        self.cell = cell
        self.bus = bus
        self.run_file = Path(run_file).resolve()
        self.run_dir = self.run_file.with_name(self.run_file.stem + ".dev")
        self.clock = SimClock(speedup)
        self.cfg = gantry_cfg or load_gantry_config()
        self.grasp_depth_mm = grasp_depth_mm
        self.schedule = list(faults or [])
        self.seed = seed
        self.lock = threading.RLock()   # the plant: emulator threads and the main loop share it
        self.health = Heartbeat(bus, "sim", device="simulated cell")
        self.grasp_events = 0
        self.release_events = 0
        self.events: collections.deque[tuple[str, tuple[float, float, float]]] = \
            collections.deque()
        self.faults_injected = 0
        self._started = 0.0
        self._last_truth = 0.0
        self._gantry_fault_until = 0.0
        self._gantry_unplugged = False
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
        self.bus.subscribe(ch.SIM_FAULT, sim_fault_t, self._on_fault)
        self.bus.subscribe(ch.SIM_ORACLE_REQUEST, oracle_request_t, self._on_oracle)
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
                self._publish_truth()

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

    # --- debug channels ---------------------------------------------------------------
    def _publish_truth(self) -> None:
        msg = self.cell.truth(utime=utime_now())
        self.bus.publish(ch.SIM_TRUTH, msg)

    def _on_oracle(self, channel: str, msg: oracle_request_t) -> None:
        if not 0 < msg.n <= MAX_ORACLE_POINTS:
            self.bus.reject(channel, f"oracle request {msg.request_id}: {msg.n} points "
                                     f"(1..{MAX_ORACLE_POINTS} allowed)")
            return
        xs = np.asarray(msg.x_mm, dtype=float)
        ys = np.asarray(msg.y_mm, dtype=float)
        if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
            self.bus.reject(channel, f"oracle request {msg.request_id}: non-finite coordinates")
            return
        try:
            with self.lock:
                expected, noise = self.cell.expected_mass(int(msg.pick_tray), xs, ys,
                                                          self.grasp_depth_mm)
                surface = self.cell.surface_height(int(msg.pick_tray), xs, ys)
        except ValueError as exc:
            self.bus.reject(channel, f"oracle request {msg.request_id}: {exc}")
            return
        out = oracle_response_t()
        out.utime = utime_now()
        out.request_id = msg.request_id
        out.n = msg.n
        out.expected_g = np.broadcast_to(np.asarray(expected, float), xs.shape).tolist()
        out.noise_std_g = np.broadcast_to(np.asarray(noise, float), xs.shape).tolist()
        out.surface_z_mm = np.broadcast_to(np.asarray(surface, float), xs.shape).tolist()
        self.bus.publish(ch.SIM_ORACLE_RESPONSE, out)

    def _on_fault(self, channel: str, msg: sim_fault_t) -> None:
        duration = msg.duration_s if math.isfinite(msg.duration_s) else 0.0
        try:
            self.inject(msg.device, msg.fault, max(0.0, duration))
        except ValueError as exc:
            self.bus.reject(channel, str(exc))

    def inject(self, device: str, fault: str, duration_s: float = 0.0) -> None:
        """Inject a fault by the words of `sim_fault_t`; ValueError says what is unknown."""
        if device in ("scale_a", "scale_b") and self.scales:
            self.scales[0 if device == "scale_a" else 1].set_fault(fault, duration_s)
        elif device == "gripper" and self.gripper is not None:
            self.gripper.set_fault(fault, duration_s)
        elif device == "gantry" and self.drives is not None:
            self._gantry_fault(fault, duration_s)
        elif device == "camera" and self.camera is not None:
            self.camera.set_fault(fault, duration_s)
        else:
            raise ValueError(f"no device {device!r} to fault ({', '.join(DEVICES)})")
        if fault != "clear":
            self.faults_injected += 1
        log.warning("fault injected: %s %s%s", device, fault,
                    f" for {duration_s:.1f} s" if duration_s else "")

    def _gantry_fault(self, fault: str, duration_s: float) -> None:
        word, _, axis_name = fault.partition(":")
        if word == "drive_fault":
            if axis_name and axis_name not in AXES:
                raise ValueError(f"gantry has no axis {axis_name!r} (x, y, z)")
            self.drives.inject_fault(AXES.get(axis_name, 2))
            return      # a drive fault stays until the bridge sends a fault reset
        if word == "following_error":
            self.drives.jam(AXES.get(axis_name, 0), 1e9)
            return
        if word == "silence":
            self.slcan.silenced = True
        elif word in ("unplug", "vanish"):
            if not self._gantry_unplugged:
                self.slcan.unplug()
                self._gantry_unplugged = True
        elif word == "garbage":
            self.slcan.inject_garbage(b"t7FF2DEAD\r\x00\xffnoise\rtZZZ\r")
        elif word == "clear":
            self._gantry_clear()
            return
        else:
            raise ValueError(f"gantry has no fault {fault!r} (drive_fault[:axis], "
                             "following_error[:axis], silence, unplug, vanish, garbage, clear)")
        self._gantry_fault_until = time.monotonic() + duration_s if duration_s > 0 else 0.0

    def _gantry_clear(self) -> None:
        self.slcan.silenced = False
        for i in range(3):
            self.drives.jam(i, 0.0)
        if self._gantry_unplugged:
            self.slcan.plug()
            self._gantry_unplugged = False
        self._gantry_fault_until = 0.0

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
        if self._gantry_fault_until and now >= self._gantry_fault_until:
            self._gantry_clear()
        while self.schedule and now - self._started >= self.schedule[0].at_s:
            f = self.schedule.pop(0)
            try:
                self.inject(f.device, f.fault, f.duration_s)
            except ValueError as exc:
                log.error("scheduled fault skipped: %s", exc)
        try:
            self.camera.serve_pending()
        except Exception:  # a render failure must not take the whole cell down
            log.exception("camera render failed; the request gets no frame")
        if now - self._last_truth >= TRUTH_PERIOD_S:
            self._last_truth = now
            with self.lock:
                self._publish_truth()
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
                        help="cell file for the gantry (default: the built-in cell)")


def run(args: argparse.Namespace) -> int:
    from cellctl.notify import SystemdNotifier
    from cellctl.sim.cell import SimCell
    from cellctl.sim.food import load_food

    logging.getLogger("canopen").setLevel(logging.WARNING)
    faults = load_fault_file(args.faults) if args.faults else []
    cell = SimCell(load_food(args.food), seed=args.seed)
    cell_file = Path(args.cell_file) if args.cell_file else (
        Path(__file__).resolve().parents[1] / "config" / "cell.toml")
    motion = tomllib.loads(cell_file.read_text()).get("motion", {})
    bus = Bus(args.lcm_url)
    runner = SimRunner(cell, bus, args.run_file, speedup=args.speedup,
                       gantry_cfg=load_gantry_config(cell_file), faults=faults, seed=args.seed,
                       grasp_depth_mm=float(motion.get("grasp_depth_mm", 20.0)))
    running = True

    def on_signal(*_: object) -> None:
        nonlocal running
        running = False

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    notifier = SystemdNotifier()
    try:
        runner.start()
        notifier.ready(f"simulated cell, run file {runner.run_file}")
        print(f"simulated cell running: run file {runner.run_file}", flush=True)
        while running:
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
