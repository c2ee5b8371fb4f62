"""`cellctl bridge camera --backend sim|realsense`: RGB-D frames on trigger.

Each `camera_trigger_t` on CAMERA_TRIGGER gets one `rgbd_frame_t` on CAMERA_FRAME with
frame_id = request_id, compressed as the trigger asks (`cellctl.vision.frames`). A
trigger goes through the bridges' gate first (`firmware_bridge.authority`: signed with the
site key and fresh, so that only the controller makes the camera capture); one that is
not, or that asks for an impossible compression, is rejected with its reason; a capture
that fails is reported in the health message and the camera is reopened; a frame whose
depth is mostly missing goes out (the controller decides) but degrades health.
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import time

import numpy as np

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.health import Heartbeat, utime_now
from cellctl.config.cell import load_cell
from cellctl.msgs import camera_trigger_t, device_health_t, rgbd_frame_t
from cellctl.notify import SystemdNotifier, stop_on_signals
from cellctl.vision.frames import FrameError, encode_frame
from firmware_bridge.authority import CommandGate, add_key_argument, key_from_args
from firmware_bridge.camera.backend import CameraBackend, CameraError, make_backend
from firmware_bridge.freshness import FreshCommands, add_window_argument

log = logging.getLogger("camera")

COMPRESSIONS = {rgbd_frame_t.COMPRESSION_NONE, rgbd_frame_t.COMPRESSION_PNG,
                rgbd_frame_t.COMPRESSION_JPEG, rgbd_frame_t.COMPRESSION_ZLIB}
NAN_WARNING_FRACTION = 0.5
REOPEN_PERIOD_S = 1.0


class CameraBridge:
    def __init__(self, bus: Bus, backend: CameraBackend, timeout_s: float = 2.0,
                 process: str = "camera", key: str = "",
                 fresh: FreshCommands | None = None) -> None:
        self.bus = bus
        self.gate = CommandGate("camera", key, fresh)
        self.refused = 0
        self.backend = backend
        self.timeout_s = timeout_s
        self.health = Heartbeat(bus, process, device=backend.name)
        self.triggers: collections.deque[camera_trigger_t] = collections.deque()
        self.max_pending = 4
        self.is_open = False
        self.failures = 0
        self.frames = 0
        self.problem = "not opened yet"
        self._next_open = 0.0
        bus.subscribe(ch.CAMERA_TRIGGER, camera_trigger_t, self._on_trigger)

    def _on_trigger(self, channel: str, msg: camera_trigger_t) -> None:
        unfit = self.gate.admit(msg)
        if unfit:
            self.refused += 1
            self.bus.reject(channel, f"refused trigger {msg.request_id} seq {msg.seq}: {unfit}")
            return
        if msg.rgb_compression not in COMPRESSIONS:
            self.bus.reject(channel, f"request {msg.request_id}: unknown rgb compression "
                                     f"{msg.rgb_compression}")
            return
        if msg.depth_compression not in COMPRESSIONS - {rgbd_frame_t.COMPRESSION_JPEG}:
            self.bus.reject(channel, f"request {msg.request_id}: depth compression "
                                     f"{msg.depth_compression} is unknown or lossy")
            return
        if len(self.triggers) >= self.max_pending:
            old = self.triggers.popleft()
            self.bus.reject(channel, f"request {old.request_id} dropped: "
                                     f"{self.max_pending} triggers already waiting")
        self.triggers.append(msg)

    def ensure_open(self, now: float) -> bool:
        if self.is_open:
            return True
        if now < self._next_open:
            return False
        self._next_open = now + REOPEN_PERIOD_S
        try:
            self.backend.open()
        except CameraError as exc:
            self.problem = str(exc)
            log.warning("camera not available: %s", exc)
            return False
        if self.frames or self.failures:
            self.health.reconnects += 1
        self.is_open, self.problem = True, ""
        log.info("camera backend %s open", self.backend.name)
        return True

    def serve_one(self, trigger: camera_trigger_t) -> bool:
        try:
            frame, msg = self.backend.capture_encoded(trigger.request_id, self.timeout_s)
            frame.frame_id = trigger.request_id
            if (msg is not None and msg.rgb_compression == trigger.rgb_compression
                    and msg.depth_compression == trigger.depth_compression):
                # already encoded as asked (the simulator's frames): forward, not re-encode
                msg.frame_id, msg.utime = trigger.request_id, utime_now()
            else:
                msg = encode_frame(frame, trigger.rgb_compression, trigger.depth_compression,
                                   utime=utime_now())
        except (CameraError, FrameError) as exc:
            self.failures += 1
            self.health.rx_errors += 1
            self.problem = f"request {trigger.request_id} failed: {exc}"
            log.error("%s", self.problem)
            if self.failures >= 3 and isinstance(exc, CameraError):
                self.backend.close()
                self.is_open = False
            return False
        self.bus.publish(ch.CAMERA_FRAME, msg)
        self.frames += 1
        self.failures = 0
        self.health.rx_ok += 1
        nan = float(np.mean(~np.isfinite(frame.depth_mm)))
        self.problem = (f"depth missing on {nan:.0%} of the last frame"
                        if nan > NAN_WARNING_FRACTION else "")
        return True

    def step(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if self.triggers and self.ensure_open(now):
            self.serve_one(self.triggers.popleft())
        elif not self.is_open:
            self.ensure_open(now)
        if not self.is_open:
            self.health.set(device_health_t.NO_LINK, self.problem or "camera not open")
        elif self.problem:
            self.health.set(device_health_t.DEGRADED, self.problem)
        else:
            self.health.set(device_health_t.OK, f"{self.frames} frames served")
        self.health.tick()

    def shutdown(self) -> None:
        self.backend.close()
        self.is_open = False


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backend", choices=("sim", "realsense"), default="sim")
    parser.add_argument("--lcm-url", default=None, help="LCM URL (default: LCM_DEFAULT_URL)")
    parser.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for a frame")
    parser.add_argument("--serial", default="", help="realsense: the camera's serial number")
    parser.add_argument("--cell-file", default="", help="realsense: cell file with [camera]")
    add_key_argument(parser)
    add_window_argument(parser)


def _realsense_options(args: argparse.Namespace) -> dict[str, object]:
    cam = load_cell(args.cell_file or None).camera
    return {"mm_per_px": cam.mm_per_px, "origin_x_mm": cam.origin_x_mm,
            "origin_y_mm": cam.origin_y_mm, "camera_z_mm": cam.camera_z_mm,
            "serial": args.serial}


def run(args: argparse.Namespace) -> int:
    bus = Bus(args.lcm_url)
    options: dict[str, object] = ({"bus": bus} if args.backend == "sim"
                                  else _realsense_options(args))
    bridge = CameraBridge(bus, make_backend(args.backend, **options),
                          timeout_s=args.timeout if math.isfinite(args.timeout) else 2.0,
                          key=key_from_args(args), fresh=FreshCommands(args.command_window_s))
    stop = stop_on_signals("camera bridge")
    notifier = SystemdNotifier()
    notifier.ready(f"camera bridge ({args.backend})")
    log.info("camera bridge, backend %s, LCM %s", args.backend, bus.url or "default")
    try:
        while not stop.is_set():
            try:
                bus.handle(0.02)
                bridge.step()
            except Exception:  # a bridge never dies of one bad pass
                log.exception("camera bridge step failed; carrying on")
                time.sleep(0.05)
            notifier.watchdog()
    finally:
        notifier.stopping()
        bridge.shutdown()
    return 0
