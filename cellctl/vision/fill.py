"""Depth without holes: a running average over repeated captures, then inpainting what is left.

A stereo camera misses different pixels in different captures, so averaging the
valid values of a few captures fills most holes (Algorithm 1: "while Depth.ContainsNaN:
RunningAverage"). Holes that stay (shadows) are filled by cv2.inpaint from their
surroundings, but only when they are few; otherwise the depth is not trusted.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

MIN_FILL_GAIN = 0.25  # another capture is worth it while the last one filled this share


class DepthAverager:
    """Running mean of the valid (finite) depth values of each pixel over captures."""

    def __init__(self) -> None:
        self._sum: np.ndarray | None = None
        self._count: np.ndarray | None = None
        self._holes = 0
        self.captures = 0
        self.hole_history: list[int] = []

    def add(self, depth_mm: np.ndarray) -> int:
        """Add one capture; returns the number of pixels still without any valid value."""
        depth = np.asarray(depth_mm, dtype=np.float32)
        if self._sum is None:
            self._sum = np.zeros(depth.shape, np.float64)
            self._count = np.zeros(depth.shape, np.int32)
        elif depth.shape != self._sum.shape:
            raise ValueError(f"capture is {depth.shape[1]} x {depth.shape[0]} px, earlier ones "
                             f"were {self._sum.shape[1]} x {self._sum.shape[0]} px")
        assert self._count is not None
        valid = np.isfinite(depth)
        np.add(self._sum, depth, out=self._sum, where=valid)   # no gather/scatter copies
        self._count += valid
        self._holes = int(self._count.size - np.count_nonzero(self._count))
        self.captures += 1
        self.hole_history.append(self._holes)
        return self._holes

    @property
    def holes(self) -> int:
        return 0 if self._count is None else self._holes

    @property
    def hole_fraction(self) -> float:
        return 0.0 if self._count is None else self.holes / self._count.size

    @property
    def improving(self) -> bool:
        """True when the last capture filled some holes (so another may fill more)."""
        return self.gaining(0.0)

    def gaining(self, min_gain: float) -> bool:
        """True when the last capture filled more than min_gain of the holes left before it.

        Holes that stay from capture to capture (shadows, steep slopes) are not filled by
        averaging; once captures stop paying off, inpainting has to do the rest.
        """
        h = self.hole_history
        return len(h) < 2 or (h[-1] < h[-2] and h[-1] <= (1.0 - min_gain) * h[-2])

    def mean(self) -> np.ndarray:
        if self._sum is None or self._count is None:
            raise ValueError("no capture added yet")
        with np.errstate(invalid="ignore", divide="ignore"):
            out = (self._sum / self._count).astype(np.float32)
        out[self._count == 0] = np.nan
        return out


def inpaint_depth(depth_mm: np.ndarray, radius_px: int = 3) -> np.ndarray:
    """Fill the NaN pixels of a float depth image from their surroundings (cv2.inpaint, Telea)."""
    depth = np.asarray(depth_mm, dtype=np.float32)
    holes = ~np.isfinite(depth)
    if not holes.any():
        return depth.copy()
    if holes.all():
        raise ValueError("the depth image has no valid pixel to inpaint from")
    src = np.where(holes, 0.0, depth).astype(np.float32)
    filled = cv2.inpaint(src, holes.astype(np.uint8), float(radius_px), cv2.INPAINT_TELEA)
    out = np.where(holes, filled, depth).astype(np.float32)
    # Telea can leave a hole pixel unset when it lies far from any valid one: fall back to
    # the nearest valid value along the row, then the median, so the result is finite.
    if not np.all(np.isfinite(out)):
        out[~np.isfinite(out)] = float(np.nanmedian(depth))
    return out


@dataclass
class FillResult:
    ok: bool
    depth_mm: np.ndarray | None
    captures: int
    holes_after_average: int
    hole_fraction: float
    inpainted: bool
    reason: str


def finish_fill(averager: DepthAverager, max_inpaint_fraction: float,
                radius_px: int = 3) -> FillResult:
    """Turn the averaged captures into a hole-free depth, or say why it cannot be trusted."""
    mean = averager.mean()
    holes, fraction = averager.holes, averager.hole_fraction
    if holes == 0:
        return FillResult(True, mean, averager.captures, 0, 0.0, False,
                          f"depth complete after {averager.captures} capture(s)")
    if fraction > max_inpaint_fraction:
        return FillResult(False, None, averager.captures, holes, fraction, False,
                          f"depth still has {100 * fraction:.1f} % holes after "
                          f"{averager.captures} capture(s) (at most "
                          f"{100 * max_inpaint_fraction:.1f} % may be inpainted)")
    return FillResult(True, inpaint_depth(mean, radius_px), averager.captures, holes, fraction,
                      True, f"depth averaged over {averager.captures} capture(s), "
                            f"{holes} px ({100 * fraction:.2f} %) inpainted")


def fill_depth(captures: Sequence[np.ndarray], max_captures: int = 5,
               max_inpaint_fraction: float = 0.05, radius_px: int = 3,
               min_gain: float = MIN_FILL_GAIN) -> FillResult:
    """The controller's FILL decision on captures already taken, for in-process callers.

    Captures are averaged in order until no hole is left, a capture fills no further
    hole, or max_captures are used; what is left is inpainted when it is few enough.
    """
    if not captures:
        raise ValueError("fill_depth needs at least one capture")
    averager = DepthAverager()
    for depth in captures[:max_captures]:
        averager.add(depth)
        if not needs_another_capture(averager, max_captures, min_gain):
            break
    return finish_fill(averager, max_inpaint_fraction, radius_px)


def needs_another_capture(averager: DepthAverager, max_captures: int,
                          min_gain: float = MIN_FILL_GAIN) -> bool:
    """FILL asks for another capture while holes remain, captures help, and tries are left."""
    return (averager.holes > 0 and averager.gaining(min_gain)
            and averager.captures < max_captures)
