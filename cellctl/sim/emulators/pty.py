"""Pseudo-terminal pairs: the simulator's end of a serial cable.

`PtyPair(link)` opens a pty (`os.openpty()`), puts the slave side in raw mode (no echo,
no line editing, no CR/LF translation: a serial cable passes bytes untouched), keeps the
master non-blocking for the emulator, and points a stable symlink (`link`) at the slave
device so that a bridge can be given one path that survives the cable being "pulled":

- `vanish()` closes both ends and removes the link. A bridge that holds the slave open
  then reads EOF/EIO (pyserial raises `SerialException`), exactly like a USB-serial
  adapter pulled out of the PC.
- `reappear()` opens a fresh pty and points the link at it again; a bridge that
  reconnects to the same path finds the device back.

The emulator keeps its own descriptor on the slave so that the line settings stay put
and the master never reads EIO between two bridge connections; bytes written while no
bridge listens are dropped by the bridge's input flush on open (pyserial and the
Dynamixel SDK both flush).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import termios
import tty
from pathlib import Path

log = logging.getLogger("sim.pty")


class PtyPair:
    """One pseudo-terminal; `fd` is the master (device side), `slave_path` the bridge side."""

    def __init__(self, link: str | Path | None = None) -> None:
        self.link = Path(link) if link is not None else None
        self.fd = -1
        self._slave_fd = -1
        self.slave_path = ""
        self.dropped_bytes = 0
        self._open()

    def _open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)
        attrs = termios.tcgetattr(slave)
        attrs[3] &= ~termios.ECHO  # lflag: never echo the device's output back to it
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self.fd, self._slave_fd = master, slave
        self.slave_path = os.ttyname(slave)
        if self.link is not None:
            self.link.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.link.with_name(self.link.name + ".tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            os.symlink(self.slave_path, tmp)
            os.replace(tmp, self.link)  # atomic: a bridge never sees a half-made link
        log.debug("pty %s open (link %s)", self.slave_path, self.link)

    @property
    def path(self) -> str:
        """The path a bridge opens: the stable link when there is one."""
        return str(self.link) if self.link is not None else self.slave_path

    @property
    def is_open(self) -> bool:
        return self.fd >= 0

    def read(self, n: int = 4096) -> bytes:
        """Bytes the bridge sent, b"" when none are waiting (never blocks)."""
        if self.fd < 0:
            return b""
        try:
            return os.read(self.fd, n)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # no slave open at the moment
                return b""
            raise

    def write(self, data: bytes) -> int:
        """Send bytes to the bridge; what does not fit in the pty buffer is dropped and counted."""
        if self.fd < 0 or not data:
            return 0
        sent = 0
        try:
            while sent < len(data):
                sent += os.write(self.fd, data[sent:])
        except (BlockingIOError, OSError):
            self.dropped_bytes += len(data) - sent
        return sent

    def vanish(self) -> None:
        """The cable is pulled: close both ends and remove the link."""
        for fd in (self.fd, self._slave_fd):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.fd = self._slave_fd = -1
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                self.link.unlink()

    def reappear(self) -> None:
        """The cable is plugged back: a fresh pty behind the same link."""
        if self.fd < 0:
            self._open()

    def close(self) -> None:
        self.vanish()

    def __enter__(self) -> PtyPair:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RawFd(PtyPair):
    """A master descriptor the caller opened itself: the same read/write, no link to manage.

    `vanish()` only stops the traffic (the caller owns the descriptor); `reappear()` resumes.
    """

    def __init__(self, fd: int) -> None:  # noqa: D107 - no pty of our own to open
        self.link = None
        self._owned_fd = fd
        self.fd = fd
        self._slave_fd = -1
        self.slave_path = ""
        self.dropped_bytes = 0
        os.set_blocking(fd, False)

    def vanish(self) -> None:
        self.fd = -1

    def reappear(self) -> None:
        self.fd = self._owned_fd

    def close(self) -> None:
        self.fd = -1


def as_pty(fd_or_path: int | str | Path | PtyPair) -> PtyPair:
    """Accept what an emulator's caller has: a PtyPair, a link path to create, or a master fd."""
    if isinstance(fd_or_path, PtyPair):
        return fd_or_path
    if isinstance(fd_or_path, int):
        return RawFd(fd_or_path)
    return PtyPair(fd_or_path)
