"""`cellctl replay LOG --url URL`: play a recorded run into a separate LCM URL.

Reads the log with the Python `lcm.EventLog` rather than running lcm-logplayer, so a
channel filter, a speed factor, a progress bar and the safety check below sit in one
place. The safety check: the target URL must differ from the live cell's
($LCM_DEFAULT_URL) unless --onto-live-bus is given on purpose (the replay-protection
test does exactly that, to show that the controller ignores replayed commands and
orders). Onto the live bus, device command channels (gantry, gripper, scales, camera,
SIM_FAULT) are left out unless --include-device-commands: the bridges obey any
well-formed command, so replaying them would move the hardware.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import sys
import time
from pathlib import Path

from tqdm import tqdm

from cellctl.bus import Bus
from cellctl.ops.logfile import LogError, events, log_paths

log = logging.getLogger("replay")


# Channels a device obeys without asking who sent it: never replayed onto a live bus
# unless asked for by name (--include-device-commands).
DEVICE_COMMANDS = re.compile(r"GANTRY_COMMAND|GRIPPER_COMMAND|SCALE_._COMMAND|CAMERA_TRIGGER"
                             r"|SIM_FAULT|PLANNER_RELOAD")


def replay(paths: list[Path], url: str, speed: float = 1.0, channel: str = ".*",
           progress: bool = False, skip: re.Pattern[str] | None = None) -> int:
    """Publish every matching event to url, spaced like the original (speed > 0) or as
    fast as possible (speed 0). Returns the number of events published."""
    pattern = re.compile(channel)
    bus = Bus(url)
    if url.startswith("tcpq://"):
        time.sleep(0.5)  # the TCP provider connects in the background; let it finish
    count = 0
    first_utime: int | None = None
    started = time.monotonic()
    total = sum(p.stat().st_size for p in log_paths(paths))
    bar = tqdm(total=total, unit="B", unit_scale=True, desc="replay", disable=not progress)
    try:
        for utime, ch, data in events(paths):
            bar.update(len(data) + len(ch) + 24)
            if not pattern.fullmatch(ch) or (skip is not None and skip.fullmatch(ch)):
                continue
            if first_utime is None:
                first_utime = utime
            if speed > 0:
                due = started + (utime - first_utime) / 1e6 / speed
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            bus.publish_raw(ch, data)
            count += 1
    finally:
        bar.close()
    return count


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", nargs="+", type=Path, help="log file(s) or a log directory")
    parser.add_argument("--url", required=True, help="LCM URL to replay into (not the live cell)")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="1 = as recorded, 2 = twice as fast, 0 = as fast as possible")
    parser.add_argument("--channel", default=".*", help="regex of channels to replay")
    parser.add_argument("--onto-live-bus", action="store_true",
                        help="allow --url to be the live cell's $LCM_DEFAULT_URL (device "
                        "commands are then left out)")
    parser.add_argument("--include-device-commands", action="store_true",
                        help="with --onto-live-bus: replay gantry/gripper/scale/camera "
                        "commands too (the devices would obey them)")


def run(args: argparse.Namespace) -> int:
    live = os.environ.get("LCM_DEFAULT_URL", "")
    if live and args.url == live and not args.onto_live_bus:
        print(f"replay: {args.url} is the live cell's bus ($LCM_DEFAULT_URL); replay into a "
              "separate URL, or pass --onto-live-bus if you really mean it", file=sys.stderr)
        return 2
    if args.speed < 0:
        print("replay: --speed must be >= 0", file=sys.stderr)
        return 2
    try:
        onto_live = args.onto_live_bus and args.url == live
        skip = DEVICE_COMMANDS if onto_live and not args.include_device_commands else None
        if skip is not None:
            log.warning("replaying onto the live bus: device commands are left out")
        count = replay(args.log, args.url, args.speed, args.channel, progress=True,
                       skip=skip)
    except LogError as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 1
    except re.error as exc:
        print(f"replay: --channel is not a valid regex: {exc}", file=sys.stderr)
        return 2
    print(f"replayed {count} messages into {args.url}")
    return 0
