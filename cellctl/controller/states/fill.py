"""FILL: average captures until the depth has no NaN (bounded tries), inpaint what is left,
then locate both trays from their ArUco markers."""

from __future__ import annotations

from cellctl.controller.context import Cell
from cellctl.controller.states.base import StateWork, Step
from cellctl.vision.aruco import TrayNotFound, find_trays
from cellctl.vision.fill import finish_fill, needs_another_capture


class Fill(StateWork):
    name = "FILL"

    def run(self, cell: Cell) -> Step | None:
        cycle = cell.cycle
        assert cycle is not None and cycle.last_frame is not None
        frame = cycle.last_frame
        settings = cell.config.fill
        try:
            holes = cycle.averager.add(frame.depth_mm)
        except ValueError as exc:
            return Step("fault", f"camera: {exc}")
        if needs_another_capture(cycle.averager, settings.max_captures,
                                 settings.min_fill_gain):
            return Step("recapture", f"depth has {holes} px of holes after "
                                     f"{cycle.averager.captures} capture(s): capturing again")
        result = finish_fill(cycle.averager, settings.max_inpaint_fraction,
                             settings.inpaint_radius_px)
        if not result.ok or result.depth_mm is None:
            return Step("fault", f"camera: {result.reason}")
        filled = frame.with_depth(result.depth_mm)
        try:
            regions = find_trays(filled, cell.geometry, cell.config.min_markers)
        except TrayNotFound as exc:
            return Step("fault", f"camera: cannot locate the trays: {exc}")
        cycle.frame = filled
        cycle.regions = regions
        return Step("filled", f"{result.reason}; both trays located from their markers")
