"""Reading LCM log files (lcm.EventLog), one run possibly split over several files."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import lcm


class LogError(ValueError):
    """A log path does not exist or is not an LCM log; the message names it."""


def log_paths(paths: list[Path]) -> list[Path]:
    """Files as given; a directory stands for every LCM log in it, oldest first."""
    out: list[Path] = []
    for path in paths:
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_file() and ".lcmlog" in p.name)
            if not found:
                raise LogError(f"{path} holds no .lcmlog files")
            out += found
        elif path.is_file():
            out.append(path)
        else:
            raise LogError(f"{path} does not exist")
    return out


def events(paths: list[Path]) -> Iterator[tuple[int, str, bytes]]:
    """(utime, channel, data) of every event, file after file.

    A file cut short (the logger was killed mid-write) ends at its last whole event;
    lcm.EventLog stops there without raising.
    """
    for path in log_paths(paths):
        try:
            log = lcm.EventLog(str(path), "r")
        except (OSError, ValueError) as exc:
            raise LogError(f"{path} is not an LCM log: {exc}") from exc
        try:
            for event in log:
                yield event.timestamp, event.channel, event.data
        finally:
            log.close()
