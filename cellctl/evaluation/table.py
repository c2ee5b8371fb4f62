"""The results table in the paper's layout: rows = dataset size x method, columns =
targets x tolerance (5 %, 10 %), one block per food. Text for the terminal, Markdown for
docs/results.md (optionally with the paper's number beside ours)."""

from __future__ import annotations

import math
from typing import Any

METHOD_ORDER = ("random", "baseline", "ee", "ee-oof", "rnd", "p-success", "oracle", "oracle-u")
METHOD_NAMES = {"random": "Random", "baseline": "Baseline", "ee": "EE", "ee-oof": "EE-OOF",
                "rnd": "RND", "p-success": "P-success", "oracle": "Oracle",
                "oracle-u": "Oracle-U"}
TOLS = (5.0, 10.0)


def _fmt_rate(rec: dict[str, Any] | None, with_ci: bool) -> str:
    if rec is None or rec.get("rate") is None or not math.isfinite(rec["rate"]):
        return "-"
    text = f"{rec['rate']:.2f}"
    if with_ci:
        text += f" [{rec['ci_low']:.2f},{rec['ci_high']:.2f}]"
    return text


def _fmt_paper(rec: dict[str, Any] | None) -> str:
    if rec is None or rec.get("paper_rate") is None:
        return ""
    return f"{rec['paper_rate']:.2f}"


def _index(records: list[dict[str, Any]], food: str) -> tuple[dict, list[int], list[str],
                                                               list[int], dict[int, float]]:
    idx: dict[tuple, dict[str, Any]] = {}
    sizes: set[int] = set()
    methods: set[str] = set()
    targets: dict[int, float] = {}
    for rec in records:
        if rec["food"] != food:
            continue
        idx[(rec["size"], rec["method"], rec["target_index"], float(rec["tol_pct"]))] = rec
        sizes.add(rec["size"])
        methods.add(rec["method"])
        targets[rec["target_index"]] = rec["target_g"]
    ordered = [m for m in METHOD_ORDER if m in methods] + sorted(methods - set(METHOD_ORDER))
    return idx, sorted(sizes), ordered, sorted(targets), targets


def _header_cells(food: str, idx: dict, t_indices: list[int], targets: dict[int, float]
                  ) -> list[str]:
    cells = []
    for t in t_indices:
        for tol in TOLS:
            tol_g = next((r["tol_g"] for k, r in idx.items() if k[2] == t and k[3] == tol), None)
            tol_text = f"{tol:g}% ({tol_g:.3g} g)" if tol_g is not None else f"{tol:g}%"
            cells.append(f"{targets[t]:g} g {tol_text}")
    return cells


def _rows(idx: dict, sizes: list[int], methods: list[str], t_indices: list[int]
          ) -> list[tuple[int, str]]:
    """The (size, rule) rows of a table: a rule's row only at the sizes it was run at (a
    food's records may come from two runs)."""
    return [(size, method) for size in sizes for method in methods
            if any((size, method, t, tol) in idx for t in t_indices for tol in TOLS)]


def format_table(records: list[dict[str, Any]], food: str, with_ci: bool = True) -> str:
    """One food's block as aligned text in the paper's layout."""
    idx, sizes, methods, t_indices, targets = _index(records, food)
    if not idx:
        return f"{food}: no results\n"
    header = ["size", "method"] + _header_cells(food, idx, t_indices, targets)
    rows = [header]
    for size, method in _rows(idx, sizes, methods, t_indices):
        row = [str(size), METHOD_NAMES.get(method, method)]
        for t in t_indices:
            for tol in TOLS:
                row.append(_fmt_rate(idx.get((size, method, t, tol)), with_ci))
        rows.append(row)
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = [f"{food}  (success rate judged by scale readings; 95 % Wilson interval)"]
    for n, row in enumerate(rows):
        lines.append("  ".join(c.ljust(w) if i < 2 else c.rjust(w)
                               for i, (c, w) in enumerate(zip(row, widths, strict=True))))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines) + "\n"


def format_markdown(records: list[dict[str, Any]], food: str, with_paper: bool = True) -> str:
    """One food's block as a Markdown table; `ours [CI] / paper` per cell."""
    idx, sizes, methods, t_indices, targets = _index(records, food)
    if not idx:
        return f"*{food}: no results*\n"
    header = ["size", "method"] + _header_cells(food, idx, t_indices, targets)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for size, method in _rows(idx, sizes, methods, t_indices):
        row = [str(size), METHOD_NAMES.get(method, method)]
        for t in t_indices:
            for tol in TOLS:
                rec = idx.get((size, method, t, tol))
                cell = _fmt_rate(rec, with_ci=True)
                paper = _fmt_paper(rec) if with_paper else ""
                row.append(f"{cell} / {paper}" if paper else cell)
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"
