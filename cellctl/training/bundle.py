"""Write a trained model set as a versioned bundle: weights, bundle.json, curves.png."""

from __future__ import annotations

import datetime as dt
import logging
from pathlib import Path

import numpy as np

from cellctl.training.fit import Curve
from cellctl.training.pipeline import TRAINER, TrainResult
from models.bundle import save_bundle

log = logging.getLogger("training")


def plot_curves(curves: list[Curve], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(curves), figsize=(3.2 * len(curves), 3.0), squeeze=False)
    for ax, curve in zip(axes[0], curves, strict=True):
        ax.plot(curve.train, label="train")
        ax.plot(curve.val, label="validation")
        if curve.best_epoch >= 0:
            ax.axvline(curve.best_epoch, color="k", linestyle=":", label="kept")
        ax.set_title(curve.name, fontsize=9)
        ax.set_xlabel("epoch")
        ax.set_yscale("log")
    axes[0][0].set_ylabel("loss (normalised)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def builtin_profile_text(food: str) -> str:
    """The TOML text of a built-in food profile, "" when `food` is not one."""
    from importlib import resources

    resource = resources.files("cellctl") / "foods" / f"{food}.toml"
    return resource.read_text(encoding="utf-8") if resource.is_file() else ""


def write_bundle(out: str | Path, result: TrainResult, food: str, mass: np.ndarray,
                 dataset_hash: str, sample_ids: list[int], seed: int,
                 source: str = "", food_profile: str = "") -> Path:
    """The bundle directory `out`; its version names food, time and dataset. The food
    profile's text (food_profile, else the result's, else the built-in of that name) goes
    into bundle.json, so the bundle can be used again without the profile file."""
    now = dt.datetime.now(dt.UTC)
    version = f"{food}-{now:%Y%m%dT%H%M%SZ}-{dataset_hash[:8]}"
    train_mass = np.asarray(mass)[result.train_index]
    meta = {
        "version": version,
        "food": food,
        "trainer": TRAINER,
        "created_utc": now.isoformat(timespec="seconds"),
        "dataset_hash": dataset_hash,
        "source": source,
        "seed": int(seed),
        "sizes": {"samples": int(len(mass)), "train": int(len(result.train_index)),
                  "val": int(len(result.val_index))},
        "sample_ids": [int(i) for i in sample_ids],
        "mass_range_g": [float(train_mass.min()), float(train_mass.max())],
        "mass_mean_g": float(train_mass.mean()),
        "mass_std_g": float(train_mass.std()),
        "metrics": result.metrics,
        "food_profile_toml": food_profile or result.food_profile or builtin_profile_text(food),
        "curves": [c.to_dict() for c in result.curves],
    }
    path = save_bundle(out, result.models, meta)
    plot_curves(result.curves, path / "curves.png")
    log.info("wrote model bundle %s to %s", version, path)
    return path
