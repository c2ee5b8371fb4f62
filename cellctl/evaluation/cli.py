"""`cellctl eval`: the paper's Table I/II on the simulated cell.

    cellctl eval --food coffee --sizes 50,100,200,500,1000 \
        --methods random,baseline,ee,ee-oof,rnd,oracle,oracle-u --attempts 50 --seeds 3 \
        --json results/coffee.json

Prints the table in the paper's layout and the wall time. Interrupt it and run the same
command again: collections, trained bundles and finished cells in --workdir are reused.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

from cellctl.evaluation.harness import ALL_METHODS, EvalConfig, Evaluation, food_key, known_methods
from cellctl.evaluation.records import write_records
from cellctl.evaluation.table import format_table
from cellctl.training.cli import surface_noise_option

log = logging.getLogger("eval")


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}"
                                         ) from exc
    if not values or any(v <= 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive whole numbers, got {text!r}")
    return values


def _methods(text: str) -> list[str]:
    values = [v.strip() for v in text.split(",") if v.strip()]
    known = known_methods()
    unknown = [v for v in values if v not in known]
    if unknown or not values:
        raise argparse.ArgumentTypeError(f"unknown method(s) {', '.join(unknown) or '(none)'}; "
                                         f"known: {', '.join(known)}")
    return values


def command_line(args: argparse.Namespace) -> str:
    """The command that reproduces this run (for docs/results.md)."""
    parts = ["cellctl eval"] + [f"--food {f}" for f in args.food]
    parts += [f"--sizes {','.join(map(str, args.sizes))}", f"--methods {','.join(args.methods)}",
              f"--attempts {args.attempts}", f"--seeds {args.seeds}"]
    if args.first_seed:
        parts.append(f"--first-seed {args.first_seed}")
    if args.targets != "data":
        parts.append(f"--targets {args.targets}")
    if args.collect != 1300 or args.train_pool != 1000:
        parts.append(f"--collect {args.collect} --train-pool {args.train_pool}")
    if args.subsets != "first":
        parts.append(f"--subsets {args.subsets}")
    if args.collect_policy != "random":
        parts.append(f"--collect-policy {args.collect_policy}")
    if args.tolerance_pct:
        parts.append(f"--tolerance-pct {args.tolerance_pct:g}")
    if args.prior_scale != "1.0":
        parts.append(f"--prior-scale {args.prior_scale}")
    if not args.surface_noise:
        parts.append("--no-surface-noise")
    if args.json is not None:
        parts.append(f"--json {args.json}")
    return " ".join(parts)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--food", action="append", required=True,
                        help="food profile (built-in name or .toml path); repeat for several")
    parser.add_argument("--sizes", type=_int_list, default=[50, 100, 200, 500, 1000],
                        help="training-set sizes, comma-separated (default 50,100,200,500,1000)")
    parser.add_argument("--methods", type=_methods, default=list(ALL_METHODS),
                        help="selection rules, comma-separated: any rule the planner knows "
                             "(default: the paper's seven)")
    parser.add_argument("--attempts", type=int, default=50, help="attempts per cell (default 50)")
    parser.add_argument("--seeds", type=int, default=3, help="number of seeds (default 3)")
    parser.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--json", type=Path, default=None, help="write the records here")
    parser.add_argument("--workdir", type=Path, default=Path("eval_runs"),
                        help="collections, bundles and finished cells (resume from here)")
    parser.add_argument("--targets", choices=("data", "paper"), default="data",
                        help="data: mean-std, mean, mean+std of the 1000 training grasps "
                             "(default); paper: the paper's fixed targets in grams")
    parser.add_argument("--collect", type=int, default=1300,
                        help="random grasps collected per food and seed (default 1300)")
    parser.add_argument("--train-pool", type=int, default=1000,
                        help="of which the first N are the training pool (default 1000)")
    parser.add_argument("--switch-below-g", type=float, default=None,
                        help="switch direction when the pick tray holds less (g); default: "
                             "the controller's settings (controller.toml)")
    parser.add_argument("--collect-policy", default="random",
                        help="the controller's collect-mode policy (default random)")
    parser.add_argument("--tolerance-pct", type=float, default=0.0,
                        help="the orders' tolerance in %% (default 0: the controller's)")
    parser.add_argument("--jobs", type=int, default=2,
                        help="worker processes sharing collections, trainings and cells "
                             "(default 2, one per core)")
    parser.add_argument("--subsets", choices=("first", "random"), default="first",
                        help="training subsets: the first N grasps (default) or N drawn from "
                             "the whole training pool")
    parser.add_argument("--report", type=Path, default=None,
                        help="write plots and Markdown tables (ours / the paper's) here")
    parser.add_argument("--prior-scale", default="1.0",
                        help="the prior's gripper geometry deliberately off: footprint[,hold] "
                             "scale, e.g. 1.25 (the plant stays the same; default 1.0)")
    surface_noise_option(parser, " (as `cellctl train`; a bundle of the other noise model "
                                 "is retrained, so give each its own --workdir)")
    parser.add_argument("--no-ci", action="store_true", help="print rates without intervals")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(int(os.environ.get("CELLCTL_EVAL_THREADS", "1")))
    try:
        from cellctl.training.calibration import parse_scale

        prior = parse_scale(args.prior_scale)
        train_options: dict = {"prior_scale": prior} if prior != 1.0 else {}
        train_options["surface_noise"] = bool(args.surface_noise)
        cfg = EvalConfig(foods=args.food, sizes=args.sizes, methods=args.methods,
                         attempts=args.attempts, seeds=args.seeds, first_seed=args.first_seed,
                         collect_n=args.collect, train_n=args.train_pool, targets=args.targets,
                         workdir=args.workdir, progress=not args.no_progress,
                         switch_below_g=args.switch_below_g, subsets=args.subsets,
                         collect_policy=args.collect_policy, tolerance_pct=args.tolerance_pct,
                         jobs=args.jobs,
                         train_options=train_options)
    except ValueError as exc:
        log.error("cannot evaluate: %s", exc)
        return 2
    t0 = time.perf_counter()
    records, meta = Evaluation(cfg).run()
    wall = time.perf_counter() - t0
    for spec in cfg.foods:
        print(format_table(records, food_key(spec), with_ci=not args.no_ci))
    if args.json is not None:
        meta["wall_s"] = wall
        meta["command"] = command_line(args)
        write_records(args.json, records, meta)
        print(f"wrote {len(records)} records to {args.json}")
    if args.report is not None:
        from cellctl.evaluation.report import write_report

        tables = write_report(records, meta, args.report, command_line(args))
        print(f"wrote plots and tables to {tables.parent}")
    timings = ", ".join(f"{k} {v:.0f} s" for k, v in meta["timings"].items() if k != "wall_s")
    print(f"wall time {wall:.0f} s ({wall / 60:.1f} min) for {len(cfg.foods)} food(s), "
          f"{cfg.jobs} job(s); {timings}")
    print(f"{meta['cycles']} controller cycles, {meta['cycles_per_s']:.2f} cycles/s per "
          "process (in-process cell, event-driven clock)")
    return 0
