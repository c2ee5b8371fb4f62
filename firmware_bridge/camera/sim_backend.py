"""The `sim` camera backend: frames from the simulated cell's camera server.

The camera is the one device whose "wire" is an SDK, so the simulator's SDK is an
internal LCM channel pair: this backend publishes `camera_trigger_t` on
SIM_CAMERA_TRIGGER and waits for the `rgbd_frame_t` with the same id on
SIM_CAMERA_FRAME (`cellctl.sim.emulators.camera_server`). The bridge then publishes
the frame on CAMERA_FRAME like any other backend's.
"""

from __future__ import annotations

import itertools

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.health import utime_now
from cellctl.msgs import camera_trigger_t, rgbd_frame_t
from cellctl.vision.frames import Frame, FrameError, decode_frame
from firmware_bridge.camera.backend import CameraBackend, CameraError


class SimCameraBackend(CameraBackend):
    name = "sim"

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self._ids = itertools.count(1)
        self._frames: dict[int, rgbd_frame_t] = {}
        self._sub = None

    def open(self) -> None:
        if self._sub is None:
            self._sub = self.bus.subscribe(ch.SIM_CAMERA_FRAME, rgbd_frame_t, self._on_frame)

    def _on_frame(self, channel: str, msg: rgbd_frame_t) -> None:
        self._frames[msg.frame_id] = msg
        while len(self._frames) > 4:          # stale answers to requests that timed out
            self._frames.pop(next(iter(self._frames)))

    def capture(self, request_id: int, timeout_s: float) -> Frame:
        return self.capture_encoded(request_id, timeout_s)[0]

    def capture_encoded(self, request_id: int, timeout_s: float) -> tuple[Frame, rgbd_frame_t]:
        # our own id on the simulator's channel: the bridge's request ids come from clients
        internal = next(self._ids)
        trigger = camera_trigger_t()
        trigger.utime = utime_now()
        trigger.request_id = internal
        self.bus.publish(ch.SIM_CAMERA_TRIGGER, trigger)
        if not self.bus.spin_until(lambda: internal in self._frames, timeout_s):
            raise CameraError(f"the simulated camera sent no frame within {timeout_s:.1f} s "
                              "(is `cellctl sim run` running on this LCM URL?)")
        msg = self._frames.pop(internal)
        try:
            return decode_frame(msg), msg   # decoded: a bad frame is refused here, as before
        except FrameError as exc:
            raise CameraError(f"the simulated camera sent a bad frame: {exc}") from exc

    def close(self) -> None:
        if self._sub is not None:
            self.bus.unsubscribe(self._sub)
            self._sub = None
