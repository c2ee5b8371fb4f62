"""The learning side as the harness calls it: one bundle per (food, size, seed), the planner.

`ensure_bundle` trains on the first `size` samples of the collection (nested subsets:
the 50 are in the 100, ... as the paper partitions its 1000) and reuses a bundle that is
already there. `plan` asks the planner for one grasp point on the filled frame; the oracle
rules get the plant's noise-free expectation for the current pick tray.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("eval.learning")


def bundle_version(bundle_dir: Path) -> str:
    import json

    meta = json.loads((Path(bundle_dir) / "bundle.json").read_text())
    return str(meta.get("version", ""))


def _bundle_ok(bundle_dir: Path, size: int, net: dict | None = None) -> bool:
    """A bundle there, loadable, trained on `size` samples with the networks asked for (a
    bundle of an older network, e.g. centre-relative heights, is retrained, not reused)."""
    from models.bundle import BundleError, load_bundle
    from models.fcn import NetConfig

    if not (Path(bundle_dir) / "bundle.json").exists():
        return False
    try:
        bundle = load_bundle(bundle_dir)
    except BundleError as exc:
        log.warning("retraining: the bundle in %s does not load (%s)", bundle_dir, exc)
        return False
    if net is not None and bundle.models.cfg.to_dict() != NetConfig.from_dict(net).to_dict():
        log.info("retraining: the bundle in %s has other networks", bundle_dir)
        return False
    return int(bundle.meta.get("sizes", {}).get("samples", -1)) == size


def ensure_bundle(db: Path, food: str, size: int, out_dir: Path, seed: int,
                  options: dict[str, Any] | None = None, subset_seed: int | None = None,
                  pool: int | None = None) -> Path:
    """The bundle trained on the first `size` usable samples, or (subset_seed set) on
    `size` drawn from the first `pool` (the learning side's own dataset and bundle
    writer); trained only when it is not there yet."""
    from cellctl.training.pipeline import TrainConfig, train_models

    out_dir = Path(out_dir)
    options = dict(options or {})
    net = options.get("net", TrainConfig().net)
    if _bundle_ok(out_dir, size, net.to_dict()):
        return out_dir
    from cellctl.data.store import SampleStore
    from cellctl.training.bundle import write_bundle
    from cellctl.training.dataset import Dataset, load_dataset

    with SampleStore(db) as store:
        if subset_seed is None:
            data = load_dataset(store, food, size)
        else:
            full = load_dataset(store, food, pool)
            pick = np.sort(np.random.default_rng(subset_seed).choice(len(full.mass), size,
                                                                      replace=False))
            ids = [full.ids[i] for i in pick]
            data = Dataset(full.rgb[pick], full.height[pick], full.mass[pick], ids,
                           store.dataset_hash(ids))
    cfg = TrainConfig(seed=seed, progress=options.pop("progress", False), **options)
    log.info("training %s on %d samples (seed %d)", food, size, seed)
    result = train_models(data.rgb, data.height, data.mass, cfg)
    write_bundle(out_dir, result, food, data.mass, data.dataset_hash, data.ids, seed,
                 source=f"cellctl eval ({db})")
    return out_dir


def load_planner(bundle_dir: Path, edge_margin_mm: float):
    from cellctl.planner.planner import Planner
    from models.bundle import load_bundle

    bundle = load_bundle(bundle_dir)
    return Planner({bundle.food: bundle}, edge_margin_mm=edge_margin_mm)


def oracle_planner(edge_margin_mm: float):
    """A planner for the oracle rules alone (no learned model needed)."""
    from cellctl.planner.planner import Planner

    return Planner(None, edge_margin_mm=edge_margin_mm)


def oracle_at_insertion(sim, frame, tray: int, xs: np.ndarray, ys: np.ndarray, geometry,
                        settings) -> tuple[np.ndarray, np.ndarray]:
    """The plant's noise-free expected mass and noise for the grasp the cell would really
    make at each candidate: the tip at the controller's insertion height (the camera's
    surface minus grasp_depth, never below min_grasp_z_mm), not at "true surface - 20 mm".

    The difference matters on shallow food: there the controller's floor clamp makes the
    grasp shallower than the plant's `expected_mass(depth_mm=20)` assumes, and an oracle
    that ignores it chose points that systematically came out light.
    """
    from cellctl.evaluation import controller_api
    from cellctl.sim import grasp as grasp_model

    xs = np.asarray(xs, float)
    ys = np.asarray(ys, float)
    tips = controller_api.grasp_heights(frame, xs, ys, geometry, settings)
    t = sim.trays[int(tray)]
    lx, ly = t.to_local(xs, ys)
    lx = np.clip(lx, 0.0, t.length_mm)
    ly = np.clip(ly, 0.0, t.width_mm)
    ok = np.isfinite(tips)
    f = grasp_model.features(t, sim.food, lx, ly, np.where(ok, tips, 0.0))
    # no depth at a point: the cell could not grasp there (PICK faults); never the choice
    expected = np.where(ok, np.asarray(f.expected_g, float), -1e9)
    noise = np.where(ok, np.asarray(f.noise_std_g, float), np.inf)
    return expected, noise


def plan(planner, frame, region, target_g: float, rule: str, cell, tray: int,
         rng: np.random.Generator, window_g: float):
    """One planned grasp point (the paper's 45 x 20 grid, >= 900 candidates); the oracle
    rules score candidates with the plant's expectation of the grasp the cell would make."""

    def oracle(pick_tray: int, xs: np.ndarray, ys: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        return oracle_at_insertion(cell.sim, frame, pick_tray, xs, ys, cell.geometry,
                                   cell.settings)

    return planner.plan(frame, region, target_g, rule, window_g=window_g, pick_tray=tray,
                        oracle=oracle, rng=rng)
