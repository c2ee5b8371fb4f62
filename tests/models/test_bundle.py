"""Bundles round-trip exactly and refuse to load when broken, naming what is wrong."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from cellctl.training.synthetic import synthetic_patches
from cellctl.vision.inputs import InputNorm
from models.bundle import FORMAT, BundleError, load_bundle, save_bundle
from models.estimator import ModelSet
from models.fcn import NetConfig


def _ms() -> ModelSet:
    norm = InputNorm(height_mean=0.3, height_std=6.0)
    return ModelSet(NetConfig(), norm, replace(norm, clip=5.0), 20.0, 3.0, seed=7).eval()


def test_bundle_round_trip_gives_identical_scores(tmp_path):
    ms = _ms()
    rgb, h, _ = synthetic_patches(8, seed=1)
    path = save_bundle(tmp_path / "b", ms, {"food": "coffee", "version": "coffee-test",
                                             "mass_range_g": [10.0, 30.0]})
    bundle = load_bundle(path)
    assert bundle.food == "coffee" and bundle.version == "coffee-test"
    assert bundle.mass_range == (10.0, 30.0)
    a, b = ms.patch_scores(rgb, h), bundle.models.patch_scores(rgb, h)
    for key in ("mass", "ee", "ee_oof", "rnd"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))


def test_broken_bundles_say_what_is_wrong(tmp_path):
    with pytest.raises(BundleError, match="not a model bundle"):
        load_bundle(tmp_path)
    path = save_bundle(tmp_path / "b", _ms(), {"food": "rice", "version": "v"})
    meta = json.loads((path / "bundle.json").read_text())
    (path / "bundle.json").write_text("{not json")
    with pytest.raises(BundleError, match="not valid JSON"):
        load_bundle(path)
    del meta["food"]
    (path / "bundle.json").write_text(json.dumps(meta))
    with pytest.raises(BundleError, match="'food'"):
        load_bundle(path)
    meta["food"] = "rice"
    meta["models"]["net"]["c1"] = 4          # weights no longer fit the declared network
    (path / "bundle.json").write_text(json.dumps(meta))
    with pytest.raises(BundleError, match="weights do not fit"):
        load_bundle(path)
    meta["models"]["net"]["c1"] = NetConfig().c1
    for old, ok in ((2, True), (1, False), (FORMAT + 1, False)):
        meta["format"] = old
        (path / "bundle.json").write_text(json.dumps(meta))
        if ok:       # a format-2 bundle: a prior without a slope term, read as one
            assert load_bundle(path).food == "rice"
        else:
            with pytest.raises(BundleError, match=f"bundle format {old} is not one of"):
                load_bundle(path)
