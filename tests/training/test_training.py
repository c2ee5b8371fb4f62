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
                       rnd_fit=FitOptions(max_steps=15, patience=5),
                       physics_fit=FitOptions(batch_size=64, max_steps=60, patience=8))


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


def sample_store(db, data, n: int):
    """A sample store holding the first n synthetic patches as collect samples."""
    from cellctl.data.store import Sample, SampleStore

    rgb, h, m = data
    with SampleStore(db) as store:
        for i in range(n):
            store.add(Sample(food="coffee", mode="collect", run_id="r", cycle=i, pick_tray=0,
                             x_mm=100.0, y_mm=100.0, z_mm=50.0, u_px=100.0, v_px=100.0,
                             pick_delta_g=float(m[i]), place_delta_g=float(m[i]),
                             mass_g=float(m[i]), spill=False, patch_rgb=rgb[i],
                             patch_height=h[i]))
    return db


def test_cli_trains_from_the_store_and_writes_a_bundle(tmp_path, data, monkeypatch):
    from cellctl.training import cli
    from models.bundle import load_bundle

    rgb, h, m = data
    db = sample_store(tmp_path / "samples.db", data, 60)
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
    later = meta["metrics"]["later"]            # the 10 samples after the first 50
    assert later["n"] == 10 and {"cnn_mae_g", "prior_mae_g", "physics_mae_g",
                                 "inside_68", "inside_95"} <= set(later)
    assert "name = \"coffee\"" in meta["food_profile_toml"]   # the built-in profile
    # what the training cost, beside what it learned
    assert 0 < meta["metrics"]["train_s"] < 600 and meta["metrics"]["train_cpu_s"] > 0
    bad = parser.parse_args(["--db", str(db), "--food", "rice", "--out", str(out)])
    assert cli.run(bad) == 2


def test_calibration_scores_trained_bundles_and_pools_stores(tmp_path, data, monkeypatch):
    # `cellctl calibration --bundles`: the eval's bundles (DIR/n<N>) scored on the grasps
    # after their first N, no training; repeated --db/--bundles pairs pool the grasps
    from cellctl.training import calibration, cli

    rgb, h, m = data
    db = sample_store(tmp_path / "samples.db", data, 70)
    monkeypatch.setattr(cli, "TrainConfig", lambda **kw: _merge(tiny_config(), kw))
    parser = __import__("argparse").ArgumentParser()
    cli.configure(parser)
    bundles = tmp_path / "bundles"
    assert cli.run(parser.parse_args(["--db", str(db), "--food", "coffee", "--size", "50",
                                      "--out", str(bundles / "n50"), "--no-progress"])) == 0
    stored = json.loads((bundles / "n50" / "bundle.json").read_text())["metrics"]["later"]

    cal = __import__("argparse").ArgumentParser()
    calibration.configure(cal)
    one, two = tmp_path / "one.json", tmp_path / "two.json"
    assert calibration.run(cal.parse_args(["--db", str(db), "--food", "coffee", "--sizes",
                                           "50", "--bundles", str(bundles),
                                           "--json", str(one)])) == 0
    row = json.loads(one.read_text())["rows"][0]
    assert row["n"] == stored["n"] == 20       # the 20 grasps after the first 50
    for key in ("cnn_mae_g", "prior_mae_g", "physics_mae_g", "inside_68", "inside_95"):
        assert row[key] == pytest.approx(stored[key])
    assert calibration.run(cal.parse_args(
        ["--db", str(db), "--db", str(db), "--food", "coffee", "--sizes", "50",
         "--bundles", str(bundles), "--bundles", str(bundles), "--json", str(two)])) == 0
    pooled = json.loads(two.read_text())["rows"][0]
    assert pooled["n"] == 40 and pooled["inside_68"] == pytest.approx(row["inside_68"])
    mismatched = cal.parse_args(["--db", str(db), "--db", str(db), "--food", "coffee",
                                 "--sizes", "50", "--bundles", str(bundles)])
    assert calibration.run(mismatched) == 2
    absent = cal.parse_args(["--db", str(db), "--food", "coffee", "--sizes", "20",
                             "--bundles", str(bundles)])
    assert calibration.run(absent) == 2


def _merge(cfg: TrainConfig, kw: dict) -> TrainConfig:
    cfg.seed = kw.get("seed", cfg.seed)
    cfg.net = kw.get("net", cfg.net)
    cfg.prior_scale = kw.get("prior_scale", cfg.prior_scale)
    cfg.food_profile = kw.get("food_profile", cfg.food_profile)
    return cfg


def test_the_prior_model_learns_grams_and_stays_positive(trained, data):
    rgb, h, m = data
    metrics = trained.metrics
    va = trained.val_index
    mean_err = float(np.mean(np.abs(m[va] - trained.models.mass_mean)))
    assert metrics["prior_val_mae_g"] < 0.75 * mean_err
    assert 0.0 <= metrics["physics"]["correction_gate"] <= 1.0
    s = trained.models.patch_scores(rgb, h)
    assert np.all(s.pred_mean >= 0) and np.all(s.pred_std > 0) and np.all(s.mass >= 0)
    empty = trained.models.patch_scores(rgb[:3], np.zeros_like(h[:3]))   # nothing to grasp
    assert np.all(empty.pred_mean >= 0) and np.all(empty.prior == 0)


def test_a_wrong_prior_geometry_is_a_training_option(data):
    from cellctl.training.physics import GEOMETRY_GRID

    rgb, h, m = data
    cfg = tiny_config()
    cfg.prior_scale = (1.25, 0.75)
    result = train_models(rgb[:40], h[:40], m[:40], cfg)
    metrics = result.metrics["physics"]
    assert metrics["geometry_given"] == [1.25, 0.75]
    geo = result.models.physics.geo          # what the grasps measured, from that start
    assert geo.prior_scale_footprint / 1.25 == pytest.approx(
        min(GEOMETRY_GRID, key=lambda g: abs(g - geo.prior_scale_footprint / 1.25)))
    assert [geo.prior_scale_footprint, geo.prior_scale_hold] == metrics["geometry_fitted"]


def test_the_geometry_fit_recovers_a_wrong_footprint_and_keeps_a_right_one():
    from cellctl.training.physics import fit_geometry
    from models.prior import GripperGeometry, smin, swept_volume_patches

    _, h, _ = synthetic_patches(200, seed=4)
    true = GripperGeometry()
    volume, _ = swept_volume_patches(h, true)
    mass = 0.4 * smin(volume, 140.0) * np.exp(np.random.default_rng(0).normal(0, 0.03, 200))
    wrong = fit_geometry(h, mass, GripperGeometry(prior_scale_footprint=1.25))
    assert abs(wrong.prior_scale_footprint - 1.0) < 0.1
    assert fit_geometry(h[:20], mass[:20], true) == true


def test_a_bundle_carries_a_food_profile_outside_the_builtins(tmp_path, data):
    from cellctl.sim.food import load_food
    from cellctl.training.bundle import write_bundle
    from models.bundle import load_bundle

    profile = tmp_path / "sesame.toml"
    text = load_food.__globals__["resources"].files("cellctl").joinpath(
        "foods/coffee.toml").read_text().replace('name = "coffee"', 'name = "sesame"')
    profile.write_text(text)
    rgb, h, m = data
    cfg = tiny_config()
    cfg.food_profile = str(profile)
    result = train_models(rgb[:30], h[:30], m[:30], cfg)
    out = write_bundle(tmp_path / "b", result, "sesame", m[:30], "0" * 16, list(range(30)), 0)
    profile.unlink()                                # the bundle alone must do
    bundle = load_bundle(out)
    assert bundle.food == "sesame" and 'name = "sesame"' in bundle.food_profile_toml


def test_the_network_learns_against_the_configured_insertion_geometry():
    from cellctl.controller.config import load_cell, load_controller
    from cellctl.training.pipeline import TrainConfig, site_net_config

    net = TrainConfig().net
    assert net.grasp_depth_mm == load_cell().grasp_depth_mm
    assert net.min_grasp_z_mm == load_controller().min_grasp_z_mm
    assert site_net_config(height_mode="colormap").height_mode == "colormap"


def test_the_prior_takes_the_gripper_datasheet_from_cell_toml():
    from cellctl.controller.config import load_cell
    from cellctl.training.physics import geometry_from_config

    fingers = load_cell().gripper.fingers
    geo = geometry_from_config((1.25, 0.75))
    assert (geo.span_mm, geo.width_mm, geo.hold_mm, geo.capacity_cm3) == (
        fingers.span_mm, fingers.width_mm, fingers.hold_height_mm, fingers.capacity_cm3)
    assert geo.hold == fingers.hold_height_mm * 0.75 and geo.prior_scale_footprint == 1.25


def test_the_correction_gate_opens_only_on_evidence():
    from cellctl.training.physics import GATE_N0, shrunk_gate

    rng = np.random.default_rng(0)
    n = 400
    prior = rng.uniform(20, 60, n)
    r = rng.normal(0, 0.1, n)
    helps = prior * (1 + r) + rng.normal(0, 1, n)         # the correction is right
    useless = prior + rng.normal(0, 1, n)                  # it is noise
    # a right correction opens as far as its validation grasps vouch for it
    assert shrunk_gate(prior, r, helps, 1.0) > 0.6
    assert shrunk_gate(prior, r, helps, 1.0) < 1.1 * n / (n + GATE_N0)
    # the validation split of 50 and of 200 samples (10 and 40 grasps) prove little
    assert shrunk_gate(prior[:10], r[:10], helps[:10], 1.0) < 1.1 * 10 / (10 + GATE_N0)
    assert shrunk_gate(prior[:40], r[:40], helps[:40], 1.0) < 0.2
    assert shrunk_gate(prior, r, useless, 1.0) < 0.1
    assert shrunk_gate(prior, np.zeros(n), helps, 1.0) == 0.0


def test_the_surface_noise_fit_recovers_where_grasps_scatter():
    from cellctl.training.physics import fit_surface_noise

    rng = np.random.default_rng(5)
    n = 400
    feats = np.stack([rng.uniform(0, 1, n), rng.uniform(0, 2, n), rng.uniform(0, 1, n)], 1)
    true_std = 0.02 * np.exp(1.2 * feats[:, 0] + 0.0 * feats[:, 1] + 0.8 * feats[:, 2])
    rel = true_std * rng.standard_normal(n)
    model = fit_surface_noise(feats, rel)
    got = model.rel_std(feats)
    assert np.corrcoef(np.log(got), np.log(true_std))[0, 1] > 0.9
    assert np.median(got / true_std) == pytest.approx(1.0, abs=0.15)
    # the prior keeps a feature without a say near zero, and nothing is extrapolated
    assert abs(model.coef[2]) < 0.15 < model.coef[1]
    far = model.rel_std(np.array([[50.0, 0.0, 1.0]]))
    assert far[0] == pytest.approx(model.rel_std(np.array([[feats[:, 0].max(), 0.0, 1.0]]))[0])
    # constant noise and a constant feature: the constant-noise model
    flat = fit_surface_noise(np.c_[feats[:, :2], np.zeros(n)], 0.03 * rng.standard_normal(n))
    assert np.ptp(flat.rel_std(feats)) < 0.01 and flat.coef[3] == 0.0


def test_a_bundle_with_surface_noise_round_trips(tmp_path, data):
    from cellctl.training.bundle import write_bundle
    from models.bundle import load_bundle
    from models.prior import SURFACE_FEATURES

    rgb, h, m = data
    cfg = tiny_config()
    cfg.surface_noise = True
    result = train_models(rgb[:40], h[:40], m[:40], cfg)
    assert result.models.physics.surface is not None
    assert len(result.metrics["physics"]["surface_noise_coef"]) == 1 + len(SURFACE_FEATURES)
    out = write_bundle(tmp_path / "b", result, "coffee", m[:40], "0" * 16, list(range(40)), 0)
    loaded = load_bundle(out).models
    assert loaded.physics.surface == result.models.physics.surface
    a = result.models.patch_scores(rgb[40:60], h[40:60])
    b = loaded.patch_scores(rgb[40:60], h[40:60])
    np.testing.assert_array_equal(a.pred_std, b.pred_std)
    cfg.surface_noise = False           # --no-surface-noise: one level per food, as before
    plain = train_models(rgb[:40], h[:40], m[:40], cfg)
    assert plain.models.physics.surface is None and "surface_noise" not in \
        plain.models.physics.meta()
