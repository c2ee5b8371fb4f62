"""Candidate grasp points inside the pick tray, on the dense network's 10 px lattice.

Two samplers: the paper's 45 x 20 grid over the tray's inner rectangle (less the edge
margin), ~1 cm apart, each point snapped to the nearest lattice pixel (at most 5 px away);
and every lattice-phase pixel at a chosen stride (stride 10 costs one dense pass, stride 5
four, stride 1 a hundred). Points are integer pixels (u, v).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.fcn import CENTRE_PX, LATTICE_PX

GRID_LONG, GRID_SHORT = 45, 20
PHASE = CENTRE_PX % LATTICE_PX     # lattice pixels: u % 10 == v % 10 == 5


@dataclass
class Candidates:
    u: np.ndarray   # int64 pixel columns
    v: np.ndarray   # int64 pixel rows

    def __len__(self) -> int:
        return len(self.u)


def _bilinear(corners: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    tl, tr, br, bl = corners
    s, t = s[..., None], t[..., None]
    return (1 - s) * (1 - t) * tl + s * (1 - t) * tr + s * t * br + (1 - s) * t * bl


def shrink(corners: np.ndarray, margin_px: float) -> np.ndarray:
    """The quadrilateral margin_px inside each side (corners clockwise from top-left)."""
    c = np.asarray(corners, np.float64).reshape(4, 2)
    width = 0.5 * (np.linalg.norm(c[1] - c[0]) + np.linalg.norm(c[2] - c[3]))
    height = 0.5 * (np.linalg.norm(c[3] - c[0]) + np.linalg.norm(c[2] - c[1]))
    if width <= 2 * margin_px or height <= 2 * margin_px:
        raise ValueError(f"tray region {width:.0f} x {height:.0f} px is smaller than twice "
                         f"the {margin_px:.0f} px edge margin")
    ms, mt = margin_px / width, margin_px / height
    s = np.array([ms, 1 - ms, 1 - ms, ms])
    t = np.array([mt, mt, 1 - mt, 1 - mt])
    return _bilinear(c, s, t)


def snap(values: np.ndarray) -> np.ndarray:
    """Nearest lattice pixel coordinate (≡ 5 mod 10)."""
    # round to 1e-6 first so float noise of the bilinear map cannot split a column on a tie
    steps = np.floor(np.round((np.asarray(values) - PHASE) / LATTICE_PX, 6) + 0.5)
    return (steps * LATTICE_PX + PHASE).astype(np.int64)


def inside(quad: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Points inside a convex quadrilateral given clockwise (image coordinates)."""
    ok = np.ones(np.shape(u), bool)
    for a, b in zip(quad, np.roll(quad, -1, axis=0), strict=True):
        cross = (b[0] - a[0]) * (v - a[1]) - (b[1] - a[1]) * (u - a[0])
        ok &= cross >= -1e-9
    return ok


def paper_grid(corners: np.ndarray, margin_px: float, n_long: int = GRID_LONG,
               n_short: int = GRID_SHORT) -> Candidates:
    """n_long x n_short points spread over the tray less its margin, the long side along the
    tray's long axis. The points span the margin quad shrunk by a further half lattice step,
    so snapping (<= 5 px per axis) keeps them inside the margin."""
    quad = shrink(corners, margin_px)
    spread = shrink(corners, margin_px + LATTICE_PX / 2)
    along_u = np.linalg.norm(quad[1] - quad[0]) >= np.linalg.norm(quad[3] - quad[0])
    nu, nv = (n_long, n_short) if along_u else (n_short, n_long)
    s, t = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv))
    pts = _bilinear(spread, s.ravel(), t.ravel())
    u, v = snap(pts[:, 0]), snap(pts[:, 1])
    keep = inside(quad, u, v)
    uv = np.unique(np.stack([u[keep], v[keep]], 1), axis=0)
    return Candidates(uv[:, 0].copy(), uv[:, 1].copy())


def strided(corners: np.ndarray, margin_px: float, stride_px: int,
            valid: np.ndarray | None = None) -> Candidates:
    """Every pixel at `stride_px` (starting on the lattice phase) inside the shrunk tray.

    valid: optional H x W mask (e.g. finite raw depth); pixels where it is False are left out.
    """
    if stride_px < 1:
        raise ValueError(f"stride must be at least 1 px, got {stride_px}")
    quad = shrink(corners, margin_px)
    lo, hi = np.floor(quad.min(0)), np.ceil(quad.max(0))
    u0 = lo[0] - ((lo[0] - PHASE) % stride_px)
    v0 = lo[1] - ((lo[1] - PHASE) % stride_px)
    uu, vv = np.meshgrid(np.arange(u0, hi[0] + 1, stride_px), np.arange(v0, hi[1] + 1, stride_px))
    u, v = uu.ravel().astype(np.int64), vv.ravel().astype(np.int64)
    keep = inside(quad, u, v)
    if valid is not None:
        h, w = valid.shape
        inb = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        keep &= inb
        keep[keep] = valid[v[keep], u[keep]]
    return Candidates(u[keep], v[keep])


def candidates_for(corners: np.ndarray, margin_px: float, stride_px: int = 0,
                   valid: np.ndarray | None = None) -> Candidates:
    """stride_px 0: the paper's 45 x 20 grid; otherwise every valid pixel at that stride."""
    if stride_px == 0:
        return paper_grid(corners, margin_px)
    return strided(corners, margin_px, stride_px, valid)
