"""`cellctl eval-summary F.json ...`: each rule's rate averaged over the targets, and the
best learned rule's and p-success's rates as a share of the oracle's on the same trays.

The figures `docs/results.md` quotes in its summary are printed by this command from the
records `cellctl eval --json` wrote.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

from cellctl.evaluation.table import METHOD_ORDER, TOLS

LEARNED = ("baseline", "ee", "ee-oof", "rnd", "p-success")


def cell_key(record: dict) -> tuple[str, int, str, object, float]:
    """What one record stands for: food, size, rule, target and tolerance."""
    return (record["food"], int(record["size"]), record["method"],
            record.get("target_index", record.get("target_label")), float(record["tol_pct"]))


def mean_rates(records: list[dict], field: str = "rate"
               ) -> dict[tuple[str, int, str, float], float]:
    """(food, size, method, tol_pct) -> the rate (or another field) averaged over the
    targets; records without the field are left out."""
    rates: dict[tuple[str, int, str, float], list[float]] = defaultdict(list)
    for r in records:
        if field in r:
            rates[(r["food"], int(r["size"]), r["method"], float(r["tol_pct"]))].append(
                r[field])
    return {k: sum(v) / len(v) for k, v in rates.items()}


def summary_lines(records: list[dict]) -> list[str]:
    """A Markdown table per food: size, tolerance, every rule, best learned / oracle."""
    means = mean_rates(records)
    lines: list[str] = []
    for food in sorted({k[0] for k in means}):
        methods = [m for m in METHOD_ORDER if any(k[0] == food and k[2] == m for k in means)]
        ratios = ["best learned / oracle"] + (["p-success / oracle"] if "p-success" in methods
                                              else [])
        lines += [f"**{food}**", "",
                  "| size | tol | " + " | ".join(methods + ratios) + " |",
                  "|---" * (len(methods) + len(ratios) + 2) + "|"]
        for size in sorted({k[1] for k in means if k[0] == food}):
            for tol in sorted(TOLS, reverse=True):
                def rate(m: str, food: str = food, size: int = size, tol: float = tol) -> float:
                    return means.get((food, size, m, tol), math.nan)
                learned = [rate(m) for m in LEARNED if not math.isnan(rate(m))]
                oracle = rate("oracle")
                best = max(learned) / oracle if learned and oracle > 0 else math.nan
                shares = [best]
                if len(ratios) == 2:
                    shares.append(rate("p-success") / oracle if oracle > 0 else math.nan)
                # the shares to three digits: they are held against targets such as 0.95 x,
                # which two digits would round across
                cells = [_cell(rate(m)) for m in methods] + [_cell(v, 3) for v in shares]
                lines.append(f"| {size} | {tol:g} % | " + " | ".join(cells) + " |")
        lines += ["", below_random_line(means, food), ""]
    return lines


def _cell(rate: float, digits: int = 2) -> str:
    """A table cell: the rate, or a dash where the rule was not run at that size."""
    return "–" if math.isnan(rate) else f"{rate:.{digits}f}"


BUDGET_RULES = "p-success,oracle,oracle-u"


def budget_lines(records: list[dict], rules: list[str]) -> list[str]:
    """Per food, size, tolerance and rule: the rate, and where its misses come from (the
    records' `offset_*` and `scatter_sd_pct`, `records.miss_budget`), averaged over the
    targets like the rates. A rule without a model (`oracle`) has one row per tolerance,
    size "any". Records written before those fields existed give no row."""
    chosen = [r for r in records if r["method"] in rules and "offset_sd_pct" in r]
    means = {f: mean_rates(chosen, f) for f in
             ("rate", "offset_mean_pct", "offset_sd_pct", "scatter_sd_pct")}
    # a model-free rule's records repeat, the same, under every size: one row, size 0
    free = {r["method"] for r in chosen if r.get("size_independent")}
    rows = {(f, 0 if m in free else s, t, m): (f, s, m, t) for f, s, m, t in means["rate"]}
    lines: list[str] = []
    for food in sorted({k[0] for k in rows}):
        lines += [f"**{food}**: the chosen grasps' noise-free mass against the target "
                  "(offset) and the plant's scatter about it, % of the target", "",
                  "| size | tol | rule | rate | offset mean | offset std | scatter std |",
                  "|---|---|---|---|---|---|---|"]
        for (f, size, tol, method) in sorted(rows, key=lambda k: (k[1], -k[2],
                                                                rules.index(k[3]))):
            if f != food:
                continue
            mean = {k: v.get(rows[(f, size, tol, method)], math.nan)
                    for k, v in means.items()}
            lines.append(f"| {size or 'any'} | {tol:g} % | {method} | {mean['rate']:.2f} | "
                         f"{mean['offset_mean_pct']:+.1f} | {mean['offset_sd_pct']:.1f} | "
                         f"{mean['scatter_sd_pct']:.1f} |")
        lines.append("")
    return lines


def below_random_line(means: dict[tuple[str, int, str, float], float], food: str) -> str:
    """Which learned rules fell below random grasping (mean over the targets), where."""
    below = []
    for (f, size, m, tol), rate in sorted(means.items()):
        floor = means.get((f, size, "random", tol))
        if f == food and m in LEARNED and floor is not None and rate < floor:
            below.append(f"{m} at {size} samples, {tol:g} % ({rate:.3f} < {floor:.3f})")
    if not below:
        return f"Every learned rule at or above random grasping on {food}."
    return f"Below random grasping on {food}: " + "; ".join(below) + "."


def _write_reports(runs: list[tuple[Path, list[dict], dict]], out_dir: Path) -> bool:
    """One report per food from every run that holds it (a food's rules may come from two
    runs on the same collections, e.g. the paper's seven rules and p-success); False, and
    why, when two runs of one food had different targets (not the same trays)."""
    from cellctl.evaluation.report import write_report

    foods = dict.fromkeys(r["food"] for _, ours, _ in runs for r in ours)
    for food in foods:
        mine = [(path, [r for r in ours if r["food"] == food], meta)
                for path, ours, meta in runs if any(r["food"] == food for r in ours)]
        targets = {path: meta.get("foods", {}).get(food, {}).get("targets")
                   for path, _, meta in mine}
        known = {json.dumps(t) for t in targets.values() if t is not None}
        if len(known) > 1:
            print(f"cellctl eval-summary: {food}'s runs had different targets "
                  f"({', '.join(str(p) for p in targets)}): one report per food needs the "
                  "same collections")
            return False
        meta = next((m for _, _, m in mine if food in m.get("foods", {})), {})
        tables = write_report([r for _, ours, _ in mine for r in ours], meta, out_dir,
                              [str(m.get("command", "")) for _, _, m in mine])
        print(f"wrote plots and tables of {food} "
              f"({', '.join(p.name for p, _, _ in mine)}) to {tables}")
    return True


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("records", nargs="+", type=Path, help="JSON written by cellctl eval")
    parser.add_argument("--report", type=Path, default=None,
                        help="also write each JSON's plots and per-target tables here (as "
                             "cellctl eval --report, from the records and their .meta.json)")
    parser.add_argument("--budget", nargs="?", const=BUDGET_RULES, default=None,
                        metavar="RULES",
                        help="also print where the misses come from: the chosen grasps' "
                             "noise-free mass against the target and the plant's scatter, "
                             f"for these rules (default {BUDGET_RULES})")


def run(args: argparse.Namespace) -> int:
    from cellctl.evaluation.records import read_records

    records: list[dict] = []
    runs: list[tuple[Path, list[dict], dict]] = []
    held: dict[tuple, Path] = {}
    given = set(args.records)
    for path in args.records:
        if path.name.endswith(".meta.json") and \
                path.with_name(path.name[:-len(".meta.json")] + ".json") in given:
            continue            # a glob such as results/paper_*.json also caught the metas
        try:
            ours = read_records(path)
            meta_path = path.with_suffix(".meta.json")
            meta = json.loads(meta_path.read_text(encoding="utf-8")) \
                if meta_path.exists() else {}
        except (OSError, ValueError) as exc:
            print(f"cellctl eval-summary: cannot read {path}: {exc}")
            return 2
        # the same cell from two files would be averaged into one rate: refuse it
        for r in ours:
            key = cell_key(r)
            if held.setdefault(key, path) != path:
                print(f"cellctl eval-summary: {held[key]} and {path} both hold {key[0]} "
                      f"{key[2]} at {key[1]} samples, target {key[3]}, {key[4]:g} %: give "
                      "each cell once (one run's records per food)")
                return 2
        records += ours
        runs.append((path, ours, meta))
    if args.report is not None and not _write_reports(runs, args.report):
        return 2
    print("\n".join(summary_lines(records)))
    if args.budget:
        print("\n".join(budget_lines(records, [m.strip() for m in args.budget.split(",")])))
    return 0
