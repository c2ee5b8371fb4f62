"""`cellctl bench collect`: full-stack collection rate in weighed cycles per second.

Runs the same stack as `cellctl collect` (simulator, bridges, controller as separate
processes over the TCP hub on loopback) with the simulated motion sped up, warms up for
a few cycles, then times the next N. The paper's real cell: 12.5 s per cycle.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from cellctl.bus import Bus
from cellctl.data.store import SampleStore
from cellctl.ops.collect import COLLECT_PROCESSES, cell_env
from cellctl.ops.session import CellSession, SessionError


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--food", default="coffee")
    parser.add_argument("--cycles", type=int, default=40, help="timed cycles")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--speedup", type=float, default=50.0)
    parser.add_argument("--json", type=Path, default=None)


def run(args: argparse.Namespace) -> int:
    from cellctl.launcher import Cell

    total = args.warmup + args.cycles
    with tempfile.TemporaryDirectory(prefix="cellctl-bench-") as tmp:
        work = Path(tmp)
        db = work / "bench.db"
        env = cell_env(db, 0, args.speedup, work / "state")
        with Cell(sim=True, food=args.food, env=env, only=COLLECT_PROCESSES, workdir=work,
                  quiet=True) as cell:
            session = CellSession(Bus(cell.url), sender="cellctl-bench")
            stamps: list[float] = []
            session.on_grasp = lambda _msg: stamps.append(time.monotonic())
            try:
                session.start("collect", total)
            except SessionError as exc:
                print(f"cellctl bench collect: {exc}")
                return 1
            deadline = time.monotonic() + 30 + 30 * total
            while len(stamps) < total and time.monotonic() < deadline:
                session.spin(0.1)
                if session.state_name in ("FAULT", "ESTOP"):
                    print(f"cellctl bench collect: {session.describe()}")
                    return 1
            session.stop()
        with SampleStore(db) as store:
            stored = store.count()
    if len(stamps) < total:
        print(f"cellctl bench collect: only {len(stamps)} of {total} cycles finished")
        return 1
    timed = stamps[args.warmup:]
    cycles_per_s = (len(timed) - 1) / (timed[-1] - timed[0]) if len(timed) > 1 else 0.0
    load = os.getloadavg()[0]
    print(f"full-stack collection: {cycles_per_s:.2f} cycles/s over {len(timed) - 1} cycles "
          f"({1 / cycles_per_s:.2f} s per cycle; paper's real cell 12.5 s), motion sped up "
          f"{args.speedup:g}x, {stored} samples stored, load average {load:.1f} on "
          f"{os.cpu_count()} CPUs")
    figures = {"cycles_per_s": round(cycles_per_s, 3), "cycles": len(timed) - 1,
               "speedup": args.speedup, "samples_stored": stored, "load_avg_1min": load}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=1) + "\n")
    return 0
