"""Candidates: the paper's 45 x 20 grid and the strided sampler, on the 10 px lattice."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.planner.candidates import inside, paper_grid, shrink, strided

RECT = np.array([[60, 70], [663, 70], [663, 447], [60, 447]], float)


def test_the_paper_grid_has_900_points_about_a_centimetre_apart_inside_the_margin():
    c = paper_grid(RECT, 35)
    assert len(c) == 900
    assert np.all(c.u % 10 == 5) and np.all(c.v % 10 == 5)
    assert c.u.min() >= 95 and c.u.max() <= 628 and c.v.min() >= 105 and c.v.max() <= 412
    us, vs = np.unique(c.u), np.unique(c.v)
    assert len(us) == 45 and len(vs) == 20
    assert 10 <= np.diff(us).mean() <= 14 and 10 <= np.diff(vs).mean() <= 18


def test_a_tray_rotated_in_the_image_keeps_its_grid_inside():
    angle = np.deg2rad(3)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    quad = (RECT - RECT.mean(0)) @ rot.T + RECT.mean(0)
    c = paper_grid(quad, 35)
    assert len(c) >= 880
    assert np.all(inside(shrink(quad, 35), c.u, c.v))


def test_strided_sampler_takes_every_valid_pixel_at_the_stride():
    c10 = strided(RECT, 35, 10)
    c5 = strided(RECT, 35, 5)
    assert np.all(c10.u % 10 == 5)
    assert 3.5 < len(c5) / len(c10) < 4.5
    valid = np.ones((520, 1440), bool)
    valid[:, :300] = False
    cv = strided(RECT, 35, 10, valid)
    assert cv.u.min() >= 300 and len(cv) < len(c10)
    with pytest.raises(ValueError):
        strided(RECT, 35, 0)


def test_a_region_smaller_than_its_margins_is_refused():
    with pytest.raises(ValueError, match="edge margin"):
        paper_grid(np.array([[0, 0], [50, 0], [50, 50], [0, 50]], float), 35)
