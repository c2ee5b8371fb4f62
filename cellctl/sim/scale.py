"""A tray scale (A&D EW-i class): whole-gram display, settling after a load change, overload.

The pan carries the tray (`tare_g`, tared off at installation, so the display shows the
food) plus the food. A change of load starts a decaying oscillation

    offset(t) = A * exp(-(t - t0) / TAU_S) * cos(2 pi F_HZ (t - t0)),  A = 0.6 * |change| + 2 g

and the scale reports unstable until `SETTLE_S` has passed and the oscillation is below
half a display step; the display is the load rounded to `resolution_g`. Beyond
`capacity_g` (gross, tray included) it reports overload.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TAU_S = 0.35
F_HZ = 2.5
SETTLE_S = 0.8
STABLE_BAND_DIVS = 0.5


@dataclass(frozen=True)
class ScaleState:
    displayed_g: float  # net load rounded to the display resolution
    stable: bool
    overload: bool


class ScaleModel:
    def __init__(self, capacity_g: float = 12000.0, tare_g: float = 1400.0,
                 resolution_g: float = 1.0) -> None:
        if not capacity_g > 0 or not resolution_g > 0 or not tare_g >= 0:
            raise ValueError("scale: capacity and resolution must be > 0, tare >= 0")
        self.capacity_g = float(capacity_g)
        self.tare_g = float(tare_g)
        self.resolution_g = float(resolution_g)
        self.zero_offset_g = 0.0  # set by zero()/tare commands (Z / T)
        self._food_g = 0.0
        self._t0 = -1e9
        self._amp = 0.0

    def update(self, food_mass_g: float, sim_time_s: float) -> None:
        """Tell the scale the food now on it; a change starts a settling transient."""
        change = float(food_mass_g) - self._food_g
        if abs(change) > 1e-9:
            # a new transient on top of whatever is left of the last one
            left = self._oscillation(sim_time_s)
            self._amp = 0.6 * abs(change) + 2.0 + abs(left)
            self._t0 = float(sim_time_s)
        self._food_g = float(food_mass_g)

    def zero(self, sim_time_s: float) -> None:
        """Re-zero (the Z / T commands): the present net load reads 0 from now on."""
        self.zero_offset_g = self._food_g

    def _oscillation(self, t: float) -> float:
        dt = t - self._t0
        if dt < 0 or self._amp == 0.0:
            return 0.0
        return self._amp * math.exp(-dt / TAU_S) * math.cos(2 * math.pi * F_HZ * dt)

    def reading(self, sim_time_s: float) -> ScaleState:
        osc = self._oscillation(sim_time_s)
        net = self._food_g - self.zero_offset_g + osc
        gross = self.tare_g + self._food_g + osc
        decay = self._amp * math.exp(-(sim_time_s - self._t0) / TAU_S)
        settled = (sim_time_s - self._t0) >= SETTLE_S and decay < STABLE_BAND_DIVS * (
            self.resolution_g
        )
        shown = round(net / self.resolution_g) * self.resolution_g
        return ScaleState(displayed_g=float(shown), stable=bool(settled),
                          overload=bool(gross > self.capacity_g))
