"""The `realsense` camera backend: an Intel RealSense D4xx through `pyrealsense2`.

Optional extra: `pip install cellctl[realsense]`. UNTESTED WITHOUT HARDWARE: it follows
the pyrealsense2 examples (pipeline, depth aligned to colour, depth scale from the
sensor) but has never run against a camera in this project's CI; treat it as a
starting point for commissioning, and check the calibration on the cell.

The cell frame needs a fronto-parallel view: the camera looks straight down from
`camera_z_mm`, and a site calibration gives mm_per_px and the pixel origin (from the
tray markers at commissioning). Those come from the cell file's [camera] table.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np

from cellctl.vision.frames import Frame
from firmware_bridge.camera.backend import CameraBackend, CameraError


class RealSenseBackend(CameraBackend):
    name = "realsense"

    def __init__(self, width: int = 1280, height: int = 720, fps: int = 15,
                 mm_per_px: float = 1.0, origin_x_mm: float = 0.0, origin_y_mm: float = 0.0,
                 camera_z_mm: float = 900.0, serial: str = "") -> None:
        self.width, self.height, self.fps = width, height, fps
        self.mm_per_px, self.origin = mm_per_px, (origin_x_mm, origin_y_mm)
        self.camera_z_mm = camera_z_mm
        self.serial = serial
        self._pipeline = None
        self._align = None
        self._depth_scale_mm = 1.0

    def open(self) -> None:
        try:
            import pyrealsense2 as rs  # optional extra
        except ImportError as exc:
            raise CameraError("the realsense backend needs pyrealsense2: "
                              "pip install 'cellctl[realsense]'") from exc
        try:
            config = rs.config()
            if self.serial:
                config.enable_device(self.serial)
            config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16,
                                 self.fps)
            config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8,
                                 self.fps)
            pipeline = rs.pipeline()
            profile = pipeline.start(config)
            sensor = profile.get_device().first_depth_sensor()
            self._depth_scale_mm = float(sensor.get_depth_scale()) * 1000.0
            self._align = rs.align(rs.stream.color)
            self._pipeline = pipeline
        except RuntimeError as exc:   # pyrealsense2 raises RuntimeError for device problems
            raise CameraError(f"RealSense camera did not start: {exc}") from exc

    def capture(self, request_id: int, timeout_s: float) -> Frame:
        if self._pipeline is None:
            raise CameraError("RealSense camera is not open")
        try:
            frames = self._pipeline.wait_for_frames(int(timeout_s * 1000))
            frames = self._align.process(frames)
            depth, color = frames.get_depth_frame(), frames.get_color_frame()
        except RuntimeError as exc:
            raise CameraError(f"RealSense camera sent no frame: {exc}") from exc
        if not depth or not color:
            raise CameraError("RealSense frame set lacks depth or colour")
        raw = np.asanyarray(depth.get_data()).astype(np.float32)
        depth_mm = raw * np.float32(self._depth_scale_mm)
        depth_mm[raw == 0] = np.nan
        rgb = np.ascontiguousarray(np.asanyarray(color.get_data()), dtype=np.uint8)
        return Frame(rgb, depth_mm, self.mm_per_px, self.origin[0], self.origin[1],
                     self.camera_z_mm, frame_id=request_id, utime=int(time.time() * 1e6),
                     camera_id=f"realsense:{self.serial or 'first'}")

    def close(self) -> None:
        if self._pipeline is not None:
            with contextlib.suppress(RuntimeError):   # already stopped or unplugged
                self._pipeline.stop()
            self._pipeline = None
