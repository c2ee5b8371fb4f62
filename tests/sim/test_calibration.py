"""Calibration against the paper: random-grasp statistics, the oracle, and real aleatoric noise.

Tolerances: the paper's figures (coffee 22 +- 5 g, rice 60 +- 15 g over 1000 grasps) come
from one real run each; we accept the mean within +-10 % and the std within +-25 %, which
also covers the seed-to-seed spread of shorter runs. The grasps are the controller's
collect cycles in process, weighed by its scales; the test uses 300 to stay fast
(`cellctl sim stats --grasps 1000` gives the full figures, see docs/simulation.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.sim.cell import SimCell
from cellctl.sim.collect import controller_grasps
from cellctl.sim.devices.inprocess import InProcessCell
from cellctl.sim.food import load_food

PAPER = {"coffee": (22.0, 5.0), "rice": (60.0, 15.0)}
TARGET = {"coffee": 22.0, "rice": 60.0, "oatmeal": 20.0, "peanuts": 30.0}


@pytest.fixture(scope="module")
def rice_run():
    return controller_grasps(SimCell(load_food("rice"), seed=0), 300, seed=0)


@pytest.mark.parametrize("name", ["coffee", "rice"])
def test_random_grasps_match_the_paper(name, rice_run):
    """The controller's collect grasps, by its scales."""
    result = rice_run if name == "rice" else controller_grasps(SimCell(load_food(name), 0),
                                                               300, 0)
    mean, std = PAPER[name]
    m = result.measured_g[~result.spill]
    assert abs(m.mean() - mean) <= 0.10 * mean
    assert abs(m.std() - std) <= 0.25 * std


# the controller's random grasps over 1000 cycles (docs/simulation.md, `cellctl sim stats
# --grasps 1000 --seed 0`); the paper gives only these foods' targets, not their spread
CONTROLLER_1000 = {"oatmeal": (19.8, 7.3), "peanuts": (28.7, 9.8)}


@pytest.mark.parametrize("name", ["oatmeal", "peanuts"])
def test_oatmeal_and_peanuts_plausible_for_the_paper_targets(name):
    result = controller_grasps(SimCell(load_food(name), seed=0), 100, seed=0)
    target = TARGET[name]
    m = result.measured_g[~result.spill]
    # the paper's target lies well inside the spread of random grasps
    assert np.percentile(m, 20) < target < np.percentile(m, 80)
    # and 100 grasps agree with the documented 1000 within the bands of the paper foods'
    # test above (mean 10 %, std 25 %: a 100-grasp std/mean of 0.41 is 0.37 +- its
    # sampling error, not a different food)
    mean, std = CONTROLLER_1000[name]
    assert abs(m.mean() - mean) <= 0.10 * mean
    assert abs(m.std() - std) <= 0.25 * std


@pytest.mark.parametrize("name", ["coffee", "rice", "oatmeal", "peanuts"])
def test_oracle_hits_the_mean_target(name):
    """A quick version of the evaluation's oracle row: the controller serves an order with
    the oracle rule (closest expected mass of the grasp it will make on the paper's 45 x 20
    grid), success judged by its scales (whole grams) at 10 % tolerance."""
    cell = InProcessCell(1, name)
    try:
        cell.collect(10)
        target = TARGET[name]
        got = np.array([r.measured_g for r in cell.serve(target, 20, "oracle")])
    finally:
        cell.close()
    assert np.mean(np.abs(got - target) <= 0.1 * target) >= 0.9  # >= 0.95 in the 300-attempt
    #                                                              measurement (docs/simulation.md)


def test_noise_is_real_and_heteroscedastic(rice_run):
    r = rice_run
    resid = r.mass_g - r.expected_g
    # even the perfect (noise-free) model cannot get to zero error
    assert np.sqrt(np.mean(resid**2)) > 0.02 * r.mass_g.mean()
    # ... and its error is larger where the true noise level is larger
    q1, q3 = np.percentile(r.noise_std_g / r.expected_g, [25, 75])
    rel = resid / r.expected_g
    low = np.sqrt(np.mean(rel[r.noise_std_g / r.expected_g <= q1] ** 2))
    high = np.sqrt(np.mean(rel[r.noise_std_g / r.expected_g >= q3] ** 2))
    assert high > 1.4 * low
    # most of the spread comes from the surface, not from noise
    assert np.var(r.expected_g) > 0.85 * np.var(r.mass_g)


def test_a_fitted_mass_model_keeps_an_error_that_varies_across_the_tray():
    """A simple mass model fitted on 300 rice grasps: least squares on the volume that the
    visible surface puts above the fingertips inside the footprint (5 mm samples) and its
    square. Its held-out error stays above the aleatoric floor (never zero), and it is
    larger in the noisiest quarter of the held-out grasps than in the quietest.

    A test of the plant's grasp model alone (grasps at uniform points of the fuller tray,
    the tip 20 mm below the true surface), not of the cell's cycle."""
    cell = SimCell(load_food("rice"), seed=7)
    rng = np.random.default_rng(7)
    g = cell.geometry

    def uniform_point(tray: int) -> tuple[float, float]:
        t, m = cell.trays[tray], g.edge_margin_mm
        return (float(t.inner_x_mm + rng.uniform(m, t.length_mm - m)),
                float(t.inner_y_mm + rng.uniform(m, t.width_mm - m)))

    ox, oy = (a.ravel() for a in np.meshgrid(np.arange(-32.5, 33, 5.0),
                                              np.arange(-30.0, 31, 5.0)))
    feats, mass, noise = [], [], []
    for _ in range(400):
        pick = int(cell.tray_mass_g(1) > cell.tray_mass_g(0))
        x, y = uniform_point(pick)
        t = cell.trays[pick]
        px = np.clip(x + ox, t.inner_x_mm, t.inner_x_mm + t.length_mm)
        py = np.clip(y + oy, t.inner_y_mm, t.inner_y_mm + t.width_mm)
        centre = float(cell.surface_height(pick, x, y))
        tip = max(centre - 20.0, 1.0)
        vol = float(np.clip(cell.surface_height(pick, px, py) - tip, 0, 45).sum()) * 25e-3
        feats.append([vol, vol**2 / 100.0, 1.0])
        out = cell.grasp(x, y, centre - 20.0)
        mass.append(out.mass_g)
        noise.append(out.noise_std_g)
        cell.release(*uniform_point(1 - pick))
    a, m, s = np.array(feats), np.array(mass), np.array(noise)
    tr, te = slice(0, 300), slice(300, 400)
    w, *_ = np.linalg.lstsq(a[tr], m[tr], rcond=None)
    err = m[te] - a[te] @ w
    rmse = float(np.sqrt(np.mean(err**2)))
    # the visible surface explains most of the spread ...
    assert rmse < 0.5 * float(np.std(m[te]))
    # ... but it cannot beat the aleatoric noise floor, let alone reach zero error
    assert rmse > 0.9 * float(np.sqrt(np.mean(s[te] ** 2))) > 1.0
    # its error varies across the tray: larger where the surface makes outcomes noisier
    noisy = s[te] / m[te] >= np.percentile(s[te] / m[te], 75)
    quiet = s[te] / m[te] <= np.percentile(s[te] / m[te], 25)
    assert np.mean(np.abs(err[noisy] / m[te][noisy])) > np.mean(np.abs(err[quiet] / m[te][quiet]))
