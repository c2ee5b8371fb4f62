"""A typed LCM bus that never lets a bad message crash its process.

The bus is a dependency: `Bus("memq://")` in a unit test (one queue inside
one process), `Bus("tcpq://127.0.0.1:PORT")` across processes on a
development machine (see `cellctl hub`), `Bus()` with the LCM default or
`LCM_DEFAULT_URL` on the line.

Outside data is bounded before it is decoded: a message longer than its channel's limit
(`channels.max_message_bytes`) is refused unread, and one whose type fingerprint is not
the subscribed type's is refused before any field is read. Every refusal goes through one
`Refusals` (cellctl/bus/refusals.py): the first of each kind is logged at once, the rest
are summarised every 10 s, and the counts travel in the process's health messages.
"""

from __future__ import annotations

import logging
import os
import re
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import lcm

from cellctl.bus.channels import max_message_bytes
from cellctl.bus.refusals import Refusals

log = logging.getLogger("bus")

_VARIABLE = re.compile(r"'[^']*'|\"[^\"]*\"|[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def reason_kind(reason: str) -> str:
    """The short kind of a refusal reason, for counting: ids and numbers taken out
    ("request 12: 16 requests already waiting" -> "request #: # requests already waiting")."""
    return _VARIABLE.sub("#", reason)[:64]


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
        self.refusals = Refusals(log)
        self._typed: dict[str, int] = {}     # typed subscriptions per channel (exact names)
        self.received = 0
        self.published = 0

    @property
    def rejected(self) -> int:
        """Messages refused so far (every kind, every channel)."""
        return self.refusals.total

    @property
    def last_rejection(self) -> str:
        return self.refusals.last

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
        self, channel: str, msg_type: type[M], handler: Callable[[str, M], None],
        max_bytes: int | None = None,
    ) -> Subscription:
        """Call `handler(channel, message)` for every message that decodes as msg_type.

        A message longer than max_bytes (default: the channel's limit), of another
        type, or that does not decode (truncated, garbage) is counted in `rejected`,
        logged with its reason, and dropped. An exception in the handler is logged with
        its traceback and does not stop the loop.
        """
        name = msg_type.__name__
        fingerprint = msg_type._get_packed_fingerprint()  # type: ignore[attr-defined]

        def on_message(ch: str, data: bytes) -> None:
            limit = max_message_bytes(ch) if max_bytes is None else max_bytes
            if len(data) > limit:
                self.reject(ch, f"a {len(data)}-byte message is over the {limit}-byte limit "
                                f"of {ch}: not decoded", kind="too large")
                return
            if bytes(data[:8]) != fingerprint:
                self.reject(ch, f"does not decode as {name}: not a {name} (its type "
                                "fingerprint differs)", kind="bad fingerprint")
                return
            try:
                msg = msg_type.decode(data)  # type: ignore[attr-defined]
            except Exception as exc:  # every decode failure is bad input, never fatal
                self.reject(ch, f"does not decode as {name}: {exc}", kind="does not decode")
                return
            self.received += 1
            try:
                handler(ch, msg)
            except Exception:
                log.exception("handler for %s failed on a %s", ch, msg_type.__name__)

        handle = self._lcm.subscribe(channel, on_message)
        self._typed[channel] = self._typed.get(channel, 0) + 1
        return Subscription(channel, msg_type, handle)

    def subscribers(self, channel: str) -> int:
        """Typed subscriptions to `channel` on this bus: each one decodes, and may refuse,
        every message on it (in-process rigs share one bus among several parts)."""
        return self._typed.get(channel, 0)

    def subscribe_raw(self, channel: str, handler: Callable[[str, bytes], None],
                      max_bytes: int | None = None) -> Subscription:
        """Raw bytes of every message on channel (longer than max_bytes, default the
        channel's limit: refused unread)."""
        def on_message(ch: str, data: bytes) -> None:
            limit = max_message_bytes(ch) if max_bytes is None else max_bytes
            if len(data) > limit:
                self.reject(ch, f"a {len(data)}-byte message is over the {limit}-byte limit "
                                f"of {ch}: not read", kind="too large")
                return
            try:
                handler(ch, data)
            except Exception:
                log.exception("raw handler for %s failed", ch)

        handle = self._lcm.subscribe(channel, on_message)
        return Subscription(channel, bytes, handle)

    def unsubscribe(self, sub: Subscription) -> None:
        self._lcm.unsubscribe(sub.handle)
        if sub.msg_type is not bytes and self._typed.get(sub.channel):
            self._typed[sub.channel] -= 1

    def reject(self, channel: str, reason: str, sender: str = "", kind: str = "") -> None:
        """Count and log a message that was received but must not be acted on.

        `reason` is the full words; `kind` the short form it is counted under (default:
        the reason without its numbers and quoted names); `sender` who sent it, if known."""
        self.refusals.refuse(channel, kind or reason_kind(reason), reason, sender)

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
        self.refusals.tick()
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
        # lcm.LCM has no close(); dropping the last reference releases the socket and the
        # subscribers' handlers (which the garbage collector cannot find through the C
        # object: an owner whose handlers refer back to it is freed only this way).
        self._lcm = None  # type: ignore[assignment]
