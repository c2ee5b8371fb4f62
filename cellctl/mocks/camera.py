"""A mock RGB-D camera: a synthetic frame with the ArUco markers where cell.toml puts them,
the food surfaces of both trays, and NaN holes when the script says so."""

from __future__ import annotations

import numpy as np

from cellctl.bus import channels as ch
from cellctl.mocks.base import MockDevice
from cellctl.mocks.script import Rule
from cellctl.msgs import camera_trigger_t
from cellctl.vision.aruco import draw_markers
from cellctl.vision.frames import Frame, encode_frame

FOOD_RGB = np.array([111, 78, 55], np.float32)      # roasted coffee
BACKGROUND_RGB = 175
RIM_RGB = 215


class MockCamera(MockDevice):
    name = "camera"
    latency_s = 0.05
    period_s = 1e9   # no steady status: frames come on trigger

    def __init__(self, bus, clock, world) -> None:
        super().__init__(bus, clock, world)
        g = world.geometry
        h, w = g.height_px, g.width_px
        self.pending: list[tuple[float, int, int, int]] = []   # due, id, compressions
        self._rules: dict[int, Rule | None] = {}
        self.frames_sent = 0
        self._template = Frame(np.full((h, w, 3), BACKGROUND_RGB, np.uint8),
                               np.zeros((h, w), np.float32), g.mm_per_px, g.origin_x_mm,
                               g.origin_y_mm, g.camera_z_mm, camera_id="mock")
        v, u = np.mgrid[0:h, 0:w].astype(np.float32)
        self._x, self._y = self._template.px_to_mm(u, v)
        self._masks = {}
        for name, tray in g.trays.items():
            x0, y0, x1, y1 = tray.inner_rect_mm
            self._masks[name] = (self._x >= x0) & (self._x <= x1) & (self._y >= y0) & \
                (self._y <= y1)
            rim = (self._x >= x0 - 4) & (self._x <= x1 + 4) & (self._y >= y0 - 4) & \
                (self._y <= y1 + 4)
            self._template.rgb[rim] = RIM_RGB
        self._plain_rgb = self._template.rgb.copy()
        draw_markers(self._template.rgb, self._template, g)
        bus.subscribe(ch.CAMERA_TRIGGER, camera_trigger_t, self._on_trigger)

    def _on_trigger(self, _channel: str, msg: camera_trigger_t) -> None:
        count = self.world.count_op(self.name, "trigger")
        rule = self.world.op_fault(self.name, "trigger", count)
        if rule is not None and rule.fault == "silent":
            return
        depth_c = msg.depth_compression if msg.depth_compression in (0, 1, 3) else 0
        rgb_c = msg.rgb_compression if msg.rgb_compression in (0, 1, 2, 3) else 0
        self.pending.append((self.clock.monotonic() + self.latency_s, msg.request_id, rgb_c,
                             depth_c))
        self._rules[msg.request_id] = rule

    def render(self, hide_markers: bool = False) -> Frame:
        g = self.world.geometry
        height = np.full(self._x.shape, g.tray_depth_mm, np.float32)   # rims and table
        rgb = (self._plain_rgb if hide_markers else self._template.rgb).copy()
        for name, mask in self._masks.items():
            surface = self.world.surface_mm(name, self._x[mask], self._y[mask])
            height[mask] = surface
            shade = (0.75 + 0.25 * self.world.bump(self._x[mask], self._y[mask]))[:, None]
            rgb[mask] = np.clip(FOOD_RGB * shade, 0, 255).astype(np.uint8)
        depth = (g.camera_z_mm - height).astype(np.float32)
        return Frame(rgb, depth, g.mm_per_px, g.origin_x_mm, g.origin_y_mm, g.camera_z_mm,
                     camera_id="mock")

    def step(self, now: float) -> None:
        due = [p for p in self.pending if p[0] <= now]
        self.pending = [p for p in self.pending if p[0] > now]
        for _, request_id, rgb_c, depth_c in due:
            rule = self._rules.pop(request_id, None)
            fault = rule.fault if rule else ""
            if fault == "garbage":
                self.bus.publish_raw(ch.CAMERA_FRAME, b"\x00garbage, not a frame")
                continue
            frame = self.render(hide_markers=fault == "no_markers")
            if fault in ("nan_holes", "nan_storm"):
                default = 0.06 if fault == "nan_holes" else 0.9
                fraction = rule.value if rule is not None and np.isfinite(rule.value) \
                    else default
                holes = self.world.rng.random(frame.depth_mm.shape) < fraction
                frame.depth_mm[holes] = np.nan
            frame.frame_id = request_id
            frame.utime = self.clock.utime()
            self.bus.publish(ch.CAMERA_FRAME, encode_frame(frame, rgb_c, depth_c))
            self.frames_sent += 1
