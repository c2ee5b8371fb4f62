"""The CI version of the evaluation (every grasp by the controller in process): small sizes,
few attempts, one seed — invariants that must hold whatever the physics: rates in [0, 1],
random <= oracle, the oracle >= 0.95 at 10 % for the mean target, and success judged by the
scales (garbage predictions do not move the judged success)."""

from __future__ import annotations

import dataclasses
import math
import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")


import torch  # noqa: E402

from cellctl.evaluation import harness  # noqa: E402
from cellctl.evaluation.harness import EvalConfig, Evaluation  # noqa: E402
from cellctl.evaluation.records import validate_record  # noqa: E402
from cellctl.training.fit import FitOptions  # noqa: E402
from models.fcn import NetConfig  # noqa: E402

torch.set_num_threads(1)

QUICK_TRAIN = {
    "fit": FitOptions(max_epochs=15, max_steps=120, patience=5),
    "head_fit": FitOptions(lr=3e-3, batch_size=64, max_epochs=15, max_steps=120, patience=5),
    "k_folds": 2,
    "net": NetConfig(c1=4, c2=8, c3=8, hidden=8),
}


ATTEMPTS = {"random": 20, "oracle": 20}   # the model-free rules are cheap: more attempts


def _config(tmp_path, methods, attempts, sizes=(40,)) -> EvalConfig:
    return EvalConfig(foods=["coffee"], sizes=list(sizes), methods=list(methods),
                      attempts=attempts, seeds=1, collect_n=60, train_n=50,
                      workdir=tmp_path, train_options=dict(QUICK_TRAIN), progress=False,
                      attempts_by_method=dict(ATTEMPTS), jobs=1)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("quick_eval")
    cfg = _config(workdir, ["random", "baseline", "ee", "rnd", "oracle"], attempts=6)
    records, meta = Evaluation(cfg).run()
    return cfg, records, meta


def _rec(records, method, label="mean", tol=10.0):
    return next(r for r in records if r["method"] == method and r["target_label"] == label
                and r["tol_pct"] == tol)


def test_every_record_is_complete_and_in_range(quick) -> None:
    cfg, records, _ = quick
    methods = {r["method"] for r in records}
    assert methods == {"random", "baseline", "ee", "rnd", "oracle"}
    # 5 methods x 1 size x 3 targets x 2 tolerances
    assert len(records) == 5 * 1 * 3 * 2
    for rec in records:
        validate_record(rec)
        assert rec["attempts"] == cfg.attempts_for(rec["method"])
        if rec["method"] != "random":
            assert rec["min_candidates"] >= 900   # the paper's 45 x 20 grid
        assert 0.0 <= rec["rate"] <= 1.0
        assert rec["ci_low"] <= rec["rate"] <= rec["ci_high"]


def test_random_never_beats_the_oracle(quick) -> None:
    _, records, _ = quick
    for label in ("mean-std", "mean", "mean+std"):
        for tol in (5.0, 10.0):
            assert _rec(records, "random", label, tol)["rate"] <= \
                _rec(records, "oracle", label, tol)["rate"]


def test_oracle_hits_the_mean_target_at_ten_percent(quick) -> None:
    _, records, _ = quick
    assert _rec(records, "oracle")["rate"] >= 0.95


def test_targets_come_from_the_training_pool(quick) -> None:
    _, records, meta = quick
    info = meta["foods"]["coffee"]
    assert info["train_std_g"] > 0
    mean_target = next(t for t in info["targets"] if t["label"] == "mean")["grams"]
    assert mean_target == round(info["train_mean_g"])


def test_success_is_judged_by_the_scales_not_by_predictions(quick, tmp_path, monkeypatch
                                                            ) -> None:
    cfg, records, _ = quick
    from cellctl.planner.planner import Planner

    real_plan = Planner.plan

    def garbage_predictions(self, *args, **kwargs):
        plan = real_plan(self, *args, **kwargs)
        fields = {f.name for f in dataclasses.fields(plan)}
        changes = {k: v for k, v in (("predicted_g", 1e6), ("uncertainty", -1.0))
                   if k in fields}
        return dataclasses.replace(plan, **changes)

    monkeypatch.setattr(Planner, "plan", garbage_predictions)   # the planner the cell runs
    # the same collection and bundles (copied work directory), the cells recomputed
    import shutil

    shutil.copytree(cfg.workdir, tmp_path / "w", dirs_exist_ok=True)
    shutil.rmtree(tmp_path / "w" / "coffee" / "seed0" / "cells")
    again = dataclasses.replace(cfg, workdir=tmp_path / "w", methods=["baseline"])
    records2, _ = Evaluation(again).run()
    for method in ("baseline",):
        for label in ("mean-std", "mean", "mean+std"):
            a, b = _rec(records, method, label), _rec(records2, method, label)
            assert b["successes"] == a["successes"]
            assert a["mean_measured_g"] == pytest.approx(b["mean_measured_g"])
    # and the attempts really carried the garbage
    cells = list((tmp_path / "w" / "coffee" / "seed0" / "cells" / "baseline").rglob("*.json"))
    assert cells
    import json

    attempt = json.loads(cells[0].read_text())["attempts"][0]
    assert attempt["predicted_g"] == 1e6 or math.isnan(attempt["predicted_g"])


def test_a_finished_run_resumes_without_recomputing(quick, monkeypatch) -> None:
    cfg, records, meta = quick

    def must_not_run(*args, **kwargs):
        raise AssertionError("a finished cell was recomputed")

    import cellctl.sim.devices.inprocess as inprocess
    import cellctl.training.pipeline as pipeline

    monkeypatch.setattr(harness, "run_attempts", must_not_run)
    monkeypatch.setattr(inprocess.InProcessCell, "__init__", must_not_run)
    monkeypatch.setattr(pipeline, "train_models", must_not_run)
    records2, meta2 = Evaluation(cfg).run()
    assert [r["successes"] for r in records2] == [r["successes"] for r in records]
    # the trainings' time is the training's, not the resumed run's look at the bundle
    assert meta["timings"]["coffee.trainings_s"] > 10 * meta2["timings"]["coffee.trainings_s"]


def test_the_evaluation_runs_through_the_controller(tmp_path, monkeypatch) -> None:
    """Every collect run and every cell of `cellctl eval` constructs the product's
    Controller, and every attempt is a grasp result it published (a tiny run)."""
    from cellctl.controller.controller import Controller

    built: list[Controller] = []
    real_init = Controller.__init__

    def spy(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        built.append(self)

    monkeypatch.setattr(Controller, "__init__", spy)
    cfg = EvalConfig(foods=["coffee"], sizes=[10], methods=["random", "oracle"], attempts=3,
                     seeds=1, collect_n=12, train_n=10, workdir=tmp_path, progress=False,
                     jobs=1)
    records, meta = Evaluation(cfg).run()
    # one collect run, then one cell per method and target (3 data targets)
    assert len(built) == 1 + 2 * 3
    served = [c for c in built[1:] if c.cell.samples_stored]
    assert len(served) == 6 and all(c.cell.samples_stored == 3 for c in served)
    assert meta["cycles"] == 12 + 6 * 3 and meta["cycles_per_s"] > 0
    assert {r["method"] for r in records} == {"random", "oracle"}
