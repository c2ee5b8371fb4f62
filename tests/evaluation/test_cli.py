"""`cellctl eval` flags: the issue's exact flags parse; bad values are refused with words."""

from __future__ import annotations

import argparse

import pytest

from cellctl.evaluation import cli


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="cellctl eval")
    cli.configure(parser)
    return parser.parse_args(argv)


def test_the_issues_command_line_parses() -> None:
    args = _parse(["--food", "coffee", "--food", "rice", "--sizes", "50,100,200,500,1000",
                   "--methods", "random,baseline,ee,ee-oof,rnd,oracle,oracle-u",
                   "--attempts", "50", "--seeds", "3", "--json", "out.json"])
    assert args.food == ["coffee", "rice"]
    assert args.sizes == [50, 100, 200, 500, 1000]
    assert args.methods[-1] == "oracle-u"
    assert (args.attempts, args.seeds, str(args.json)) == (50, 3, "out.json")
    assert "--sizes 50,100,200,500,1000" in cli.command_line(args)


@pytest.mark.parametrize("argv", [["--food", "coffee", "--methods", "ee,magic"],
                                  ["--food", "coffee", "--sizes", "50,-1"],
                                  ["--food", "coffee", "--sizes", "fifty"],
                                  []])
def test_bad_flags_are_refused(argv: list[str], capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        _parse(argv)
    assert exc.value.code == 2


def test_an_impossible_configuration_is_refused_not_crashed(capsys) -> None:
    args = _parse(["--food", "coffee", "--sizes", "2000", "--no-progress"])
    assert cli.run(args) == 2


def test_subsets_flag_reaches_the_config() -> None:
    from cellctl.evaluation.harness import EvalConfig

    args = _parse(["--food", "coffee", "--subsets", "random"])
    assert args.subsets == "random" and "--subsets random" in cli.command_line(args)
    with pytest.raises(ValueError, match="subsets"):
        EvalConfig(foods=["coffee"], subsets="sometimes")


def test_a_wrong_prior_geometry_reaches_the_training_options() -> None:
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    args = parser.parse_args(["--food", "coffee", "--prior-scale", "1.25"])
    assert "--prior-scale 1.25" in cli.command_line(args)
    from cellctl.training.calibration import parse_scale

    assert parse_scale(args.prior_scale) == 1.25 and parse_scale("0.75,1.25") == (0.75, 1.25)


def test_a_bundle_without_the_prior_model_or_of_another_geometry_is_retrained(tmp_path) -> None:
    from dataclasses import replace

    from cellctl.evaluation.learning_api import _bundle_ok
    from cellctl.training.pipeline import TRAINER
    from cellctl.vision.inputs import InputNorm
    from models.bundle import save_bundle
    from models.estimator import ModelSet
    from models.fcn import NetConfig
    from models.physics import PhysicsModel, SurfaceNoise
    from models.prior import GripperGeometry, PriorParams

    norm = InputNorm(height_std=8.0)
    ms = ModelSet(NetConfig(), norm, replace(norm, clip=5.0), 22.0, 5.0).eval()
    meta = {"food": "coffee", "version": "v", "sizes": {"samples": 50}, "trainer": TRAINER}
    save_bundle(tmp_path / "old", ms, meta)
    assert not _bundle_ok(tmp_path / "old", 50)
    ms.physics = PhysicsModel(ms.cfg, GripperGeometry(), PriorParams(0.4, 1.0))
    save_bundle(tmp_path / "new", ms, meta)
    assert _bundle_ok(tmp_path / "new", 50, surface_noise=False)
    assert not _bundle_ok(tmp_path / "new", 50, prior_scale=1.25, surface_noise=False)
    # the grasps moved the fitted geometry off the datasheet it was given: still the bundle
    # of the datasheet run, reused on resume (not retrained, which would redo its cells)
    ms.physics = PhysicsModel(ms.cfg, GripperGeometry(prior_scale_footprint=1.12,
                                                      prior_scale_hold=0.9),
                              PriorParams(0.4, 1.0))
    fitted = {**meta, "metrics": {"physics": {"geometry_given": [1.0, 1.0]}}}
    save_bundle(tmp_path / "fitted", ms, fitted)
    assert _bundle_ok(tmp_path / "fitted", 50, surface_noise=False)
    assert not _bundle_ok(tmp_path / "fitted", 50, prior_scale=1.25, surface_noise=False)
    # trained by an older trainer (bundle.json without "trainer"): retrained, so that a
    # resumed table never mixes two trainers' bundles
    save_bundle(tmp_path / "older", ms, {k: v for k, v in fitted.items() if k != "trainer"})
    assert not _bundle_ok(tmp_path / "older", 50, surface_noise=False)
    # the noise model asked for (--[no-]surface-noise) and the one in the bundle must agree:
    # a bundle of one noise level is retrained for the default, surface noise
    assert not _bundle_ok(tmp_path / "fitted", 50)
    ms.physics.surface = SurfaceNoise((-3.0, 0.1, 0.1, 0.1, 0.1), (0.0,) * 4, (1.0,) * 4,
                                      (0.0,) * 4, (1.0,) * 4)
    save_bundle(tmp_path / "surface", ms, fitted)
    assert _bundle_ok(tmp_path / "surface", 50)
    assert not _bundle_ok(tmp_path / "surface", 50, surface_noise=False)


def test_surface_noise_reaches_the_training_options(monkeypatch) -> None:
    seen = {}

    class Stop(Exception):
        pass

    class Capture:
        def __init__(self, cfg) -> None:
            seen["cfg"] = cfg

        def run(self):
            raise Stop

    monkeypatch.setattr(cli, "Evaluation", Capture)
    args = _parse(["--food", "coffee", "--no-surface-noise", "--prior-scale", "1.25",
                   "--no-progress"])
    assert "--prior-scale 1.25 --no-surface-noise" in cli.command_line(args)
    with pytest.raises(Stop):
        cli.run(args)
    assert seen["cfg"].train_options == {"prior_scale": 1.25, "surface_noise": False}
    # the default is the surface noise model; the old flag still says so (older records'
    # commands carry it) and the command line leaves the default out
    for argv in (["--food", "coffee"], ["--food", "coffee", "--surface-noise"]):
        args = _parse([*argv, "--no-progress"])
        assert "surface-noise" not in cli.command_line(args)
        with pytest.raises(Stop):
            cli.run(args)
        assert seen["cfg"].train_options == {"surface_noise": True}


def test_the_paper_rules_cells_are_keyed_on_the_paper_networks_alone(tmp_path) -> None:
    # retraining the prior + correction model alone (e.g. another noise model) keeps the
    # paper rules' finished cells; a changed paper network, or p-success, does not
    from dataclasses import replace

    import torch

    from cellctl.evaluation.harness import bundle_keys
    from cellctl.vision.inputs import InputNorm
    from models.bundle import save_bundle
    from models.estimator import ModelSet
    from models.fcn import NetConfig
    from models.physics import PhysicsModel, SurfaceNoise
    from models.prior import GripperGeometry, PriorParams

    norm = InputNorm(height_std=8.0)
    torch.manual_seed(0)
    ms = ModelSet(NetConfig(), norm, replace(norm, clip=5.0), 22.0, 5.0).eval()
    ms.physics = PhysicsModel(ms.cfg, GripperGeometry(), PriorParams(0.4, 1.0))
    meta = {"food": "coffee", "sizes": {"samples": 50}, "mass_range_g": [5.0, 35.0]}
    save_bundle(tmp_path / "one", ms, {**meta, "version": "coffee-t1"})
    ms.physics.surface = SurfaceNoise((-3.0, 0.1, 0.1, 0.1, 0.1), (0.0,) * 4, (1.0,) * 4,
                                      (0.0,) * 4, (1.0,) * 4)
    ms.physics.gate = 0.5
    save_bundle(tmp_path / "two", ms, {**meta, "version": "coffee-t2"})
    key = {d: bundle_keys(["rnd", "p-success"], str(tmp_path / d), f"coffee-{d}")
           for d in ("one", "two")}
    assert key["one"]["rnd"] == key["two"]["rnd"]
    assert key["one"]["p-success"] != key["two"]["p-success"]
    with torch.no_grad():
        ms.rnd_predictor.head.out.bias.add_(1e-6)
    save_bundle(tmp_path / "three", ms, {**meta, "version": "coffee-t3"})
    assert bundle_keys(["rnd"], str(tmp_path / "three"), "t3")["rnd"] != key["two"]["rnd"]
    save_bundle(tmp_path / "four", ms, {**meta, "version": "coffee-t4", "mass_range_g": [1, 2]})
    assert bundle_keys(["rnd"], str(tmp_path / "four"), "v") != \
        bundle_keys(["rnd"], str(tmp_path / "three"), "v")
