"""Helpers of the planner tests: the tray of the default cell and untrained bundles."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from cellctl.vision.inputs import InputNorm
from models.bundle import Bundle, load_bundle, save_bundle
from models.estimator import ModelSet
from models.fcn import NetConfig

torch.set_num_threads(1)

TRAY_A = np.array([[60, 70], [663, 70], [663, 447], [60, 447]], float)


def make_bundle(food: str = "coffee", version: str = "coffee-test", seed: int = 0,
                mass_range=(5.0, 40.0)) -> tuple[ModelSet, dict]:
    norm = InputNorm(height_mean=0.0, height_std=8.0)
    ms = ModelSet(NetConfig(), norm, replace(norm, clip=5.0), 22.0, 5.0, seed=seed).eval()
    meta = {"food": food, "version": version, "mass_range_g": list(mass_range),
            "created_utc": f"2026-01-01T00:00:{seed:02d}+00:00"}
    return ms, meta


def saved(path, **kw) -> Bundle:
    ms, meta = make_bundle(**kw)
    return load_bundle(save_bundle(path, ms, meta))

