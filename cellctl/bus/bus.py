"""A typed LCM bus that never lets a bad message crash its process.

The bus is a dependency: `Bus("memq://")` in a unit test (one queue inside
one process), `Bus("tcpq://127.0.0.1:PORT")` across processes on a
development machine (see `cellctl hub`), `Bus()` with the LCM default or
`LCM_DEFAULT_URL` on the line.
"""

from __future__ import annotations

import logging
import os
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import lcm

log = logging.getLogger("bus")


class LcmMessage(Protocol):
    def encode(self) -> bytes: ...


M = TypeVar("M")


@dataclass
class Subscription:
    channel: str
    msg_type: type
    handle: Any


class Bus:
    """One LCM instance, with decode errors counted and logged instead of raised."""

    def __init__(self, url: str | None = None) -> None:
        self.url = url if url is not None else os.environ.get("LCM_DEFAULT_URL", "")
        self._lcm = lcm.LCM(self.url) if self.url else lcm.LCM()
        self._tcp = self.url.startswith("tcpq")
        self._publish_lock = threading.Lock()
        self._no_delay()
        self.rejected = 0
        self.received = 0
        self.published = 0
        self.last_rejection = ""

    def _no_delay(self) -> None:
        """TCP_NODELAY on the tcpq socket; set on every publish, since a reconnect opens a
        new socket (one setsockopt, a microsecond).

        LCM's tcpq client writes every message as five small send() calls and sets no
        socket option: with Nagle's algorithm on, the later pieces wait for the hub to
        acknowledge the first, and a delayed ACK makes that up to 40 ms per message.
        """
        if not self._tcp:
            return
        fd = self._lcm.fileno()
        if fd < 0:
            return
        try:
            sock = socket.socket(fileno=fd)
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            finally:
                sock.detach()   # the descriptor stays LCM's
        except OSError as exc:
            log.debug("could not set TCP_NODELAY on the LCM socket: %s", exc)

    def publish(self, channel: str, msg: LcmMessage) -> None:
        self.publish_raw(channel, msg.encode())

    def publish_raw(self, channel: str, data: bytes) -> None:
        with self._publish_lock:
            self._lcm.publish(channel, data)
            self._no_delay()
        self.published += 1

    def subscribe(
        self, channel: str, msg_type: type[M], handler: Callable[[str, M], None]
    ) -> Subscription:
        """Call `handler(channel, message)` for every message that decodes as msg_type.

        A message that does not decode (wrong type, truncated, garbage) is
        counted in `rejected`, logged with its reason, and dropped. An exception
        in the handler is logged with its traceback and does not stop the loop.
        """

        def on_message(ch: str, data: bytes) -> None:
            try:
                msg = msg_type.decode(data)  # type: ignore[attr-defined]
            except Exception as exc:  # every decode failure is bad input, never fatal
                self.reject(ch, f"does not decode as {msg_type.__name__}: {exc}")
                return
            self.received += 1
            try:
                handler(ch, msg)
            except Exception:
                log.exception("handler for %s failed on a %s", ch, msg_type.__name__)

        handle = self._lcm.subscribe(channel, on_message)
        return Subscription(channel, msg_type, handle)

    def subscribe_raw(self, channel: str, handler: Callable[[str, bytes], None]) -> Subscription:
        handle = self._lcm.subscribe(channel, handler)
        return Subscription(channel, bytes, handle)

    def unsubscribe(self, sub: Subscription) -> None:
        self._lcm.unsubscribe(sub.handle)

    def reject(self, channel: str, reason: str) -> None:
        """Count and log a message that was received but must not be acted on."""
        self.rejected += 1
        self.last_rejection = f"{channel}: {reason}"
        if self.rejected <= 20 or self.rejected % 100 == 0:
            log.warning("rejected a message on %s (%d so far): %s", channel, self.rejected, reason)

    def handle(self, timeout_s: float) -> bool:
        """Dispatch at most one message; wait up to timeout_s for it. True if one came."""
        ready, _, _ = select.select([self._lcm.fileno()], [], [], max(0.0, timeout_s))
        if ready:
            self._lcm.handle()
            return True
        return False

    def drain(self, timeout_s: float = 0.0, max_messages: int = 10_000) -> int:
        """Dispatch every message that is waiting, waiting up to timeout_s for the first."""
        count = 0
        wait = timeout_s
        while count < max_messages and self.handle(wait):
            count += 1
            wait = 0.0
        return count

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self.handle(min(remaining, 0.05))
        return True

    def fileno(self) -> int:
        return self._lcm.fileno()

    def close(self) -> None:
        # lcm.LCM has no close(); dropping the last reference releases the socket.
        self._lcm = None  # type: ignore[assignment]
