"""Recording with the logger unit, rebuilding the report, replaying into a separate URL."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import lcm
import pytest

from cellctl.bus import Bus, channels
from cellctl.bus.health import Heartbeat
from cellctl.bus.hub import Hub
from cellctl.msgs import cell_state_t, grasp_result_t
from cellctl.ops import replay as replay_mod
from cellctl.ops.logger import log_files, prune
from cellctl.ops.report import build_report, format_report

CYCLE = ["HOME", "SELECT_TRAY", "CAPTURE", "FILL", "PLAN", "PICK", "PLACE", "WEIGH"]


def publish_run(bus: Bus) -> dict:
    """A scripted run: 3 served cycles, a fault after the second, a reset."""
    beat = Heartbeat(bus, "controller", period_s=0.0)
    seq = 0
    results = [(19.0, True, True), (21.5, False, True), (25.0, False, False)]

    def state(name, cycle, reason=""):
        nonlocal seq
        seq += 1
        msg = cell_state_t()
        msg.utime, msg.seq, msg.state, msg.cycle = int(time.time() * 1e6), seq, name, cycle
        msg.mode, msg.reason, msg.samples_stored = "serve", reason, cycle
        bus.publish(channels.CELL_STATE, msg)
        bus.publish(channels.CELL_STATE, msg)  # the 5 Hz repeat must not count twice
        beat.tick(force=True)
        time.sleep(0.002)

    state("IDLE", 0, "started")
    for cycle, (mass, ok5, ok10) in enumerate(results, start=1):
        for name in CYCLE:
            state(name, cycle - 1)
        g = grasp_result_t()
        g.cycle, g.mode, g.food, g.rule, g.target_g = cycle, "serve", "coffee", "ee", 20.0
        g.predicted_g, g.measured_g, g.pick_delta_g, g.place_delta_g = 20.0, mass, mass, mass
        g.success_5, g.success_10 = ok5, ok10
        bus.publish(channels.GRASP_RESULT, g)
        state("HOME", cycle)
        if cycle == 2:
            state("FAULT", cycle, "scale b did not answer within 2.0 s")
            state("IDLE", cycle, "reset by operator")
    bus.publish_raw(channels.CELL_STATE, b"\x00garbage")
    state("IDLE", 3, "order done")
    return {"cycles": 3, "grasps": 3}


def wait_for_size(path_dir, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        files = log_files(path_dir)
        if files and files[-1].stat().st_size > 0:
            return files
        time.sleep(0.05)
    return log_files(path_dir)


@pytest.fixture
def recorded_run(hub, tmp_path):
    """Record the scripted run with `cellctl logger` on the TCP hub; return the log dir."""
    log_dir = tmp_path / "lcmlog"
    env = dict(os.environ, LCM_DEFAULT_URL=hub.url)
    proc = subprocess.Popen([sys.executable, "-m", "cellctl.cli", "logger", "--dir",
                             str(log_dir), "--split-mb", "0.002"], env=env,
                            stderr=subprocess.PIPE, text=True)
    try:
        bus = Bus(hub.url)
        ready = []
        bus.subscribe(channels.health("logger"), __import__("cellctl.msgs", fromlist=["x"])
                      .device_health_t, lambda ch, m: ready.append(m.status))
        assert bus.spin_until(lambda: 0 in ready, 15), "the logger never reported healthy"
        publish_run(bus)
        beat = Heartbeat(bus, "gantry", period_s=0.0)
        for _ in range(100):  # a second of heartbeats: enough bytes to rotate files
            beat.tick()
            time.sleep(0.01)
        time.sleep(0.5)  # flush interval is 100 ms
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=15)
    assert proc.returncode == 0, err
    return log_dir


def test_report_rebuilds_the_run_from_the_log_alone(recorded_run, capsys):
    files = log_files(recorded_run)
    assert len(files) >= 2, "--split-mb 0.002 should have rotated into several files"
    report = build_report([recorded_run])
    assert report.max_cycle == 3
    assert len(report.grasps) == 3
    assert [g["measured_g"] for g in report.grasps] == [19.0, 21.5, 25.0]
    assert [r for _, _, r in report.faults] == ["scale b did not answer within 2.0 s"]
    seq = report.state_sequence()
    assert seq[:len(CYCLE) + 1] == ["IDLE", *CYCLE]
    assert seq.count("WEIGH") == 3 and seq.count("FAULT") == 1
    target = report.per_target()["20"]
    assert target["grasps"] == 3
    assert math.isclose(target["success_5"], 1 / 3)
    assert math.isclose(target["success_10"], 2 / 3)
    assert report.undecodable[channels.CELL_STATE] == 1
    assert report.processes["controller"].heartbeats > 0
    text = format_report(report)
    assert "3 cycles, 3 grasps weighed" in text
    assert "target 20 g: 3 grasps, success 33 % at 5 %, 67 % at 10 %" in text


def test_replay_goes_into_a_separate_url_only(recorded_run, hub):
    with Hub() as other:
        live, separate = Bus(hub.url), Bus(other.url)
        got_live, got_separate = [], []
        live.subscribe(channels.GRASP_RESULT, grasp_result_t, lambda c, m: got_live.append(m))
        separate.subscribe(channels.GRASP_RESULT, grasp_result_t,
                           lambda c, m: got_separate.append(m))
        sent = replay_mod.replay([recorded_run], other.url, speed=0)
        assert sent > 50
        assert separate.spin_until(lambda: len(got_separate) == 3, 10)
        live.drain(0.5)
        assert got_live == []
        assert [m.measured_g for m in got_separate] == [19.0, 21.5, 25.0]


def test_replay_keeps_the_recorded_timing(tmp_path):
    path = tmp_path / "t.lcmlog"
    log = lcm.EventLog(str(path), "w", overwrite=True)
    for i in range(3):
        log.write_event(1_000_000 + i * 200_000, "X", b"x")
    log.close()
    start = time.monotonic()
    assert replay_mod.replay([path], "memq://", speed=1.0) == 3
    assert time.monotonic() - start >= 0.38
    start = time.monotonic()
    assert replay_mod.replay([path], "memq://", speed=4.0, channel="X") == 3
    assert time.monotonic() - start < 0.3


def test_replay_refuses_the_live_bus_unless_told(tmp_path, monkeypatch, capsys):
    from cellctl.cli import main

    path = tmp_path / "t.lcmlog"
    log = lcm.EventLog(str(path), "w", overwrite=True)
    log.write_event(1, "X", b"x")
    log.close()
    monkeypatch.setenv("LCM_DEFAULT_URL", "tcpq://127.0.0.1:1")
    assert main(["replay", str(path), "--url", "tcpq://127.0.0.1:1"]) == 2
    assert "live cell" in capsys.readouterr().err
    assert main(["replay", str(path), "--url", "memq://", "--speed", "0"]) == 0


def test_report_survives_garbage_and_truncated_logs(tmp_path, capsys):
    from cellctl.cli import main

    good = tmp_path / "good.lcmlog"
    log = lcm.EventLog(str(good), "w", overwrite=True)
    msg = cell_state_t()
    msg.state, msg.cycle = "HOME", 4
    for _ in range(5):
        log.write_event(1, channels.CELL_STATE, msg.encode())
    log.close()
    data = good.read_bytes()
    (tmp_path / "cut.lcmlog").write_bytes(data[: len(data) - 7])
    (tmp_path / "junk.lcmlog").write_bytes(os.urandom(500))
    assert main(["report", str(tmp_path / "cut.lcmlog"), str(tmp_path / "junk.lcmlog"),
                 "--json", str(tmp_path / "r.json")]) == 0
    assert "0 grasps weighed" in capsys.readouterr().out
    assert main(["report", str(tmp_path / "missing.lcmlog")]) == 1
    assert "does not exist" in capsys.readouterr().err


def test_prune_keeps_the_newest_files(tmp_path):
    for i in range(5):
        (tmp_path / f"cellctl-2026010{i}-000000.lcmlog.00").write_bytes(b"x" * 1000)
    removed = prune(tmp_path, keep_bytes=2500)
    assert [p.name[:16] for p in removed] == ["cellctl-20260100", "cellctl-20260101",
                                              "cellctl-20260102"]
    assert len(log_files(tmp_path)) == 2


def test_onto_the_live_bus_device_commands_are_left_out(hub, tmp_path, monkeypatch):
    from cellctl.cli import main
    from cellctl.msgs import cell_command_t, gantry_command_t

    path = tmp_path / "t.lcmlog"
    log = lcm.EventLog(str(path), "w", overwrite=True)
    log.write_event(1, channels.GANTRY_COMMAND, gantry_command_t().encode())
    log.write_event(2, channels.CELL_COMMAND, cell_command_t().encode())
    log.close()
    bus = Bus(hub.url)
    got = []
    bus.subscribe(channels.GANTRY_COMMAND, gantry_command_t, lambda c, m: got.append(c))
    bus.subscribe(channels.CELL_COMMAND, cell_command_t, lambda c, m: got.append(c))
    bus.drain(0.3)
    monkeypatch.setenv("LCM_DEFAULT_URL", hub.url)
    assert main(["replay", str(path), "--url", hub.url, "--onto-live-bus", "--speed", "0"]) == 0
    assert bus.spin_until(lambda: len(got) >= 1, 5)
    bus.drain(0.5)
    assert got == [channels.CELL_COMMAND]
