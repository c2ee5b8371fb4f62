"""The LCM TCP hub, bound to loopback use.

Clients connect with `tcpq://127.0.0.1:PORT`. This keeps development, demos and
tests off the machine's network: nothing is multicast.

The hub is `cellctl.bus.tcphub` (Python, the same tcpq protocol, TCP_NODELAY, one write
per message, listening on 127.0.0.1 only). `Hub(kind="java")` or CELLCTL_HUB=java runs
`lcm.lcm.TCPService` from the lcm wheel's lcm.jar instead, as before: it relays each
message as five writes with Nagle's algorithm on, which costs up to 40 ms per message
whenever the receiver delays its ACK (see `tcphub`).
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

log = logging.getLogger("hub")


def lcm_jar() -> Path:
    import lcm

    jar = Path(lcm.__file__).resolve().parent.parent / "share" / "java" / "lcm.jar"
    if not jar.exists():
        raise FileNotFoundError(f"lcm.jar not found at {jar}: reinstall the lcm wheel")
    return jar


def java_binary() -> str:
    java = shutil.which("java")
    if not java:
        raise FileNotFoundError(
            "no Java runtime on PATH: `make venv` installs default-jre-headless")
    return java


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for_port(port: int, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"LCM TCP hub did not listen on 127.0.0.1:{port} within {timeout_s} s")


def _die_with_parent() -> None:
    """In the hub child before exec: SIGTERM when the process that started it dies, even
    by SIGKILL, so a killed test or launcher leaves no hub behind (Linux prctl)."""
    try:
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class Hub:
    """A TCP hub child process; use as a context manager."""

    def __init__(self, port: int | None = None, kind: str | None = None) -> None:
        self.port = port or free_port()
        self.kind = kind or os.environ.get("CELLCTL_HUB", "python")
        if self.kind not in ("python", "java"):
            raise ValueError(f"hub kind {self.kind!r}: python or java")
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"tcpq://127.0.0.1:{self.port}"

    def start(self) -> Hub:
        if self.kind == "java":
            cmd = [java_binary(), "-Xmx256m", "-cp", str(lcm_jar()), "lcm.lcm.TCPService",
                   str(self.port)]
        else:
            cmd = [sys.executable, "-m", "cellctl.bus.tcphub", str(self.port)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True, preexec_fn=_die_with_parent)
        wait_for_port(self.port)
        log.info("LCM TCP hub (%s) listening on %s", self.kind, self.url)
        return self

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None

    def __enter__(self) -> Hub:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=int(os.environ.get("CELLCTL_HUB_PORT", 7700)))


def run(args: argparse.Namespace) -> int:
    hub = Hub(args.port).start()
    print(f"export LCM_DEFAULT_URL={hub.url}", flush=True)

    def terminate(signum: int, _frame: object) -> None:
        # Leave wait() by exception: stopping the child inside the handler would re-enter
        # Popen.wait() and deadlock on its lock.
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, terminate)
    try:
        assert hub.proc is not None
        return hub.proc.wait()
    finally:
        hub.stop()
