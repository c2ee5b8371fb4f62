"""The issue-2 demo: the controller and every mock device as separate processes over the LCM
TCP hub on loopback, running collect cycles; prints the state sequence and grasped masses.

    from cellctl.mocks.demo import run_mock_demo
    summary = run_mock_demo(5)      # {"cycles": 5, "states": [...], "masses_g": [...], ...}
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.hub import Hub
from cellctl.msgs import cell_state_t, grasp_result_t


def _stop(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run_mock_demo(cycles: int = 5, workdir: str | Path | None = None, timeout_s: float = 120.0,
                  out=sys.stdout) -> dict[str, Any]:
    """Run `cycles` collect cycles of the controller against the mocks; print and return
    what happened. Raises RuntimeError when the run does not finish in time."""
    workdir = Path(workdir or tempfile.mkdtemp(prefix="cellctl-mock-demo-"))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    cli = [sys.executable, "-m", "cellctl.cli"]
    states: list[cell_state_t] = []
    results: list[grasp_result_t] = []
    sequence: list[str] = []
    last: tuple[str, str] | None = None

    def on_state(_c: str, msg: cell_state_t) -> None:
        nonlocal last
        states.append(msg)
        if (msg.state, msg.reason) != last:
            last = (msg.state, msg.reason)
            sequence.append(msg.state)
            arrow = f"{msg.previous_state} -> {msg.state}" if msg.previous_state else msg.state
            print(f"  cycle {msg.cycle:>2}  {arrow:<27} {msg.reason}", file=out, flush=True)

    def on_result(_c: str, msg: grasp_result_t) -> None:
        results.append(msg)
        print(f"  >>> cycle {msg.cycle}: grasped {msg.measured_g:.1f} g from tray "
              f"{'ab'[msg.pick_tray]} (pick scale -{msg.pick_delta_g:.0f} g, place scale "
              f"+{msg.place_delta_g:.0f} g){', SPILL' if msg.spill else ''}, sample "
              f"{msg.sample_id}", file=out, flush=True)

    with Hub() as hub:
        print(f"LCM TCP hub on {hub.url}; work files in {workdir}", file=out, flush=True)
        bus = Bus(hub.url)
        bus.subscribe(ch.CELL_STATE, cell_state_t, on_state)
        bus.subscribe(ch.GRASP_RESULT, grasp_result_t, on_result)
        procs = [subprocess.Popen([*cli, "mock", "--url", hub.url], env=env,
                                  stderr=subprocess.DEVNULL)]
        time.sleep(0.5)
        procs.append(subprocess.Popen(
            [*cli, "controller", "--url", hub.url, "--mode", "collect", "--cycles", str(cycles),
             "--exit-when-idle", "--store", str(workdir / "samples.db"), "--state-dir",
             str(workdir / "state")], env=env, stderr=subprocess.DEVNULL))
        start = time.monotonic()
        try:
            finished = bus.spin_until(
                lambda: len(results) >= cycles and bool(states) and states[-1].state == "IDLE",
                timeout_s)
        finally:
            _stop(procs)
    elapsed = time.monotonic() - start
    if not finished:
        raise RuntimeError(f"the mock demo did not finish {cycles} cycles in {timeout_s:g} s "
                           f"(last state {states[-1].state if states else 'none'})")
    masses = [r.measured_g for r in results]
    print(f"\n{len(results)} cycles in {elapsed:.1f} s over separate processes; grasped masses: "
          + ", ".join(f"{m:.0f} g" for m in masses), file=out, flush=True)
    print("state sequence: " + " > ".join(sequence), file=out, flush=True)
    return {"cycles": len(results), "states": sequence, "masses_g": masses,
            "samples_stored": states[-1].samples_stored, "faults": states[-1].faults,
            "elapsed_s": elapsed, "store": str(workdir / "samples.db")}


if __name__ == "__main__":
    run_mock_demo(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
