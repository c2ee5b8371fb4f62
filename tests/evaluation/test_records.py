"""Records: pooled over seeds, size-independent methods under every size, strict JSON."""

from __future__ import annotations

import json
import math

import pytest

from cellctl.evaluation.records import (
    REQUIRED_KEYS,
    Attempt,
    CellResult,
    aggregate,
    read_records,
    validate_record,
    write_records,
)


def _cell(seed: int, method: str, size: int, measured: list[float], target: float = 22.0
          ) -> CellResult:
    return CellResult("coffee", seed, size, method, "mean", 1, target,
                      [Attempt(0.0, 0.0, m, predicted_g=target) for m in measured])


def test_aggregate_pools_seeds_and_judges_each_tolerance() -> None:
    cells = [_cell(0, "baseline", 50, [22, 23, 24, 30]),
             _cell(1, "baseline", 50, [21, 20, 22, 40])]
    recs = aggregate(cells, sizes=[50])
    by_tol = {r["tol_pct"]: r for r in recs}
    assert set(by_tol) == {5.0, 10.0}
    # 5 %: 1.1 g band -> {22, 23}, {21, 22}; 10 %: 2.2 g -> {22, 23, 24}, {21, 20, 22}
    assert by_tol[5.0]["successes"] == 4 and by_tol[5.0]["attempts"] == 8
    assert by_tol[10.0]["successes"] == 6
    assert by_tol[10.0]["rate_per_seed"] == [0.75, 0.75]
    # the paper's header grams (2 g at 5 %) also let 24 and 20 pass
    assert by_tol[5.0]["successes_header_g"] == 6
    for rec in recs:
        validate_record(rec)
        assert set(REQUIRED_KEYS) <= set(rec)


def test_size_independent_methods_appear_under_every_size() -> None:
    cells = [_cell(0, "oracle", 0, [22, 22]), _cell(0, "ee", 50, [22, 10]),
             _cell(0, "ee", 100, [22, 22])]
    recs = aggregate(cells, sizes=[50, 100])
    oracle = [r for r in recs if r["method"] == "oracle" and r["tol_pct"] == 10.0]
    assert sorted(r["size"] for r in oracle) == [50, 100]
    assert all(r["size_independent"] for r in oracle)


def test_a_cell_whose_order_carried_a_tolerance_is_judged_at_it_alone() -> None:
    # p-success plans with the order's tolerance: its 5 % order is judged at 5 %, its 10 %
    # order at 10 %; a rule without a tolerance is one cell judged at both
    at5 = _cell(0, "p-success", 50, [22, 22])
    at5.order_tol_pct = 5.0
    at10 = _cell(0, "p-success", 50, [24, 24, 24])
    at10.order_tol_pct = 10.0
    recs = aggregate([at5, at10, _cell(0, "oracle", 0, [22, 24])], sizes=[50])
    by = {(r["method"], r["tol_pct"]): r for r in recs}
    assert by[("p-success", 5.0)]["attempts"] == 2 and by[("p-success", 5.0)]["rate"] == 1.0
    assert by[("p-success", 5.0)]["order_tol_pct"] == [5.0]
    assert by[("p-success", 10.0)]["attempts"] == 3 and by[("p-success", 10.0)]["rate"] == 1.0
    assert by[("oracle", 5.0)]["successes"] == 1 and by[("oracle", 10.0)]["successes"] == 2


def test_only_rules_that_plan_with_the_tolerance_get_an_order_per_tolerance() -> None:
    from cellctl.evaluation.harness import EvalConfig

    cfg = EvalConfig(foods=["coffee"], methods=["baseline", "p-success"])
    assert cfg.order_tolerances("p-success") == [5.0, 10.0]
    assert cfg.order_tolerances("baseline") == [0.0]
    fixed = EvalConfig(foods=["coffee"], methods=["p-success"], tolerance_pct=7.0)
    assert fixed.order_tolerances("p-success") == [7.0]


def test_validate_names_the_problem() -> None:
    rec = aggregate([_cell(0, "ee", 50, [22])], sizes=[50])[0]
    bad = dict(rec)
    del bad["ci_low"]
    with pytest.raises(ValueError, match="ci_low"):
        validate_record(bad)
    bad = dict(rec, successes=5)
    with pytest.raises(ValueError, match="successes"):
        validate_record(bad)


def test_write_read_roundtrip_is_strict_json(tmp_path) -> None:
    recs = aggregate([_cell(0, "ee", 50, [22, float("nan")])], sizes=[50])
    path = tmp_path / "out.json"
    write_records(path, recs, meta={"wall_s": 1.0})
    text = path.read_text()
    assert "NaN" not in text
    assert json.loads(text)[0]["food"] == "coffee"
    back = read_records(path)
    assert back[0]["successes"] == recs[0]["successes"]
    assert (tmp_path / "out.meta.json").exists()


def test_cell_json_roundtrip() -> None:
    cell = _cell(3, "rnd", 200, [20.0, 21.0])
    back = CellResult.from_json(json.loads(json.dumps(cell.to_json())))
    assert (back.food, back.seed, back.size, back.method) == ("coffee", 3, 200, "rnd")
    assert [a.measured_g for a in back.attempts] == [20.0, 21.0]
    assert math.isnan(back.attempts[0].uncertainty)
