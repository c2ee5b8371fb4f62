"""Targets, tolerances and the success judgement — by the scales, never by a prediction.

- Targets: mean - std, mean, mean + std of the grasp masses of the 1000-sample training
  set (the paper, Sec. VI-B), rounded to whole grams because the scales read whole grams
  and the paper's targets are whole grams (coffee 17/22/27 g, rice 45/60/75 g).
- Success (`judge`): the paper's formula |measured - target| / target <= tol, by the
  controller's own `decisions.success`, so a served order and an evaluation attempt are
  judged alike. The measured mass is the controller's grasped mass from the two scales
  (whole-gram readings; the mean of the pick tray's drop and the place tray's gain).
  The planner's prediction never enters the judgement: `judge` takes only the measurement.
- The paper's column headers give gram tolerances that are ceil(tol x target) (coffee
  22 g: 5 % -> 2 g, 10 % -> 3 g; rice 75 g: 5 % -> 4 g), more lenient than the formula in
  its text (22 g at 5 % is 1.1 g). We judge by the formula and also report the header
  rule (`judge_header`) so both readings of the paper can be compared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cellctl.controller import decisions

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


def _check(target_g: float, tol_pct: float) -> None:
    if not (target_g > 0 and tol_pct > 0):
        raise ValueError(f"target and tolerance must be positive, got {target_g} g, {tol_pct} %")


def tolerance_g(target_g: float, tol_pct: float) -> float:
    """The band half-width of the paper's formula: tol x target, in grams."""
    _check(target_g, tol_pct)
    return round(target_g * tol_pct / 100.0, 6)


def header_tolerance_g(target_g: float, tol_pct: float) -> float:
    """The gram tolerance of the paper's column headers: ceil(tol x target)."""
    # round first so 5 % of 60 g (3.0000000000000004) stays 3 g
    return float(math.ceil(tolerance_g(target_g, tol_pct)))


def judge(measured_g: float, target_g: float, tol_pct: float) -> bool:
    """Success of one attempt from the scale-measured grasp mass alone (paper's formula)."""
    _check(target_g, tol_pct)
    return bool(decisions.success(measured_g, target_g, tol_pct))


def judge_header(measured_g: float, target_g: float, tol_pct: float) -> bool:
    """Success by the paper's header tolerances (ceil grams)."""
    if not math.isfinite(measured_g):
        return False
    return abs(measured_g - target_g) <= header_tolerance_g(target_g, tol_pct) + 1e-9
