"""A service process's life under systemd: the notification (Type=notify: READY=1,
WATCHDOG=1, STATUS=... to $NOTIFY_SOCKET) and the stop (SIGTERM from systemd, SIGINT from
a terminal).

The notification is written by hand because the protocol is one datagram on a Unix socket
and the libraries for it (python-systemd) need libsystemd headers to build; without
NOTIFY_SOCKET every call is a no-op, so processes run the same outside systemd.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import threading
import time

log = logging.getLogger("process")


def stop_on_signals(name: str) -> threading.Event:
    """The stop of a process's main loop: an Event that SIGTERM (systemd's stop) or SIGINT
    (Ctrl-C) sets, with a log line that names the process and the signal. Call it from the
    main thread (Python delivers signals there)."""
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        if not stop.is_set():
            log.info("%s: got %s, stopping", name, signal.Signals(signum).name)
        stop.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    return stop


class SystemdNotifier:
    def __init__(self) -> None:
        address = os.environ.get("NOTIFY_SOCKET", "")
        self._address = "\0" + address[1:] if address.startswith("@") else address
        usec = os.environ.get("WATCHDOG_USEC", "")
        self.watchdog_interval_s = int(usec) / 1e6 / 2 if usec.isdigit() else 0.0
        self._last_watchdog = 0.0
        self._sock: socket.socket | None = None
        if self._address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def send(self, state: str) -> None:
        if self._sock is None:
            return
        with contextlib.suppress(OSError):  # systemd went away: nothing to tell it
            self._sock.sendto(state.encode(), self._address)

    def ready(self, status: str = "") -> None:
        self.send("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, status: str) -> None:
        self.send(f"STATUS={status}")

    def stopping(self) -> None:
        self.send("STOPPING=1")

    def watchdog(self) -> None:
        """Ping the watchdog at most twice per WatchdogSec; call it from the main loop."""
        now = time.monotonic()
        if self.watchdog_interval_s and now - self._last_watchdog >= self.watchdog_interval_s:
            self._last_watchdog = now
            self.send("WATCHDOG=1")
