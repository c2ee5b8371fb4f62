"""PLAN: where to grasp. collect: a uniform random point of the pick tray (minus the edge
margin), or with the explore policy (after its first random grasps) the planner's `explore`
rule, and a random point when the planner does not answer in time or refuses. serve: ask
the planner with the order's target and rule, the pick tray's corner pixels and the filled
frame (request id, timeout, retry). When that plan has no candidate within the window of the
target (`outside_window`) and the other tray holds enough food, the planner is asked once
more for the other tray, and the cell switches direction if that plan has one
(controller.toml [trays] switch_out_of_reach)."""

from __future__ import annotations

import logging
import math

import numpy as np

from cellctl.controller.config import compression_code
from cellctl.controller.context import Cell, Order
from cellctl.controller.decisions import (
    can_switch_to,
    collect_rule,
    grasp_height,
    insertion_z,
    other_tray,
    random_grasp_point,
)
from cellctl.controller.devices import DONE, FAILED
from cellctl.controller.states.base import StateWork, Step
from cellctl.msgs import plan_request_t, plan_response_t
from cellctl.vision.frames import encode_frame

log = logging.getLogger("controller")


class Plan(StateWork):
    name = "PLAN"

    def on_enter(self, cell: Cell) -> None:
        self.request = None
        self.ids: list[int] = []
        self.exploring = False
        self.tray: str | None = None      # the tray the request is for
        self.first = None                 # the pick tray's plan while the other's is asked
        assert cell.run is not None and cell.cycle is not None
        if cell.run.mode == "serve":
            order = cell.order
            assert order is not None
            t, r = cell.config.timeouts, cell.config.retries
            self._ask_planner(cell, order.food, order.rule, order.target_g,
                              f"plan for {order.target_g:g} g ({order.rule})",
                              t.planner_s, r.planner)
        elif collect_rule(cell.config.collect_policy, cell.run.done,
                          cell.config.explore_after) == "explore":
            # one try: a collection grasp is not worth waiting for (random instead)
            self.exploring = True
            self._ask_planner(cell, cell.food, "explore", math.nan, "explore grasp point",
                              cell.config.timeouts.planner_s, 0)

    def _ask_planner(self, cell: Cell, food: str, rule: str, target_g: float, what: str,
                     timeout_s: float, retries: int, tray: str | None = None) -> None:
        cycle = cell.cycle
        assert cycle is not None and cycle.frame is not None and cycle.pick_tray is not None
        self.tray = tray or cycle.pick_tray
        region = cycle.regions[self.tray]
        cfg = cell.config
        frame_msg = encode_frame(cycle.frame, compression_code(cfg.plan_rgb_compression),
                                 compression_code(cfg.plan_depth_compression),
                                 utime=cell.clock.utime())

        def build(request_id: int) -> plan_request_t:
            msg = plan_request_t()
            msg.utime = cell.clock.utime()
            msg.request_id = request_id
            msg.food = food
            msg.rule = rule
            msg.target_g = target_g
            msg.tolerance_pct = cell.order.tolerance_pct if cell.order is not None else 0.0
            msg.window_g = cell.config.window_g
            msg.stride_px = 0
            msg.pick_tray = 0 if self.tray == "a" else 1
            msg.tray_corners_px = [[float(c) for c in row] for row in region.corners_px]
            msg.frame = frame_msg
            return msg

        self.request, self.ids = cell.devices.planner.request(what, build, timeout_s, retries)

    def run(self, cell: Cell) -> Step | None:
        cycle = cell.cycle
        assert cycle is not None and cycle.frame is not None and cycle.pick_tray is not None
        region = cycle.regions[cycle.pick_tray]
        margin = cell.geometry.edge_margin_mm
        fallback = ""
        if self.exploring and self.request is not None:
            outcome = self.request.poll()
            if outcome == FAILED:
                fallback = f" ({self.request.reason}: random instead)"
                self.request = None
            elif outcome != DONE:
                return None
        if self.request is None:
            x, y = random_grasp_point(cell.rng, region, margin)
            cycle.rule = "random"
            how = f"random grasp point{fallback}"
        elif self.exploring:
            resp = cell.devices.planner.responses[self.ids[-1]]
            x, y = float(resp.x_mm), float(resp.y_mm)
            if not (math.isfinite(x) and math.isfinite(y)) or not region.contains(x, y):
                x, y = random_grasp_point(cell.rng, region, margin)
                cycle.rule = "random"
                how = (f"random grasp point (the planner's explore point ({resp.x_mm:.1f}, "
                       f"{resp.y_mm:.1f}) mm lies outside tray {cycle.pick_tray})")
            else:
                cycle.predicted_g = float(resp.predicted_g)
                cycle.rule = "explore"
                how = (f"planner (explore) expects {resp.predicted_g:.1f} g, the least known "
                       "or least collected there")
        else:
            outcome = self.request.poll()
            if outcome == FAILED and self.first is not None:
                log.info("plan for tray %s: %s; keeping tray %s's plan", self.tray,
                         self.request.reason, cycle.pick_tray)
                outcome = DONE
            elif outcome == FAILED:
                answered = self.ids and self.ids[-1] in cell.devices.planner.responses
                if cell.config.planner_error == "abort_order" and answered and cell.orders:
                    dropped = cell.orders.popleft()
                    return Step("abort", f"{self.request.reason}; order {dropped.order_id} "
                                         "dropped as configured")
                return Step("fault", self.request.reason)
            if outcome != DONE:
                return None
            order = cell.order
            assert order is not None
            resp, switched = self._other_tray(cell, order)
            if resp is None:
                return None
            region = cycle.regions[cycle.pick_tray]
            x, y = float(resp.x_mm), float(resp.y_mm)
            if not (math.isfinite(x) and math.isfinite(y)) or not region.contains(x, y):
                return Step("fault", f"the planner chose ({x:.1f}, {y:.1f}) mm, outside tray "
                                     f"{cycle.pick_tray}: refusing to grasp there")
            cycle.predicted_g, cycle.uncertainty = float(resp.predicted_g), float(resp.uncertainty)
            cycle.target_g, cycle.rule = order.target_g, order.rule
            how = (f"planner ({order.rule}) predicts {resp.predicted_g:.1f} g "
                   f"for a {order.target_g:g} g target{switched}")
        try:
            surface = grasp_height(cycle.frame, x, y)
        except ValueError as exc:
            return Step("fault", f"cannot grasp at ({x:.1f}, {y:.1f}) mm: {exc}")
        u, v = cycle.frame.mm_to_px(x, y)
        cycle.x_mm, cycle.y_mm = x, y
        cycle.u_px, cycle.v_px = float(np.asarray(u)), float(np.asarray(v))
        cycle.z_mm = insertion_z(surface, cell.geometry.grasp_depth_mm,
                                 cell.config.min_grasp_z_mm)
        return Step("planned", f"{how}: grasp tray {cycle.pick_tray} at ({x:.0f}, {y:.0f}) mm, "
                               f"surface {surface:.0f} mm, insert to {cycle.z_mm:.0f} mm")

    def _other_tray(self, cell: Cell, order: Order) -> tuple[plan_response_t | None, str]:
        """The plan to grasp by, and words when it switched direction. None: the other
        tray's plan was asked for and is awaited. The pick tray's plan stands unless it has
        no candidate within the window, the other tray holds enough food, and the other
        tray's plan has one."""
        cycle = cell.cycle
        assert cycle is not None and cycle.pick_tray is not None
        planner = cell.devices.planner
        answered = self.ids[-1] in planner.responses
        resp = planner.responses[self.ids[-1]] if answered else None
        if self.first is None:
            cfg = cell.config
            if (cfg.switch_out_of_reach and resp.outside_window
                    and other_tray(cycle.pick_tray) in cycle.regions and cycle.masses_before
                    and can_switch_to(cycle.masses_before, cycle.pick_tray,
                                      cfg.switch_below_g, cfg.switch_below_fraction)):
                self.first = resp
                other = other_tray(cycle.pick_tray)
                self._ask_planner(cell, order.food, order.rule, order.target_g,
                                  f"plan for {order.target_g:g} g ({order.rule}) on tray "
                                  f"{other}", cfg.timeouts.planner_s, 0, tray=other)
                return None, ""
            return resp, ""
        first, self.first = self.first, None
        if resp is None or not resp.ok or resp.outside_window:
            return first, ""
        current = cycle.pick_tray
        cycle.pick_tray = cell.current_tray = self.tray
        return resp, (f"; tray {current} has no grasp predicted within {cell.config.window_g:g} g "
                      f"of it (closest {first.predicted_g:.1f} g): switching direction, "
                      f"picking from tray {self.tray}")
