"""Granular flow: mass-conserving relaxation of a height field to the angle of repose.

The classic height-field sand model: wherever the height difference between two
neighbouring cells (4-neighbours and diagonals) exceeds the critical difference
`tan(repose) * distance`, a share of the excess moves downhill across that edge. Every
flux is added to one cell and subtracted from its neighbour, so the total volume is
conserved to floating-point rounding. Tray walls are closed boundaries (no flux leaves
the array). Each edge carries at most `RATE` of its excess; with 8 neighbours and
RATE = 1/8 a cell can never give away more than it holds, so heights stay >= 0
(an exact guarantee, no clamping that would break conservation).

Written by hand in NumPy rather than taken from a library: no maintained package does
height-field avalanches, and the model is twenty lines of array arithmetic.

Speed: a grasp or a place disturbs only a small patch, so `relax` works on a window
around the disturbance and widens the window whenever material flows at its edge.
"""

from __future__ import annotations

import numpy as np

RATE = 0.125  # share of the excess moved per edge per iteration (<= 1/8 keeps h >= 0)
SQRT2 = float(np.sqrt(2.0))


def _step(h: np.ndarray, t_axis: float, t_diag: float) -> tuple[float, np.ndarray]:
    """One relaxation sweep in place; returns the largest excess and a per-cell activity map."""
    active = np.zeros(h.shape, dtype=bool)
    worst = 0.0
    # (slice of the first cell, slice of its neighbour, critical difference)
    pairs = (
        ((slice(None), slice(None, -1)), (slice(None), slice(1, None)), t_axis),
        ((slice(None, -1), slice(None)), (slice(1, None), slice(None)), t_axis),
        ((slice(None, -1), slice(None, -1)), (slice(1, None), slice(1, None)), t_diag),
        ((slice(None, -1), slice(1, None)), (slice(1, None), slice(None, -1)), t_diag),
    )
    fluxes = []
    for a, b, crit in pairs:
        d = h[b] - h[a]  # > 0: b is higher, material flows from b to a
        excess = np.abs(d) - crit
        if excess.size == 0:
            continue
        m = float(excess.max())
        if m <= 0.0:
            continue
        worst = max(worst, m)
        q = np.where(excess > 0.0, np.copysign(excess, d) * RATE, 0.0)
        fluxes.append((a, b, q))
    # Apply all fluxes after computing them (a Jacobi sweep: order-independent).
    for a, b, q in fluxes:
        h[a] += q
        h[b] -= q
        moving = q != 0.0
        active[a] |= moving
        active[b] |= moving
    return worst, active


def relax(
    h: np.ndarray,
    tan_repose: float,
    cell_mm: float,
    window: tuple[int, int, int, int] | None = None,
    tol_mm: float = 0.05,
    max_iter: int = 4000,
    grow: int = 12,
) -> int:
    """Relax `h` (mm, modified in place) until no slope exceeds the angle of repose by more
    than `tol_mm` per cell. `window` = (row0, row1, col0, col1) limits the work to a patch;
    it grows by `grow` cells on any side where material still flows at its edge.
    Returns the number of sweeps done."""
    rows, cols = h.shape
    r0, r1, c0, c1 = window if window is not None else (0, rows, 0, cols)
    r0, c0 = max(0, r0), max(0, c0)
    r1, c1 = min(rows, r1), min(cols, c1)
    t_axis = tan_repose * cell_mm + tol_mm
    t_diag = tan_repose * cell_mm * SQRT2 + tol_mm
    for it in range(1, max_iter + 1):
        sub = h[r0:r1, c0:c1]
        worst, active = _step(sub, t_axis, t_diag)
        if worst <= 0.0:
            return it
        # widen the window where the flow reaches an edge that is not a tray wall
        if r0 > 0 and active[0].any():
            r0 = max(0, r0 - grow)
        if r1 < rows and active[-1].any():
            r1 = min(rows, r1 + grow)
        if c0 > 0 and active[:, 0].any():
            c0 = max(0, c0 - grow)
        if c1 < cols and active[:, -1].any():
            c1 = min(cols, c1 + grow)
    return max_iter


def max_slope(h: np.ndarray, cell_mm: float) -> float:
    """Largest neighbour-to-neighbour slope (rise over run) in the field, axes and diagonals."""
    s = [
        np.abs(np.diff(h, axis=1)).max(initial=0.0) / cell_mm,
        np.abs(np.diff(h, axis=0)).max(initial=0.0) / cell_mm,
        np.abs(h[1:, 1:] - h[:-1, :-1]).max(initial=0.0) / (cell_mm * SQRT2),
        np.abs(h[1:, :-1] - h[:-1, 1:]).max(initial=0.0) / (cell_mm * SQRT2),
    ]
    return float(max(s))
