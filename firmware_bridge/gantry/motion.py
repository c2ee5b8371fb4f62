"""Safe paths for the gantry, enforced in the bridge: limits checked, travel at safe height.

Pure: a move request becomes a list of waypoints, or is refused with the reason.
"""

from __future__ import annotations

from firmware_bridge.gantry.config import GantryConfig

Point = tuple[float, float, float]


class MoveRefused(ValueError):
    """A move the bridge will not make; the message says why, in words."""


def plan_path(current: Point, target: Point, cfg: GantryConfig) -> list[Point]:
    """Waypoints from `current` to `target`.

    A move that changes x or y (by more than the position window) first rises to the safe
    height (unless it is above it already), travels there, and only then goes down to the
    target height; a move in z alone goes straight. The target must be inside the travel
    limits; the current position need not be (a drive can be pushed outside by hand), but
    then the path is the straight recovery move up to safe height first.
    """
    reason = cfg.within_limits(target)
    if reason:
        raise MoveRefused(reason)
    window = cfg.position_window_mm
    travels = abs(target[0] - current[0]) > window or abs(target[1] - current[1]) > window
    if not travels:
        return [target] if abs(target[2] - current[2]) > window / 2 else []
    travel_z = max(cfg.safe_z_mm, current[2])
    path: list[Point] = []
    if current[2] < travel_z - window / 2:
        path.append((current[0], current[1], travel_z))
    path.append((target[0], target[1], travel_z))
    if abs(target[2] - travel_z) > window / 2:
        path.append(target)
    return path
