"""Crash safety (issue 7.4): kill -9 each process at points of a cycle, under the launcher.

After each kill: the store passes SQLite's integrity check, no grasp is stored twice,
every announced grasp is stored, the controller comes back in IDLE and does not move by
itself, the launcher restarts what was killed, and the cell continues after a reset.
The whole simulated stack runs as separate processes over a TCP hub on loopback.
"""

from __future__ import annotations

import time

import pytest

from cellctl.bus import channels
from cellctl.msgs import cell_command_t, gantry_command_t, gripper_command_t

pytestmark = [pytest.mark.hub, pytest.mark.slow]

RUNNING = ("HOME", "SELECT_TRAY", "CAPTURE", "FILL", "PLAN", "PICK", "PLACE", "WEIGH")


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    from cellctl.launcher import Cell
    from cellctl.ops.soak import SOAK_PROCESSES

    work = tmp_path_factory.mktemp("crash")
    env = {"CELLCTL_DB": str(work / "samples.db"), "CELLCTL_SIM_SPEEDUP": "50"}
    with Cell(sim=True, env=env, only=SOAK_PROCESSES, workdir=work, health_timeout_s=60,
              quiet=True) as running:
        yield running


@pytest.fixture
def soak(cell):
    from cellctl.ops.soak import Soak

    driver = Soak(cell, cycles=0, rate=0.0, progress=False)
    driver.bus.drain(0.5)
    yield driver
    driver.command(cell_command_t.STOP)
    driver.wait_state(("IDLE", "FAULT"), 30)


def db_of(cell):
    from pathlib import Path

    return Path(cell.env["CELLCTL_DB"])


def run_cycles(soak, n: int, timeout_s: float = 120.0) -> None:
    goal = soak.result.cycles + n
    soak.recover()
    deadline = time.monotonic() + timeout_s
    while soak.result.cycles < goal:
        assert time.monotonic() < deadline, f"no {n} cycles within {timeout_s} s"
        soak.bus.handle(0.05)
        if soak.state is not None and soak.state.state in ("FAULT", "IDLE"):
            soak.recover()


def assert_store_sound(soak, cell):
    from cellctl.ops.soak import check_store

    rows, lost, dup, integrity = check_store(db_of(cell), soak.announced)
    assert integrity == "ok"
    assert dup == 0, "a grasp was stored twice"
    assert lost == 0, "an announced grasp is missing from the store"
    assert rows >= len(soak.announced)


def kill_in_state(soak, cell, process: str, state: str, delay_s: float = 0.0,
                  timeout_s: float = 90.0) -> int:
    soak.recover()
    assert soak.wait_state((state,), timeout_s), f"the cell never reached {state}"
    if delay_s:
        time.sleep(delay_s)
    return cell.kill(process)


def test_controller_killed_during_weigh_comes_back_idle_and_still(soak, cell):
    run_cycles(soak, 1)
    motion = []
    soak.bus.subscribe(channels.GANTRY_COMMAND, gantry_command_t,
                       lambda c, m: motion.append(("gantry", m.command, m.utime)))
    soak.bus.subscribe(channels.GRIPPER_COMMAND, gripper_command_t,
                       lambda c, m: motion.append(("gripper", m.command, m.utime)))
    old = kill_in_state(soak, cell, "controller", "WEIGH")
    killed_us = int(time.time() * 1e6)
    soak.state = None
    cell.wait_restarted("controller", old, timeout_s=60)
    assert soak.wait_state(("IDLE",), 30), "the restarted controller did not report IDLE"
    soak.bus.drain(2.0)
    assert soak.state.state == "IDLE"
    # commands the old controller sent before it died may still be in flight: only what
    # was sent after the kill counts
    moves = [m for m in motion if m[0] == "gantry" and m[1] == gantry_command_t.MOVE
             and m[2] > killed_us]
    assert moves == [], "the restarted controller moved the gantry by itself"
    assert cell.restarts("controller") >= 1
    assert_store_sound(soak, cell)
    run_cycles(soak, 2)
    assert_store_sound(soak, cell)


@pytest.mark.parametrize("delay_s", [0.0, 0.02])
def test_sample_writer_killed_mid_write_loses_nothing_stored(soak, cell, delay_s):
    """The controller writes the sample in WEIGH: kill it just after it enters WEIGH."""
    run_cycles(soak, 1)
    old = kill_in_state(soak, cell, "controller", "WEIGH", delay_s=delay_s)
    cell.wait_restarted("controller", old, timeout_s=60)
    assert_store_sound(soak, cell)
    run_cycles(soak, 1)
    assert_store_sound(soak, cell)


@pytest.mark.parametrize("bridge, state", [("gripper", "PICK"), ("gantry", "PLACE"),
                                           ("camera", "CAPTURE")])
def test_a_bridge_killed_mid_cycle_restarts_and_the_cell_continues(soak, cell, bridge, state):
    run_cycles(soak, 1)
    old = kill_in_state(soak, cell, bridge, state)
    cell.wait_restarted(bridge, old, timeout_s=60)
    assert cell.pid(bridge) != old
    run_cycles(soak, 2)  # resets the controller if the kill faulted it
    assert_store_sound(soak, cell)


# A scale bridge restarted on the simulator's pseudo-terminal cannot set 7E1 again (the
# kernel answers tcsetattr with EINVAL on the second open); the driver then opens the pty
# as it is (firmware_bridge/scale/driver.py). These run on a cell of their own.
@pytest.mark.parametrize("bridge, state", [("scale_b", "WEIGH"), ("scale_a", "SELECT_TRAY")])
def test_a_scale_bridge_killed_mid_cycle_restarts_and_the_cell_continues(tmp_path, bridge,
                                                                         state):
    from cellctl.launcher import Cell
    from cellctl.ops.soak import SOAK_PROCESSES, Soak

    env = {"CELLCTL_DB": str(tmp_path / "samples.db"), "CELLCTL_SIM_SPEEDUP": "50"}
    with Cell(sim=True, env=env, only=SOAK_PROCESSES, workdir=tmp_path, health_timeout_s=60,
              quiet=True) as own:
        soak = Soak(own, cycles=0, rate=0.0, progress=False)
        soak.bus.drain(0.5)
        run_cycles(soak, 1)
        old = kill_in_state(soak, own, bridge, state)
        own.wait_restarted(bridge, old, timeout_s=15)
        run_cycles(soak, 2, timeout_s=60)
        assert_store_sound(soak, own)


def test_random_kills_through_the_soak_lose_nothing(cell):
    from cellctl.ops.soak import KILL_FAULTS, Soak

    soak = Soak(cell, cycles=6, rate=0.5, seed=7, faults=list(KILL_FAULTS), progress=False)
    soak.run()
    result = soak.finish(db_of(cell))
    assert result.cycles >= 6
    assert result.lost == 0 and result.duplicates == 0 and result.integrity == "ok"
    assert result.faults_injected >= 1
    assert result.faults_recovered == result.faults_injected - len(result.unrecovered)


def test_planner_killed_during_a_plan_restarts_and_serving_continues(tmp_path):
    """Serve mode with the simulator's oracle rule (needs no trained bundle)."""
    from cellctl.launcher import Cell
    from cellctl.ops.send import make_order
    from cellctl.ops.soak import SOAK_PROCESSES, Soak

    (tmp_path / "bundles").mkdir()
    env = {"CELLCTL_DB": str(tmp_path / "samples.db"), "CELLCTL_SIM_SPEEDUP": "50",
           "CELLCTL_BUNDLES": str(tmp_path / "bundles")}
    with Cell(sim=True, env=env, only=[*SOAK_PROCESSES, "planner"], workdir=tmp_path,
              health_timeout_s=90, quiet=True) as cell:
        soak = Soak(cell, cycles=0, rate=0.0, progress=False)
        soak.bus.drain(0.5)

        def serve(count: int) -> None:
            soak.bus.publish(channels.ORDER, make_order(22.0, count, "coffee", "oracle",
                                                        sender="crash-test"))
            soak.bus.drain(0.5)
            soak.command(cell_command_t.START, "serve", 0)

        serve(3)
        assert soak.wait_state(("PLAN",), 90), "the cell never planned"
        old = cell.kill("planner")
        cell.wait_restarted("planner", old, timeout_s=90)
        # the plan in flight is lost: the controller retries or faults, never hangs
        assert soak.bus.spin_until(lambda: soak.state.state in ("FAULT", "PICK", "IDLE")
                                   or soak.result.cycles > 0, 60)
        if soak.state.state == "FAULT":
            soak.command(cell_command_t.RESET)
            assert soak.wait_state(("IDLE",), 10)
        goal = soak.result.cycles + 1
        if soak.state.state == "IDLE":
            serve(2)
        assert soak.bus.spin_until(lambda: soak.result.cycles >= goal, 120), \
            f"no served grasp after the planner restart ({soak.state.state}: {soak.state.reason})"
        assert_store_sound(soak, cell)
