"""`cellctl calibration`: how well the models predict grasps from later tray states.

For each training size N: train every model on the first N usable samples of the store
(as the cell would, on what it has collected so far), then score the next `--later`
samples, which come from later, emptier tray states than anything in training:

- mass MAE of the prior alone, of prior + correction (`p-success`'s mean) and of the
  paper's CNN (`baseline`), and of predicting the training mean;
- calibration of the predictive distribution: the share of measured masses inside the
  central 68 % and 95 % intervals, overall and per third of the measured mass (light,
  middle, heavy grasps);
- a reliability plot (`--plot`): observed share inside the central interval against its
  nominal coverage, one line per N (a calibrated model lies on the diagonal).

    cellctl calibration --db samples.sqlite --food sesame --sizes 20,50,200 [--later 300]
                        [--prior-scale 1.25] [--plot reliability.png] [--json out.json]

With `--bundles DIR` nothing is trained: the bundles DIR/n<N> already trained on the first N
grasps of the store (the layout of `cellctl eval --workdir W`: W/<food>/seed<k>/bundles)
are scored instead. `--db` and `--bundles` may be repeated in pairs (one per evaluation
seed); the figures are then pooled over all the pairs' later grasps.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from cellctl.training.cli import surface_noise_option
from cellctl.training.pipeline import SURFACE_NOISE, TrainConfig, later_figures, train_models

COVERAGES = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.68, 0.8, 0.9, 0.95, 0.99)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--db", required=True, action="append",
                        help="sample store (SQLite file); repeat with --bundles to pool")
    parser.add_argument("--bundles", action="append", default=None,
                        help="score the bundles DIR/n<N> trained on this store's first N "
                             "grasps instead of training (one per --db)")
    parser.add_argument("--food", required=True, help="food name in the store")
    parser.add_argument("--sizes", default="20,50,200",
                        help="training sizes, comma-separated (default 20,50,200)")
    parser.add_argument("--later", type=int, default=300,
                        help="held-out later grasps scored after the first N (default 300)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--prior-scale", default="1.0",
                        help="the prior's footprint[,hold] scale: a deliberately wrong "
                             "gripper geometry (e.g. 1.25 or 0.75,1.25)")
    surface_noise_option(parser, " (when training, without --bundles)")
    parser.add_argument("--plot", default=None, help="reliability plot PNG to write")
    parser.add_argument("--json", default=None, help="write the figures here")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")


def parse_scale(text: str) -> float | tuple[float, float]:
    parts = [float(p) for p in str(text).split(",") if p.strip()]
    if len(parts) == 1 and parts[0] > 0:
        return parts[0]
    if len(parts) == 2 and min(parts) > 0:
        return parts[0], parts[1]
    raise ValueError(f"prior scale {text!r} is not one or two positive numbers")


def reliability(mean: np.ndarray, std: np.ndarray, mass: np.ndarray) -> list[float]:
    from models.physics import interval

    out = []
    for cover in COVERAGES:
        lo, hi = interval(mean, std, cover)
        out.append(float(np.mean((mass >= lo) & (mass <= hi))))
    return out


def by_mass_third(mean: np.ndarray, std: np.ndarray, mass: np.ndarray) -> dict:
    from models.physics import interval

    edges = np.quantile(mass, [1 / 3, 2 / 3])
    bins = np.digitize(mass, edges)
    out = {}
    for b, name in enumerate(("light", "middle", "heavy")):
        sel = bins == b
        if not sel.any():
            continue
        row = {"n": int(sel.sum()), "mass_g": [float(mass[sel].min()), float(mass[sel].max())]}
        for cover in (0.68, 0.95):
            lo, hi = interval(mean[sel], std[sel], cover)
            row[f"inside_{int(cover * 100)}"] = float(np.mean((mass[sel] >= lo)
                                                              & (mass[sel] <= hi)))
        out[name] = row
    return out


def later_row(n: int, s, mass: np.ndarray, train_mean: float | np.ndarray,
              gate: float | None, train_s: float = float("nan")) -> dict:
    """One size's figures from the scores `s` of the grasps after the first n: the errors and
    interval coverage (`later_figures`), and with the prior model its reliability curve,
    coverage per mass third and correction gate."""
    mass = np.asarray(mass, np.float64)
    row = {"size": n, "train_s": train_s, **later_figures(s, mass, train_mean)}
    if s.pred_mean is not None:
        row["reliability"] = reliability(s.pred_mean, s.pred_std, mass)
        row["by_mass"] = by_mass_third(s.pred_mean, s.pred_std, mass)
        row["gate"] = gate
    return row


def measure(rgb: np.ndarray, height: np.ndarray, mass: np.ndarray, sizes: list[int],
            later: int, seed: int, prior_scale: float | tuple[float, float],
            surface_noise: bool = SURFACE_NOISE) -> list[dict]:
    rows = []
    for n in sizes:
        if n + 10 > len(mass):
            raise ValueError(f"{n} training samples leave fewer than 10 later ones "
                             f"(the store has {len(mass)})")
        held = slice(n, min(len(mass), n + later))
        t0 = time.perf_counter()
        res = train_models(rgb[:n], height[:n], mass[:n],
                           TrainConfig(seed=seed, prior_scale=prior_scale, progress=False,
                                       surface_noise=surface_noise))
        train_s = time.perf_counter() - t0
        physics = res.models.physics
        row = later_row(n, res.models.patch_scores(rgb[held], height[held]), mass[held],
                        res.models.mass_mean, physics.gate if physics else None, train_s)
        rows.append(row)
    return rows


def measure_bundles(stores: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                    bundle_dirs: list[Path], sizes: list[int], later: int) -> list[dict]:
    """The figures of `measure` for bundles already trained on each store's first N grasps
    (bundle_dirs[i] / f"n{N}"), pooled over the (store, bundles) pairs."""
    from models.bundle import BundleError, load_bundle
    from models.estimator import concat_scores

    rows = []
    for n in sizes:
        scores, masses, means, gates = [], [], [], []
        for (rgb, height, mass), root in zip(stores, bundle_dirs, strict=True):
            path = Path(root) / f"n{n}"
            try:
                bundle = load_bundle(path)
            except BundleError as exc:
                raise ValueError(f"no bundle of {n} samples in {root}: {exc}") from exc
            trained = int(bundle.meta.get("sizes", {}).get("samples", -1))
            if trained != n:
                raise ValueError(f"{path} was trained on {trained} samples, not {n}")
            held = slice(n, min(len(mass), n + later))
            if held.stop - n < 10:
                raise ValueError(f"{n} training samples leave fewer than 10 later ones in a "
                                 f"store of {len(mass)}")
            models = bundle.models
            scores.append(models.patch_scores(rgb[held], height[held]))
            masses.append(np.asarray(mass[held], np.float64))
            means.append(np.full(len(masses[-1]), models.mass_mean))
            gates.append(models.physics.gate if models.physics else np.nan)
        gate = float(np.nanmean(gates))
        row = {**later_row(n, concat_scores(scores), np.concatenate(masses),
                           np.concatenate(means), gate), "pooled_over": len(stores)}
        rows.append(row)
    return rows


def plot(rows: list[dict], title: str, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.2, 4.0))
    ax.plot([0, 1], [0, 1], color="0.6", linestyle=":", label="calibrated")
    for row in rows:
        if "reliability" in row:
            ax.plot(COVERAGES, row["reliability"], marker="o", label=f"N = {row['size']}")
    ax.set_xlabel("nominal coverage of the central interval")
    ax.set_ylabel("share of later grasps inside")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    import torch

    from cellctl.data.store import SampleStore
    from cellctl.training.dataset import load_dataset

    torch.set_num_threads(max(1, args.threads))
    try:
        sizes = [int(s) for s in str(args.sizes).split(",") if s.strip()]
        scale = parse_scale(args.prior_scale)
        if args.bundles and len(args.bundles) != len(args.db):
            raise ValueError(f"{len(args.db)} --db but {len(args.bundles)} --bundles: give "
                             "one bundle directory per store")
        if not args.bundles and len(args.db) > 1:
            raise ValueError("several --db pool only bundles already trained (--bundles)")
        stores = []
        for db in args.db:
            with SampleStore.existing(db) as store:
                data = load_dataset(store, args.food)
            stores.append((data.rgb, data.height, data.mass))
        if args.bundles:
            rows = measure_bundles(stores, [Path(b) for b in args.bundles], sizes, args.later)
        else:
            rows = measure(*stores[0], sizes, args.later, args.seed, scale, args.surface_noise)
    except (ValueError, KeyError, OSError) as exc:
        print(f"cellctl calibration: {exc}", file=sys.stderr)
        return 2
    how = (f"bundles trained on the first N grasps of {len(args.db)} store(s), pooled"
           if args.bundles else f"trained on the first N grasps, prior scale {args.prior_scale}")
    print(f"{args.food}: {how}; scored on the next {args.later} (later tray states)")
    print(f"{'N':>5} {'later':>5} {'prior':>7} {'prior+c':>7} {'CNN':>7} {'mean':>7} "
          f"{'in68':>5} {'in95':>5} {'gate':>5} {'train s':>7}")
    for r in rows:
        print(f"{r['size']:>5} {r['n']:>5} {r.get('prior_mae_g', float('nan')):>7.2f} "
              f"{r.get('physics_mae_g', float('nan')):>7.2f} {r['cnn_mae_g']:>7.2f} "
              f"{r['predict_mean_mae_g']:>7.2f} {r.get('inside_68', float('nan')):>5.2f} "
              f"{r.get('inside_95', float('nan')):>5.2f} {r.get('gate') or 0:>5.2f} "
              + (f"{r['train_s']:>7.1f}" if np.isfinite(r["train_s"]) else f"{'-':>7}"))
        for name, b in r.get("by_mass", {}).items():
            print(f"{'':>5} {name:>6} {b['mass_g'][0]:5.1f}-{b['mass_g'][1]:5.1f} g: "
                  f"in68 {b['inside_68']:.2f}, in95 {b['inside_95']:.2f} ({b['n']})")
    print("(MAE in g on the later grasps; in68 / in95: share inside the predicted central "
          "68 % / 95 % interval)")
    if args.plot:
        plot(rows, f"{args.food}: reliability on later grasps", args.plot)
        print(f"reliability plot {args.plot}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"food": args.food, "db": args.db, "bundles": args.bundles,
                       "prior_scale": args.prior_scale, "rows": rows}, fh, indent=1)
    return 0
