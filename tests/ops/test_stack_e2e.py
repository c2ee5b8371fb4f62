"""The soak and replay protection on the whole simulated stack (separate processes, TCP hub)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cellctl.bus import channels
from cellctl.ops.logger import log_files
from firmware_bridge.freshness import DEFAULT_WINDOW_S

pytestmark = [pytest.mark.hub, pytest.mark.slow]


def test_a_short_soak_with_faults_loses_nothing(tmp_path):
    out = tmp_path / "soak.json"
    proc = subprocess.run([sys.executable, "-m", "cellctl.cli", "soak", "--cycles", "12",
                           "--faults", "0.3", "--seed", "3", "--workdir", str(tmp_path / "w"),
                           "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert out.exists(), proc.stdout + proc.stderr[-3000:]
    result = json.loads(out.read_text())
    assert list(result)[:6] == ["cycles", "faults_injected", "faults_recovered", "grasps",
                                "samples_stored", "lost"]
    assert result["cycles"] >= 12
    assert result["lost"] == 0 and result["duplicates"] == 0
    assert result["samples_stored"] >= result["grasps"] == result["cycles"]
    assert result["faults_injected"] >= 1
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    assert "lost:             0" in proc.stdout


def test_replaying_a_recorded_run_onto_the_live_bus_moves_nothing(tmp_path):
    """Record a run (START, cycles, STOP) with the logger; restart the cell; replay."""
    from cellctl.launcher import Cell
    from cellctl.ops.soak import SOAK_PROCESSES, Soak

    env = {"CELLCTL_DB": str(tmp_path / "samples.db"), "CELLCTL_SIM_SPEEDUP": "50"}
    log_dir = tmp_path / "lcmlog"
    with Cell(sim=True, env=env, only=SOAK_PROCESSES, workdir=tmp_path, health_timeout_s=60,
              quiet=True) as cell:
        logger = subprocess.Popen([sys.executable, "-m", "cellctl.cli", "logger", "--dir",
                                   str(log_dir)], env=dict(os.environ, LCM_DEFAULT_URL=cell.url),
                                  stderr=subprocess.DEVNULL)
        time.sleep(1.5)
        soak = Soak(cell, cycles=2, rate=0.0, progress=False)
        soak.run()
        time.sleep(0.5)
        logger.send_signal(signal.SIGTERM)
        logger.wait(timeout=10)
        recorded_until = time.time()
        grasps_before = soak.result.cycles

    # the report, from the log alone, agrees with what the soak saw live
    from cellctl.ops.report import build_report

    report = build_report([log_dir])
    assert len(report.grasps) == grasps_before
    assert {g["sample_id"] for g in report.grasps} == soak.announced
    seq = report.state_sequence()
    assert seq.count("WEIGH") >= grasps_before
    assert {"controller", "scale_a", "scale_b", "gripper", "gantry", "camera"} <= \
        set(report.processes)

    # the next day: a fresh cell with the same controller state directory
    with Cell(sim=True, env=env, only=SOAK_PROCESSES, workdir=tmp_path, health_timeout_s=60,
              quiet=True) as cell:
        from cellctl.bus import Bus
        from cellctl.msgs import cell_state_t, device_health_t, gantry_status_t, sim_truth_t

        bus = Bus(cell.url)
        states, gantry, truth = [], [], []
        bus.subscribe(channels.CELL_STATE, cell_state_t, lambda c, m: states.append(m))
        bus.subscribe(channels.GANTRY_STATUS, gantry_status_t, lambda c, m: gantry.append(m))
        bus.subscribe(channels.SIM_TRUTH, sim_truth_t, lambda c, m: truth.append(m))
        gantry_health: list[device_health_t] = []
        bus.subscribe(channels.health("gantry"), device_health_t,
                      lambda c, m: gantry_health.append(m))
        bus.drain(1.0)
        # Stock lcm-logplayer, every channel: the device commands reach the bridges directly,
        # and only the bridges' own freshness check stands between them and the motors.
        wait_s = recorded_until + DEFAULT_WINDOW_S + 0.5 - time.time()
        if wait_s > 0:
            time.sleep(wait_s)
        started_us = int(time.time() * 1e6)
        files = log_files(log_dir)
        assert files
        for path in files:
            subprocess.run([str(Path(sys.executable).parent / "lcm-logplayer"), "-s", "4",
                            "-l", cell.url, str(path)], check=True, timeout=120,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        bus.spin_until(lambda: False, 3.0)  # 3 s of live traffic (drain returns early)
        # replayed messages carry yesterday's utime; the live ones are from now on
        live_states = [s for s in states if s.utime >= started_us]
        live_gantry = [g for g in gantry if g.utime >= started_us]
        live_truth = [t for t in truth if t.utime >= started_us]
        assert grasps_before >= 2
        assert live_states, "no live CELL_STATE during the replay"
        assert {s.state for s in live_states} == {"IDLE"}, \
            "a replayed command moved the controller out of IDLE"
        assert live_states[-1].rejected_messages > 0, \
            "the controller did not count the replayed commands as rejected"
        assert all(g.state != gantry_status_t.MOVING for g in live_gantry), "the gantry moved"
        live_health = [h for h in gantry_health if h.utime >= started_us]
        assert live_health and live_health[-1].rejected_messages > 0, \
            "the gantry bridge did not refuse the replayed moves"
        if live_truth:
            assert live_truth[-1].grasps == 0, "the simulated plant saw a grasp"
