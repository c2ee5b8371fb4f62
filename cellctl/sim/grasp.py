"""The grasp model: what a two-finger parallel gripper closing with its tip at z captures.

Geometry (fixed orientation): the fingers close along x. Open, they span `SPAN_MM` (70 mm,
twice the cell's 35 mm edge margin) and are `WIDTH_MM` (64 mm) wide along y; the
footprint is that 70 x 64 mm rectangle centred on the grasp point. Curved fingers hold
material up to `HOLD_MM` above the tip, and the closed gripper holds at most `CAP_CM3` (140 cm3).

For tip height z_t = max(z, FLOOR_MM) and the food surface h(x, y) in the footprint F:

    V      = integral over F of clip(h - z_t, 0, HOLD_MM) dA               (swept volume)
    V_held = V / (1 + (V / V_cap)^4)^(1/4),  V_cap = CAP_CM3 * (1 + compressibility)
    eta    = efficiency * (1 - slope_loss * min(s, 1.5)^2)
    m_exp  = density * eta * V_held * (1 - P_break * breakage_loss / 2)

with s the footprint's best-fit plane slope over tan(angle of repose). The aleatoric
noise is relative and grows with what the camera sees:

    sigma = base + n_slope * min(s, 1.5)^2 + n_rim * min(rim, 1.5) + n_wall * wall
            + n_shallow * shallow

    rim     = RMS residual of the surface about its best-fit plane in F / RIM_MM
              (hole rims, pile edges, ridges)
    wall    = exp(-d / WALL_MM), d = gap between the footprint and the nearest wall
    shallow = clip(1 - (h_c - FLOOR_MM) / (grasp depth + 10 mm), 0, 1), h_c food height at
              the grasp point (food shallower than the insertion depth: fingers scrape)

The captured mass is m_exp * exp(sigma * eps - sigma^2 / 2), eps ~ N(0, 1) (log-normal:
positive, mean m_exp), times a breakage loss for peanuts, and never more than the
material that was really swept. Everything the fingers swept but did not keep falls back
into the tray at the grasp point; nothing is lost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellctl.sim.food import Food
from cellctl.sim.tray import Tray

SPAN_MM = 70.0  # opening along x
WIDTH_MM = 64.0  # finger width along y
HOLD_MM = 45.0  # material above this height over the tip slides off the closed fingers
CAP_CM3 = 140.0 # volume the closed fingers hold
FLOOR_MM = 1.0  # the fingertips stop this far above the tray floor
RIM_MM = 12.0 # roughness that counts as a full "rim"
WALL_MM = 12.0  # decay length of the wall effect
DEFAULT_DEPTH_MM = 20.0


class _Sampler:
    """Footprint sample points, one per height-field cell pitch, for one tray shape.

    With the sample pitch equal to the cell pitch, every sample of a candidate shares the
    same sub-cell offset, so the bilinear surface under the whole footprint is one block
    copy (a sliding-window view of the edge-padded field) and two interpolation passes."""

    def __init__(self, tray: Tray) -> None:
        self.nx = int(round(SPAN_MM / tray.cell_x_mm))
        self.ny = int(round(WIDTH_MM / tray.cell_y_mm))
        self.dx = ((np.arange(self.nx) - (self.nx - 1) / 2) * tray.cell_x_mm).astype(np.float32)
        self.dy = ((np.arange(self.ny) - (self.ny - 1) / 2) * tray.cell_y_mm).astype(np.float32)
        self.sxx = float((self.dx.astype(np.float64) ** 2).sum() * self.ny)
        self.syy = float((self.dy.astype(np.float64) ** 2).sum() * self.nx)
        self.pad = max(self.nx, self.ny) // 2 + 3
        self.area = tray.cell_x_mm * tray.cell_y_mm


_SAMPLERS: dict[tuple[int, int, float, float], _Sampler] = {}


def _sampler(tray: Tray) -> _Sampler:
    key = (tray.rows, tray.cols, tray.cell_x_mm, tray.cell_y_mm)
    if key not in _SAMPLERS:
        _SAMPLERS[key] = _Sampler(tray)
    return _SAMPLERS[key]


def _footprint_heights(tray: Tray, sp: _Sampler, lx: np.ndarray, ly: np.ndarray):
    """Bilinear surface at every footprint sample, (n, ny, nx) float32, and the inside mask."""
    pad = sp.pad
    hp = np.pad(tray.h.astype(np.float32), pad, mode="edge")
    fc0 = lx / tray.cell_x_mm - 0.5 - (sp.nx - 1) / 2  # fractional cell of the first sample
    fr0 = ly / tray.cell_y_mm - 0.5 - (sp.ny - 1) / 2
    fc0 = np.clip(fc0, -pad + 1, tray.cols + pad - sp.nx - 2)
    fr0 = np.clip(fr0, -pad + 1, tray.rows + pad - sp.ny - 2)
    c0 = np.floor(fc0).astype(np.intp)
    r0 = np.floor(fr0).astype(np.intp)
    tc = (fc0 - c0).astype(np.float32)[:, None, None]
    tr = (fr0 - r0).astype(np.float32)[:, None, None]
    win = np.lib.stride_tricks.sliding_window_view(hp, (sp.ny + 1, sp.nx + 1))
    b = win[r0 + pad, c0 + pad]  # (n, ny+1, nx+1) copy
    bx = b[:, :, :-1] + tc * (b[:, :, 1:] - b[:, :, :-1])
    hs = bx[:, :-1, :] + tr * (bx[:, 1:, :] - bx[:, :-1, :])
    px = lx[:, None] + sp.dx[None, :]
    py = ly[:, None] + sp.dy[None, :]
    inx = (px >= 0) & (px <= tray.length_mm)
    iny = (py >= 0) & (py <= tray.width_mm)
    return hs, inx, iny


@dataclass(frozen=True)
class GraspFeatures:
    """Per-candidate quantities of the grasp model (arrays of the candidates' shape)."""

    expected_g: np.ndarray
    noise_rel: np.ndarray  # relative std of the log-normal noise
    noise_std_g: np.ndarray  # std of the outcome in grams
    swept_cm3: np.ndarray
    slope: np.ndarray  # plane slope / tan(repose)
    rim: np.ndarray
    wall: np.ndarray
    shallow: np.ndarray
    break_prob: np.ndarray
    tip_z: np.ndarray
    surface_z: np.ndarray


def features(
    tray: Tray, food: Food, lx: np.ndarray, ly: np.ndarray, tip_z: np.ndarray
) -> GraspFeatures:
    """The grasp model at tray-local points (lx, ly) with fingertips at `tip_z` (vectorised).

    Noise-free and without side effects; this is also the oracle."""
    lx = np.atleast_1d(np.asarray(lx, float))
    ly = np.atleast_1d(np.asarray(ly, float))
    shape = np.broadcast_shapes(lx.shape, ly.shape, np.shape(tip_z))
    lx = np.broadcast_to(lx, shape).ravel()
    ly = np.broadcast_to(ly, shape).ravel()
    tz = np.maximum(np.broadcast_to(np.asarray(tip_z, float), shape).ravel(), FLOOR_MM)
    sp = _sampler(tray)
    hs, inx, iny = _footprint_heights(tray, sp, lx, ly)
    hc = tray.surface(lx, ly)
    col = np.clip(hs - tz.astype(np.float32)[:, None, None], 0.0, HOLD_MM)
    col_x = col.sum(axis=2, where=inx[:, None, :]) if not inx.all() else col.sum(axis=2)
    swept = (col_x * iny).sum(axis=1).astype(np.float64) * sp.area / 1000.0  # cm3
    cap = CAP_CM3 * (1.0 + food.compressibility)
    held = swept / (1.0 + (swept / cap) ** 4) ** 0.25
    # best-fit plane over the footprint; the basis (1, dx, dy) is orthogonal on the grid
    n_s = sp.nx * sp.ny
    rows_sum = hs.sum(axis=2)  # (n, ny)
    total = rows_sum.sum(axis=1).astype(np.float64)
    mean = total / n_s
    gx = (hs @ sp.dx).sum(axis=1).astype(np.float64) / sp.sxx
    gy = (rows_sum @ sp.dy).astype(np.float64) / sp.syy
    sq = np.einsum("nij,nij->n", hs, hs, dtype=np.float64)
    resid2 = sq - n_s * mean**2 - gx**2 * sp.sxx - gy**2 * sp.syy
    rough = np.sqrt(np.maximum(resid2, 0.0) / n_s)
    s = np.minimum(np.hypot(gx, gy) / food.tan_repose, 1.5)
    rim = np.minimum(rough / RIM_MM, 1.5)
    gap = np.minimum.reduce(
        [
            lx - SPAN_MM / 2,
            tray.length_mm - lx - SPAN_MM / 2,
            ly - WIDTH_MM / 2,
            tray.width_mm - ly - WIDTH_MM / 2,
        ]
    )
    wall = np.exp(-np.maximum(gap, 0.0) / WALL_MM)
    shallow = np.clip(1.0 - (hc - FLOOR_MM) / (DEFAULT_DEPTH_MM + 10.0), 0.0, 1.0)
    eta = food.efficiency * (1.0 - food.slope_loss * s**2)
    # peanuts: an overfilled gripper squeezes kernels until some break and fall out
    fill = held / cap
    p_break = food.breakage_prob * np.clip((fill - 0.7) / 0.4, 0.0, 1.0)
    loss = food.breakage_loss
    base = food.density_g_cm3 * eta * held
    expected = base * (1.0 - p_break * loss / 2.0)
    sigma = (
        food.noise_base
        + food.noise_slope * s**2
        + food.noise_rim * rim
        + food.noise_wall * wall
        + food.noise_shallow * shallow
    )
    var_break = p_break * loss**2 / 3.0 - (p_break * loss / 2.0) ** 2
    rel_var = (np.exp(sigma**2) - 1.0) + var_break
    std = base * np.sqrt(rel_var)

    def out(a):
        return a.reshape(shape)

    return GraspFeatures(
        expected_g=out(expected),
        noise_rel=out(sigma),
        noise_std_g=out(std),
        swept_cm3=out(swept),
        slope=out(s),
        rim=out(rim),
        wall=out(wall),
        shallow=out(shallow),
        break_prob=out(p_break),
        tip_z=out(tz),
        surface_z=out(hc),
    )


@dataclass(frozen=True)
class Capture:
    captured_g: float
    expected_g: float
    noise_std_g: float
    spilled_g: float  # swept but not kept: fell back into the tray
    broke: bool


def execute(tray: Tray, food: Food, lx: float, ly: float, tip_z: float,
            rng: np.random.Generator) -> Capture:
    """Close the gripper in `tray`: remove what it keeps, let the rest fall back, relax.

    Draws exactly three random numbers from `rng` per call (noise, break, break share) so
    the sequence of outcomes depends only on the sequence of grasps."""
    f = features(tray, food, np.array([lx]), np.array([ly]), np.array([tip_z]))
    eps, u_break, u_share = rng.standard_normal(), rng.random(), rng.random()
    tz = float(f.tip_z[0])
    # the swept material, cell by cell, with sub-cell coverage of the footprint
    r0, c0, w = tray.coverage(lx - SPAN_MM / 2, lx + SPAN_MM / 2,
                              ly - WIDTH_MM / 2, ly + WIDTH_MM / 2)
    if w.size == 0:
        return Capture(0.0, 0.0, 0.0, 0.0, False)
    block = tray.h[r0 : r0 + w.shape[0], c0 : c0 + w.shape[1]]
    column = np.clip(block - tz, 0.0, HOLD_MM) * w
    avail_g = float(column.sum()) * tray.cell_area_mm2 * tray.density_g_mm3
    sigma = float(f.noise_rel[0])
    eta = food.efficiency * (1.0 - food.slope_loss * float(f.slope[0]) ** 2)
    cap = CAP_CM3 * (1.0 + food.compressibility)
    held = float(f.swept_cm3[0]) / (1.0 + (float(f.swept_cm3[0]) / cap) ** 4) ** 0.25
    mass = food.density_g_cm3 * eta * held * float(np.exp(sigma * eps - 0.5 * sigma**2))
    broke = bool(u_break < float(f.break_prob[0]))
    if broke:
        mass *= 1.0 - food.breakage_loss * u_share
    mass = float(min(max(mass, 0.0), avail_g))
    if avail_g <= 0.0:
        return Capture(0.0, float(f.expected_g[0]), float(f.noise_std_g[0]), 0.0, broke)
    # remove the swept column, keep `mass`, drop the rest back where it came from
    keep = mass / avail_g
    block -= column * keep
    spilled = avail_g - mass
    tray.collapse(r0, r0 + w.shape[0], c0, c0 + w.shape[1])
    return Capture(mass, float(f.expected_g[0]), float(f.noise_std_g[0]), spilled, broke)
