"""The paper-layout table, the figures and the resumable-run files."""

from __future__ import annotations

import numpy as np

from cellctl.evaluation.cache import RunLayout, atomic_write_json, fingerprint, read_json
from cellctl.evaluation.plots import plot_mass_histograms, plot_success_vs_size
from cellctl.evaluation.records import Attempt, CellResult, aggregate
from cellctl.evaluation.reference import reference_index
from cellctl.evaluation.table import format_markdown, format_table


def _records() -> list[dict]:
    cells = []
    for t_index, (label, target) in enumerate([("mean-std", 17.0), ("mean", 22.0),
                                               ("mean+std", 27.0)]):
        for method, size in [("random", 0), ("baseline", 50), ("ee", 50), ("baseline", 100),
                             ("ee", 100), ("oracle", 0)]:
            measured = [target, target + 1, target + 4, target - 2]
            cells.append(CellResult("coffee", 0, size, method, label, t_index, target,
                                    [Attempt(0, 0, m) for m in measured]))
    return aggregate(cells, sizes=[50, 100], reference=reference_index())


def test_text_table_has_the_paper_layout() -> None:
    text = format_table(_records(), "coffee")
    lines = text.splitlines()
    header = lines[1]
    for col in ("17 g 5% (0.85 g)", "17 g 10% (1.7 g)", "22 g 5% (1.1 g)", "27 g 10% (2.7 g)"):
        assert col in header
    body = [line for line in lines[3:] if line.strip()]
    assert len(body) == 2 * 4  # 2 sizes x 4 methods
    assert body[0].split()[:2] == ["50", "Random"]
    assert "Oracle" in body[3]
    assert format_table(_records(), "rice") == "rice: no results\n"


def test_markdown_puts_the_paper_beside_ours() -> None:
    md = format_markdown(_records(), "coffee")
    row = next(line for line in md.splitlines() if line.startswith("| 50 | EE |"))
    # coffee, 50 samples, EE, 17 g, 5 %: the paper says 0.52
    assert "/ 0.52" in row.split("|")[3]


def test_plots_are_written(tmp_path) -> None:
    out = plot_success_vs_size(_records(), "coffee", tmp_path / "s.png")
    assert out.stat().st_size > 1000
    masses = np.random.default_rng(0).normal(22, 5, 300)
    hist = plot_mass_histograms(masses, "coffee", tmp_path / "h.png")
    assert hist.stat().st_size > 1000


def test_cache_files_are_atomic_and_torn_files_read_as_missing(tmp_path) -> None:
    path = RunLayout(tmp_path).cell_file("coffee", 1, "ee", 50, "mean+std")
    atomic_write_json(path, {"a": 1})
    assert read_json(path) == {"a": 1}
    assert not list(path.parent.glob(".*tmp"))
    path.write_text('{"a": ')   # a torn write from some other tool
    assert read_json(path) is None
    assert read_json(tmp_path / "missing.json") is None


def test_fingerprint_is_stable_and_sensitive() -> None:
    a = fingerprint({"attempts": 50, "seed": 1})
    assert a == fingerprint({"seed": 1, "attempts": 50})
    assert a != fingerprint({"attempts": 51, "seed": 1})


def test_report_writes_tables_and_figures(tmp_path) -> None:
    from cellctl.evaluation.report import write_report

    meta = {"foods": {"coffee": {"targets": [{"label": "mean", "grams": 22.0}],
                                 "train_mean_g": 22.0, "train_std_g": 5.0,
                                 "masses_first_seed": list(np.random.default_rng(1)
                                                           .normal(22, 5, 200))}}}
    tables = write_report(_records(), meta, tmp_path, "cellctl eval --food coffee")
    text = tables.read_text()
    assert tables.name == "tables_coffee.md"
    assert "cellctl eval --food coffee" in text and "| 50 | EE |" in text
    assert (tmp_path / "coffee_mass_hist.png").exists()
    assert (tmp_path / "coffee_success_vs_size.png").exists()
