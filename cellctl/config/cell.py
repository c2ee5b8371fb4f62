"""The cell file (cell.toml): camera, trays, motion, gantry and gripper, read in one place.

Every user of the cell's geometry or device limits (controller, simulator, vision,
evaluation, the gantry and camera bridges) takes it from `load_cell`. The model mirrors
the file's tables (`cell.camera.mm_per_px`, `cell.gripper.fingers.span_mm`); the flat
names the controller and simulator have always used (`cell.safe_z_mm`,
`cell.inner_length_mm`) are read-only views of the same fields.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from cellctl.config import (
    DEFAULT_CELL,
    ConfigError,
    NonNegative,
    Number,
    Positive,
    Section,
    Text,
    Whole,
    read_toml,
    validate,
)

__all__ = ["DEFAULT_CELL", "CameraSection", "CellGeometry", "ConfigError", "Fingers",
           "GantrySection", "GripperSection", "MotionSection", "TraySection", "TrayGeometry",
           "load_cell", "parse_cell"]

Triple = tuple[Number, Number, Number]
NodeId = Annotated[Whole, Field(ge=1, le=127)]
# OpenCV's ArUco dictionaries (cv2.aruco.DICT_*), named here so that a bridge can load the
# cell file without importing OpenCV.
ArucoDictionary = Literal[
    "DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000",
    "DICT_5X5_50", "DICT_5X5_100", "DICT_5X5_250", "DICT_5X5_1000",
    "DICT_6X6_50", "DICT_6X6_100", "DICT_6X6_250", "DICT_6X6_1000",
    "DICT_7X7_50", "DICT_7X7_100", "DICT_7X7_250", "DICT_7X7_1000",
    "DICT_ARUCO_ORIGINAL", "DICT_APRILTAG_16h5", "DICT_APRILTAG_25h9",
    "DICT_APRILTAG_36h10", "DICT_APRILTAG_36h11", "DICT_ARUCO_MIP_36h12"]


class CameraSection(Section):
    width_px: Annotated[Whole, Field(ge=1)]
    height_px: Annotated[Whole, Field(ge=1)]
    mm_per_px: Positive
    origin_x_mm: Number
    origin_y_mm: Number
    camera_z_mm: Positive


class TraySection(Section):
    """[tray]: the size and markers that both trays share."""
    inner_length_mm: Positive          # along x
    inner_width_mm: Positive           # along y
    depth_mm: Positive
    marker_size_mm: Positive
    marker_gap_mm: NonNegative
    aruco_dictionary: ArucoDictionary


class TrayGeometry(Section):
    """One tray where it stands: [trays.NAME] with the shared size of [tray]."""
    name: Text
    inner_x_mm: Number                 # top-left inner corner
    inner_y_mm: Number
    length_mm: Positive
    width_mm: Positive
    marker_ids: tuple[Whole, Whole, Whole, Whole]  # top-left, top-right, bottom-right, bottom-left

    @property
    def inner_rect_mm(self) -> tuple[float, float, float, float]:
        return (self.inner_x_mm, self.inner_y_mm, self.inner_x_mm + self.length_mm,
                self.inner_y_mm + self.width_mm)


class MotionSection(Section):
    safe_z_mm: Positive                # travel height, above the tray rims
    home_x_mm: Number
    home_y_mm: Number
    home_z_mm: Positive
    place_z_mm: Positive               # release height above the place tray
    grasp_depth_mm: Positive           # insertion below the surface at the grasp point
    edge_margin_mm: NonNegative        # grasp points stay this far from the walls


class GantrySection(Section):
    """[gantry]: the CiA 402 drives; the bridge enforces these limits."""
    node_ids: tuple[NodeId, NodeId, NodeId]          # CANopen node ids of the X, Y, Z drives
    counts_per_mm: tuple[Positive, Positive, Positive]
    min_mm: Triple                                   # travel limits of the tool tip
    max_mm: Triple
    start_mm: Triple | None = None     # where simulated drives power up (None: home)
    speed_mm_s: Positive               # profile velocity when a command gives none
    max_speed_mm_s: Positive
    acceleration_mm_s2: Positive
    position_window_mm: Positive       # a move is done within this of its target
    heartbeat_ms: Annotated[Whole, Field(ge=1)]
    heartbeat_timeout_s: Positive      # a drive silent this long is NO_LINK

    @model_validator(mode="after")
    def _limits_in_order(self) -> GantrySection:
        for i, axis in enumerate("xyz"):
            if self.min_mm[i] >= self.max_mm[i]:
                raise ValueError(f"gantry.min_mm must be below gantry.max_mm for {axis} "
                                 f"(got {self.min_mm[i]:g} >= {self.max_mm[i]:g})")
        return self


class Fingers(Section):
    """[gripper.fingers]: the datasheet geometry of the two-finger parallel gripper."""
    span_mm: Positive                  # opening between the fingertips, along x
    width_mm: Positive                 # finger width, along y
    hold_height_mm: Positive           # height above the tips that the closed fingers hold
    capacity_cm3: Positive             # volume the closed fingers hold


class GripperSection(Section):
    fingers: Fingers


class CellGeometry(Section):
    """The whole cell file, validated."""
    camera: CameraSection
    tray: TraySection
    trays: dict[Literal["a", "b"], TrayGeometry]
    motion: MotionSection
    gantry: GantrySection
    gripper: GripperSection

    @model_validator(mode="before")
    @classmethod
    def _place_trays(cls, data: Any) -> Any:
        """Each [trays.NAME] takes its name and the shared size of [tray]."""
        if not (isinstance(data, dict) and isinstance(data.get("trays"), dict)):
            return data
        size = data.get("tray") if isinstance(data.get("tray"), dict) else {}
        trays = {}
        for name, place in data["trays"].items():
            if isinstance(place, dict):
                for key in ("name", "length_mm", "width_mm"):
                    if key in place:
                        raise ValueError(f"trays.{name}.{key} is not a known field (the size "
                                         "of both trays is [tray] inner_length_mm/width_mm)")
                place = {**place, "name": name, "length_mm": size.get("inner_length_mm"),
                         "width_mm": size.get("inner_width_mm")}
            trays[name] = place
        return {**data, "trays": trays}

    @model_validator(mode="after")
    def _whole_cell(self) -> CellGeometry:
        if set(self.trays) != {"a", "b"}:
            raise ValueError(f"trays must hold [trays.a] and [trays.b], got "
                             f"{', '.join(sorted(self.trays)) or 'none'}")
        ids = self.trays["a"].marker_ids + self.trays["b"].marker_ids
        if len(set(ids)) != len(ids):
            raise ValueError("trays.a.marker_ids and trays.b.marker_ids must be eight "
                             f"different ids (got {list(ids)})")
        g = self.gantry
        if not g.min_mm[2] <= self.motion.safe_z_mm <= g.max_mm[2]:
            raise ValueError(f"motion.safe_z_mm must lie inside the gantry's z travel limits "
                             f"{g.min_mm[2]:g}..{g.max_mm[2]:g} mm "
                             f"(got {self.motion.safe_z_mm:g})")
        if g.speed_mm_s > g.max_speed_mm_s:
            raise ValueError(f"gantry.speed_mm_s must not exceed gantry.max_speed_mm_s "
                             f"(got {g.speed_mm_s:g} > {g.max_speed_mm_s:g})")
        return self

    # --- the flat names of the fields above, as the controller and simulator use them ----
    @property
    def width_px(self) -> int:
        return self.camera.width_px

    @property
    def height_px(self) -> int:
        return self.camera.height_px

    @property
    def mm_per_px(self) -> float:
        return self.camera.mm_per_px

    @property
    def origin_x_mm(self) -> float:
        return self.camera.origin_x_mm

    @property
    def origin_y_mm(self) -> float:
        return self.camera.origin_y_mm

    @property
    def camera_z_mm(self) -> float:
        return self.camera.camera_z_mm

    @property
    def inner_length_mm(self) -> float:
        return self.tray.inner_length_mm

    @property
    def inner_width_mm(self) -> float:
        return self.tray.inner_width_mm

    @property
    def tray_depth_mm(self) -> float:
        return self.tray.depth_mm

    @property
    def depth_mm(self) -> float:
        return self.tray.depth_mm

    @property
    def marker_size_mm(self) -> float:
        return self.tray.marker_size_mm

    @property
    def marker_gap_mm(self) -> float:
        return self.tray.marker_gap_mm

    @property
    def aruco_dictionary(self) -> str:
        return self.tray.aruco_dictionary

    @property
    def safe_z_mm(self) -> float:
        return self.motion.safe_z_mm

    @property
    def home_x_mm(self) -> float:
        return self.motion.home_x_mm

    @property
    def home_y_mm(self) -> float:
        return self.motion.home_y_mm

    @property
    def home_z_mm(self) -> float:
        return self.motion.home_z_mm

    @property
    def place_z_mm(self) -> float:
        return self.motion.place_z_mm

    @property
    def grasp_depth_mm(self) -> float:
        return self.motion.grasp_depth_mm

    @property
    def edge_margin_mm(self) -> float:
        return self.motion.edge_margin_mm


def parse_cell(data: dict[str, Any], source: str = "cell.toml") -> CellGeometry:
    """A parsed cell document, validated; errors name `source` and the field."""
    return validate(CellGeometry, data, source)


def load_cell(path: str | Path | None = None) -> CellGeometry:
    """The cell file at `path`, or the packaged one (cellctl/config/cell.toml)."""
    path = Path(path) if path else DEFAULT_CELL
    return parse_cell(read_toml(path), path.name)


