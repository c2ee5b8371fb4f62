"""The camera bridge's backend interface: one RGB-D capture on request, or an error in words.

A backend owns the camera's SDK (or, for `sim`, the simulator's camera channel) and
returns registered frames (`cellctl.vision.frames.Frame`: RGB aligned to depth, with
the cell calibration mm_per_px / origin / camera_z). The bridge process does the LCM side.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from cellctl.msgs import rgbd_frame_t
from cellctl.vision.frames import Frame


class CameraError(RuntimeError):
    """The camera could not deliver a frame (not connected, timed out, bad data); says why."""


class CameraBackend(ABC):
    name = "camera"

    @abstractmethod
    def open(self) -> None:
        """Connect to the camera; raise CameraError if it is not there."""

    @abstractmethod
    def capture(self, request_id: int, timeout_s: float) -> Frame:
        """One frame, taken after this call began; raise CameraError on failure."""

    def capture_encoded(self, request_id: int,
                        timeout_s: float) -> tuple[Frame, rgbd_frame_t | None]:
        """The frame, and the `rgbd_frame_t` it arrived as when the SDK delivers frames
        already encoded (the simulator's camera), so that the bridge can forward it
        without encoding it again; None for a camera that hands over pixels."""
        return self.capture(request_id, timeout_s), None

    @abstractmethod
    def close(self) -> None:
        """Release the camera; safe to call twice."""


def make_backend(name: str, **options: object) -> CameraBackend:
    if name == "sim":
        from firmware_bridge.camera.sim_backend import SimCameraBackend

        return SimCameraBackend(**options)  # type: ignore[arg-type]
    if name == "realsense":
        from firmware_bridge.camera.realsense_backend import RealSenseBackend

        return RealSenseBackend(**options)  # type: ignore[arg-type]
    raise CameraError(f"unknown camera backend {name!r}: use sim or realsense")
