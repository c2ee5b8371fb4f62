"""The full stack and the in-process cell make the same grasps, to the gram.

One seed runs twice. The full stack: `cellctl sim run` (the plant behind its wires), the
scale, gripper, gantry and camera bridges, the planner and the controller, each its own
process on the TCP hub, driven by `CellSession` as `cellctl collect` drives it. In
process: `InProcessCell`, the same `Controller` on memq:// against the in-process devices
on the event-driven clock. Both get the same controller seed (its random grasp and place
points), the same pour and the same controller settings overlay, and run 22 collect
cycles, long enough for two direction switches (`switch_below_fraction`), then one order
of 10 grasps with the p-success rule and a bundle trained here on the full stack's stored
samples (its scale feedback included: on both paths each grasp's weighed mass must reach
the planner before the next plan). Compared, cycle by cycle, is what each controller chose
on its own and what its scales read: pick tray, grasp point and insertion height to 0.1
mm, both scales' deltas and the mass to the gram (the scales' 1 g display: equal readings,
no slack), the spill flag, the planner's prediction. The plant's own truth (what the
fingers held: SIM_TRUTH on the full stack, the plant's record in process) is compared too,
so a failure says whether the plant diverged or only a reading did.

Where the two may differ, and what the test does about it:

- The settle reading. A stable A&D display can still flip by one digit while the last
  of the oscillation (under half a digit) dies away, and the two paths read the scales
  at different simulated instants: in process every 0.1 s of cell time (the bridge's
  10 Hz), on the full stack every line of the simulated stream (100 lines per wall
  second, 0.5 s of cell time at speed-up 50), with wall-clock jitter. With the line's
  `settle_min_s` (0.2 s) and everything else equal, 8 of the 32 place readings of seed
  101 differ by 1 g for that reason alone (and with them the mass, by 0.5 g). The
  overlay therefore waits 3 s of cell time after the release (a few milliseconds of
  wall time here), when the oscillation of a grasp's load is below 0.01 g: the display
  then shows the settled mass and both paths must read the same gram.
- A fault. A fault whose timing is wall-clock (a late status under load) would shift the
  full stack's sequence against the in-process one; the full stack's recovered faults
  are printed with any mismatch.
- In-process device behaviours that the full stack does not share, each found by this
  test: the in-process gripper releasing (a draw of the plant's place stream, so
  every later landing point moves) on an OPEN while the fingers are already open, where
  the Dynamixel emulator releases only when the fingers part; and the in-process gantry
  stopping at the commanded float position, reached as start + 1.0 * (target - start),
  where the drives stop exactly at whole encoder counts (1 um). A few um, or even the
  1e-14 mm that the interpolation misses by, change the height field; the granular flow
  carries that on until a later render, grasp or plan differs (seed 101 hides the
  1e-14 mm for 32 cycles; seed 102, the test's, shows it at the sixth served grasp).
  Both are fixed; `known_in_process_differences()` probes the devices for them and a test
  of its own fails if either comes back, beside the plain pass or fail of the comparison.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
import torch

from cellctl.bus import Bus, channels
from cellctl.controller.clock import FakeClock
from cellctl.controller.config import load_controller
from cellctl.data.store import SampleStore
from cellctl.evaluation.learning_api import ensure_bundle
from cellctl.mocks.script import FaultScript
from cellctl.msgs import device_health_t, gantry_command_t, gripper_command_t, sim_truth_t
from cellctl.ops.collect import (
    COLLECT_PROCESSES,
    SimCellOptions,
    drive_collection,
    sim_cell,
    toml_tables,
)
from cellctl.ops.session import CellSession
from cellctl.sim.devices.cell import DeviceCell
from cellctl.sim.devices.inprocess import InProcessCell, eval_config
from cellctl.training.fit import FitOptions

pytestmark = [pytest.mark.hub, pytest.mark.slow]

SEED = 102
FOOD = "coffee"
SPEEDUP = 50.0
COLLECT = 22
SERVE = 10
TARGET_G = 20.0
RULE = "p-success"
TOLERANCE_PCT = 10.0
# tray a holds a little more than tray b, and the controller switches when its pick tray
# falls below 48 % of the food of both: a switch after about ten grasps, another after
# about ten more
TRAY_A_G, TRAY_B_G = 2400.0, 2200.0
SETTINGS = {"trays": {"switch_below_fraction": 0.48},
            "weigh": {"settle_min_s": 3.0}}     # simulated seconds; see the docstring
QUICK = {"k_folds": 2, "fit": FitOptions(max_steps=200, patience=15),
         "oof_fit": FitOptions(max_steps=20), "rnd_fit": FitOptions(max_steps=20),
         "head_fit": FitOptions(batch_size=64, max_steps=40)}
POINT_MM = 0.05        # equal to 0.1 mm
FIELDS = ("cycle", "mode", "rule", "pick_tray", "x_mm", "y_mm", "z_mm", "pick_delta_g",
          "place_delta_g", "measured_g", "spill", "predicted_g", "success_10")


def chosen(record: object, truth_g: float) -> dict[str, object]:
    """What one cycle chose and read (a grasp_result_t or a CycleRecord), and the truth."""
    out = {name: getattr(record, name) for name in FIELDS}
    out["true_g"] = truth_g
    return out


def run_full_stack(work: Path) -> dict[str, object]:
    db = work / "samples.db"
    bundles = work / "bundles"
    options = SimCellOptions(controller_seed=SEED, controller_settings=SETTINGS,
                             tray_a_g=TRAY_A_G, tray_b_g=TRAY_B_G, bundles=bundles)
    truth: dict[int, float] = {}
    foods: set[str] = set()
    t0 = time.monotonic()
    with SampleStore(db) as store, \
            sim_cell(FOOD, db, SEED, SPEEDUP, work, [*COLLECT_PROCESSES, "planner"],
                     options) as cell:
        started_s = time.monotonic() - t0
        bus = Bus(cell.url)
        bus.subscribe(channels.SIM_TRUTH, sim_truth_t,
                      lambda _c, m: truth.__setitem__(int(m.grasps), float(m.last_grasp_g)))
        bus.subscribe(channels.health("planner"), device_health_t,
                      lambda _c, m: foods.update(m.foods))
        session = CellSession(bus, sender="test-equivalence")
        collected = drive_collection(session, FOOD, COLLECT, lambda: store.count(FOOD),
                                     progress=False)
        bundle = ensure_bundle(db, FOOD, store.count(FOOD), bundles / FOOD, 0, dict(QUICK))
        # the planner finds the new bundle by itself (it watches its directory); the
        # controller learns it from the planner's heartbeat
        assert bus.spin_until(lambda: FOOD in foods, 30.0), "the planner did not load the bundle"
        session.spin(1.5)
        served = session.serve(TARGET_G, SERVE, FOOD, RULE, TOLERANCE_PCT)
        session.spin(0.5)       # the last SIM_TRUTH
    grasps = [*collected.results, *served]
    return {"rows": [chosen(g, truth.get(i + 1, math.nan)) for i, g in enumerate(grasps)],
            "faults": collected.faults, "bundle": bundle, "wall_s": time.monotonic() - t0,
            "start_s": started_s}


def run_in_process(work: Path, bundle: Path) -> dict[str, object]:
    overlay = work / "controller-overlay.toml"
    overlay.write_text(toml_tables(SETTINGS))
    config = eval_config(load_controller(None, overlay), food=FOOD)
    t0 = time.monotonic()
    cell = InProcessCell(SEED, FOOD, store_path=work / "samples.db", config=config,
                         controller_seed=SEED, tray_a_g=TRAY_A_G, tray_b_g=TRAY_B_G)
    try:
        records = cell.collect(COLLECT)
        cell.load_bundle(bundle)
        records += cell.serve(TARGET_G, SERVE, RULE, TOLERANCE_PCT)
    finally:
        cell.close()
    return {"rows": [chosen(r, r.true_g) for r in records], "wall_s": time.monotonic() - t0}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> tuple[dict, dict]:
    torch.set_num_threads(1)
    full = run_full_stack(tmp_path_factory.mktemp("full"))
    inproc = run_in_process(tmp_path_factory.mktemp("inprocess"), full["bundle"])
    print(f"\nfull stack {full['wall_s']:.1f} s (up in {full['start_s']:.1f} s), in process "
          f"{inproc['wall_s']:.1f} s, {len(full['rows'])} cycles each")
    return full, inproc


def differences(full: dict, inproc: dict) -> list[str]:
    out = []
    for a, b in zip(full["rows"], inproc["rows"], strict=True):
        for name in (*FIELDS, "true_g"):
            x, y = a[name], b[name]
            if name in ("x_mm", "y_mm", "z_mm"):
                same = abs(x - y) <= POINT_MM
            elif name == "predicted_g":
                same = (math.isnan(x) and math.isnan(y)) or abs(x - y) <= 1e-3
            elif name == "true_g":
                same = abs(x - y) <= 1e-6
            else:
                same = x == y
            if not same:
                out.append(f"cycle {a['cycle']} ({a['mode']}) {name}: full stack {x!r}, "
                           f"in process {y!r}")
    return out


def report(full: dict, inproc: dict) -> str:
    diffs = differences(full, inproc)
    lines = diffs[:12] + ([f"... {len(diffs) - 12} more"] if len(diffs) > 12 else [])
    if full["faults"]:
        lines.append(f"the full stack recovered from faults: {full['faults']}")
    return "\n".join(lines)


class PlantProbe:
    """Stands in for the plant under the in-process gripper and gantry: counts releases."""

    def __init__(self) -> None:
        self.clock = FakeClock()
        self.faults = FaultScript(start=self.clock.monotonic())
        self.xyz = (0.0, 0.0, 0.0)
        self.releases = 0

    def now(self) -> float:
        return self.clock.monotonic()

    def grasp(self) -> float:
        return 0.0

    def release(self, spill_fraction: float = 0.0) -> float:
        self.releases += 1
        return 0.0


def known_in_process_differences() -> list[str]:
    """The in-process device behaviours known to differ from the full stack's (see the
    module docstring), as the devices show them now."""
    bus, plant = Bus("memq://"), PlantProbe()
    devices = DeviceCell(bus, plant, only=["gripper", "gantry"], home_xyz=plant.xyz)
    found = []
    open_cmd = gripper_command_t()
    open_cmd.utime, open_cmd.seq, open_cmd.command = plant.clock.utime(), 1, \
        gripper_command_t.OPEN
    open_cmd.goal_position_deg = open_cmd.goal_current_ma = math.nan
    bus.publish(channels.GRIPPER_COMMAND, open_cmd)
    bus.drain()
    if plant.releases:
        found.append("the in-process gripper releases on an OPEN while already open")
    for seq, to_mm in enumerate((190.0, 5.9674), start=1):
        move = gantry_command_t()
        move.utime, move.seq, move.command = plant.clock.utime(), seq, gantry_command_t.MOVE
        move.x_mm = move.y_mm = move.z_mm = to_mm
        move.speed_mm_s = math.nan
        bus.publish(channels.GANTRY_COMMAND, move)
        bus.drain()
        plant.clock.advance(10.0)
        devices.tick()
    if plant.xyz != (5.967, 5.967, 5.967):
        found.append(f"the in-process gantry ends a move from 190 mm to 5.9674 mm at "
                     f"{plant.xyz[2]!r} mm (the drives: exactly 5967 counts, 5.967 mm)")
    return found


def check(full: dict, inproc: dict) -> None:
    if differences(full, inproc):
        pytest.fail(report(full, inproc))


def test_the_in_process_devices_show_none_of_the_known_differences() -> None:
    assert known_in_process_differences() == []


def test_both_paths_run_the_whole_plan(runs) -> None:
    full, inproc = runs
    for rows in (full["rows"], inproc["rows"]):
        modes = [r["mode"] for r in rows]
        assert modes == ["collect"] * COLLECT + ["serve"] * SERVE
        trays = [r["pick_tray"] for r in rows[:COLLECT]]
        switches = sum(a != b for a, b in zip(trays, trays[1:], strict=False))
        assert switches >= 1, f"no direction switch in the collect cycles: {trays}"
        assert all(r["rule"] == RULE for r in rows[COLLECT:])


def test_collect_cycles_choose_and_weigh_the_same(runs) -> None:
    full, inproc = runs
    check({"rows": full["rows"][:COLLECT], "faults": full["faults"]},
          {"rows": inproc["rows"][:COLLECT]})


def test_served_order_chooses_and_weighs_the_same(runs) -> None:
    full, inproc = runs
    check({"rows": full["rows"][COLLECT:], "faults": full["faults"]},
          {"rows": inproc["rows"][COLLECT:]})
