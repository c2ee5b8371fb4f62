"""`cellctl train --db PATH --food F --size N --out BUNDLE [--seed S]`.

--food is the food's name in the store, or its profile file (a .toml path: the name is the
file's stem); the profile goes into the bundle. The samples after the first N (up to
--later) are scored into the bundle's metrics["later"]: the error on later tray states.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import torch

from cellctl.data.store import SampleStore
from cellctl.training.bundle import write_bundle
from cellctl.training.dataset import load_dataset, load_later
from cellctl.training.pipeline import SURFACE_NOISE, TrainConfig, site_net_config, train_models

log = logging.getLogger("training")


def surface_noise_option(parser: argparse.ArgumentParser, note: str = "") -> None:
    """--surface-noise / --no-surface-noise, the same switch on train, eval and calibration."""
    parser.add_argument("--surface-noise", action=argparse.BooleanOptionalAction,
                        default=SURFACE_NOISE,
                        help="the prior + correction model's noise level from the surface "
                             "under the fingers (slope, roughness, floor, rim; the default); "
                             "--no-surface-noise: one relative level per food" + note)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--db", required=True, help="sample store (SQLite file)")
    parser.add_argument("--food", required=True,
                        help="food name in the store, or its profile (.toml path)")
    parser.add_argument("--food-profile", default=None,
                        help="the food profile (.toml) to keep in the bundle (default: the "
                             "--food path, or the built-in profile of that name)")
    parser.add_argument("--later", type=int, default=300,
                        help="score this many samples after the first --size into the "
                             "bundle's metrics (later tray states; default 300, 0: none)")
    parser.add_argument("--prior-scale", default="1.0",
                        help="the prior's footprint[,hold] scale: a deliberately wrong "
                             "gripper geometry for the robustness evaluation (default 1.0)")
    surface_noise_option(parser)
    parser.add_argument("--size", type=int, default=None, help="number of samples (default all)")
    parser.add_argument("--subset-seed", type=int, default=None,
                        help="draw --size samples at random with this seed (default: the first)")
    parser.add_argument("--out", required=True, help="bundle directory to write")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--folds", type=int, default=5, help="k for the out-of-fold EE targets")
    parser.add_argument("--height-mode", choices=("relative", "colormap"), default="relative",
                        help="height input: raw relative mm (default, dense-capable) or the "
                             "paper's pseudo-colour (per-patch scoring only)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    """Every refusal is one line on stderr and exit code 2, never a traceback."""
    torch.set_num_threads(max(1, args.threads))
    try:
        return _run(args)
    except (ValueError, KeyError, OSError) as exc:
        print(f"cellctl train: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    from cellctl.training.calibration import parse_scale

    food, profile = args.food, args.food_profile or ""
    if food.endswith(".toml"):
        food, profile = Path(food).stem, profile or food
    if profile:
        from cellctl.config.food import load_food

        load_food(profile)                  # a broken profile is refused before training
    later = None
    with SampleStore.existing(args.db) as store:
        data = load_dataset(store, food, args.size, args.subset_seed)
        if args.size is not None and args.subset_seed is None and args.later > 0:
            later = load_later(store, food, args.size, args.later)
    cfg = TrainConfig(seed=args.seed, k_folds=args.folds,
                      net=site_net_config(height_mode=args.height_mode),
                      prior_scale=parse_scale(args.prior_scale), food_profile=profile,
                      surface_noise=args.surface_noise,
                      progress=not args.no_progress and sys.stderr.isatty())
    result = train_models(data.rgb, data.height, data.mass, cfg, later=later)
    path = write_bundle(args.out, result, food, data.mass, data.dataset_hash, data.ids,
                        args.seed, source=str(args.db))
    m = result.metrics
    print(f"bundle {path}: {len(data.mass)} {food} samples, validation RMSE "
          f"{m['mass_val_rmse_g']:.2f} g "
          f"(predicting the mean: {m['predict_mean_val_rmse_g']:.2f} g)")
    print(json.dumps({k: v for k, v in m.items() if not isinstance(v, dict)}, indent=1))
    return 0
