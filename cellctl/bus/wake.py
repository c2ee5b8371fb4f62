"""A wake-up a thread can give a `select()` loop: the self-pipe trick.

A library callback thread (canopen's notifier, an emulator's SDO server) calls `set()`;
the loop that waits on its bus with `select()` also waits on `fileno()`, and so wakes at
once instead of at its next poll. Hand-written because the standard library has no
thread-safe, select()-able event (asyncio's is bound to one event loop).
"""

from __future__ import annotations

import contextlib
import os


class WakePipe:
    def __init__(self) -> None:
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)

    def fileno(self) -> int:
        """Readable from a `set()` until the next `clear()`."""
        return self._r

    def set(self) -> None:
        with contextlib.suppress(BlockingIOError):   # pipe full: a wake-up is pending anyway
            os.write(self._w, b"\0")

    def clear(self) -> None:
        with contextlib.suppress(BlockingIOError):
            while os.read(self._r, 4096):
                pass

    def close(self) -> None:
        for fd in (self._r, self._w):
            with contextlib.suppress(OSError):
                os.close(fd)
