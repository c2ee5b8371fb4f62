"""Device bridges: one process per device, each owning one link and speaking its real protocol.

Shared by the bridges: where a device's port comes from. A bridge takes `--port PATH`
(on the line: /dev/ttyUSB0, /dev/serial/by-id/...) or `--run-file FILE --run-key KEY`
(the JSON the simulator writes, e.g. `{"scale_a": "/tmp/cell/scale_a", "gripper": ...}`;
a value may also be an object with a "port" or "path" field). The run file is read again
on every connection attempt, so a simulator restarted on new ptys is found again.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger("bridge")


def add_port_arguments(parser: argparse.ArgumentParser, default_key: str) -> None:
    parser.add_argument("--port", help="serial device path (wins over --run-file)")
    parser.add_argument("--run-file", type=Path,
                        help="JSON run file written by `cellctl sim run` naming the ports")
    parser.add_argument("--run-key", default=default_key,
                        help="key of this device in the run file (default: "
                             f"{default_key or 'from the device id'})")


def port_from_run_file(path: Path, key: str) -> str | None:
    """The port named under `key`, or None (missing file, missing key, bad JSON: logged)."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        log.warning("cannot read run file %s: %s", path, exc)
        return None
    value = data.get(key) if isinstance(data, dict) else None
    if value is None and isinstance(data, dict) and isinstance(data.get("ports"), dict):
        value = data["ports"].get(key)
    if isinstance(value, dict):
        value = value.get("port") or value.get("path")
    return str(value) if isinstance(value, str) and value else None


def port_resolver(args: argparse.Namespace) -> Callable[[], str | None]:
    """A function giving the port to open now, from --port or the run file."""
    if getattr(args, "port", None):
        port = str(args.port)
        return lambda: port
    run_file = getattr(args, "run_file", None)
    if run_file is None:
        raise SystemExit("give --port PATH or --run-file FILE")
    key = args.run_key
    return lambda: port_from_run_file(Path(run_file), key)
