"""`cellctl train --db PATH --food F --size N --out BUNDLE [--seed S]`."""

from __future__ import annotations

import argparse
import json
import logging
import sys

import torch

from cellctl.data.store import SampleStore
from cellctl.training.bundle import write_bundle
from cellctl.training.dataset import load_dataset
from cellctl.training.pipeline import TrainConfig, site_net_config, train_models

log = logging.getLogger("training")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--db", required=True, help="sample store (SQLite file)")
    parser.add_argument("--food", required=True)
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
    torch.set_num_threads(max(1, args.threads))
    try:
        with SampleStore(args.db) as store:
            data = load_dataset(store, args.food, args.size, args.subset_seed)
    except (ValueError, KeyError) as exc:
        print(f"cellctl train: {exc}", file=sys.stderr)
        return 2
    cfg = TrainConfig(seed=args.seed, k_folds=args.folds,
                      net=site_net_config(height_mode=args.height_mode),
                      progress=not args.no_progress and sys.stderr.isatty())
    try:
        result = train_models(data.rgb, data.height, data.mass, cfg)
    except ValueError as exc:
        print(f"cellctl train: {exc}", file=sys.stderr)
        return 2
    path = write_bundle(args.out, result, args.food, data.mass, data.dataset_hash, data.ids,
                        args.seed, source=str(args.db))
    m = result.metrics
    print(f"bundle {path}: {len(data.mass)} {args.food} samples, validation RMSE "
          f"{m['mass_val_rmse_g']:.2f} g "
          f"(predicting the mean: {m['predict_mean_val_rmse_g']:.2f} g)")
    print(json.dumps({k: v for k, v in m.items() if not isinstance(v, dict)}, indent=1))
    return 0
