"""Granular flow on a height field: mass-conserving relaxation to the angle of repose.

A surface is stable when no neighbour-to-neighbour slope (axes and diagonals) exceeds
t = tan(angle of repose). Two exact, vectorised operations keep the trays stable:

* `lower_envelope(h)`: the highest stable surface below h,
      low(p) = min_q [ h(q) + t * d8(p, q) ]
  with d8 the octagonal (8-neighbour chamfer) distance inside the tray. It is computed
  exactly with eight 1-D running-minimum passes (x, y and both diagonals, each way):
  along a line, min_j [h_j + t|i - j|] = min(cummin(h - t i) + t i, the same reversed).
  Walls are closed boundaries: no path leaves the tray.

* `collapse(h)` (after a grasp): material above the envelope, e = h - low, slides down
  into the basin it overhangs (the cells it left plus the disturbed footprint) and fills
  it like a liquid to the level L with  sum over the basin of max(0, L - low) = sum(e).
  The result max(low, L) is again stable (a maximum of stable surfaces) and holds exactly
  the same volume: a grasp hole becomes a conical crater at the angle of repose with a
  flat floor. A couple of rounds settle any step the pond leaves at its edge.

* `deposit_cone(h, ...)` (a place): a released load forms a cone at the angle of repose
  on top of the surface, f = max(h, A - t * r), with the apex A found by bisection so the
  added volume is the placed volume (the last rounding is scaled away exactly).

Written by hand in NumPy: no maintained library does height-field granular flow, and
these exact projections are ~100x faster than iterating a local toppling rule (which
needs thousands of sweeps to creep the last fraction of a millimetre down a long slope).
`relax_iterative` (the classic toppling rule) is kept as a cross-check in the tests.
"""

from __future__ import annotations

import numpy as np

SQRT2 = float(np.sqrt(2.0))


def _line_env(a: np.ndarray, step: float, axis: int) -> np.ndarray:
    n = a.shape[axis]
    shape = [1] * a.ndim
    shape[axis] = n
    ramp = (np.arange(n, dtype=a.dtype) * step).reshape(shape)
    fwd = np.minimum.accumulate(a - ramp, axis=axis) + ramp
    rev = np.flip(a, axis=axis)
    bwd = np.flip(np.minimum.accumulate(rev - ramp, axis=axis) + ramp, axis=axis)
    return np.minimum(fwd, bwd)


def _skew_index(rows: int, cols: int, anti: bool) -> np.ndarray:
    r, c = np.mgrid[0:rows, 0:cols]
    shifted = c + r if anti else c - r + (rows - 1)
    return (r * (cols + rows - 1) + shifted).ravel()


_SKEW_CACHE: dict[tuple[int, int, bool], np.ndarray] = {}


def _diag_env(h: np.ndarray, step: float, anti: bool) -> np.ndarray:
    rows, cols = h.shape
    key = (rows, cols, anti)
    idx = _SKEW_CACHE.get(key)
    if idx is None:
        idx = _SKEW_CACHE.setdefault(key, _skew_index(rows, cols, anti))
    sk = np.full((rows, cols + rows - 1), np.inf)
    sk.flat[idx] = h.ravel()
    env = _line_env(sk, step, axis=0)
    return env.flat[idx].reshape(rows, cols)


def lower_envelope(h: np.ndarray, tan_repose: float, cell_x_mm: float,
                   cell_y_mm: float) -> np.ndarray:
    """The highest surface below `h` whose slopes nowhere exceed `tan_repose`."""
    g = _line_env(h, tan_repose * cell_x_mm, axis=1)
    g = _line_env(g, tan_repose * cell_y_mm, axis=0)
    diag = tan_repose * float(np.hypot(cell_x_mm, cell_y_mm))
    g = _diag_env(g, diag, anti=False)
    g = _diag_env(g, diag, anti=True)
    return np.minimum(g, h)


def _fill_level(values: np.ndarray, volume: float) -> float:
    """Level L with sum(max(0, L - values)) == volume (values in cell-height units)."""
    a = np.sort(values)
    csum = np.cumsum(a)
    k = np.arange(1, a.size + 1)
    need = k * a - csum  # volume to raise the k lowest cells to the k-th value
    j = int(np.searchsorted(need, volume, side="right"))  # cells 0..j-1 get filled
    j = max(1, min(j, a.size))
    return float((volume + csum[j - 1]) / j)


def collapse(h: np.ndarray, tan_repose: float, cell_x_mm: float, cell_y_mm: float,
             basin: np.ndarray | None = None, rounds: int = 2, tol_mm: float = 1e-9) -> bool:
    """Let the unstable parts of `h` (mm, in place) slide into their basin.

    Two rounds of pond filling, then a final exact clean-up: whatever still stands above
    the envelope is cut and re-deposited as a small cone at the lowest point of the basin.
    Returns True."""
    region = np.zeros(h.shape, dtype=bool) if basin is None else basin.copy()
    f = h.copy()
    total = float(f.sum())
    stable = False
    for _ in range(rounds):
        low = lower_envelope(f, tan_repose, cell_x_mm, cell_y_mm)
        excess = f - low
        moved = excess > tol_mm
        if not moved.any():
            stable = True  # f is its own envelope
            break
        region |= moved
        # the foot of the slope: one cell around the cut region
        grown = region.copy()
        grown[1:, :] |= region[:-1, :]
        grown[:-1, :] |= region[1:, :]
        grown[:, 1:] |= region[:, :-1]
        grown[:, :-1] |= region[:, 1:]
        region = grown
        volume = float(excess[moved].sum())
        level = _fill_level(low[region], volume)
        low[region] = np.maximum(low[region], level)
        f = low
    if not stable:
        f = lower_envelope(f, tan_repose, cell_x_mm, cell_y_mm)
    rest = float(total - f.sum())  # what is left over, including rounding
    if rest > tol_mm:
        masked = np.where(region, f, np.inf) if region.any() else f
        r, c = np.unravel_index(int(np.argmin(masked)), f.shape)
        deposit_cone(f, rest * cell_x_mm * cell_y_mm, float(c), float(r), tan_repose,
                     cell_x_mm, cell_y_mm, np.inf)
    elif rest != 0.0 and region.any():
        f[region] += rest / region.sum()  # rounding residue (< 1e-9 mm)
    h[:] = f
    return True


def deposit_cone(h: np.ndarray, volume_mm3: float, col: float, row: float, tan_repose: float,
                 cell_x_mm: float, cell_y_mm: float, max_height: float) -> float:
    """Add a cone of `volume_mm3` centred at fractional cell (col, row); returns the volume
    that did not fit below `max_height` (the rim), which the caller counts as spilled."""
    rows, cols = h.shape
    area = cell_x_mm * cell_y_mm
    target = volume_mm3 / area  # in cell-height units
    if target <= 0.0:
        return 0.0
    # a window for the cone: 1.6 x the radius of the same cone on a flat floor, widened
    # (and the deposit redone) whenever the cone still reaches the window's edge
    reach = 1.6 * (3.0 * volume_mm3 / (np.pi * tan_repose)) ** (1 / 3) + 6.0
    while True:
        lost = _deposit_in_window(h, target, col, row, tan_repose, cell_x_mm, cell_y_mm,
                                  max_height, reach)
        if lost is not None:
            return lost
        reach *= 2.0


def _deposit_in_window(h: np.ndarray, target: float, col: float, row: float,
                       tan_repose: float, cell_x_mm: float, cell_y_mm: float,
                       max_height: float, reach: float) -> float | None:
    rows, cols = h.shape
    area = cell_x_mm * cell_y_mm
    rc = int(reach / cell_x_mm) + 2
    rr = int(reach / cell_y_mm) + 2
    r0, r1 = max(0, int(row) - rr), min(rows, int(row) + rr + 1)
    c0, c1 = max(0, int(col) - rc), min(cols, int(col) + rc + 1)
    sub = h[r0:r1, c0:c1]
    xs = (np.arange(c0, c1) - col) * cell_x_mm
    ys = (np.arange(r0, r1) - row) * cell_y_mm
    dist = np.hypot(ys[:, None], xs[None, :])
    cone = -tan_repose * dist

    base = float(sub.sum())

    def added(apex: float) -> float:
        return float(np.maximum(sub, apex + cone).sum()) - base

    lo = float(sub.min())
    hi = float(sub.max()) + target + tan_repose * dist.max() + 1.0
    for _ in range(32):
        mid = 0.5 * (lo + hi)
        if added(mid) < target:
            lo = mid
        else:
            hi = mid
    new = np.maximum(sub, hi + cone)
    add = new - sub
    whole = r0 == 0 and c0 == 0 and r1 == rows and c1 == cols
    touches = (
        (r0 > 0 and add[0].any()) or (r1 < rows and add[-1].any())
        or (c0 > 0 and add[:, 0].any()) or (c1 < cols and add[:, -1].any())
    )
    if touches and not whole:
        return None
    total = add.sum()
    if total > 0:
        add *= target / total  # exact volume; shape error < 1e-9
    sub += add
    over = sub > max_height
    lost = 0.0
    if over.any():
        lost = float((sub[over] - max_height).sum()) * area
        sub[over] = max_height
    return lost


def max_slope(h: np.ndarray, cell_x_mm: float, cell_y_mm: float | None = None) -> float:
    """Largest neighbour-to-neighbour slope (rise over run), axes and diagonals."""
    cy = cell_x_mm if cell_y_mm is None else cell_y_mm
    d = float(np.hypot(cell_x_mm, cy))
    s = [
        np.abs(np.diff(h, axis=1)).max(initial=0.0) / cell_x_mm,
        np.abs(np.diff(h, axis=0)).max(initial=0.0) / cy,
        np.abs(h[1:, 1:] - h[:-1, :-1]).max(initial=0.0) / d,
        np.abs(h[1:, :-1] - h[:-1, 1:]).max(initial=0.0) / d,
    ]
    return float(max(s))


def relax_iterative(h: np.ndarray, tan_repose: float, cell_mm: float, sweeps: int,
                    rate: float = 0.125) -> None:
    """The classic local toppling rule (reference for tests): each sweep moves `rate` of
    every edge's excess slope downhill; conservative, h >= 0 for rate <= 1/8."""
    t_axis = tan_repose * cell_mm
    t_diag = tan_repose * cell_mm * SQRT2
    pairs = (
        ((slice(None), slice(None, -1)), (slice(None), slice(1, None)), t_axis),
        ((slice(None, -1), slice(None)), (slice(1, None), slice(None)), t_axis),
        ((slice(None, -1), slice(None, -1)), (slice(1, None), slice(1, None)), t_diag),
        ((slice(None, -1), slice(1, None)), (slice(1, None), slice(None, -1)), t_diag),
    )
    for _ in range(sweeps):
        fluxes = []
        for a, b, crit in pairs:
            d = h[b] - h[a]
            q = np.copysign(np.maximum(np.abs(d) - crit, 0.0), d) * rate
            fluxes.append((a, b, q))
        for a, b, q in fluxes:
            h[a] += q
            h[b] -= q
