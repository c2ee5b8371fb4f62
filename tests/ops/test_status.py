"""`cellctl status`: what the line engineer sees, built from the bus alone."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest

from cellctl.bus import Bus, channels
from cellctl.bus.health import Heartbeat
from cellctl.msgs import cell_state_t, device_health_t, grasp_result_t
from cellctl.ops.status import StatusBoard


def grasp(cycle, measured, ok5, ok10, mode="serve"):
    g = grasp_result_t()
    g.cycle, g.mode, g.measured_g, g.target_g, g.rule = cycle, mode, measured, 20.0, "ee"
    g.success_5, g.success_10, g.pick_tray = ok5, ok10, 1
    return g


def test_the_board_shows_health_state_last_grasp_and_served_success():
    bus = Bus("memq://")
    board = StatusBoard()
    board.attach(bus)
    Heartbeat(bus, "scale_a").tick()
    gantry = Heartbeat(bus, "gantry")
    gantry.set(device_health_t.NO_LINK, "drive 2 heartbeat lost")
    gantry.tick()
    state = cell_state_t()
    state.state, state.mode, state.cycle, state.reason = "FAULT", "serve", 7, "gantry lost"
    bus.publish(channels.CELL_STATE, state)
    for i, (m, ok5, ok10) in enumerate([(20.2, True, True), (21.5, False, True),
                                        (25.0, False, False), (19.9, True, True)]):
        bus.publish(channels.GRASP_RESULT, grasp(i, m, ok5, ok10))
    bus.publish(channels.GRASP_RESULT, grasp(9, 30.0, False, False, mode="collect"))
    bus.drain()
    text = board.render()
    assert "controller: FAULT (mode serve, cycle 7" in text
    assert "why: gantry lost" in text
    assert "served: 4 grasps, success 50 % at 5 %, 75 % at 10 %" in text
    assert "last grasp: cycle 9, 30.0 g" in text
    lines = {line.split()[0]: line for line in text.splitlines() if line[:1].islower()}
    assert "STARTING" in lines["scale_a"]
    assert "NO LINK" in lines["gantry"] and "drive 2 heartbeat lost" in lines["gantry"]
    later = board.render(now=time.monotonic() + 10)
    assert "SILENT" in later and "silent 10 s" in later


def test_an_empty_bus_says_so():
    text = StatusBoard().render()
    assert "no CELL_STATE heard" in text and "no heartbeats heard" in text


@pytest.mark.hub
def test_cellctl_status_once_over_the_hub(hub):
    bus = Bus(hub.url)
    stop = threading.Event()

    def beat():
        hb = Heartbeat(bus, "planner", period_s=0.1)
        hb.set(device_health_t.OK, "bundle coffee-v3 loaded")
        while not stop.wait(0.05):
            hb.tick()

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        out = subprocess.run([sys.executable, "-m", "cellctl.cli", "status", "--once",
                              "--seconds", "2.5"], env=dict(os.environ, LCM_DEFAULT_URL=hub.url),
                             capture_output=True, text=True, timeout=30)
    finally:
        stop.set()
        thread.join()
    assert out.returncode == 0, out.stderr
    assert "planner" in out.stdout and "bundle coffee-v3 loaded" in out.stdout
