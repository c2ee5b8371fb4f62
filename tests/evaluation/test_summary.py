"""`cellctl eval-summary`: rates averaged over the targets and divided by the oracle's."""

from __future__ import annotations

from cellctl.evaluation.summary import mean_rates, summary_lines


def _rec(method: str, target: int, rate: float, tol: float = 10.0) -> dict:
    return {"food": "bean", "size": 20, "method": method, "target_index": target,
            "tol_pct": tol, "rate": rate}


def test_the_best_learned_rule_is_divided_by_the_oracle_on_the_same_trays():
    records = [_rec("oracle", 0, 1.0), _rec("oracle", 1, 0.6),
               _rec("baseline", 0, 0.2), _rec("baseline", 1, 0.4),
               _rec("p-success", 0, 0.7), _rec("p-success", 1, 0.5),
               _rec("random", 0, 0.1), _rec("random", 1, 0.3)]
    assert abs(mean_rates(records)[("bean", 20, "p-success", 10.0)] - 0.6) < 1e-12
    row = next(line for line in summary_lines(records) if line.startswith("| 20 | 10 %"))
    # random 0.2, baseline 0.3, p-success 0.6, oracle 0.8: best learned / oracle = 0.75
    assert row == "| 20 | 10 % | 0.20 | 0.30 | 0.60 | 0.80 | 0.750 | 0.750 |"
    # records without p-success (e.g. the paper's rules alone): no column of NaNs for it
    paper = [r for r in records if r["method"] != "p-success"]
    lines = summary_lines(paper)
    assert "| size | tol | random | baseline | oracle | best learned / oracle |" in lines
    assert "| 20 | 10 % | 0.20 | 0.30 | 0.80 | 0.375 |" in lines


def test_a_rule_not_run_at_a_size_is_a_dash_not_nan():
    records = [_rec("oracle", 0, 1.0), _rec("random", 0, 0.2), _rec("baseline", 0, 0.4)]
    records += [{**r, "size": 500} for r in records] + [
        {**_rec("p-success", 0, 0.9), "size": 500}]
    lines = summary_lines(records)
    assert "| 20 | 10 % | 0.20 | 0.40 | – | 1.00 | 0.400 | – |" in lines
    assert "| 500 | 10 % | 0.20 | 0.40 | 0.90 | 1.00 | 0.900 | 0.900 |" in lines
    assert not any("nan" in line for line in lines)


def test_it_names_every_learned_rule_that_fell_below_random():
    records = [_rec("random", 0, 0.3), _rec("baseline", 0, 0.2), _rec("p-success", 0, 0.9),
               _rec("oracle", 0, 1.0)]
    lines = summary_lines(records)
    assert "Below random grasping on bean: baseline at 20 samples, 10 % (0.200 < 0.300)." in lines
    fine = summary_lines([_rec("random", 0, 0.3), _rec("p-success", 0, 0.9)])
    assert "Every learned rule at or above random grasping on bean." in fine


def test_report_writes_plots_and_tables_from_the_records_alone(tmp_path):
    # `eval-summary F.json --report D`: the plots and per-target tables of `cellctl eval
    # --report`, from the written records and their meta, without running anything again
    import argparse

    from cellctl.evaluation import summary
    from cellctl.evaluation.records import Attempt, CellResult, aggregate, write_records

    cells = [CellResult("bean", 0, size, method, "mean", 1, 22.0,
                        [Attempt(0.0, 0.0, m) for m in (21.0, 22.0, 25.0)])
             for method, size in (("random", 0), ("baseline", 20), ("oracle", 0))]
    path = tmp_path / "bean.json"
    write_records(path, aggregate(cells, [20]), {"command": "cellctl eval --food bean"})
    parser = argparse.ArgumentParser()
    summary.configure(parser)
    out = tmp_path / "report"
    assert summary.run(parser.parse_args([str(path), "--report", str(out)])) == 0
    tables = (out / "tables_bean.md").read_text()
    assert "Reproduce: `cellctl eval --food bean`" in tables and "Baseline" in tables
    assert (out / "bean_success_vs_size.png").stat().st_size > 1000


def test_one_report_per_food_from_two_runs_on_the_same_trays(tmp_path, capsys):
    # the paper's seven rules in one run, p-success at two sizes in another: one table and
    # one plot for the food with every rule, both commands to reproduce it; runs whose
    # targets differ (other collections) are not pooled
    import argparse

    from cellctl.evaluation import summary
    from cellctl.evaluation.records import Attempt, CellResult, aggregate, write_records

    def run(name: str, rules: tuple, target_g: float = 22.0) -> str:
        cells = [CellResult("bean", 0, size, method, "mean", 1, target_g,
                            [Attempt(0.0, 0.0, m) for m in (21.0, 22.0, 25.0)])
                 for method, size in rules]
        meta = {"command": f"cellctl eval {name}",
                "foods": {"bean": {"targets": [{"label": "mean", "grams": target_g}],
                                   "train_mean_g": target_g, "train_std_g": 2.0}}}
        write_records(tmp_path / name, aggregate(cells, [20, 500]), meta)
        return str(tmp_path / name)

    paper = run("paper.json", (("random", 0), ("baseline", 20), ("baseline", 500),
                               ("oracle", 0)))
    ours = run("p.json", (("p-success", 500),))
    parser = argparse.ArgumentParser()
    summary.configure(parser)
    out = tmp_path / "report"
    metas = [str(tmp_path / "paper.meta.json"), str(tmp_path / "p.meta.json")]
    # as a shell expands results/*.json: the records and their metas
    assert summary.run(parser.parse_args([paper, *metas, ours, "--report", str(out)])) == 0
    tables = (out / "tables_bean.md").read_text()
    assert "Reproduce: `cellctl eval paper.json`" in tables
    assert "Reproduce: `cellctl eval p.json`" in tables
    assert "Baseline" in tables and "| 500 | P-success |" in tables
    assert "| 20 | P-success |" not in tables           # not run at 20 samples: no row
    assert "wrote plots and tables of bean (paper.json, p.json)" in capsys.readouterr().out
    other = run("other.json", (("p-success", 20),), target_g=30.0)
    assert summary.run(parser.parse_args([paper, other, "--report", str(out)])) == 2
    assert "bean's runs had different targets" in capsys.readouterr().out


def test_two_files_with_the_same_cell_are_refused_not_averaged(tmp_path, capsys):
    # e.g. an old and a new run of one food: averaging them would print a rate neither run had
    import argparse
    import json

    from cellctl.evaluation import summary

    for name, rate in (("old.json", 0.7), ("new.json", 0.9)):
        (tmp_path / name).write_text(json.dumps([{**_rec("p-success", 0, rate),
                                                  "target_label": "mean"}]))
    parser = argparse.ArgumentParser()
    summary.configure(parser)
    assert summary.run(parser.parse_args([str(tmp_path / "old.json"),
                                          str(tmp_path / "new.json")])) == 2
    out = capsys.readouterr().out
    assert "both hold bean p-success at 20 samples" in out and "0.80" not in out


def test_the_miss_budget_splits_a_rules_misses_into_its_choice_and_the_plants_scatter():
    # two grasps at a 20 g target: chosen where 21 g and 19 g are expected (offset +-5 %),
    # the plant then gave 1 g more than expected both times (scatter 0: no spread about it)
    from cellctl.evaluation.records import Attempt, CellResult, aggregate
    from cellctl.evaluation.summary import budget_lines

    attempts = [Attempt(0.0, 0.0, 22.0, true_g=22.0, expected_g=21.0),
                Attempt(0.0, 0.0, 20.0, true_g=20.0, expected_g=19.0),
                Attempt(0.0, 0.0, 0.0, refused=True)]
    rec = aggregate([CellResult("bean", 0, 20, "p-success", "mean", 1, 20.0, attempts)],
                    [20])[0]
    assert rec["offset_mean_pct"] == 0.0 and abs(rec["offset_sd_pct"] - 5.0) < 1e-12
    assert rec["scatter_sd_pct"] == 0.0
    lines = budget_lines([rec], ["p-success"])
    assert "| 20 | 5 % | p-success | 0.33 | +0.0 | 5.0 | 0.0 |" in lines
    assert budget_lines([rec], ["oracle"]) == []
    # a model-free rule's cell is reported under every size: one row, size "any"
    oracle = aggregate([CellResult("bean", 0, 0, "oracle", "mean", 1, 20.0, attempts[:2])],
                       [20, 50])
    rows = [line for line in budget_lines(oracle, ["oracle"]) if "| oracle |" in line]
    assert rows == ["| any | 10 % | oracle | 1.00 | +0.0 | 5.0 | 0.0 |",
                    "| any | 5 % | oracle | 0.50 | +0.0 | 5.0 | 0.0 |"]
