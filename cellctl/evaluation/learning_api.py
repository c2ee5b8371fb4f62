"""The learning side as the harness calls it: one bundle per (food, size, seed).

`ensure_bundle` trains on the first `size` scale-labelled samples of the collection's
store (nested subsets: the 50 are in the 100, ... as the paper partitions its 1000) and
reuses a bundle that is already there. The planner that serves the bundle runs inside the
in-process cell (`cellctl.sim.devices.InProcessCell`), as the planner process on a line.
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


# what the paper's rules read of a bundle: its five networks (weights, configuration, input
# whitening) and the samples and masses they were trained on
PAPER_NETS = ("mass", "ee", "ee_oof", "rnd_target", "rnd_predictor")
PAPER_META = ("food", "trainer", "dataset_hash", "sample_ids", "mass_range_g",
              "food_profile_toml")


def paper_key(bundle_dir: Path) -> str:
    """A hash of what the paper's rules read of the bundle, and nothing else.

    The version names the training's time, so any retraining, e.g. of the prior +
    correction model alone, would make every cell of the bundle stale. The paper's networks
    are trained first, from the same seed, and do not change with the prior model's
    options; keyed on their content, the paper's rules keep their finished cells when only
    that model changes (and lose them when a byte of their own networks does)."""
    import hashlib
    import json

    import torch

    bundle_dir = Path(bundle_dir)
    meta = json.loads((bundle_dir / "bundle.json").read_text())
    state = torch.load(bundle_dir / "weights.pt", map_location="cpu", weights_only=True)
    digest = hashlib.sha256()
    nets = {k: v for k, v in meta.get("models", {}).items() if k != "physics"}
    digest.update(json.dumps({"models": nets, **{k: meta.get(k) for k in PAPER_META}},
                             sort_keys=True).encode())
    for part in PAPER_NETS:
        for name, tensor in sorted(state[part].items()):
            digest.update(f"{part}.{name}{tuple(tensor.shape)}".encode())
            digest.update(tensor.contiguous().numpy().tobytes())
    return "paper-nets-" + digest.hexdigest()[:16]


def given_geometry(bundle) -> tuple[float, float] | None:
    """The prior geometry's (footprint, hold) scales a bundle was *given* to train with (its
    physics model holds the fitted ones, which the grasps may have moved off the given)."""
    given = bundle.meta.get("metrics", {}).get("physics", {}).get("geometry_given")
    if given is not None:
        return float(given[0]), float(given[1])
    physics = bundle.models.physics
    if physics is None:
        return None
    return physics.geo.prior_scale_footprint, physics.geo.prior_scale_hold


def _bundle_ok(bundle_dir: Path, size: int, net: dict | None = None,
               prior_scale: object = 1.0, surface_noise: bool | None = None) -> bool:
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
    from cellctl.training.pipeline import TRAINER

    if bundle.meta.get("trainer", 1) != TRAINER:
        log.info("retraining: the bundle in %s was trained by trainer %s, not %s", bundle_dir,
                 bundle.meta.get("trainer", 1), TRAINER)
        return False
    physics = bundle.models.physics
    scale = prior_scale if isinstance(prior_scale, tuple | list) else (prior_scale,) * 2
    if physics is None or given_geometry(bundle) != tuple(float(v) for v in scale):
        log.info("retraining: the bundle in %s has no prior + correction model of this "
                 "geometry", bundle_dir)
        return False
    if surface_noise is None:
        from cellctl.training.pipeline import SURFACE_NOISE

        surface_noise = SURFACE_NOISE
    if (physics.surface is not None) != bool(surface_noise):
        log.info("retraining: the bundle in %s has %s surface noise model", bundle_dir,
                 "a" if physics.surface is not None else "no")
        return False
    return int(bundle.meta.get("sizes", {}).get("samples", -1)) == size


def ensure_bundle(db: Path, food: str, size: int, out_dir: Path, seed: int,
                  options: dict[str, Any] | None = None, subset_seed: int | None = None,
                  pool: int | None = None) -> Path:
    """The bundle trained on the first `size` usable samples, or (subset_seed set) on
    `size` drawn from the first `pool` (the learning side's own dataset and bundle
    writer); trained only when it is not there yet."""
    from cellctl.training.pipeline import SURFACE_NOISE, TrainConfig, train_models

    out_dir = Path(out_dir)
    options = dict(options or {})
    net = options.get("net", TrainConfig().net)
    if _bundle_ok(out_dir, size, net.to_dict(), options.get("prior_scale", 1.0),
                  bool(options.get("surface_noise", SURFACE_NOISE))):
        return out_dir
    from cellctl.data.store import SampleStore
    from cellctl.training.bundle import write_bundle
    from cellctl.training.dataset import Dataset, load_dataset, load_later

    later = None
    with SampleStore(db) as store:
        if subset_seed is None:
            data = load_dataset(store, food, size)
            later = load_later(store, food, size)   # metrics.later: later tray states
        else:
            full = load_dataset(store, food, pool)
            pick = np.sort(np.random.default_rng(subset_seed).choice(len(full.mass), size,
                                                                      replace=False))
            ids = [full.ids[i] for i in pick]
            data = Dataset(full.rgb[pick], full.height[pick], full.mass[pick], ids,
                           store.dataset_hash(ids))
    cfg = TrainConfig(seed=seed, progress=options.pop("progress", False), **options)
    log.info("training %s on %d samples (seed %d)", food, size, seed)
    result = train_models(data.rgb, data.height, data.mass, cfg, later=later)
    write_bundle(out_dir, result, food, data.mass, data.dataset_hash, data.ids, seed,
                 source=f"cellctl eval ({db})")
    return out_dir
