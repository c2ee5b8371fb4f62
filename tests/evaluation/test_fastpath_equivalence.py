"""The in-process fast path gives the same grasp outcomes as the full stack for one seed.

The full stack (`cellctl collect`: the simulated cell behind its wires, the bridges, the
controller) collects a few random grasps into a sample store; the fast path then runs the
same plant seed and replays those grasp points through the controller's decision functions.
Same pick trays, same insertion heights, the same scale-measured masses to the scales' 1 g
resolution: the fast path measures what the cell would have measured.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys

import pytest

collect_mod = importlib.import_module("cellctl.ops.collect")

from cellctl.data.store import SampleStore  # noqa: E402
from cellctl.evaluation.harness import make_sim  # noqa: E402
from cellctl.evaluation.plant import FastCell  # noqa: E402

CYCLES = 4
SEED = 5
RESOLUTION_G = 1.0


@pytest.mark.hub
@pytest.mark.slow
def test_fast_path_replays_the_full_stack(tmp_path) -> None:
    db = tmp_path / "full.sqlite"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-m", "cellctl.cli", "collect", "--food", "coffee",
         "--samples", str(CYCLES), "--seed", str(SEED), "--db", str(db),
         "--workdir", str(tmp_path / "cell"), "--no-progress"],
        capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with SampleStore(db) as store:
        full = store.load("coffee")
    assert len(full) == CYCLES

    cell = FastCell(make_sim("coffee", SEED), seed=SEED)
    points = iter([(s.x_mm, s.y_mm) for s in full])

    def replay(frame, region, tray, rng):
        x, y = next(points)
        return x, y, None

    for sample in full:
        out, _ = cell.run_cycle(replay)
        assert out.pick_tray == sample.pick_tray
        assert out.z_mm == pytest.approx(sample.z_mm, abs=0.5)
        # a stable A&D reading still flickers by one digit (1 g) with the moment it is
        # read, and the full stack reads in real time: the deltas agree to the resolution
        assert abs(out.pick_delta_g - sample.pick_delta_g) <= RESOLUTION_G
        assert abs(out.place_delta_g - sample.place_delta_g) <= RESOLUTION_G
        assert abs(out.mass_g - sample.mass_g) <= RESOLUTION_G
        assert out.spill == sample.spill
