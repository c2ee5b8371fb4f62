"""Random grasping straight on the plant, as the paper's Algorithm 1 does it (no bus, no devices).

Pick from the heavier tray; once the pick tray holds less than `switch_fraction` of all
the food, switch direction. Grasp points are uniform over the tray's inner area minus
the edge margin, the tip 20 mm below the surface there; the place point is uniform over
the other tray. Used by `cellctl sim stats`, the snapshot histograms, the calibration tests
and the speed benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from cellctl.sim.cell import SimCell

SWITCH_FRACTION = 0.3


@dataclass
class RandomGrasps:
    pick_tray: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    mass_g: np.ndarray
    expected_g: np.ndarray
    noise_std_g: np.ndarray
    placed_g: np.ndarray


def random_point(cell: SimCell, tray: int, rng: np.random.Generator) -> tuple[float, float]:
    g = cell.geometry
    t = cell.trays[tray]
    m = g.edge_margin_mm
    x = t.inner_x_mm + rng.uniform(m, g.inner_length_mm - m)
    y = t.inner_y_mm + rng.uniform(m, g.inner_width_mm - m)
    return float(x), float(y)


class Direction:
    """Algorithm 1's SelectTray / SwitchDirection."""

    def __init__(self, cell: SimCell, switch_fraction: float = SWITCH_FRACTION) -> None:
        self.cell = cell
        self.switch_fraction = switch_fraction
        self.pick = int(cell.tray_mass_g(1) > cell.tray_mass_g(0))

    def select(self) -> int:
        total = self.cell.tray_mass_g(0) + self.cell.tray_mass_g(1)
        if self.cell.tray_mass_g(self.pick) < self.switch_fraction * total:
            self.pick = 1 - self.pick
        return self.pick


def run_random(cell: SimCell, n: int, seed: int = 0, progress: bool = False,
               step_s: float = 12.5) -> RandomGrasps:
    """`n` random pick-and-place cycles on `cell`; returns what each grasp took."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    direction = Direction(cell)
    out = {k: np.zeros(n) for k in RandomGrasps.__dataclass_fields__}
    depth = cell.geometry.grasp_depth_mm
    for i in tqdm(range(n), desc=f"random grasps ({cell.food.name})", disable=not progress,
                  unit="grasp"):
        pick = direction.select()
        x, y = random_point(cell, pick, rng)
        z = float(cell.surface_height(pick, x, y)) - depth
        outcome = cell.grasp(x, y, z)
        px, py = random_point(cell, 1 - pick, rng)
        placed = cell.release(px, py)
        cell.advance(step_s)
        for key, value in (("pick_tray", pick), ("x_mm", x), ("y_mm", y),
                           ("mass_g", outcome.mass_g), ("expected_g", outcome.expected_g),
                           ("noise_std_g", outcome.noise_std_g), ("placed_g", placed)):
            out[key][i] = value
    out["pick_tray"] = out["pick_tray"].astype(int)
    return RandomGrasps(**out)
