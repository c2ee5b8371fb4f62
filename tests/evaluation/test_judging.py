"""Targets from data, tolerances in grams as the paper's headers, judging by the scales."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.evaluation.judging import (
    data_targets,
    header_tolerance_g,
    judge,
    judge_header,
    paper_targets,
    tolerance_g,
)


@pytest.mark.parametrize(("target", "tol", "grams"), [
    (17, 5, 1), (17, 10, 2), (22, 5, 2), (22, 10, 3), (27, 5, 2), (27, 10, 3),
    (45, 5, 3), (45, 10, 5), (60, 5, 3), (60, 10, 6), (75, 5, 4), (75, 10, 8),
    (20, 5, 1), (20, 10, 2), (30, 5, 2), (30, 10, 3),
])
def test_header_tolerance_reproduces_every_header_of_the_paper(target: float, tol: float,
                                                               grams: float) -> None:
    assert header_tolerance_g(target, tol) == grams


def test_judge_is_the_papers_formula_on_the_measured_mass() -> None:
    assert tolerance_g(22, 5) == pytest.approx(1.1)
    assert judge(22.0, 22.0, 5)
    assert judge(23.0, 22.0, 5)        # 1.1 g band
    assert not judge(24.0, 22.0, 5)
    assert judge(20.0, 22.0, 10)       # 2.2 g band
    assert not judge(19.5, 22.0, 10)
    assert judge(57.0, 60.0, 5)        # 3 g band, the boundary counts
    assert not judge(float("nan"), 22.0, 10)
    with pytest.raises(ValueError):
        judge(22.0, 0.0, 5)


def test_header_rule_is_more_lenient() -> None:
    assert judge_header(24.0, 22.0, 5) and not judge(24.0, 22.0, 5)
    assert judge_header(19.0, 22.0, 10) and not judge(19.0, 22.0, 10)
    assert not judge_header(25.0, 22.0, 5)


def test_data_targets_are_mean_minus_std_mean_mean_plus_std_in_whole_grams() -> None:
    rng = np.random.default_rng(0)
    masses = rng.normal(22.0, 5.0, 1000)
    targets = data_targets(masses)
    assert [t.label for t in targets] == ["mean-std", "mean", "mean+std"]
    mean, std = masses.mean(), masses.std(ddof=1)
    assert [t.grams for t in targets] == [round(mean - std), round(mean), round(mean + std)]


def test_data_targets_need_data() -> None:
    with pytest.raises(ValueError, match="at least 2"):
        data_targets(np.array([np.nan, 3.0]))


def test_paper_targets() -> None:
    assert [t.grams for t in paper_targets("coffee")] == [17, 22, 27]
    assert [t.grams for t in paper_targets("rice")] == [45, 60, 75]
    assert [(t.label, t.grams) for t in paper_targets("peanuts")] == [("mean", 30)]
    with pytest.raises(ValueError, match="no fixed targets"):
        paper_targets("sugar")
