"""Targets, tolerances and the success judgement — by the scales, never by a prediction.

- Targets: mean - std, mean, mean + std of the grasp masses of the 1000-sample training
  set (the paper, Sec. VI-B), rounded to whole grams because the scales read whole grams
  and the paper's targets are whole grams (coffee 17/22/27 g, rice 45/60/75 g).
- Tolerance in grams: ceil(tol x target), the gram figures in the paper's column headers
  (coffee 22 g: 5 % -> 2 g, 10 % -> 3 g; rice 75 g: 5 % -> 4 g, 10 % -> 8 g).
- Success: |scale-measured grasp mass - target| <= tolerance in grams, where the
  measured mass is what the scales show (whole grams). The planner's prediction never
  enters the judgement: `judge` takes only the measured mass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TARGET_LABELS = ("mean-std", "mean", "mean+std")

# The paper's fixed targets (Table I: coffee and rice; Table II: oatmeal and peanuts).
PAPER_TARGETS_G: dict[str, tuple[float, ...]] = {
    "coffee": (17.0, 22.0, 27.0),
    "rice": (45.0, 60.0, 75.0),
    "oatmeal": (20.0,),
    "peanuts": (30.0,),
}


@dataclass(frozen=True)
class Target:
    label: str       # "mean-std", "mean", "mean+std" or "paper"
    grams: float     # whole grams


def data_targets(masses_g: np.ndarray) -> list[Target]:
    """Targets at mean - std, mean, mean + std of the given grasp masses (whole grams)."""
    masses = np.asarray(masses_g, dtype=np.float64)
    masses = masses[np.isfinite(masses)]
    if masses.size < 2:
        raise ValueError(f"need at least 2 finite grasp masses to set targets, got {masses.size}")
    mean = float(masses.mean())
    std = float(masses.std(ddof=1))
    values = (mean - std, mean, mean + std)
    return [Target(label, float(max(1.0, round(v)))) for label, v in zip(TARGET_LABELS, values,
                                                                         strict=True)]


def paper_targets(food: str) -> list[Target]:
    """The paper's fixed targets for a food, labelled like the data-derived ones."""
    grams = PAPER_TARGETS_G.get(food)
    if grams is None:
        raise ValueError(f"the paper has no fixed targets for food {food!r}; "
                         f"known: {', '.join(sorted(PAPER_TARGETS_G))}")
    labels = TARGET_LABELS if len(grams) == 3 else ("mean",)
    return [Target(label, g) for label, g in zip(labels, grams, strict=True)]


def tolerance_g(target_g: float, tol_pct: float) -> float:
    """The tolerance in whole grams: ceil(tol x target), as in the paper's headers."""
    if target_g <= 0 or tol_pct <= 0:
        raise ValueError(f"target and tolerance must be positive, got {target_g} g, {tol_pct} %")
    # round first so 5 % of 60 g (3.0000000000000004) stays 3 g
    return float(math.ceil(round(target_g * tol_pct / 100.0, 6)))


def judge(measured_g: float, target_g: float, tol_pct: float) -> bool:
    """Success of one attempt from the scale-measured grasp mass alone."""
    if not math.isfinite(measured_g):
        return False
    return abs(measured_g - target_g) <= tolerance_g(target_g, tol_pct) + 1e-9
