"""The simulated camera's "SDK": renders the cell on SIM_CAMERA_TRIGGER, answers on
SIM_CAMERA_FRAME.

The camera is the one device whose wire is an SDK, not a byte stream. The split: the
simulator publishes rendered frames on the internal channel pair SIM_CAMERA_TRIGGER /
SIM_CAMERA_FRAME, and the camera bridge's `sim` backend (firmware_bridge/camera/
sim_backend.py) forwards them as CAMERA_FRAME, so the bridge process, its compression and
its health reporting are the same code as with a real camera.

Faults: `nan_storm` (most of the depth image missing, as a stereo camera blinded by
glare), `silence` (no frames at all), `clear`.
"""

from __future__ import annotations

import collections
import logging
import time
from collections.abc import Callable

import numpy as np

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.health import utime_now
from cellctl.msgs import camera_trigger_t
from cellctl.vision.frames import Frame, encode_frame

log = logging.getLogger("sim.camera")

NAN_STORM_FRACTION = 0.85


class CameraServer:
    def __init__(self, bus: Bus, render: Callable[[int, int], Frame], seed: int = 0) -> None:
        self.bus = bus
        self.render = render
        self.pending: collections.deque[camera_trigger_t] = collections.deque(maxlen=8)
        self.fault = ""
        self.fault_until = 0.0
        self.served = 0
        self._rng = np.random.default_rng(seed + 7919)
        bus.subscribe(ch.SIM_CAMERA_TRIGGER, camera_trigger_t,
                      lambda _c, m: self.pending.append(m))

    def set_fault(self, fault: str, duration_s: float = 0.0) -> None:
        if fault not in ("nan_storm", "silence", "clear"):
            raise ValueError(f"the camera has no fault {fault!r} (nan_storm, silence, clear)")
        self.fault = "" if fault == "clear" else fault
        self.fault_until = time.monotonic() + duration_s if duration_s > 0 else 0.0
        log.info("camera fault: %s", self.fault or "cleared")

    def _storm(self, frame: Frame) -> Frame:
        depth = frame.depth_mm.copy()
        # blotches rather than salt: coarse random cells, as glare blinds whole regions
        h, w = depth.shape
        cells = self._rng.random(((h + 15) // 16, (w + 15) // 16)) < NAN_STORM_FRACTION
        depth[np.kron(cells, np.ones((16, 16), bool))[:h, :w]] = np.nan
        return frame.with_depth(depth)

    def serve_pending(self) -> int:
        if self.fault_until and time.monotonic() >= self.fault_until:
            self.set_fault("clear")
        served = 0
        while self.pending:
            trigger = self.pending.popleft()
            if self.fault == "silence":
                continue
            frame = self.render(int(trigger.request_id), utime_now())
            frame.frame_id = int(trigger.request_id)
            frame.camera_id = frame.camera_id or "sim"
            if self.fault == "nan_storm":
                frame = self._storm(frame)
            self.bus.publish(ch.SIM_CAMERA_FRAME, encode_frame(frame))
            served += 1
        self.served += served
        return served
