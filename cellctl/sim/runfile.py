"""The run file of a running simulated cell: where its devices are and how to reach its bus.

`cellctl sim run` writes it (JSON, atomically); each bridge reads its device path from it
(the serial bridges through `firmware_bridge.port_from_run_file`, which reads "ports"):

    {"pid": 1234, "lcm_url": "tcpq://127.0.0.1:7700", "food": "rice", "seed": 1,
     "speedup": 20.0, "started_utime": ...,
     "ports": {"scale_a": "/dev/pts/5", "scale_b": "/dev/pts/6", "gripper": "/dev/pts/7",
                 "gantry": "slcan:/path/to/runs/sim-gantry.tty", "camera": "sim"}}
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

DEVICES = ("scale_a", "scale_b", "gripper", "gantry", "camera")


class RunFileError(ValueError):
    """The run file is missing, unreadable or lacks the device asked for; says which."""


def write_run_file(path: str | Path, data: dict[str, Any]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def read_run_file(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise RunFileError(f"no run file at {path}: is `cellctl sim run` running?") from exc
    except (OSError, json.JSONDecodeError) as exc:
        raise RunFileError(f"cannot read the run file {path}: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("ports"), dict):
        raise RunFileError(f"run file {path} has no 'ports' table")
    return data


def device_path(path: str | Path, device: str) -> str:
    data = read_run_file(path)
    value = data["ports"].get(device)
    if not isinstance(value, str) or not value:
        raise RunFileError(f"run file {path} names no path for device {device!r}")
    return value
