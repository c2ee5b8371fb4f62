"""Training: learns from patches, early-stops, is reproducible, writes a loadable bundle."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from cellctl.training.fit import FitOptions
from cellctl.training.pipeline import TrainConfig, split, train_models
from cellctl.training.synthetic import synthetic_patches

torch.set_num_threads(1)


def tiny_config(seed: int = 0) -> TrainConfig:
    return TrainConfig(seed=seed, k_folds=2, progress=False,
                       fit=FitOptions(max_steps=120, patience=8),
                       oof_fit=FitOptions(max_steps=30, patience=5),
                       head_fit=FitOptions(batch_size=64, max_steps=60, patience=8),
                       rnd_fit=FitOptions(max_steps=15, patience=5))


@pytest.fixture(scope="module")
def data():
    return synthetic_patches(100, seed=11)


@pytest.fixture(scope="module")
def trained(data):
    rgb, h, m = data
    return train_models(rgb, h, m, tiny_config())


def test_the_mass_model_beats_predicting_the_mean(trained):
    m = trained.metrics
    assert m["mass_val_rmse_g"] < 0.75 * m["predict_mean_val_rmse_g"]


def test_early_stopping_keeps_the_best_validation_epoch(trained, data):
    rgb, h, m = data
    curve = trained.curves[0]
    assert curve.name == "mass" and curve.best_val == min(curve.val)
    va = trained.val_index
    pred = trained.models.patch_scores(rgb[va], h[va]).mass
    norm_mse = np.mean(((pred - m[va]) / trained.models.mass_std) ** 2)
    assert norm_mse == pytest.approx(curve.best_val, rel=1e-4)


def test_ee_targets_differ_in_sample_and_out_of_fold(trained):
    m = trained.metrics
    assert m["k_folds"] == 2
    assert m["oof_mae_g"] != m["in_sample_mae_g"]
    ee = [c for c in trained.curves if c.name in ("ee", "ee-oof")]
    assert len(ee) == 2 and all(np.isfinite(c.best_val) for c in ee)


def test_training_is_reproducible_with_a_seed(data):
    rgb, h, m = data
    rgb, h, m = rgb[:40], h[:40], m[:40]
    cfg = tiny_config(seed=5)
    cfg.fit = FitOptions(max_steps=20, patience=3)
    a = train_models(rgb, h, m, cfg).models.state_dict()
    b = train_models(rgb, h, m, cfg).models.state_dict()
    for net in a:
        for key in a[net]:
            torch.testing.assert_close(a[net][key], b[net][key], atol=0, rtol=0)


def test_split_holds_out_a_validation_set_and_refuses_tiny_data():
    tr, va = split(50, 0.2, np.random.default_rng(0))
    assert len(va) == 10 and len(tr) == 40 and not set(tr) & set(va)
    with pytest.raises(ValueError, match="at least"):
        split(5, 0.2, np.random.default_rng(0))


def test_cli_trains_from_the_store_and_writes_a_bundle(tmp_path, data, monkeypatch):
    from cellctl.data.store import Sample, SampleStore
    from cellctl.training import cli
    from models.bundle import load_bundle

    rgb, h, m = data
    db = tmp_path / "samples.db"
    with SampleStore(db) as store:
        for i in range(60):
            store.add(Sample(food="coffee", mode="collect", run_id="r", cycle=i, pick_tray=0,
                             x_mm=100.0, y_mm=100.0, z_mm=50.0, u_px=100.0, v_px=100.0,
                             pick_delta_g=float(m[i]), place_delta_g=float(m[i]),
                             mass_g=float(m[i]), spill=False, patch_rgb=rgb[i],
                             patch_height=h[i]))
    monkeypatch.setattr(cli, "TrainConfig", lambda **kw: _merge(tiny_config(), kw))
    out = tmp_path / "bundle"
    parser = __import__("argparse").ArgumentParser()
    cli.configure(parser)
    args = parser.parse_args(["--db", str(db), "--food", "coffee", "--size", "50",
                              "--out", str(out), "--seed", "1", "--no-progress"])
    assert cli.run(args) == 0
    meta = json.loads((out / "bundle.json").read_text())
    assert meta["food"] == "coffee" and meta["sizes"]["samples"] == 50
    assert meta["version"].startswith("coffee-") and len(meta["dataset_hash"]) == 16
    assert (out / "curves.png").stat().st_size > 1000
    lo, hi = meta["mass_range_g"]
    assert m[:50].min() <= lo < hi <= m[:50].max()
    assert load_bundle(out).version == meta["version"]
    bad = parser.parse_args(["--db", str(db), "--food", "rice", "--out", str(out)])
    assert cli.run(bad) == 2


def _merge(cfg: TrainConfig, kw: dict) -> TrainConfig:
    cfg.seed = kw.get("seed", cfg.seed)
    cfg.net = kw.get("net", cfg.net)
    return cfg


def test_the_network_learns_against_the_configured_insertion_geometry():
    from cellctl.controller.config import load_cell, load_controller
    from cellctl.training.pipeline import TrainConfig, site_net_config

    net = TrainConfig().net
    assert net.grasp_depth_mm == load_cell().grasp_depth_mm
    assert net.min_grasp_z_mm == load_controller().min_grasp_z_mm
    assert site_net_config(height_mode="colormap").height_mode == "colormap"
