"""The paper's numbers as data: complete, in range, spot-checked against the tables."""

from __future__ import annotations

from cellctl.evaluation.judging import PAPER_TARGETS_G, header_tolerance_g
from cellctl.evaluation.reference import load_reference, reference_index


def test_table_one_and_two_are_complete() -> None:
    cells = load_reference()
    # Table I: 2 foods x 5 sizes x 4 methods x 3 targets x 2 tols; Table II: 2 x 1 x 4 x 1 x 2
    assert len(cells) == 2 * 5 * 4 * 3 * 2 + 2 * 4 * 2
    assert all(0.0 <= c.rate <= 1.0 for c in cells)


def test_spot_values_match_the_paper() -> None:
    ref = reference_index()
    assert ref[("coffee", 50, "ee", 0, 10.0)] == 0.82
    assert ref[("coffee", 1000, "baseline", 1, 10.0)] == 0.98
    assert ref[("rice", 200, "random", 1, 10.0)] == 0.295
    assert ref[("rice", 1000, "baseline", 2, 10.0)] == 1.00
    assert ref[("oatmeal", 50, "rnd", 0, 5.0)] == 0.46
    assert ref[("peanuts", 50, "ee", 0, 10.0)] == 0.61


def test_the_paper_tolerances_agree_with_our_gram_rule() -> None:
    for c in load_reference():
        assert c.target_g == PAPER_TARGETS_G[c.food][c.target_index]
        assert c.tol_g == header_tolerance_g(c.target_g, c.tol_pct)
