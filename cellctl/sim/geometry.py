"""The cell's geometry as the simulator sees it, read from `cellctl/config/cell.toml`."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path


class GeometryError(ValueError):
    """A cell geometry file that cannot be used; the message names the field."""


@dataclass(frozen=True)
class TrayPlacement:
    name: str  # "a" or "b"
    inner_x_mm: float  # top-left inner corner in the cell frame
    inner_y_mm: float
    marker_ids: tuple[int, int, int, int]  # top-left, top-right, bottom-right, bottom-left


@dataclass(frozen=True)
class CellGeometry:
    width_px: int
    height_px: int
    mm_per_px: float
    origin_x_mm: float
    origin_y_mm: float
    camera_z_mm: float
    inner_length_mm: float  # along x
    inner_width_mm: float  # along y
    depth_mm: float
    marker_size_mm: float
    marker_gap_mm: float
    aruco_dictionary: str
    trays: tuple[TrayPlacement, TrayPlacement]
    safe_z_mm: float
    place_z_mm: float
    grasp_depth_mm: float
    edge_margin_mm: float


def _get(doc: dict, dotted: str, kind: type):
    node: object = doc
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise GeometryError(f"cell geometry: field '{dotted}' is missing")
        node = node[part]
    if kind is float and isinstance(node, int) and not isinstance(node, bool):
        node = float(node)
    if not isinstance(node, kind) or isinstance(node, bool):
        raise GeometryError(f"cell geometry: field '{dotted}' must be {kind.__name__}")
    return node


def parse_geometry(doc: dict) -> CellGeometry:
    trays = []
    for name in ("a", "b"):
        ids = _get(doc, f"trays.{name}.marker_ids", list)
        if len(ids) != 4 or not all(isinstance(i, int) for i in ids):
            raise GeometryError(f"cell geometry: field 'trays.{name}.marker_ids' needs 4 ids")
        trays.append(
            TrayPlacement(
                name=name,
                inner_x_mm=_get(doc, f"trays.{name}.inner_x_mm", float),
                inner_y_mm=_get(doc, f"trays.{name}.inner_y_mm", float),
                marker_ids=tuple(ids),  # type: ignore[arg-type]
            )
        )
    return CellGeometry(
        width_px=_get(doc, "camera.width_px", int),
        height_px=_get(doc, "camera.height_px", int),
        mm_per_px=_get(doc, "camera.mm_per_px", float),
        origin_x_mm=_get(doc, "camera.origin_x_mm", float),
        origin_y_mm=_get(doc, "camera.origin_y_mm", float),
        camera_z_mm=_get(doc, "camera.camera_z_mm", float),
        inner_length_mm=_get(doc, "tray.inner_length_mm", float),
        inner_width_mm=_get(doc, "tray.inner_width_mm", float),
        depth_mm=_get(doc, "tray.depth_mm", float),
        marker_size_mm=_get(doc, "tray.marker_size_mm", float),
        marker_gap_mm=_get(doc, "tray.marker_gap_mm", float),
        aruco_dictionary=_get(doc, "tray.aruco_dictionary", str),
        trays=(trays[0], trays[1]),
        safe_z_mm=_get(doc, "motion.safe_z_mm", float),
        place_z_mm=_get(doc, "motion.place_z_mm", float),
        grasp_depth_mm=_get(doc, "motion.grasp_depth_mm", float),
        edge_margin_mm=_get(doc, "motion.edge_margin_mm", float),
    )


def load_geometry(path: str | Path | None = None) -> CellGeometry:
    """The default cell (`cellctl/config/cell.toml`) or the geometry file at `path`."""
    if path is None:
        raw = (resources.files("cellctl") / "config" / "cell.toml").read_text(encoding="utf-8")
    else:
        raw = Path(path).read_text(encoding="utf-8")
    return parse_geometry(tomllib.loads(raw))
