"""Scale feedback: the scales' verdict on the planner's own recent plans corrects the
predictive distribution of the rules that read it (`p-success`).

A bundle is trained on the grasps of one stretch of the trays' life; later grasps meet
trays that have been dug into and poured onto, and a prior fitted on the first 50 grasps
misses them by a few per cent, about half the 5 % band of a light target. The cell weighs
every grasp it serves, so the planner keeps learning while it serves:

* every plan it answers for such a rule leaves its raw predicted mean under its grasp
  point (the last `MAX_PENDING`);
* when the controller publishes that grasp's result (`grasp_result_t`, both scales), the
  residual r = log((measured + M0) / (predicted + M0)) joins the last `grasps` residuals
  of that food and pick tray (a tray's own state is what drifts; a direction switch starts
  from the other tray's residuals);
* the correction is their shrunk mean b = sum(r) / (n + n0), clamped to +-`MAX_LOG`:
  with few grasps it stays near 0 (n0 pseudo-grasps of zero residual). Every candidate's
  mean becomes (m + M0) e^b - M0 and its std grows by the correction's standard error.

A result whose grasp point matches no plan this planner answered is ignored (nothing on the
bus can steer the planner by publishing results), as are spills and masses that are not
positive. A new bundle for the food forgets its residuals.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from models.physics import M0_G

MAX_PENDING = 16          # plans remembered while their grasps are under way
MAX_LOG = math.log(1.25)  # the correction never scales a prediction by more than +-25 %
DEFAULT_GRASPS = 20       # residuals kept per food and tray (recent state, not history)
DEFAULT_N0 = 3.0          # pseudo-grasps of zero residual behind the shrunk mean


@dataclass(frozen=True)
class Correction:
    log_factor: float     # b: means scale as (m + M0) e^b - M0
    se: float             # its standard error (log units)
    n: int                # residuals behind it

    def apply(self, mean: np.ndarray, std: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        base = np.asarray(mean, np.float64) + M0_G
        corrected = np.maximum(base * math.exp(self.log_factor) - M0_G, 0.0)
        return corrected, np.sqrt(np.asarray(std, np.float64) ** 2 + (base * self.se) ** 2)

    def words(self, tray: int) -> str:
        return (f"scale feedback x{math.exp(self.log_factor):.3f} from {self.n} grasp(s) of "
                f"tray {'ab'[tray]}")


NO_CORRECTION = Correction(0.0, 0.0, 0)


class ScaleFeedback:
    """Residuals of served grasps per (food, pick tray) and the correction they give."""

    def __init__(self, grasps: int = DEFAULT_GRASPS, n0: float = DEFAULT_N0) -> None:
        if grasps < 1 or not n0 >= 0:
            raise ValueError(f"scale feedback needs grasps >= 1 and n0 >= 0, got {grasps}, {n0}")
        self.grasps = int(grasps)
        self.n0 = float(n0)
        self._pending: collections.OrderedDict[tuple, float] = collections.OrderedDict()
        self._residuals: dict[tuple[str, int], collections.deque[float]] = {}
        self.used = 0
        self.ignored = 0

    @staticmethod
    def _key(food: str, tray: int, x_mm: float, y_mm: float) -> tuple:
        return (food, int(tray), round(float(x_mm), 1), round(float(y_mm), 1))

    def planned(self, food: str, tray: int, x_mm: float, y_mm: float, raw_mean_g: float
                ) -> None:
        """A plan was answered: remember its raw (uncorrected) predicted mean."""
        if not math.isfinite(raw_mean_g):
            return
        key = self._key(food, tray, x_mm, y_mm)
        self._pending.pop(key, None)
        self._pending[key] = float(raw_mean_g)
        while len(self._pending) > MAX_PENDING:
            self._pending.popitem(last=False)

    def observe(self, food: str, tray: int, x_mm: float, y_mm: float, measured_g: float,
                spill: bool) -> bool:
        """A grasp result; True when it was one of our plans and its residual counts."""
        if tray not in (0, 1) or not (math.isfinite(x_mm) and math.isfinite(y_mm)):
            self.ignored += 1
            return False
        raw = self._pending.pop(self._key(food, tray, x_mm, y_mm), None)
        if raw is None or spill or not (math.isfinite(measured_g) and measured_g > 0):
            self.ignored += 1
            return False
        residual = math.log((measured_g + M0_G) / (max(raw, 0.0) + M0_G))
        self._residuals.setdefault((food, int(tray)), collections.deque(
            maxlen=self.grasps)).append(residual)
        self.used += 1
        return True

    def correction(self, food: str, tray: int) -> Correction:
        res = self._residuals.get((food, int(tray)))
        if not res:
            return NO_CORRECTION
        r = np.asarray(res, np.float64)
        n = len(r)
        b = float(np.clip(r.sum() / (n + self.n0), -MAX_LOG, MAX_LOG))
        se = float(r.std() / math.sqrt(n + self.n0)) if n > 1 else 0.0
        return Correction(b, se, n)

    def forget(self, food: str) -> None:
        """A new bundle for `food`: its residuals described the old one."""
        for key in [k for k in self._residuals if k[0] == food]:
            del self._residuals[key]
        for key in [k for k in self._pending if k[0] == food]:
            del self._pending[key]
