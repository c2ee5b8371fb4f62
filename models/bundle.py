"""Model bundles: a versioned directory that the planner and the evaluation harness load.

Layout::

    BUNDLE/
      bundle.json     version, format, food, dataset hash, sizes, metrics, normalisation
      weights.pt      state dicts of mass, ee, ee_oof, rnd_target, rnd_predictor
      curves.png      training curves (written by cellctl.training)

`format` is the layout version (bumped when this file changes incompatibly); `version` is
the model version the planner reports: food, creation time and dataset hash.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import torch

from models.estimator import ModelSet

# 2: the height channel is absolute (made relative in the network); 3: the physics prior
# may carry a slope loss (`models.prior.PriorParams`), which a reader of format 2 would
# drop without a word. A format-2 bundle reads as a prior without one.
FORMAT = 3
READABLE_FORMATS = (2, 3)
META_FILE = "bundle.json"
WEIGHTS_FILE = "weights.pt"


class BundleError(ValueError):
    """A bundle directory that cannot be loaded; the message says which file or field."""


@dataclass
class Bundle:
    models: ModelSet
    meta: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def food(self) -> str:
        return str(self.meta.get("food", ""))

    @property
    def version(self) -> str:
        return str(self.meta.get("version", ""))

    @property
    def food_profile_toml(self) -> str:
        """The food profile the bundle was trained for (TOML text; "" in older bundles)."""
        return str(self.meta.get("food_profile_toml", ""))

    @property
    def mass_range(self) -> tuple[float, float]:
        lo, hi = self.meta.get("mass_range_g", [float("-inf"), float("inf")])
        return float(lo), float(hi)


def save_bundle(path: str | Path, models: ModelSet, meta: dict) -> Path:
    """Write weights first, bundle.json last (atomically): a reader never sees half a bundle."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    torch.save(models.state_dict(), path / WEIGHTS_FILE)
    full = {"format": FORMAT, **meta, "models": models.meta()}
    fd, tmp = tempfile.mkstemp(dir=path, prefix=".bundle.", suffix=".json")
    with os.fdopen(fd, "w") as fh:
        json.dump(full, fh, indent=2, sort_keys=True)
    os.replace(tmp, path / META_FILE)
    return path


def load_bundle(path: str | Path) -> Bundle:
    path = Path(path)
    meta_path = path / META_FILE
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError as exc:
        raise BundleError(f"{meta_path} does not exist: not a model bundle") from exc
    except json.JSONDecodeError as exc:
        raise BundleError(f"{meta_path} is not valid JSON: {exc}") from exc
    for key in ("format", "food", "version", "models"):
        if key not in meta:
            raise BundleError(f"{meta_path} has no field {key!r}")
    if meta["format"] not in READABLE_FORMATS:
        raise BundleError(f"{meta_path}: bundle format {meta['format']} is not one of "
                          f"{', '.join(map(str, READABLE_FORMATS))} (this cellctl writes "
                          f"{FORMAT})")
    try:
        state = torch.load(path / WEIGHTS_FILE, map_location="cpu", weights_only=True)
        models = ModelSet.from_meta(meta["models"], state)
    except FileNotFoundError as exc:
        raise BundleError(f"{path / WEIGHTS_FILE} does not exist") from exc
    except (RuntimeError, KeyError, TypeError) as exc:
        raise BundleError(f"{path}: weights do not fit the networks in bundle.json: {exc}") \
            from exc
    return Bundle(models=models, meta=meta, path=path)
