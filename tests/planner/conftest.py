"""Fixtures of the planner tests: a synthetic frame, an untrained bundle, a bundle folder."""

from __future__ import annotations

import pytest
from planner_fixtures import make_bundle

from cellctl.training.synthetic import synthetic_frame
from models.bundle import Bundle, save_bundle


@pytest.fixture(scope="session")
def frame():
    return synthetic_frame(seed=2, hole_fraction=0.001)


@pytest.fixture
def bundle() -> Bundle:
    ms, meta = make_bundle()
    return Bundle(ms, meta)


@pytest.fixture
def bundle_dir(tmp_path):
    ms, meta = make_bundle()
    save_bundle(tmp_path / "coffee-1", ms, meta)
    return tmp_path
