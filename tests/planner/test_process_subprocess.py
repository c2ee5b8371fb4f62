"""`cellctl planner` as its own OS process behind a TCP hub on loopback: plans, then stops."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
from planner_fixtures import TRAY_A, saved

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.msgs import device_health_t, plan_request_t, plan_response_t
from cellctl.vision.frames import encode_frame

pytestmark = [pytest.mark.hub, pytest.mark.slow]


def test_the_planner_process_answers_over_the_hub(hub, tmp_path, frame):
    saved(tmp_path / "coffee-1")
    env = {**os.environ, "LCM_DEFAULT_URL": hub.url, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "cellctl.cli", "planner", "--bundles",
                             str(tmp_path)], env=env, stderr=subprocess.PIPE, text=True)
    try:
        bus = Bus(hub.url)
        replies, beats = {}, []
        bus.subscribe(ch.PLAN_RESPONSE, plan_response_t,
                      lambda c, m: replies.setdefault(m.request_id, m))
        bus.subscribe(ch.health("planner"), device_health_t, lambda c, m: beats.append(m))
        assert bus.spin_until(lambda: bool(beats), 60), "no heartbeat from the planner"
        msg = plan_request_t()
        msg.request_id, msg.food, msg.rule, msg.target_g = 7, "coffee", "rnd", 22.0
        msg.window_g, msg.pick_tray = 0.5, 0
        msg.tray_corners_px = TRAY_A.tolist()
        msg.frame = encode_frame(frame)
        bus.publish(ch.PLAN_REQUEST, msg)
        assert bus.spin_until(lambda: 7 in replies, 30), "no plan response"
        assert replies[7].ok and replies[7].n_candidates == 900
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err[-2000:]
    assert "planner stopped after 1 plans" in err
