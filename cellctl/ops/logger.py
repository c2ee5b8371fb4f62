"""`cellctl logger`: the logger unit: lcm-logger records every channel into rotating files.

lcm-logger (the lcm wheel's) does the recording; this wrapper gives it what a unit
needs: a directory with one file series per start (`cellctl-YYYYmmdd-HHMMSS.lcmlog.NN`,
a new file every --split-mb), pruning of the oldest files beyond --keep-mb, a heartbeat
on HEALTH_LOGGER saying what is being written, and a clean stop on SIGTERM (lcm-logger
flushes and closes its file). If lcm-logger dies, this process exits with its status
so systemd (Restart=always) or the launcher starts a fresh file series.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
from pathlib import Path

from cellctl.bus import Bus
from cellctl.bus.health import Heartbeat
from cellctl.msgs import device_health_t
from cellctl.notify import stop_on_signals

log = logging.getLogger("logger")

PATTERN = "cellctl-%Y%m%d-%H%M%S.lcmlog"


def lcm_logger_binary() -> str:
    import lcm

    path = Path(lcm.__file__).resolve().parent.parent / "bin" / "lcm-logger"
    if not path.exists():
        raise FileNotFoundError(f"lcm-logger not found at {path}: reinstall the lcm wheel")
    return str(path)


def log_files(directory: Path) -> list[Path]:
    """Every log file in the directory, oldest first (names sort by start time)."""
    return sorted(p for p in directory.glob("cellctl-*.lcmlog*") if p.is_file())


def prune(directory: Path, keep_bytes: int, protect: Path | None = None) -> list[Path]:
    """Delete the oldest files until the directory holds at most keep_bytes."""
    files = log_files(directory)
    total = sum(p.stat().st_size for p in files)
    removed = []
    for path in files:
        if total <= keep_bytes or path == protect:
            break
        size = path.stat().st_size
        path.unlink(missing_ok=True)
        total -= size
        removed.append(path)
        log.info("removed old log %s (%.1f MB) to stay under %.0f MB", path.name, size / 1e6,
                 keep_bytes / 1e6)
    return removed


def logger_command(url: str, directory: Path, split_mb: float, channel: str) -> list[str]:
    # Short options on purpose: lcm-logger 1.5.3 mis-parses `--strftime --increment
    # --split-mb=N` (it never splits and drops FILE), while `-s -i --split-mb=N` works.
    cmd = [lcm_logger_binary(), "-q", "-s", "-i", f"--split-mb={split_mb:g}", "-c", channel]
    if url:
        cmd += ["-l", url]
    return [*cmd, str(directory / PATTERN)]


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dir", type=Path, required=True, help="directory for the log files")
    parser.add_argument("--url", default=os.environ.get("LCM_DEFAULT_URL", ""),
                        help="LCM URL to record (default $LCM_DEFAULT_URL)")
    parser.add_argument("--split-mb", type=float, default=128.0,
                        help="start a new file when the current one passes this size")
    parser.add_argument("--keep-mb", type=float, default=4096.0,
                        help="delete the oldest files beyond this total")
    parser.add_argument("--channel", default=".*", help="channel regex to record")


def run(args: argparse.Namespace) -> int:
    args.dir.mkdir(parents=True, exist_ok=True)
    cmd = logger_command(args.url, args.dir, args.split_mb, args.channel)
    stop = stop_on_signals("logger")
    bus = Bus(args.url or None)
    beat = Heartbeat(bus, "logger", device="lcm-logger")
    child = subprocess.Popen(cmd, stdin=subprocess.DEVNULL)
    log.info("recording %s into %s", args.url or "the default LCM URL", args.dir)
    try:
        while not stop.is_set():
            code = child.poll()
            if code is not None:
                log.error("lcm-logger stopped (status %d); exiting so the unit restarts", code)
                return code or 1
            files = log_files(args.dir)
            current = files[-1] if files else None
            prune(args.dir, int(args.keep_mb * 1e6), protect=current)
            size = current.stat().st_size if current is not None else 0
            if current is not None and (size > 0 or len(files) > 1):
                beat.set(device_health_t.OK, f"writing {current.name} "
                         f"({size / 1e6:.1f} MB, {len(files)} files)")
            elif current is not None:
                # lcm-logger opens its file before it subscribes: OK only once it has
                # recorded something (this heartbeat, at the latest), so that nothing
                # published after an OK is missed
                beat.set(device_health_t.STARTING, f"lcm-logger opened {current.name}, "
                                                   "waiting for its first event")
            else:
                beat.set(device_health_t.STARTING, "waiting for lcm-logger to open its file")
            beat.tick()
            stop.wait(0.2)
        return 0
    finally:
        if child.poll() is None:
            child.send_signal(signal.SIGINT)  # lcm-logger flushes and closes on SIGINT
            try:
                child.wait(timeout=5)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
