"""`cellctl bridge scale` as its own OS process over the TCP hub: bad input never kills it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cellctl.bus import Bus
from cellctl.bus.channels import SCALE_COMMAND, SCALE_READING, health
from cellctl.msgs import device_health_t, scale_reading_t
from cellctl.sim.emulators.ad_scale import AdScaleEmulator, ScaleState

pytestmark = pytest.mark.hub


def wait_for(bus: Bus, proc: subprocess.Popen, what: str, predicate, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"the bridge died (exit {proc.returncode}) waiting for {what}"
        bus.drain(0.05)
        if predicate():
            return
    raise AssertionError(f"timed out waiting for {what}")


def test_bridge_process_survives_garbage_floods_and_a_pulled_cable(hub, tmp_path: Path) -> None:
    grams = {"g": 321}
    emu = AdScaleEmulator(tmp_path / "scale_a", lambda: ScaleState(grams["g"]), seed=5).start()
    run_file = tmp_path / "sim.json"
    run_file.write_text(f'{{"scale_a": "{emu.path}"}}')
    bus = Bus(hub.url)
    readings: list[scale_reading_t] = []
    beats: list[device_health_t] = []
    bus.subscribe(SCALE_READING["a"], scale_reading_t, lambda _c, m: readings.append(m))
    bus.subscribe(health("scale_a"), device_health_t, lambda _c, m: beats.append(m))
    env = dict(os.environ, LCM_DEFAULT_URL=hub.url, PYTHONUNBUFFERED="1")
    log_path = tmp_path / "bridge.log"
    log_file = log_path.open("wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "cellctl.cli", "bridge", "scale", "--id", "a",
         "--run-file", str(run_file), "--silence-timeout", "0.5"],
        env=env, stdout=subprocess.DEVNULL, stderr=log_file)
    try:
        def stable() -> bool:
            return bool(readings) and readings[-1].status == scale_reading_t.STABLE \
                and readings[-1].mass_g == 321
        wait_for(bus, proc, "a first stable reading", stable, 20.0)

        emu.garbage(20)
        emu.pty.write(bytes(range(256)) * 8)            # noise without line ends
        emu.pty.write(b"\r\n".join([b"ST,", b"\xff" * 80, b"OL,", b"EC,", b"US,+12"]) + b"\r\n")
        bus.publish_raw(SCALE_COMMAND["a"], b"\x00not an lcm message")
        wait_for(bus, proc, "an ERROR reading",
                 lambda: any(m.status == scale_reading_t.ERROR for m in readings), 5.0)
        readings.clear()
        wait_for(bus, proc, "a stable reading after the garbage", stable, 5.0)

        emu.unplug(vanish=True)
        readings.clear()
        wait_for(bus, proc, "NO_LINK",
                 lambda: any(m.status == scale_reading_t.NO_LINK for m in readings), 5.0)
        emu.plug()
        readings.clear()
        wait_for(bus, proc, "a stable reading after the replug", stable, 10.0)
        wait_for(bus, proc, "health that counts it all",
                 lambda: bool(beats) and beats[-1].rx_errors >= 1 and beats[-1].reconnects >= 1
                 and beats[-1].rejected_messages >= 1, 5.0)
        assert beats[-1].status == device_health_t.OK
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=10)
        log_file.close()
        stderr = log_path.read_text(errors="replace")
        emu.close()
    assert code == 0, stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-2000:]
