"""The paper's success rates (Tables I and II) as data, from `paper_reference.toml`."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

REFERENCE_PATH = Path(__file__).with_name("paper_reference.toml")
TOLERANCES_PCT = (5.0, 10.0)


@dataclass(frozen=True)
class PaperCell:
    food: str
    size: int
    method: str
    target_g: float
    target_index: int   # 0, 1, 2 in the paper's column order
    tol_pct: float
    tol_g: float
    rate: float
    table: str          # "table1" or "table2"


def load_reference(path: Path = REFERENCE_PATH) -> list[PaperCell]:
    """Every cell of the paper's tables, one `PaperCell` each."""
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    cells: list[PaperCell] = []
    for table, foods in data.items():
        for food, spec in foods.items():
            targets = [float(t) for t in spec["targets_g"]]
            tols = spec["tolerance_g"]
            for size_key, methods in spec["sizes"].items():
                for method, rates in methods.items():
                    if len(rates) != 2 * len(targets):
                        raise ValueError(f"{path}: {table}.{food}.sizes.{size_key}.{method} "
                                         f"has {len(rates)} rates, expected {2 * len(targets)}")
                    for i, target in enumerate(targets):
                        for j, tol_pct in enumerate(TOLERANCES_PCT):
                            cells.append(PaperCell(food, int(size_key), method, target, i,
                                                   tol_pct, float(tols[i][j]),
                                                   float(rates[2 * i + j]), table))
    return cells


def reference_index(cells: list[PaperCell] | None = None
                    ) -> dict[tuple[str, int, str, int, float], float]:
    """Look-up (food, size, method, target_index, tol_pct) -> the paper's rate."""
    cells = load_reference() if cells is None else cells
    return {(c.food, c.size, c.method, c.target_index, c.tol_pct): c.rate for c in cells}
