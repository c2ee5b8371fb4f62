"""`cellctl bench train`: wall time to train every model (mass, EE, EE-OOF, RND, prior and
correction) on 1000 samples (`--samples N`: on N)."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time

import torch

from cellctl.training.pipeline import TrainConfig, train_models


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--db", default=None, help="sample store (default: synthetic patches)")
    parser.add_argument("--food", default="coffee")
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--json", default=None, help="write the figures to this file")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(max(1, args.threads))
    if args.db:
        from cellctl.data.store import SampleStore
        from cellctl.training.dataset import load_dataset

        with SampleStore.existing(args.db) as store:
            data = load_dataset(store, args.food, args.samples)
        rgb, height, mass, source = data.rgb, data.height, data.mass, args.db
    else:
        from cellctl.training.synthetic import synthetic_patches

        rgb, height, mass = synthetic_patches(args.samples, seed=0)
        source = "synthetic patches"
    # torch.optim imports torch._dynamo at the first optimiser of a process (seconds, once):
    # imported here, outside the timed training, and printed on its own line
    import_start = time.perf_counter()
    importlib.import_module("torch._dynamo")
    import_s = time.perf_counter() - import_start
    result = train_models(rgb, height, mass, TrainConfig(progress=sys.stderr.isatty()))
    m = result.metrics
    train_s, cpu_s = m["train_s"], m["train_cpu_s"]     # timed by train_models itself
    load = os.getloadavg()
    print(f"training benchmark: {len(mass)} samples from {source}, torch threads "
          f"{torch.get_num_threads()}, {os.cpu_count()} CPUs, load average {load[0]:.2f}")
    print(f"  mass + {m['k_folds']} out-of-fold mass heads + EE + EE-OOF + RND + prior and "
          "correction: "
          f"{train_s:.1f} s wall, {cpu_s:.1f} s of CPU time (what the wall time would be on "
          f"an idle core when the machine is shared)")
    print(f"  not counted: torch's one-off import of torch._dynamo at a process's first "
          f"optimiser, {import_s:.1f} s")
    print(f"  epochs: {m['epochs']}")
    print(f"  mass validation RMSE {m['mass_val_rmse_g']:.2f} g "
          f"(predicting the mean: {m['predict_mean_val_rmse_g']:.2f} g)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"samples": int(len(mass)), "train_s": train_s}, fh, indent=1)
    return 0
