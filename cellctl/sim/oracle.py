"""The simulation-only selection rules and a quick trial of them on the plant itself.

`oracle`: the candidate whose noise-free expected mass is closest to the target — the
upper bound of any mass model. `oracle-u`: among candidates whose expected mass is within
+-0.5 g of the target, the one with the lowest true noise (falls back to `oracle` when none
is that close) — the bound of any uncertainty-aware two-stage rule. Success is judged by
the scales (whole grams, settled), as in the evaluation.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from cellctl.sim.cell import SimCell
from cellctl.sim.collect import Direction, random_point

WINDOW_G = 0.5


def select_oracle(expected_g: np.ndarray, noise_std_g: np.ndarray, target_g: float) -> int:
    return int(np.argmin(np.abs(expected_g - target_g)))


def select_oracle_u(expected_g: np.ndarray, noise_std_g: np.ndarray, target_g: float) -> int:
    close = np.flatnonzero(np.abs(expected_g - target_g) <= WINDOW_G)
    if close.size == 0:
        return select_oracle(expected_g, noise_std_g, target_g)
    return int(close[np.argmin(noise_std_g[close])])


RULES = {"oracle": select_oracle, "oracle-u": select_oracle_u}


def paper_grid(cell: SimCell, tray: int) -> tuple[np.ndarray, np.ndarray]:
    """The paper's 45 x 20 candidate grid (about 1 cm) over a tray, inside the edge margin."""
    g = cell.geometry
    t = cell.trays[tray]
    m = g.edge_margin_mm
    xs = t.inner_x_mm + np.linspace(m, g.inner_length_mm - m, 45)
    ys = t.inner_y_mm + np.linspace(m, g.inner_width_mm - m, 20)
    gx, gy = np.meshgrid(xs, ys)
    return gx.ravel(), gy.ravel()


def trial(cell: SimCell, rule: str, target_g: float, attempts: int, seed: int = 0,
          progress: bool = False) -> np.ndarray:
    """Grasp `attempts` times with `rule`; returns the scale-measured masses (g)."""
    select = RULES[rule]
    rng = np.random.default_rng(np.random.SeedSequence([seed, 31]))
    direction = Direction(cell)
    depth = cell.geometry.grasp_depth_mm
    got = np.zeros(attempts)
    t_s = cell.sim_time_s
    for k in tqdm(range(attempts), desc=f"{rule} at {target_g:g} g", disable=not progress):
        pick = direction.select()
        gx, gy = paper_grid(cell, pick)
        expected, noise = cell.expected_mass(pick, gx, gy, depth)
        i = select(expected, noise, target_g)
        before = cell.scale_reading(pick, t_s + 5.0).displayed_g
        z = float(cell.surface_height(pick, gx[i], gy[i])) - depth
        cell.grasp(float(gx[i]), float(gy[i]), z, sim_time_s=t_s + 6.0)
        got[k] = before - cell.scale_reading(pick, t_s + 12.0).displayed_g
        cell.release(*random_point(cell, 1 - pick, rng), sim_time_s=t_s + 13.0)
        t_s += 25.0
    cell.sim_time_s = t_s
    return got


def success(masses: np.ndarray, target_g: float, tol: float) -> float:
    return float(np.mean(np.abs(masses - target_g) <= tol * target_g))
