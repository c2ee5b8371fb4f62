"""The RGB-D camera as the camera bridge serves it: one `rgbd_frame_t` per `camera_trigger_t`
that passes the bridges' gate (signed, fresh), rendered by the plant and encoded with
`cellctl.vision.frames` as the trigger asks, after the capture latency."""

from __future__ import annotations

import math

import numpy as np

from cellctl.bus import channels as ch
from cellctl.msgs import camera_trigger_t
from cellctl.sim.devices.base import SimDevice
from cellctl.sim.devices.plant import Plant
from cellctl.vision.frames import Frame, encode_frame

LATENCY_S = 0.05
MAX_PENDING = 4          # the camera bridge's queue of waiting triggers


class SimCamera(SimDevice):
    name = "camera"
    period_s = math.inf      # no steady status: frames come on trigger

    def __init__(self, bus, plant: Plant, perfect_depth: bool = False, key: str = "") -> None:
        super().__init__(bus, plant, key)
        # perfect_depth: the stereo holes of the plant's camera filled before sending (a
        # test double for scripted tests that pin the state sequence, where only the fault
        # script makes holes); never in the evaluation
        self.perfect_depth = perfect_depth
        self._next_status = math.inf
        self.pending: list[tuple[float, int, int, int, object]] = []
        self.frames_sent = 0
        self._rng = np.random.default_rng(plant.sim.seed + 17)
        bus.subscribe(ch.CAMERA_TRIGGER, camera_trigger_t, self._on_trigger)

    def _on_trigger(self, channel: str, msg: camera_trigger_t) -> None:
        count = self.faults.count_op(self.name, "trigger")
        rule = self.faults.op_fault(self.name, "trigger", count)
        if rule is not None and rule.fault == "silent":
            return
        if not self.admit(channel, msg, what=f"trigger {msg.request_id}"):
            return
        if msg.depth_compression not in (0, 1, 3) or msg.rgb_compression not in (0, 1, 2, 3):
            self.bus.reject(channel, f"trigger {msg.request_id}: unknown compression "
                                     f"(rgb {msg.rgb_compression}, depth {msg.depth_compression})")
            return
        if len(self.pending) >= MAX_PENDING:
            old = self.pending.pop(0)
            self.bus.reject(channel, f"request {old[1]} dropped: {MAX_PENDING} triggers "
                                     "already waiting")
        self.pending.append((self.clock.monotonic() + LATENCY_S, msg.request_id,
                             msg.rgb_compression, msg.depth_compression, rule))

    def next_change(self) -> float:
        # triggers are served in order, each after the same latency: the first is due first
        return self.pending[0][0] if self.pending else math.inf

    def render(self, hide_markers: bool = False) -> Frame:
        self.plant.now()
        frame = self.plant.sim.render()
        if self.perfect_depth and np.isnan(frame.depth_mm).any():
            from cellctl.vision.fill import inpaint_depth

            # each tray from itself (its inner rectangle, known to the simulator), as FILL
            trays = [np.array([[t.inner_x_mm, t.inner_y_mm],
                               [t.inner_x_mm + t.length_mm, t.inner_y_mm],
                               [t.inner_x_mm + t.length_mm, t.inner_y_mm + t.width_mm],
                               [t.inner_x_mm, t.inner_y_mm + t.width_mm]])
                     for t in self.plant.sim.trays]
            corners = [np.stack(frame.mm_to_px(c[:, 0], c[:, 1]), axis=1) for c in trays]
            frame = frame.with_depth(inpaint_depth(frame.depth_mm, 3, corners))
        if hide_markers:
            frame = hide_aruco(frame, self.plant.sim.trays)
        return frame

    def step(self, now: float) -> None:
        if not self.pending or self.pending[0][0] > now:
            return
        due = [p for p in self.pending if p[0] <= now]
        self.pending = [p for p in self.pending if p[0] > now]
        for _, request_id, rgb_c, depth_c, rule in due:
            fault = rule.fault if rule is not None else ""
            if fault == "garbage":
                self.bus.publish_raw(ch.CAMERA_FRAME, b"\x00garbage, not a frame")
                continue
            frame = self.render(hide_markers=fault == "no_markers")
            if fault in ("nan_holes", "nan_storm"):
                default = 0.06 if fault == "nan_holes" else 0.9
                fraction = rule.value if np.isfinite(rule.value) else default
                frame = frame.with_depth(np.where(self._rng.random(frame.depth_mm.shape)
                                                  < fraction, np.nan,
                                                  frame.depth_mm).astype(np.float32))
            frame.frame_id = request_id
            frame.utime = self.clock.utime()
            self.bus.publish(ch.CAMERA_FRAME, encode_frame(frame, rgb_c, depth_c))
            self.frames_sent += 1


def hide_aruco(frame: Frame, trays) -> Frame:
    """The frame with everything outside the trays' walls washed out (glare, a cover over
    the flanges): no marker can be seen, the food still can."""
    h, w = frame.shape
    x, y = frame.px_to_mm(np.arange(w)[None, :], np.arange(h)[:, None])
    inside = np.zeros((h, w), bool)
    for t in trays:
        inside |= ((x >= t.inner_x_mm - 5) & (x <= t.inner_x_mm + t.length_mm + 5)
                   & (y >= t.inner_y_mm - 5) & (y <= t.inner_y_mm + t.width_mm + 5))
    rgb = frame.rgb.copy()
    rgb[~inside] = 200
    out = frame.with_depth(frame.depth_mm)
    out.rgb = rgb
    return out
