"""The controller's decisions as pure functions.

No I/O and no clock here: the same inputs give the same decision in the controller
process on the line and in the in-process cell that the evaluation runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cellctl.vision.aruco import TrayRegion
from cellctl.vision.frames import Frame

TRAYS = ("a", "b")


def other_tray(tray: str) -> str:
    return "b" if tray == "a" else "a"


@dataclass(frozen=True)
class TrayChoice:
    tray: str | None          # None: no tray holds enough food
    switched: bool
    reason: str


def select_pick_tray(masses: dict[str, float], current: str | None,
                     threshold_g: float, threshold_fraction: float = 0.0) -> TrayChoice:
    """Algorithm 1's SelectTray / SwitchDirection.

    With no current tray, pick from the heavier one. Keep picking from the current tray
    until its food falls below the threshold, then switch to the other. A tray that has
    to be picked from but holds less than the threshold is no choice (tray None).

    The threshold is threshold_g, or threshold_fraction of the food in both trays when
    that is more: the last food of a tray lies thinner than a grasp reaches, so a fixed
    number of grams that suits one fill of the cell starves the grasps of another.
    """
    a, b = float(masses["a"]), float(masses["b"])
    threshold_g = pick_threshold_g(masses, threshold_g, threshold_fraction)
    if current is None:
        tray = "a" if a >= b else "b"
        if masses[tray] < threshold_g:
            return TrayChoice(None, False, f"both trays hold less than {threshold_g:.0f} g "
                                           f"(a {a:.0f} g, b {b:.0f} g): refill the cell")
        return TrayChoice(tray, False, f"tray a holds {a:.0f} g, tray b {b:.0f} g: picking "
                                       f"from the heavier tray {tray}")
    if masses[current] >= threshold_g:
        return TrayChoice(current, False, f"picking from tray {current} "
                                          f"({masses[current]:.0f} g)")
    nxt = other_tray(current)
    if masses[nxt] < threshold_g:
        return TrayChoice(None, False, f"both trays hold less than {threshold_g:.0f} g "
                                       f"(a {a:.0f} g, b {b:.0f} g): refill the cell")
    return TrayChoice(nxt, True, f"tray {current} is down to {masses[current]:.0f} g (below "
                                 f"{threshold_g:.0f} g): switching direction, picking from "
                                 f"tray {nxt} ({masses[nxt]:.0f} g)")


def pick_threshold_g(masses: dict[str, float], threshold_g: float,
                     threshold_fraction: float = 0.0) -> float:
    """The food a tray must hold to be picked from: threshold_g, or threshold_fraction of
    the food in both trays when that is more."""
    return max(float(threshold_g),
               float(threshold_fraction) * (float(masses["a"]) + float(masses["b"])))


def can_switch_to(masses: dict[str, float], current: str, threshold_g: float,
                  threshold_fraction: float = 0.0) -> bool:
    """Whether the other tray holds enough food to be picked from (select_pick_tray's
    threshold), so that a plan there may take over from the pick tray's."""
    return float(masses[other_tray(current)]) >= pick_threshold_g(masses, threshold_g,
                                                                   threshold_fraction)


def random_grasp_point(rng: np.random.Generator, region: TrayRegion,
                       margin_mm: float) -> tuple[float, float]:
    """A uniform random point of the tray's inner rectangle, margin_mm away from the walls."""
    x0, y0, x1, y1 = region.rect_mm
    if x1 - x0 <= 2 * margin_mm or y1 - y0 <= 2 * margin_mm:
        raise ValueError(f"tray {region.tray} is too small for an edge margin of {margin_mm} mm")
    return (float(rng.uniform(x0 + margin_mm, x1 - margin_mm)),
            float(rng.uniform(y0 + margin_mm, y1 - margin_mm)))


COLLECT_POLICIES = ("random", "explore")
# explore asks the planner for every EXPLORE_EVERY-th grasp only, the others stay random:
# explored grasps alone lean to unusual tray states (shallow food, full fingers) and a
# model fitted on them alone fits the ordinary states worse than one fitted on random ones
EXPLORE_EVERY = 2


def collect_rule(policy: str, collected: int, random_first: int) -> str:
    """Collect mode's rule for the next grasp: "random" (a uniform point, chosen here) or
    "explore" (asked of the planner), which the explore policy uses once `random_first`
    grasps of the run have been collected, for every EXPLORE_EVERY-th grasp."""
    if policy not in COLLECT_POLICIES:
        known = ", ".join(COLLECT_POLICIES)
        raise ValueError(f"unknown collect policy {policy!r} (known: {known})")
    explore = (policy == "explore" and collected >= random_first
               and (collected - random_first) % EXPLORE_EVERY == 0)
    return "explore" if explore else "random"


def grasp_height(frame: Frame, x_mm: float, y_mm: float, radius_px: int = 2) -> float:
    """Surface height (mm above the tray floor) at a point: median of a small window."""
    u, v = frame.mm_to_px(x_mm, y_mm)
    cu, cv = int(round(float(u))), int(round(float(v)))
    h, w = frame.shape
    if not (0 <= cu < w and 0 <= cv < h):
        raise ValueError(f"({x_mm:.1f}, {y_mm:.1f}) mm is outside the camera image")
    window = frame.depth_mm[max(cv - radius_px, 0):cv + radius_px + 1,
                            max(cu - radius_px, 0):cu + radius_px + 1]
    valid = window[np.isfinite(window)]
    if valid.size == 0:
        raise ValueError(f"no depth at ({x_mm:.1f}, {y_mm:.1f}) mm")
    return float(frame.camera_z_mm - np.median(valid))


def insertion_z(surface_mm: float, grasp_depth_mm: float, min_z_mm: float) -> float:
    """Where the open gripper goes: grasp_depth below the surface, never below min_z."""
    return max(surface_mm - grasp_depth_mm, min_z_mm)


@dataclass(frozen=True)
class Weighing:
    mass_g: float
    spill: bool
    reason: str


def grasped_mass(pick_delta_g: float, place_delta_g: float, spill_threshold_g: float) -> Weighing:
    """The grasped mass from both scales: two measurements of one grasp.

    When they agree within the threshold the mass is their mean. When they disagree,
    food was lost on the way (or fell back): the sample is flagged as a spill and the
    mass is what arrived in the place tray, which is what an order receives.
    """
    diff = pick_delta_g - place_delta_g
    if abs(diff) <= spill_threshold_g:
        return Weighing((pick_delta_g + place_delta_g) / 2.0, False,
                        f"pick tray lost {pick_delta_g:.0f} g, place tray gained "
                        f"{place_delta_g:.0f} g")
    return Weighing(place_delta_g, True,
                    f"spill: pick tray lost {pick_delta_g:.0f} g but place tray gained "
                    f"{place_delta_g:.0f} g (differ by {abs(diff):.0f} g > "
                    f"{spill_threshold_g:.0f} g)")


def success(measured_g: float, target_g: float, tolerance_pct: float) -> bool:
    """Success by the scales: within tolerance_pct % of the target."""
    if not (math.isfinite(measured_g) and math.isfinite(target_g)):
        return False
    return abs(measured_g - target_g) <= target_g * tolerance_pct / 100.0
