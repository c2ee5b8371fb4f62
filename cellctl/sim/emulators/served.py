"""The thread that serves an emulated serial device on its pseudo-terminal.

An emulator implements `poll()` (answer what is waiting, send what is due, never block)
and `serve_wait_s()` (how long it may sleep when nothing arrives); this base runs poll()
in a daemon thread that wakes on incoming bytes, and gives start/stop/close and `with`.
"""

from __future__ import annotations

import contextlib
import logging
import select
import threading
from abc import ABC, abstractmethod
from typing import Self

from cellctl.sim.emulators.pty import PtyPair

log = logging.getLogger("sim.emulators")


class ServedOnPty(ABC):
    pty: PtyPair
    name: str = "device"

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @abstractmethod
    def poll(self) -> None:
        """Answer every waiting request and send what is due; never blocks."""

    def serve_wait_s(self) -> float:
        return 0.005

    def start(self) -> Self:
        """Serve in a daemon thread until stop()."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self.serve, name=f"emu-{self.name}",
                                            daemon=True)
            self._thread.start()
        return self

    def serve(self) -> None:
        """Serve until stop(), waiting on the pty so an idle device costs no CPU."""
        while not self._stop.is_set():
            fd = self.pty.fd
            wait = self.serve_wait_s()
            if fd >= 0:
                with contextlib.suppress(OSError, ValueError):
                    select.select([fd], [], [], wait)
            else:
                self._stop.wait(wait)
            try:
                self.poll()
            except Exception:  # the emulator must outlive any one bad exchange
                log.exception("%s: emulator step failed", self.name)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        self.stop()
        self.pty.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
