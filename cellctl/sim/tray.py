"""One tray of food as a height field.

The tray's inner area (603 x 377 mm by default) is a grid of square cells of
`CELL_MM` = 2 mm; `h[row, col]` is the food height (mm above the tray floor) at the cell
centre (x, y) = ((col + 0.5) * CELL_MM, (row + 0.5) * CELL_MM) in tray-local mm.
Between cell centres the surface is bilinear (`surface`); beyond the outermost centres
it is held flat up to the wall. 2 mm cells keep a pick-and-place step within its speed
budget; the grasp model integrates over sub-cell sample points and area-weighted cell
coverage, so results vary smoothly with the grasp point, not in 2 mm steps.

Volume is `h.sum() * CELL_MM**2` exactly; mass is volume times the food's bulk density.
"""

from __future__ import annotations

import numpy as np

from cellctl.sim.avalanche import collapse, deposit_cone, lower_envelope

CELL_MM = 2.0
COLLAPSE_MARGINS_CELLS = (26, 60)  # ~52 then ~120 mm around a grasp, then the whole tray


class Tray:
    def __init__(
        self,
        name: str,
        inner_x_mm: float,
        inner_y_mm: float,
        length_mm: float,
        width_mm: float,
        depth_mm: float,
        density_g_mm3: float,
        tan_repose: float,
    ) -> None:
        self.name = name
        self.inner_x_mm = float(inner_x_mm)
        self.inner_y_mm = float(inner_y_mm)
        self.length_mm = float(length_mm)
        self.width_mm = float(width_mm)
        self.depth_mm = float(depth_mm)
        self.density_g_mm3 = float(density_g_mm3)
        self.tan_repose = float(tan_repose)
        self.cols = int(round(length_mm / CELL_MM))
        self.rows = int(round(width_mm / CELL_MM))
        self.cell_x_mm = self.length_mm / self.cols  # ~2 mm; exact fit of the inner length
        self.cell_y_mm = self.width_mm / self.rows
        self.h = np.zeros((self.rows, self.cols), dtype=np.float64)
        self.overflow_g = 0.0  # food that rose above the rim and fell out

    # --- geometry -------------------------------------------------------------
    @property
    def cell_area_mm2(self) -> float:
        return self.cell_x_mm * self.cell_y_mm

    def to_local(self, x_mm, y_mm):
        return np.asarray(x_mm, float) - self.inner_x_mm, np.asarray(y_mm, float) - self.inner_y_mm

    def contains(self, x_mm, y_mm) -> np.ndarray:
        """Whether cell-frame points lie inside the tray's inner rectangle."""
        lx, ly = self.to_local(x_mm, y_mm)
        return (lx >= 0) & (lx <= self.length_mm) & (ly >= 0) & (ly <= self.width_mm)

    def surface(self, lx, ly) -> np.ndarray:
        """Bilinear food height at tray-local points (vectorised; clamped at the walls)."""
        fc = np.clip(np.asarray(lx, float) / self.cell_x_mm - 0.5, 0.0, self.cols - 1.0)
        fr = np.clip(np.asarray(ly, float) / self.cell_y_mm - 0.5, 0.0, self.rows - 1.0)
        c0 = np.minimum(fc.astype(np.intp), self.cols - 2)
        r0 = np.minimum(fr.astype(np.intp), self.rows - 2)
        tc = fc - c0
        tr = fr - r0
        h = self.h
        top = h[r0, c0] * (1.0 - tc) + h[r0, c0 + 1] * tc
        bot = h[r0 + 1, c0] * (1.0 - tc) + h[r0 + 1, c0 + 1] * tc
        return top * (1.0 - tr) + bot * tr

    def coverage(self, lx0: float, lx1: float, ly0: float, ly1: float):
        """Area share of each cell covered by the rectangle [lx0, lx1] x [ly0, ly1].

        Returns (row0, col0, weights) with weights shaped (rows, cols) of the touched block."""
        c0 = max(0, int(np.floor(lx0 / self.cell_x_mm)))
        c1 = min(self.cols, int(np.ceil(lx1 / self.cell_x_mm)))
        r0 = max(0, int(np.floor(ly0 / self.cell_y_mm)))
        r1 = min(self.rows, int(np.ceil(ly1 / self.cell_y_mm)))
        if c1 <= c0 or r1 <= r0:
            return r0, c0, np.zeros((0, 0))
        xs = np.arange(c0, c1 + 1) * self.cell_x_mm
        ys = np.arange(r0, r1 + 1) * self.cell_y_mm
        wx = np.clip(np.minimum(xs[1:], lx1) - np.maximum(xs[:-1], lx0), 0, None) / self.cell_x_mm
        wy = np.clip(np.minimum(ys[1:], ly1) - np.maximum(ys[:-1], ly0), 0, None) / self.cell_y_mm
        return r0, c0, np.outer(wy, wx)

    # --- mass -----------------------------------------------------------------
    def volume_mm3(self) -> float:
        return float(self.h.sum()) * self.cell_area_mm2

    def mass_g(self) -> float:
        return self.volume_mm3() * self.density_g_mm3

    def collapse(self, r0: int, r1: int, c0: int, c1: int) -> bool:
        """Let unstable material slide down after a disturbance of cells [r0:r1, c0:c1];
        volume is conserved. Works on a window around the disturbance (the rest of the
        tray was stable), widening it if the flow reaches the window's edge, and falls back
        to the whole tray last. Returns True when a window sufficed."""
        for margin in COLLAPSE_MARGINS_CELLS:
            if self._collapse_window(r0, r1, c0, c1, margin):
                return True
        full = np.zeros(self.h.shape, dtype=bool)
        full[r0:r1, c0:c1] = True
        collapse(self.h, self.tan_repose, self.cell_x_mm, self.cell_y_mm, full)
        return False

    def _collapse_window(self, r0: int, r1: int, c0: int, c1: int, margin: int) -> bool:
        wr = min(self.rows, (r1 - r0) + 2 * margin)
        wc = min(self.cols, (c1 - c0) + 2 * margin)
        top = int(np.clip((r0 + r1) // 2 - wr // 2, 0, self.rows - wr))
        left = int(np.clip((c0 + c1) // 2 - wc // 2, 0, self.cols - wc))
        view = self.h[top : top + wr, left : left + wc]
        basin = np.zeros(view.shape, dtype=bool)
        basin[max(0, r0 - top) : r1 - top, max(0, c0 - left) : c1 - left] = True
        before = view.copy()
        collapse(view, self.tan_repose, self.cell_x_mm, self.cell_y_mm, basin)
        changed = np.abs(view - before) > 1e-9
        edges = (
            top > 0 and changed[0].any(),
            top + wr < self.rows and changed[-1].any(),
            left > 0 and changed[:, 0].any(),
            left + wc < self.cols and changed[:, -1].any(),
        )
        if any(edges):
            view[:] = before
            return False
        return True

    def deposit(self, lx: float, ly: float, mass_g: float) -> float:
        """Drop `mass_g` at (lx, ly): it forms a cone at the angle of repose on the surface,
        against a wall if it lands near one (walls are closed). Returns the mass placed;
        what would rise above the rim falls out of the tray (`overflow_g`)."""
        if mass_g <= 0.0:
            return 0.0
        lost = deposit_cone(self.h, mass_g / self.density_g_mm3, lx / self.cell_x_mm - 0.5,
                            ly / self.cell_y_mm - 0.5, self.tan_repose, self.cell_x_mm,
                            self.cell_y_mm, self.depth_mm)
        lost_g = lost * self.density_g_mm3
        self.overflow_g += lost_g
        return mass_g - lost_g


def pour(tray: Tray, mass_g: float, piles: int, rng: np.random.Generator) -> None:
    """Fill `tray` with `mass_g` of food poured as `piles` uneven heaps on a thin layer.

    Each heap is a cone with a slope a little below the angle of repose (so it stands)
    at a random place, with a random share of the food; a coarse random undulation
    makes the layer between them uneven. The common apex offset is found by bisection so
    the poured volume is exactly `mass_g` (then scaled to the last gram)."""
    vol = mass_g / tray.density_g_mm3
    ys, xs = np.mgrid[0 : tray.rows, 0 : tray.cols]
    x = (xs + 0.5) * tray.cell_x_mm
    y = (ys + 0.5) * tray.cell_y_mm
    slope = tray.tan_repose * rng.uniform(0.55, 0.9, size=piles)
    cx = rng.uniform(0.1, 0.9, size=piles) * tray.length_mm
    cy = rng.uniform(0.15, 0.85, size=piles) * tray.width_mm
    weight = rng.uniform(0.0, 25.0, size=piles)  # relative apex heights
    # undulating base layer: a few random low-frequency waves
    base = np.zeros_like(x)
    for _ in range(4):
        kx, ky = rng.uniform(-1, 1, 2) * 2 * np.pi / rng.uniform(120, 400)
        base += rng.uniform(2.0, 6.0) * np.sin(kx * x + ky * y + rng.uniform(0, 2 * np.pi))

    dists = [np.hypot(x - cx[k], y - cy[k]) for k in range(piles)]

    def shape(offset: float) -> np.ndarray:
        cones = np.full_like(x, -np.inf)
        for k in range(piles):
            cones = np.maximum(cones, offset + weight[k] - slope[k] * dists[k])
        raw = np.clip(np.maximum(cones, 0.4 * offset + base), 0.0, tray.depth_mm * 0.8)
        return lower_envelope(raw, tray.tan_repose, tray.cell_x_mm, tray.cell_y_mm)

    lo, hi = 0.0, tray.depth_mm
    for _ in range(22):
        mid = 0.5 * (lo + hi)
        if shape(mid).sum() * tray.cell_area_mm2 < vol:
            lo = mid
        else:
            hi = mid
    h = shape(hi)
    total = h.sum() * tray.cell_area_mm2
    # the bisection leaves < 1e-4 of the volume: scale it away (slopes change by as little)
    if total > 0:
        tray.h[:] = h * (vol / total)
    else:
        tray.h[:] = vol / (tray.rows * tray.cols * tray.cell_area_mm2)
