"""WEIGH: both scales stable with readings newer than the release; the grasped mass from both;
the sample stored durably, and only then does the cycle count as done."""

from __future__ import annotations

import logging
import math

from cellctl.bus import channels as ch
from cellctl.controller.context import Cell
from cellctl.controller.decisions import TRAYS, grasped_mass, other_tray, success
from cellctl.controller.states.base import StateWork, Step, scales_settled
from cellctl.msgs import grasp_result_t
from cellctl.vision.patches import crop

log = logging.getLogger("controller.weigh")


class Weigh(StateWork):
    name = "WEIGH"

    def on_enter(self, cell: Cell) -> None:
        self.since = cell.clock.monotonic()

    def run(self, cell: Cell) -> Step | None:
        ready, step = scales_settled(cell, self.since, "after the place")
        if not ready:
            return step
        return self._weigh(cell)

    def _weigh(self, cell: Cell) -> Step:
        c, run = cell.cycle, cell.run
        assert c is not None and run is not None and c.pick_tray is not None
        assert c.frame is not None
        after = cell.devices.scales.masses()
        pick, place = c.pick_tray, other_tray(c.pick_tray)
        pick_delta = c.masses_before[pick] - after[pick]
        place_delta = after[place] - c.masses_before[place]
        weighing = grasped_mass(pick_delta, place_delta, cell.config.spill_threshold_g)
        order = cell.order if run.mode == "serve" else None
        target = order.target_g if order is not None else math.nan
        ok5 = order is not None and success(weighing.mass_g, target, 5.0)
        ok10 = order is not None and success(weighing.mass_g, target, 10.0)

        from cellctl.data.store import Sample

        sample = Sample(
            food=cell.food, mode=run.mode, run_id=run.run_id, cycle=c.number,
            pick_tray=TRAYS.index(pick), x_mm=c.x_mm, y_mm=c.y_mm, z_mm=c.z_mm,
            u_px=c.u_px, v_px=c.v_px, pick_delta_g=pick_delta, place_delta_g=place_delta,
            mass_g=weighing.mass_g, spill=weighing.spill,
            patch_rgb=crop(c.frame.rgb, c.u_px, c.v_px),
            patch_height=crop(c.frame.height_mm(), c.u_px, c.v_px),
            mm_per_px=c.frame.mm_per_px, target_g=target, predicted_g=c.predicted_g,
            uncertainty=c.uncertainty, rule=c.rule,
            order_id=order.order_id if order is not None else "", utime=cell.clock.utime())
        try:
            sample_id = cell.store.add(sample)
        except Exception as exc:  # StoreError, sqlite3, OSError...: the cycle must not count
            return Step("fault", f"could not store the sample of cycle {c.number}: {exc}")
        cell.samples_stored += 1
        run.done += 1

        msg = grasp_result_t()
        msg.utime = cell.clock.utime()
        msg.cycle = c.number
        msg.sample_id = sample_id
        msg.mode = run.mode
        msg.food = cell.food
        msg.order_id = sample.order_id
        msg.rule = c.rule
        msg.pick_tray = TRAYS.index(pick)
        msg.x_mm, msg.y_mm, msg.z_mm = c.x_mm, c.y_mm, c.z_mm
        msg.target_g, msg.predicted_g, msg.uncertainty = target, c.predicted_g, c.uncertainty
        msg.pick_delta_g, msg.place_delta_g = pick_delta, place_delta
        msg.measured_g = weighing.mass_g
        msg.spill = weighing.spill
        msg.success_5, msg.success_10 = ok5, ok10
        cell.bus.publish(ch.GRASP_RESULT, msg)

        words = f"grasped {weighing.mass_g:.1f} g ({weighing.reason})"
        if order is not None:
            order.remaining -= 1
            order.done += 1
            order.success_5 += int(ok5)
            order.success_10 += int(ok10)
            words += (f"; target {target:g} g: {'within' if ok10 else 'outside'} 10 %, "
                      f"{'within' if ok5 else 'outside'} 5 %; order {order.order_id} "
                      f"{order.remaining} left")
            if order.remaining <= 0:
                log.info("order %s served: %d grasps, %d within 5 %%, %d within 10 %%",
                         order.order_id, order.done, order.success_5, order.success_10)
                cell.orders.popleft()
        words += f"; sample {sample_id} stored"
        return Step("weighed", words)
