"""`cellctl sim stats`, `cellctl sim snapshot` and `cellctl bench sim` write what they promise."""

from __future__ import annotations

import json
from importlib import resources

import cv2

from cellctl.cli import main


def test_stats_json_for_builtin_and_file(tmp_path):
    out = tmp_path / "rice.json"
    assert main(["sim", "stats", "--food", "rice", "--grasps", "15", "--json", str(out)]) == 0
    stats = json.loads(out.read_text())
    assert stats["food"] == "rice" and stats["grasps"] == 15
    assert stats["mean_g"] > 0 and stats["std_g"] > 0
    path = tmp_path / "beans.toml"
    text = (resources.files("cellctl") / "foods" / "coffee.toml").read_text()
    path.write_text(text.replace('name = "coffee"', 'name = "beans"'))
    out2 = tmp_path / "beans.json"
    assert main(["sim", "stats", "--food", str(path), "--grasps", "10", "--json", str(out2)]) == 0
    assert json.loads(out2.read_text())["food"] == "beans"


def test_stats_refuses_a_bad_profile(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    text = (resources.files("cellctl") / "foods" / "coffee.toml").read_text()
    path.write_text(text.replace("density_g_cm3 = 0.40", "density_g_cm3 = -1"))
    assert main(["sim", "stats", "--food", str(path), "--grasps", "5"]) == 2
    assert "bulk.density_g_cm3" in capsys.readouterr().err


def test_snapshot_writes_the_pictures(tmp_path):
    assert main(["sim", "snapshot", "--food", "rice", "--out", str(tmp_path), "--cycles", "3",
                 "--grasps", "8"]) == 0
    for name in ("rgb.png", "depth.png", "height_a.png", "height_b.png", "histograms.png"):
        img = cv2.imread(str(tmp_path / name))
        assert img is not None and img.size > 0, name
    assert cv2.imread(str(tmp_path / "rgb.png")).shape[:2] == (520, 1440)


def test_bench_writes_its_figures(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "sim", "--steps", "5", "--renders", "2", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["step_ms_median"] > 0 and figures["render_ms_median"] > 0
    assert figures["markers_window_ms_median"] > 0 and figures["markers_whole_ms_median"] > 0


def test_bench_times_served_cycles_of_a_bundle_and_profiles_them(tmp_path, capsys):
    from dataclasses import replace

    from cellctl.vision.inputs import InputNorm
    from models.bundle import save_bundle
    from models.estimator import ModelSet
    from models.fcn import NetConfig

    norm = InputNorm(height_mean=0.0, height_std=8.0)
    models = ModelSet(NetConfig(), norm, replace(norm, clip=5.0), 22.0, 5.0).eval()
    bundle = save_bundle(tmp_path / "coffee-1", models,
                         {"food": "coffee", "version": "coffee-test",
                          "mass_range_g": [5.0, 40.0]})
    out = tmp_path / "bench.json"
    assert main(["bench", "sim", "--food", "coffee", "--steps", "2", "--renders", "1",
                 "--bundle", str(bundle), "--rule", "rnd", "--profile",
                 "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["cycle"] == "serve rnd 22 g at 10 %" and figures["step_ms_median"] > 0
    shares = figures["profile_shares"]
    assert sum(shares.values()) > 0.999 and shares["planner"] > 0
    assert "serve rnd 22 g" in capsys.readouterr().out
    assert main(["bench", "sim", "--food", "rice", "--bundle", str(bundle)]) == 2
    assert "is for coffee, not rice" in capsys.readouterr().err
