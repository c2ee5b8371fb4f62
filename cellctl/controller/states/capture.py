"""CAPTURE: trigger the camera and wait for the frame (timeout, bounded retry)."""

from __future__ import annotations

from cellctl.controller.config import compression_code
from cellctl.controller.context import Cell
from cellctl.controller.devices import DONE, FAILED
from cellctl.controller.states.base import StateWork, Step


class Capture(StateWork):
    name = "CAPTURE"

    def on_enter(self, cell: Cell) -> None:
        t, r = cell.config.timeouts, cell.config.retries
        n = cell.cycle.averager.captures + 1 if cell.cycle else 1
        cfg = cell.config
        self.request, self.ids = cell.devices.camera.request(
            f"capture {n}", t.camera_s, r.camera, compression_code(cfg.camera_rgb_compression),
            compression_code(cfg.camera_depth_compression))

    def run(self, cell: Cell) -> Step | None:
        outcome = self.request.poll()
        if outcome == FAILED:
            return Step("fault", f"camera: {self.request.reason}")
        if outcome != DONE:
            return None
        frame = cell.devices.camera.take(self.ids[-1])
        assert cell.cycle is not None
        cell.cycle.last_frame = frame
        return Step("captured", f"frame {frame.frame_id} received")
