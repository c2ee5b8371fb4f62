"""The result schema: per-attempt results, per-cell results, and the JSON records.

A *cell* is one (food, seed, size, method, target) run of attempts; it is judged at every
tolerance, except the cells of a rule that plans with the order's tolerance (p-success):
those carry the tolerance their order did (`order_tol_pct`) and are judged at it alone.
A *record* is what `--json` writes: one per food x size x method x target x tolerance,
pooled over seeds, with a Wilson interval (see `stats`).
"""

from __future__ import annotations

import json
import math
import statistics
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from cellctl.evaluation.judging import header_tolerance_g, judge, judge_header, tolerance_g
from cellctl.evaluation.stats import pooled_rate

REQUIRED_KEYS = ("food", "size", "method", "target_g", "tol_pct", "attempts", "successes",
                 "rate", "ci_low", "ci_high")

def _model_free_rules() -> frozenset[str]:
    from cellctl.planner.selection import RULES

    return frozenset(name for name, spec in RULES.items() if not spec.needs_model)


# methods whose attempts do not use a trained model (the planner's rules that need none):
# run once per (food, seed, target) and reported at every size (the same experiment, not a
# copy of a number).
SIZE_INDEPENDENT = _model_free_rules()


@dataclass
class Attempt:
    """One grasp of an evaluation attempt, as the scales saw it."""

    x_mm: float
    y_mm: float
    measured_g: float        # grasp mass from the scale readings (whole grams) -> judged
    predicted_g: float = math.nan   # the planner's prediction (never judged)
    uncertainty: float = math.nan
    true_g: float = math.nan        # the simulator's captured mass (diagnostic only)
    expected_g: float = math.nan    # the simulator's noise-free expectation (diagnostic)
    in_window: int = -1             # candidates within the window (-1: rule has no window)
    candidates: int = 0             # candidates the planner scored (0: no planner)
    fallback: bool = False          # no candidate in the window: closest taken
    spill: bool = False             # the two scales disagreed
    refused: bool = False           # the planner refused the request: no grasp, a failure


@dataclass
class CellResult:
    food: str
    seed: int
    size: int                # 0 for size-independent methods
    method: str
    target_label: str
    target_index: int
    target_g: float
    attempts: list[Attempt] = field(default_factory=list)
    wall_s: float = 0.0
    fingerprint: str = ""
    order_tol_pct: float = 0.0   # the tolerance the order carried (%); 0: the default

    def judged_at(self, tol_pct: float) -> bool:
        """Whether this cell counts at this tolerance: a cell whose order carried a
        tolerance counts only at that one."""
        return not self.order_tol_pct or self.order_tol_pct == tol_pct

    def successes(self, tol_pct: float) -> int:
        return sum(judge(a.measured_g, self.target_g, tol_pct) for a in self.attempts)

    def successes_header(self, tol_pct: float) -> int:
        return sum(judge_header(a.measured_g, self.target_g, tol_pct) for a in self.attempts)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> CellResult:
        data = dict(data)
        data["attempts"] = [Attempt(**a) for a in data.get("attempts", [])]
        return cls(**data)


def _mean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


def aggregate(cells: list[CellResult], sizes: list[int],
              tolerances: tuple[float, ...] = (5.0, 10.0),
              reference: dict | None = None) -> list[dict[str, Any]]:
    """Pool cell results over seeds into JSON records (one per food/size/method/target/tol).

    Size-independent methods (random, oracle, oracle-u) are stored with size 0 and
    reported under every requested size.
    """
    groups: dict[tuple, list[CellResult]] = defaultdict(list)
    for cell in cells:
        report_sizes = sizes if cell.size == 0 else [cell.size]
        for size in report_sizes:
            groups[(cell.food, size, cell.method, cell.target_index)].append(cell)
    records: list[dict[str, Any]] = []
    for (food, size, method, t_index), group in sorted(groups.items()):
        group = sorted(group, key=lambda c: c.seed)
        target_g = group[0].target_g
        if any(c.target_g != target_g for c in group):
            # data-derived targets can differ per seed; the record shows the seed mean
            target_g = _mean([c.target_g for c in group])
        full_group = group
        for tol in tolerances:
            group = [c for c in full_group if c.judged_at(tol)] or full_group
            all_attempts = [a for c in group for a in c.attempts]
            per_seed = [(c.successes(tol), len(c.attempts)) for c in group]
            successes, n, rate, low, high = pooled_rate(per_seed)
            rec: dict[str, Any] = {
                "food": food, "size": size, "method": method,
                "target_label": group[0].target_label, "target_index": t_index,
                "target_g": target_g, "tol_pct": tol,
                "tol_g": tolerance_g(target_g, tol),
                "attempts": n, "successes": successes, "rate": rate,
                "ci_low": low, "ci_high": high, "ci_method": "wilson, pooled over seeds",
                "seeds": [c.seed for c in group],
                "rate_per_seed": [s / k if k else math.nan for s, k in per_seed],
                "tol_header_g": header_tolerance_g(target_g, tol),
                "successes_header_g": sum(c.successes_header(tol) for c in group),
                "mean_measured_g": _mean([a.measured_g for a in all_attempts]),
                "mean_abs_error_g": _mean([abs(a.measured_g - c.target_g)
                                           for c in group for a in c.attempts]),
                "fallbacks": sum(a.fallback for a in all_attempts),
                "spills": sum(a.spill for a in all_attempts),
                "refused": sum(a.refused for a in all_attempts),
                "min_candidates": min((a.candidates for a in all_attempts if a.candidates),
                                      default=0),
                "size_independent": method in SIZE_INDEPENDENT,
                "order_tol_pct": sorted({c.order_tol_pct for c in group}),
                "judged_by": "scale readings (whole grams)",
            }
            rec["rate_header_g"] = rec["successes_header_g"] / n if n else math.nan
            rec.update(miss_budget(group))
            if reference is not None:
                rec["paper_rate"] = reference.get((food, size, method, t_index, tol))
            records.append(rec)
    return records


def miss_budget(cells: list[CellResult]) -> dict[str, float]:
    """Where the misses come from, in % of the target, over the grasps made (diagnostic,
    from the simulator's own numbers; never judged): `offset`, the chosen grasp's noise-free
    expected mass against the target (what the rule chose: mean and std), and `scatter`,
    the plant's grasp against that expectation (std: what no rule chooses away except by
    choosing quieter spots). A rule misses a band of +-tol when offset and scatter together
    leave it."""
    offset, scatter = [], []
    for c in cells:
        for a in c.attempts:
            if not a.refused and math.isfinite(a.expected_g) and c.target_g > 0:
                offset.append(100.0 * (a.expected_g - c.target_g) / c.target_g)
                if math.isfinite(a.true_g):
                    scatter.append(100.0 * (a.true_g - a.expected_g) / c.target_g)
    if len(offset) < 2:
        return {}
    out = {"offset_mean_pct": statistics.fmean(offset),
           "offset_sd_pct": statistics.pstdev(offset)}
    if len(scatter) >= 2:
        out["scatter_sd_pct"] = statistics.pstdev(scatter)
    return out


def validate_record(rec: dict[str, Any]) -> None:
    """Raise ValueError naming the first missing or out-of-range key of a record."""
    for key in REQUIRED_KEYS:
        if key not in rec:
            raise ValueError(f"record misses key {key!r}")
    if rec["attempts"] < rec["successes"] or rec["successes"] < 0:
        raise ValueError(f"record has successes={rec['successes']} of attempts={rec['attempts']}")
    if rec["attempts"] and not 0.0 <= rec["rate"] <= 1.0:
        raise ValueError(f"record rate {rec['rate']} outside [0, 1]")
    if rec["attempts"] and not rec["ci_low"] <= rec["rate"] <= rec["ci_high"]:
        raise ValueError(f"record interval [{rec['ci_low']}, {rec['ci_high']}] "
                         f"does not contain rate {rec['rate']}")


def _clean(value: Any) -> Any:
    """JSON has no NaN: write null instead."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, list):
        return [_clean(v) for v in value]
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    return value


def write_records(path: Path, records: list[dict[str, Any]], meta: dict[str, Any] | None = None
                  ) -> None:
    """Write the records as a JSON list (strict JSON: NaN as null). Meta goes beside it."""
    for rec in records:
        validate_record(rec)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_clean(records), indent=1, allow_nan=False))
    tmp.replace(path)
    if meta is not None:
        meta_path = path.with_suffix(".meta.json")
        meta_path.write_text(json.dumps(_clean(meta), indent=1, allow_nan=False))


def read_records(path: Path) -> list[dict[str, Any]]:
    data = json.loads(Path(path).read_text())
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a JSON list of records")
    out = []
    for rec in data:
        rec = {k: (math.nan if v is None and k in ("rate", "ci_low", "ci_high") else v)
               for k, v in rec.items()}
        out.append(rec)
    return out
