"""A scripted planner double: answers each plan request with a uniform point inside the pick
tray's corners (or, as the script says, late, never, with an error, garbage, a point
outside the tray, or for tray a no candidate within the window of the target). For the
controller's fault tests; the evaluation runs the real planner."""

from __future__ import annotations

import math

import numpy as np

from cellctl.bus import channels as ch
from cellctl.msgs import plan_request_t, plan_response_t
from cellctl.sim.devices.base import SimDevice
from cellctl.sim.devices.plant import Plant


class MockPlanner(SimDevice):
    name = "planner"
    latency_s = 0.05
    period_s = math.inf
    margin_px = 40.0

    def __init__(self, bus, plant: Plant, seed: int = 0) -> None:
        super().__init__(bus, plant)
        self._next_status = math.inf
        self.rng = np.random.default_rng(seed)
        self.pending: list[tuple[float, plan_request_t, str]] = []
        self.requests: list[plan_request_t] = []
        bus.subscribe(ch.PLAN_REQUEST, plan_request_t, self._on_request)

    def _on_request(self, _channel: str, msg: plan_request_t) -> None:
        self.requests.append(msg)
        count = self.faults.count_op(self.name, "request")
        rule = self.faults.op_fault(self.name, "request", count)
        fault = rule.fault if rule else ""
        if fault == "silent":
            return
        self.pending.append((self.clock.monotonic() + self.latency_s, msg, fault))

    def next_change(self) -> float:
        return min((p[0] for p in self.pending), default=math.inf)

    def step(self, now: float) -> None:
        due = [p for p in self.pending if p[0] <= now]
        self.pending = [p for p in self.pending if p[0] > now]
        for _, req, fault in due:
            if fault == "garbage":
                self.bus.publish_raw(ch.PLAN_RESPONSE, b"\xff\xfe not a plan response")
                continue
            self.bus.publish(ch.PLAN_RESPONSE, self.answer(req, fault))

    def answer(self, req: plan_request_t, fault: str = "") -> plan_response_t:
        resp = plan_response_t()
        resp.utime = self.clock.utime()
        resp.request_id = req.request_id
        if fault == "error":
            resp.ok = False
            resp.error = f"no model bundle for food {req.food!r}"
            return resp
        corners = np.array(req.tray_corners_px, np.float64)
        lo, hi = corners.min(axis=0) + self.margin_px, corners.max(axis=0) - self.margin_px
        u, v = self.rng.uniform(lo, hi)
        if fault == "outside":
            u, v = corners.min(axis=0) - 30.0
        f = req.frame
        resp.ok = True
        resp.u_px, resp.v_px = float(u), float(v)
        resp.x_mm = float(f.origin_x_mm + u * f.mm_per_px)
        resp.y_mm = float(f.origin_y_mm + v * f.mm_per_px)
        resp.predicted_g = req.target_g
        resp.uncertainty = 0.5
        resp.uncertainty_kind = "none"
        resp.n_candidates = 900
        resp.n_in_window = 12
        if fault == "out_of_reach" and req.pick_tray == 0:
            resp.predicted_g = 0.7 * req.target_g     # the closest candidate, well short
            resp.n_in_window = 0
            resp.outside_window = True
        resp.model_version = "mock"
        resp.latency_ms = self.latency_s * 1000.0
        return resp
