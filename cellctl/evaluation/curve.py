"""`cellctl eval-curve`: the learning curve of a collection policy, random against explore.

Everything runs through the controller (`cellctl.sim.devices.InProcessCell`, as `cellctl
eval`). Per food and seed, a collect run of `max(sizes)` cycles with each policy (the
controller's `[collect] policy`: random points, or after `explore_after` random grasps the
planner's `explore` rule, which refits from the samples stored so far). A bundle is trained
on the first N samples of each collection (nested, as the evaluation's subsets), and every
bundle is served one order per target with the same selection rule, from the same plant
state (the one after the random collection: common trays and noise for both policies), at
the targets of the random collection's masses (mean - std, mean, mean + std). Success is
judged by the scales. Random grasping at the same targets is the floor.

Records go to --json; the plot (success at 10 % and 5 % against samples, one line per
policy, mean over seeds and targets) to --png.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cellctl.evaluation.judging import Target, data_targets, judge

log = logging.getLogger("eval.curve")

POLICIES = ("random", "explore")


@dataclass
class CurveConfig:
    foods: list[str]
    sizes: list[int] = field(default_factory=lambda: [25, 50, 100, 200])
    policies: list[str] = field(default_factory=lambda: list(POLICIES))
    rule: str = "baseline"
    attempts: int = 20
    seeds: int = 1
    first_seed: int = 100
    workdir: Path = Path("eval_runs/curve")
    progress: bool = True

    def __post_init__(self) -> None:
        if not self.sizes or min(self.sizes) < 4:
            raise ValueError("sizes must be at least 4 samples each")
        unknown = set(self.policies) - set(POLICIES)
        if unknown:
            raise ValueError(f"unknown policies {sorted(unknown)} (known: {', '.join(POLICIES)})")
        if self.attempts < 1 or self.seeds < 1:
            raise ValueError("attempts and seeds must be at least 1")

    def eval_config(self, spec: str, policy: str):
        """The evaluation's settings for one policy's collection and bundles."""
        from cellctl.evaluation.harness import EvalConfig

        n = max(self.sizes)
        return EvalConfig(foods=[spec], sizes=list(self.sizes), methods=[self.rule],
                          attempts=self.attempts, seeds=self.seeds, first_seed=self.first_seed,
                          collect_n=n, train_n=n, workdir=self.workdir / policy,
                          collect_policy=policy, progress=self.progress)


def serve_order(state: bytes, spec: str, seed: int, rule: str, target: Target, attempts: int,
                bundle: str | None) -> list:
    """One order of `attempts` grasps by `rule`, served by the controller from `state`."""
    from cellctl.evaluation import harness
    from cellctl.sim.devices.inprocess import InProcessCell

    food = harness.food_key(spec)
    cell = InProcessCell.restore(state, harness._plant_seed(seed), spec, food_name=food,
                                 config=harness.controller_settings(food), bundle=bundle)
    try:
        return harness.run_attempts(cell, rule, target.grams, attempts)
    finally:
        cell.close()


def run_curve(cfg: CurveConfig) -> list[dict]:
    from cellctl.evaluation import harness
    from cellctl.evaluation.cache import RunLayout

    records: list[dict] = []
    for spec in cfg.foods:
        food = harness.food_key(spec)
        evals = {p: cfg.eval_config(spec, p) for p in sorted(set(cfg.policies) | {"random"})}
        for seed in range(cfg.first_seed, cfg.first_seed + cfg.seeds):
            masses = {}
            for policy, ecfg in evals.items():
                got = harness.collect(food, seed, RunLayout(ecfg.workdir), ecfg.collect_n,
                                      cfg.progress, spec, None, policy)
                masses[policy] = got.masses_g[~got.spill]
                log.info("%s seed %d, %s collection of %d: %.1f +- %.1f g, %.0f to %.0f g",
                         food, seed, policy, ecfg.collect_n, np.mean(masses[policy]),
                         np.std(masses[policy]), np.min(masses[policy]),
                         np.max(masses[policy]))
            state = RunLayout(evals["random"].workdir).plant_state(food, seed).read_bytes()
            targets = data_targets(masses["random"])
            for target in targets:
                got = serve_order(state, spec, seed, "random", target, cfg.attempts, None)
                records.append(_record(food, seed, "random grasping", 0, target, got, "random"))
            for policy in cfg.policies:
                for size in cfg.sizes:
                    bundle, _version, _s = harness.train_bundle(evals[policy], food, seed, size)
                    for target in targets:
                        got = serve_order(state, spec, seed, cfg.rule, target, cfg.attempts,
                                          bundle)
                        records.append(_record(food, seed, policy, size, target, got,
                                               cfg.rule))
                    log.info("%s seed %d, %s collection, %d samples, %s: success at 10 %% %s",
                             food, seed, policy, size, cfg.rule,
                             ", ".join(f"{r['target_g']:g} g {r['success_10']:.2f}"
                                       for r in records[-len(targets):]))
    return records


def _record(food: str, seed: int, policy: str, size: int, target: Target, got: list,
            rule: str) -> dict:
    measured = [a.measured_g for a in got]
    return {"food": food, "seed": seed, "policy": policy, "size": size, "rule": rule,
            "target": target.label, "target_g": target.grams, "attempts": len(got),
            "success_5": float(np.mean([judge(m, target.grams, 5.0) for m in measured])),
            "success_10": float(np.mean([judge(m, target.grams, 10.0) for m in measured])),
            "refused": int(sum(a.refused for a in got))}


def summarise(records: list[dict], tol: str = "success_10") -> dict[str, dict[int, float]]:
    """{policy: {size: mean success over seeds and targets}} (random grasping at size 0)."""
    out: dict[str, dict[int, list[float]]] = {}
    for r in records:
        out.setdefault(r["policy"], {}).setdefault(int(r["size"]), []).append(r[tol])
    return {p: {s: float(np.mean(v)) for s, v in sorted(d.items())} for p, d in out.items()}


def plot_curve(records: list[dict], png: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, tol, name in zip(axes, ("success_10", "success_5"), ("10 %", "5 %"), strict=True):
        curves = summarise(records, tol)
        floor = curves.pop("random grasping", {}).get(0)
        for policy, points in curves.items():
            sizes = sorted(points)
            ax.plot(sizes, [points[s] for s in sizes], marker="o", label=f"{policy} collection")
        if floor is not None:
            ax.axhline(floor, color="grey", linestyle="--", label="random grasping")
        ax.set_xscale("log")
        ax.set_xticks(sorted({int(r["size"]) for r in records if r["size"]}))
        ax.get_xaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.get_xaxis().set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_xlabel("training samples")
        ax.set_title(f"success at {name}")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("share of attempts (by the scales)")
    axes[0].legend(loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--food", action="append", required=True,
                        help="food profile (built-in name or .toml path); repeat for several")
    parser.add_argument("--sizes", default="25,50,100,200",
                        help="training-set sizes, comma-separated (default 25,50,100,200)")
    parser.add_argument("--policies", default="random,explore",
                        help="collection policies, comma-separated (default random,explore)")
    parser.add_argument("--rule", default="baseline", help="selection rule of the attempts")
    parser.add_argument("--attempts", type=int, default=20, help="attempts per cell")
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--workdir", type=Path, default=Path("eval_runs/curve"))
    parser.add_argument("--json", type=Path, default=None, help="write the records here")
    parser.add_argument("--png", type=Path, default=None, help="write the plot here")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(1)
    logging.getLogger("controller").setLevel(logging.WARNING)   # one line per cell instead
    logging.getLogger("planner").setLevel(logging.WARNING)
    try:
        cfg = CurveConfig(
            foods=args.food, sizes=[int(s) for s in args.sizes.split(",") if s.strip()],
            policies=[p.strip() for p in args.policies.split(",") if p.strip()],
            rule=args.rule, attempts=args.attempts, seeds=args.seeds,
            first_seed=args.first_seed, workdir=args.workdir, progress=not args.no_progress)
    except ValueError as exc:
        log.error("cannot run the learning curve: %s", exc)
        return 2
    from cellctl.planner.selection import RULES

    if cfg.rule not in RULES or not RULES[cfg.rule].needs_model:
        log.error("rule %r is not a learned selection rule (the learned rules: %s)", cfg.rule,
                  ", ".join(r for r, s in RULES.items() if s.needs_model))
        return 2
    t0 = time.perf_counter()
    records = run_curve(cfg)
    for policy, points in summarise(records).items():
        print(f"{policy:16s} " + "  ".join(f"n={s}: {v:.2f}" for s, v in points.items())
              + "   (success at 10 %, mean over seeds and targets)")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"records": records, "config": {
            "foods": cfg.foods, "sizes": cfg.sizes, "policies": cfg.policies, "rule": cfg.rule,
            "attempts": cfg.attempts, "seeds": cfg.seeds, "first_seed": cfg.first_seed}},
            indent=1))
        print(f"wrote {len(records)} records to {args.json}")
    if args.png is not None:
        last = cfg.first_seed + cfg.seeds - 1
        seeds = f"seed {last}" if cfg.seeds == 1 else f"seeds {cfg.first_seed}-{last}"
        title = (f"{', '.join(harness_key(f) for f in cfg.foods)}: {cfg.rule} after random / "
                 f"explore collection ({seeds}, {cfg.attempts} attempts per target)")
        print(f"plot: {plot_curve(records, args.png, title)}")
    print(f"wall time {time.perf_counter() - t0:.0f} s")
    return 0


def harness_key(spec: str) -> str:
    from cellctl.evaluation.harness import food_key

    return food_key(spec)
