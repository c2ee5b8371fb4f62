"""`cellctl plan --explain` writes the heatmap picture and refuses what it cannot plan."""

from __future__ import annotations

import argparse

from cellctl.planner import explain


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    explain.configure(parser)
    return parser.parse_args(list(argv))


def test_explain_draws_heatmaps_window_and_choice(bundle_dir, tmp_path, capsys):
    out = tmp_path / "plan.png"
    args = _args("--bundle", str(bundle_dir / "coffee-1"), "--target", "22", "--rule", "ee",
                 "--synthetic", "--explain", str(out))
    assert explain.run(args) == 0
    assert out.stat().st_size > 20_000 and out.read_bytes()[:4] == b"\x89PNG"
    assert "candidates in the window" in capsys.readouterr().out


def test_explain_refuses_a_target_outside_the_model(bundle_dir, tmp_path, capsys):
    args = _args("--bundle", str(bundle_dir / "coffee-1"), "--target", "400", "--synthetic",
                 "--explain", str(tmp_path / "x.png"))
    assert explain.run(args) == 2
    assert "outside" in capsys.readouterr().err
