"""A stand-in cell process for launcher tests: heartbeats like a real one, nothing else.

    fake_process.py --name NAME [--exit-after S] [--exit-code N] [--status N]
                    [--write-run-file PATH] [--arg VALUE]
Publishes device_health_t on HEALTH_<NAME> every 0.2 s with the message "arg=VALUE pid=..."
so a test can see the command line it was started with.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time

from cellctl.bus import Bus
from cellctl.bus.health import Heartbeat


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--name", required=True)
    parser.add_argument("--exit-after", type=float, default=0.0)
    parser.add_argument("--exit-code", type=int, default=0)
    parser.add_argument("--status", type=int, default=0)
    parser.add_argument("--write-run-file", default="")
    parser.add_argument("--arg", default="")
    args = parser.parse_args()
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    if args.write_run_file:
        with open(args.write_run_file + ".tmp", "w") as f:
            json.dump({"device": f"/dev/fake-{os.getpid()}"}, f)
        os.replace(args.write_run_file + ".tmp", args.write_run_file)
    bus = Bus()
    beat = Heartbeat(bus, args.name, period_s=0.2)
    beat.set(args.status, f"arg={args.arg} pid={os.getpid()}")
    started = time.monotonic()
    while not stop:
        beat.tick()
        if args.exit_after and time.monotonic() - started > args.exit_after:
            return args.exit_code
        time.sleep(0.05)
    return 0


if __name__ == "__main__":
    sys.exit(main())
