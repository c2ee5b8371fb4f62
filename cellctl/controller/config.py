"""The controller's settings (controller.toml), validated on load; the cell file's loader
(`load_cell`, `CellGeometry`) is `cellctl.config.cell`, named here for the controller's callers.

Configuration is data: a pydantic model per table checks every field's type and range,
and an error names the file and the field, e.g. `controller.toml: timeouts.gripper_s:
must be > 0 (got -1.0)`. Every field has a default, so an overlay (or an older file)
need only hold what it changes.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import ConfigDict, Field, model_validator
from pydantic.dataclasses import dataclass as checked_dataclass

from cellctl.config import (
    CONFIG_DIR,
    DEFAULT_CONTROLLER,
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
from cellctl.config.cell import DEFAULT_CELL, CellGeometry, TrayGeometry, load_cell
from cellctl.vision.fill import MIN_FILL_GAIN

__all__ = ["CONFIG_DIR", "DEFAULT_CELL", "DEFAULT_CONTROLLER", "CellGeometry", "ConfigError",
           "ControllerConfig", "ControllerFile", "FillSettings", "Retries", "Timeouts",
           "TrayGeometry", "Workspace", "load_cell", "load_controller", "parse_controller"]

COMPRESSIONS = ("none", "png", "jpeg", "zlib")
DEPTH_COMPRESSIONS = ("none", "png", "zlib")     # JPEG would corrupt the heights
Compression = Literal["none", "png", "jpeg", "zlib"]
DepthCompression = Literal["none", "png", "zlib"]

Fraction = Annotated[Number, Field(ge=0, le=1)]
Words = Annotated[tuple[Text, ...], Field(min_length=1)]


def compression_code(name: str) -> int:
    """rgbd_frame_t.COMPRESSION_* for a configured name."""
    return {"none": 0, "png": 1, "jpeg": 2, "zlib": 3}[name]


# The groups the controller keeps as groups (cfg.timeouts.gripper_s): checked dataclasses,
# so that dataclasses.replace() of a test or mock is checked as the file is.
_GROUP = ConfigDict(extra="forbid")


@checked_dataclass(frozen=True, config=_GROUP)
class Timeouts:
    """[timeouts]: per try of one device request (s)."""
    gantry_move_s: Positive = 10.0
    gantry_home_s: Positive = 30.0
    gripper_s: Positive = 3.0
    camera_s: Positive = 3.0
    planner_s: Positive = 5.0
    scale_settle_s: Positive = 10.0
    status_stale_s: Positive = 1.0
    state_max_s: Positive = 120.0


Tries = Annotated[Whole, Field(ge=0, le=10)]


@checked_dataclass(frozen=True, config=_GROUP)
class Retries:
    """[retries]: extra tries after the first one times out."""
    gantry: Tries = 1
    gripper: Tries = 1
    camera: Tries = 2
    planner: Tries = 1


@checked_dataclass(frozen=True, config=_GROUP)
class FillSettings:
    """[fill]: the running average of depth captures."""
    max_captures: Annotated[Whole, Field(ge=1, le=50)] = 5
    max_inpaint_fraction: Fraction = 0.05
    inpaint_radius_px: Annotated[Whole, Field(ge=1, le=50)] = 3
    min_fill_gain: Fraction = MIN_FILL_GAIN


@checked_dataclass(frozen=True, config=_GROUP)
class Workspace:
    """The gantry's workspace: its travel, cell.toml [gantry] min_mm / max_mm, the one
    source of it (the gantry bridge enforces the same box). The controller refuses a move
    to a target outside it and faults when the gantry reports a position outside it."""
    x_min_mm: Number
    x_max_mm: Number
    y_min_mm: Number
    y_max_mm: Number
    z_min_mm: Number
    z_max_mm: Number

    @classmethod
    def of(cls, cell: CellGeometry) -> Workspace:
        low, high = cell.gantry.min_mm, cell.gantry.max_mm
        return cls(x_min_mm=low[0], x_max_mm=high[0], y_min_mm=low[1], y_max_mm=high[1],
                   z_min_mm=low[2], z_max_mm=high[2])

    def contains(self, x: float, y: float, z: float) -> bool:
        return (self.x_min_mm <= x <= self.x_max_mm and self.y_min_mm <= y <= self.y_max_mm
                and self.z_min_mm <= z <= self.z_max_mm)


# ---------------------------------------------------------------- the file's other tables


class TraysSection(Section):
    min_markers: Annotated[Whole, Field(ge=1, le=4)] = 3
    switch_below_g: NonNegative = 200.0
    switch_below_fraction: Annotated[Number, Field(ge=0, le=0.5)] = 0.3
    # serve: when the plan for the pick tray has no candidate within window_g of the target,
    # also ask for the other tray (if it holds enough food) and switch direction if that
    # plan has one: a tray thinned out at its deep spots cannot give a heavy target long
    # before its grams fall below the threshold
    switch_out_of_reach: bool = True


class WeighSection(Section):
    stable_readings: Annotated[Whole, Field(ge=1, le=100)] = 2
    settle_min_s: Annotated[Number, Field(ge=0, le=60)] = 0.2
    spill_threshold_g: NonNegative = 3.0
    scale_resolution_g: Positive = 1.0       # the scales' display step


_TRAVEL_KEYS = tuple(f"{axis}_{end}_mm" for axis in "xyz" for end in ("min", "max"))


class MotionSection(Section):
    gripper_close_current_ma: Positive = 120.0
    min_grasp_z_mm: NonNegative = 3.0

    @model_validator(mode="before")
    @classmethod
    def _travel_is_the_cell_files(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key in _TRAVEL_KEYS:
                if key in data:
                    raise ValueError(f"{key} is not a controller setting: the gantry's travel "
                                     "is cell.toml [gantry] min_mm / max_mm")
        return data


class OrdersSection(Section):
    max_target_g: Positive = 150.0
    min_target_g: NonNegative = 0.0          # 0: five display steps of the scales
    foods_dir: Text = ""                     # the site's own food profiles ("": built-in only)
    model_rules: Words = ("baseline", "ee", "ee-oof", "rnd")   # rules that need a bundle
    max_count: Annotated[Whole, Field(ge=1)] = 1000
    window_g: Positive = 0.5
    default_tolerance_pct: Annotated[Number, Field(gt=0, le=100)] = 10.0
    rules: Words = ("random", "baseline", "ee", "ee-oof", "rnd", "oracle", "oracle-u")
    planner_error: Literal["fault", "abort_order"] = "fault"


class RatesSection(Section):
    tick_hz: Annotated[Number, Field(gt=0, le=1000)] = 50.0
    state_hz: Annotated[Number, Field(gt=0, le=100)] = 5.0


class FramesSection(Section):
    camera_rgb: Compression = "none"
    camera_depth: DepthCompression = "none"
    plan_rgb: Compression = "none"
    plan_depth: DepthCompression = "none"


class SecuritySection(Section):
    window_s: Positive = 30.0
    key_env: Text = "CELLCTL_COMMAND_KEY"


class CollectSection(Section):
    policy: Literal["random", "explore"] = "random"   # explore: the planner's explore rule
    explore_after: Annotated[Whole, Field(ge=0)] = 8  # random grasps of a run before it


class ControllerFile(Section):
    """controller.toml as written: its tables, each checked."""
    food: Annotated[Text, Field(min_length=1)] = "coffee"
    timeouts: Timeouts = Field(default_factory=Timeouts)
    retries: Retries = Field(default_factory=Retries)
    fill: FillSettings = Field(default_factory=FillSettings)
    trays: TraysSection = Field(default_factory=TraysSection)
    weigh: WeighSection = Field(default_factory=WeighSection)
    motion: MotionSection = Field(default_factory=MotionSection)
    orders: OrdersSection = Field(default_factory=OrdersSection)
    rates: RatesSection = Field(default_factory=RatesSection)
    frames: FramesSection = Field(default_factory=FramesSection)
    security: SecuritySection = Field(default_factory=SecuritySection)
    collect: CollectSection = Field(default_factory=CollectSection)


# ---------------------------------------------------------------- what the controller uses


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """The settings as the controller reads them: the groups, and every other table's
    fields by their own names ([frames] camera_rgb is camera_rgb_compression)."""
    food: str
    timeouts: Timeouts
    retries: Retries
    fill: FillSettings
    # [trays]
    min_markers: int
    switch_below_g: float
    switch_below_fraction: float
    switch_out_of_reach: bool
    # [weigh]
    stable_readings: int
    settle_min_s: float
    spill_threshold_g: float
    scale_resolution_g: float
    # [motion]
    gripper_close_current_ma: float
    min_grasp_z_mm: float
    # [orders]
    max_target_g: float
    min_target_g: float
    foods_dir: str
    model_rules: tuple[str, ...]
    max_count: int
    window_g: float
    default_tolerance_pct: float
    rules: tuple[str, ...]
    planner_error: str
    # [rates]
    tick_hz: float
    state_hz: float
    # [frames]
    camera_rgb_compression: str
    camera_depth_compression: str
    plan_rgb_compression: str
    plan_depth_compression: str
    # [security]
    window_s: float
    key_env: str
    # [collect]
    collect_policy: str = "random"
    explore_after: int = 8

    @classmethod
    def from_file(cls, f: ControllerFile) -> ControllerConfig:
        frames = {f"{key}_compression": value for key, value in f.frames.model_dump().items()}
        return cls(food=f.food, timeouts=f.timeouts, retries=f.retries, fill=f.fill,
                   **f.trays.model_dump(), **f.weigh.model_dump(), **f.motion.model_dump(),
                   **f.orders.model_dump(), **f.rates.model_dump(), **frames,
                   **f.security.model_dump(), collect_policy=f.collect.policy,
                   explore_after=f.collect.explore_after)


def parse_controller(data: dict[str, Any], source: str = "controller.toml") -> ControllerConfig:
    """A parsed controller document, validated; errors name `source` and the field."""
    return ControllerConfig.from_file(validate(ControllerFile, data, source))


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def load_controller(path: str | Path | None = None,
                    overlay: str | Path | None = None) -> ControllerConfig:
    """The settings of `path` (default: the packaged controller.toml), with the tables and
    keys of `overlay` on top (e.g. the simulated cell's faster settle time, written by
    `cellctl collect` / `bench collect` for their speed-up); both are validated as one."""
    path = Path(path) if path else DEFAULT_CONTROLLER
    data = read_toml(path)
    source = path.name
    if overlay:
        overlay = Path(overlay)
        data = _merge(data, read_toml(overlay))
        source = f"{path.name} + {overlay.name}"
    return parse_controller(data, source)
