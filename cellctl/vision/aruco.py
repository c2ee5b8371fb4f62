"""Find each tray's inner rectangle from its four ArUco markers alone (cv2.aruco).

The markers sit outside the tray's inner corners (`cell.toml`: ids, dictionary, size,
gap). Every detected marker of a tray gives four image points whose cell positions are
known; a homography fitted to them maps the tray's inner corners into the image, so
the region follows the markers even when the camera has moved a little.

Each marker is first looked for in a window around where `cell.toml` puts it
(`SEARCH_MARGIN_MM` on every side): eight windows of about 160 px square take about half
the whole frame's detection time, and tray location runs on every cycle. When any tray
marker is not in its window (the camera moved further than the margin, a marker is
covered or dirty) the whole frame is searched instead, so the windows never lose a marker
the whole-frame search would find. A marker found in its window has exactly the corners
the whole-frame search gives it: OpenCV's thresholds and contours are local (the largest
threshold window is 23 px, well inside the margin), and the one limit that scales with
the image (a candidate's perimeter, as a fraction of the image's larger side) is set for
each window so that it stays the whole frame's in pixels.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field

import cv2
import numpy as np

from cellctl.controller.config import CellGeometry, TrayGeometry
from cellctl.vision.frames import Frame

log = logging.getLogger("controller.vision")
_missed_windows: set[int] = set()   # markers already reported outside their windows


class TrayNotFound(ValueError):
    """Too few markers of a tray were seen; the message says which."""


@dataclass
class TrayRegion:
    tray: str
    corners_px: np.ndarray                       # 4 x 2 float32, clockwise from top-left
    rect_mm: tuple[float, float, float, float]   # x0, y0, x1, y1: inside the found corners
    markers_seen: list[int] = field(default_factory=list)

    def contains(self, x_mm: float, y_mm: float, margin_mm: float = 0.0) -> bool:
        x0, y0, x1, y1 = self.rect_mm
        return x0 + margin_mm <= x_mm <= x1 - margin_mm and y0 + margin_mm <= y_mm <= y1 - margin_mm


def marker_squares_mm(geometry: CellGeometry, tray: TrayGeometry) -> dict[int, np.ndarray]:
    """Each marker id of the tray -> its 4 corners in cell mm, in ArUco order (TL, TR, BR, BL)."""
    s, g = geometry.marker_size_mm, geometry.marker_gap_mm
    x0, y0, x1, y1 = tray.inner_rect_mm
    origins = [(x0 - g - s, y0 - g - s), (x1 + g, y0 - g - s), (x1 + g, y1 + g),
               (x0 - g - s, y1 + g)]
    squares = {}
    for marker_id, (mx, my) in zip(tray.marker_ids, origins, strict=True):
        squares[marker_id] = np.array([[mx, my], [mx + s, my], [mx + s, my + s], [mx, my + s]],
                                      dtype=np.float64)
    return squares


_PAD = 32
SEARCH_MARGIN_MM = 60.0     # a marker's search window reaches this far beyond where it should be


@functools.lru_cache(maxsize=64)
def _detector(dictionary: str, side_px: int = 0, frame_side_px: int = 0
              ) -> cv2.aruco.ArucoDetector:
    """OpenCV's detector with its default parameters; for a window of larger side side_px
    cut from a frame of larger side frame_side_px (both padded), its perimeter limits are
    rescaled to stay the frame's in pixels."""
    aruco_dict = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    params = cv2.aruco.DetectorParameters()
    if side_px and frame_side_px:
        scale = frame_side_px / side_px
        params.minMarkerPerimeterRate *= scale
        params.maxMarkerPerimeterRate *= scale
    return cv2.aruco.ArucoDetector(aruco_dict, params)


def _gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)


def _detect(gray: np.ndarray, detector: cv2.aruco.ArucoDetector) -> dict[int, np.ndarray]:
    # OpenCV's detector misses markers a few pixels from the image border; a replicated
    # border around the image lets it see them, and the offset is taken off again.
    padded = cv2.copyMakeBorder(gray, _PAD, _PAD, _PAD, _PAD, cv2.BORDER_REPLICATE)
    corners, ids, _ = detector.detectMarkers(padded)
    found: dict[int, np.ndarray] = {}
    if ids is None:
        return found
    for marker_corners, marker_id in zip(corners, ids.ravel(), strict=True):
        found[int(marker_id)] = marker_corners.reshape(4, 2).astype(np.float64) - _PAD
    return found


def detect_markers(rgb: np.ndarray, dictionary: str) -> dict[int, np.ndarray]:
    """Marker id -> its 4 image corners (px, ArUco order), the whole frame searched.
    Unknown ids are kept too."""
    return _detect(_gray(rgb), _detector(dictionary))


def search_windows(frame: Frame, geometry: CellGeometry,
                   margin_mm: float = SEARCH_MARGIN_MM) -> dict[int, tuple[int, int, int, int]]:
    """Tray marker id -> the image window (u0, v0, u1, v1, px, clipped to the frame) its
    search looks in: where cell.toml puts the marker, margin_mm beyond it on every side."""
    rows, cols = frame.rgb.shape[:2]
    margin_px = margin_mm / frame.mm_per_px
    windows = {}
    for tray in geometry.trays.values():
        for marker_id, square in marker_squares_mm(geometry, tray).items():
            us, vs = frame.mm_to_px(square[:, 0], square[:, 1])
            u0 = max(int(np.floor(us.min() - margin_px)), 0)
            v0 = max(int(np.floor(vs.min() - margin_px)), 0)
            u1 = min(int(np.ceil(us.max() + margin_px)), cols)
            v1 = min(int(np.ceil(vs.max() + margin_px)), rows)
            if u1 > u0 and v1 > v0:
                windows[marker_id] = (u0, v0, u1, v1)
    return windows


def detect_expected(frame: Frame, geometry: CellGeometry,
                    margin_mm: float = SEARCH_MARGIN_MM) -> dict[int, np.ndarray] | None:
    """Every tray marker, each found in its own search window (`search_windows`); None
    when any of them is not there (then search the whole frame)."""
    return _detect_expected(_gray(frame.rgb), frame, geometry, margin_mm)[0]


def _detect_expected(gray: np.ndarray, frame: Frame, geometry: CellGeometry,
                     margin_mm: float) -> tuple[dict[int, np.ndarray] | None, int | None]:
    """Every tray marker found in its window, or (None, the first marker id that was not
    there; None when a window lies outside the frame)."""
    frame_side = max(gray.shape) + 2 * _PAD
    windows = search_windows(frame, geometry, margin_mm)
    found: dict[int, np.ndarray] = {}
    for tray in geometry.trays.values():
        for marker_id in tray.marker_ids:
            window = windows.get(marker_id)
            if window is None:
                return None, marker_id
            u0, v0, u1, v1 = window
            side = max(u1 - u0, v1 - v0) + 2 * _PAD
            seen = _detect(gray[v0:v1, u0:u1],
                           _detector(geometry.aruco_dictionary, side, frame_side))
            if marker_id not in seen:
                return None, marker_id
            found[marker_id] = seen[marker_id] + np.array([u0, v0], np.float64)
    return found, None


def _region(frame: Frame, geometry: CellGeometry, tray: TrayGeometry,
            found: dict[int, np.ndarray], min_markers: int) -> TrayRegion:
    squares = marker_squares_mm(geometry, tray)
    seen = [i for i in tray.marker_ids if i in found]
    if len(seen) < min_markers:
        missing = [i for i in tray.marker_ids if i not in found]
        raise TrayNotFound(f"tray {tray.name}: saw {len(seen)} of its 4 ArUco markers "
                           f"(missing ids {missing}), need at least {min_markers}")
    src = np.concatenate([squares[i] for i in seen]).astype(np.float32)
    dst = np.concatenate([found[i] for i in seen]).astype(np.float32)
    homography, _ = cv2.findHomography(src, dst, 0)
    if homography is None:
        raise TrayNotFound(f"tray {tray.name}: markers {seen} do not fit one plane")
    x0, y0, x1, y1 = tray.inner_rect_mm
    inner = np.array([[[x0, y0], [x1, y0], [x1, y1], [x0, y1]]], dtype=np.float32)
    corners_px = cv2.perspectiveTransform(inner, homography).reshape(4, 2).astype(np.float32)
    xs, ys = frame.px_to_mm(corners_px[:, 0].astype(np.float64),
                            corners_px[:, 1].astype(np.float64))
    xs, ys = np.asarray(xs), np.asarray(ys)
    rect = (float(max(xs[0], xs[3])), float(max(ys[0], ys[1])),
            float(min(xs[1], xs[2])), float(min(ys[2], ys[3])))
    if rect[2] <= rect[0] or rect[3] <= rect[1]:
        raise TrayNotFound(f"tray {tray.name}: the markers give an empty rectangle {rect}")
    return TrayRegion(tray.name, corners_px, rect, seen)


def find_trays(frame: Frame, geometry: CellGeometry, min_markers: int = 3) -> dict[str, TrayRegion]:
    """{tray name: TrayRegion} for both trays; raises TrayNotFound naming what was missing.
    Each marker is looked for where it should be first, then in the whole frame."""
    gray = _gray(frame.rgb)   # once, for the windows and the whole frame alike
    found, missed = _detect_expected(gray, frame, geometry, SEARCH_MARGIN_MM)
    if found is None:
        found = _detect(gray, _detector(geometry.aruco_dictionary))
        if missed is not None and missed in found and missed not in _missed_windows:
            # seen, but not where cell.toml puts it: every cycle pays the whole-frame
            # search until the configuration matches the cell again (said once per marker)
            _missed_windows.add(missed)
            log.warning("ArUco marker %d is more than %.0f mm from where cell.toml puts it: "
                        "the trays are found by searching the whole frame (slower); if the "
                        "camera or a tray moved, update cell.toml", missed, SEARCH_MARGIN_MM)
    return {name: _region(frame, geometry, tray, found, min_markers)
            for name, tray in geometry.trays.items()}


def draw_markers(rgb: np.ndarray, frame: Frame, geometry: CellGeometry,
                 hide: tuple[int, ...] = ()) -> None:
    """Paint every tray marker into rgb (in place) where cell.toml puts it; for synthetic frames.

    Each marker gets a white quiet zone of one cell around it, as a printed marker has.
    """
    aruco_dict = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, geometry.aruco_dictionary))
    for tray in geometry.trays.values():
        for marker_id, square in marker_squares_mm(geometry, tray).items():
            if marker_id in hide:
                continue
            u0, v0 = frame.mm_to_px(square[0, 0], square[0, 1])
            u1, v1 = frame.mm_to_px(square[2, 0], square[2, 1])
            u0, v0, u1, v1 = (int(round(float(c))) for c in (u0, v0, u1, v1))
            side = max(u1 - u0, 6)
            quiet = max(side // 6, 1)
            rgb[max(v0 - quiet, 0):v0 + side + quiet, max(u0 - quiet, 0):u0 + side + quiet] = 255
            image = cv2.aruco.generateImageMarker(aruco_dict, marker_id, side)
            h = min(side, rgb.shape[0] - v0)
            w = min(side, rgb.shape[1] - u0)
            if h > 0 and w > 0 and u0 >= 0 and v0 >= 0:
                rgb[v0:v0 + h, u0:u0 + w] = image[:h, :w, None]
