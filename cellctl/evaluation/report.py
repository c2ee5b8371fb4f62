"""Figures and Markdown tables from the records, for docs/results.md."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cellctl.evaluation.plots import plot_mass_histograms, plot_success_vs_size
from cellctl.evaluation.table import format_markdown


def write_report(records: list[dict[str, Any]], meta: dict[str, Any], out_dir: Path,
                 command: str | list[str] = "") -> Path:
    """Write per food: success-vs-size plot, mass histogram; and `tables_<foods>.md` with
    every food's table (ours [95 % CI] / the paper's). command: what reproduces the
    records (several commands when they come from several runs). Returns the tables file."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = []
    commands = [command] if isinstance(command, str) else list(command)
    for line in filter(None, commands):
        parts.append(f"Reproduce: `{line}`\n")
    for food in dict.fromkeys(r["food"] for r in records):
        info = meta.get("foods", {}).get(food, {})
        plot = plot_success_vs_size(records, food, out_dir / f"{food}_success_vs_size.png")
        lines = [f"### {food}\n"]
        if info:
            targets = ", ".join(f"{t['label']} {t['grams']:g} g" for t in info["targets"])
            lines.append(f"Random grasps (training pool, all seeds): "
                         f"{info['train_mean_g']:.1f} ± {info['train_std_g']:.1f} g; "
                         f"targets: {targets}.\n")
            masses = np.array(info.get("masses_first_seed", []), float)
            if masses.size:
                hist = plot_mass_histograms(masses, food, out_dir / f"{food}_mass_hist.png")
                lines.append(f"![{food} grasp masses]({hist.name})\n")
        lines.append(format_markdown(records, food))
        lines.append(f"![{food} success vs size]({plot.name})\n")
        parts.append("\n".join(lines))
    foods = list(dict.fromkeys(r["food"] for r in records))
    tables = out_dir / f"tables_{'_'.join(foods)}.md"
    tables.write_text("\n".join(parts))
    return tables
