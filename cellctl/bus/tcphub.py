"""An LCM TCP hub in Python: the `tcpq://` protocol of `lcm.lcm.TCPService`, on loopback.

    python -m cellctl.bus.tcphub PORT

Same wire protocol as the Java TCPService in the lcm wheel's lcm.jar (so every LCM client,
lcm-spy and lcm-logger included, talks to it unchanged): the client sends MAGIC_CLIENT and
the version, the hub answers MAGIC_SERVER and the version; then the client sends
PUBLISH (channel, data), SUBSCRIBE (regex) and UNSUBSCRIBE (regex) messages, and the hub
relays each published message to every client with a subscription whose regex matches
the whole channel name (Java's `Pattern.matches`), in the order it received them.

Why not the Java one: TCPService writes each relayed message as five unbuffered writes
on a socket with Nagle's algorithm on, so the pieces after the first wait for the
receiver's (delayed) ACK: up to 40 ms per message, measured on the cell's command and
status round trips. Here every message goes out in one write on a TCP_NODELAY socket
(asyncio sets it), a slow reader gets its own buffer instead of stalling the relay for
everybody, and a camera frame is received straight into its buffer (`BufferedProtocol`).
It listens on 127.0.0.1 only.
"""

from __future__ import annotations

import asyncio
import logging
import re
import signal
import struct
import sys

log = logging.getLogger("hub")

MAGIC_SERVER = 0x287617FA
MAGIC_CLIENT = 0x287617FB
VERSION = 0x0100
PUBLISH, SUBSCRIBE, UNSUBSCRIBE = 1, 2, 3
MAX_FIELD = 512 * 1024 * 1024          # refuse absurd lengths (a garbage client)
MAX_BACKLOG = 256 * 1024 * 1024        # a client this far behind is dropped, not waited for
CHUNK = 256 * 1024                     # free space offered to each read at least
U32 = struct.Struct(">I")
HEADER = struct.Struct(">II")


class ClientConnection(asyncio.BufferedProtocol):
    """One client: parses its messages from a growing buffer, relays through the hub."""

    def __init__(self, hub: TcpHub) -> None:
        self.hub = hub
        self.transport: asyncio.Transport | None = None
        self.patterns: list[tuple[str, re.Pattern[str]]] = []
        self.matches: dict[str, bool] = {}
        self.buf = bytearray(CHUNK)
        self.start = 0        # first unparsed byte
        self.end = 0          # one past the last received byte
        self.greeted = False

    # --- asyncio ------------------------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport

    def connection_lost(self, exc: Exception | None) -> None:
        if self in self.hub.clients:
            self.hub.clients.remove(self)

    def get_buffer(self, sizehint: int) -> memoryview:
        need = max(CHUNK, self._pending_size() - (self.end - self.start))
        if len(self.buf) - self.end < need:
            # move the unparsed rest to the front, and grow to hold a whole big message
            rest = self.buf[self.start:self.end]
            size = max(len(self.buf), len(rest) + need)
            self.buf = bytearray(size)
            self.buf[:len(rest)] = rest
            self.start, self.end = 0, len(rest)
        return memoryview(self.buf)[self.end:]

    def buffer_updated(self, nbytes: int) -> None:
        self.end += nbytes
        try:
            self._parse()
        except ValueError as exc:
            log.warning("closing a client: %s", exc)
            assert self.transport is not None
            self.transport.close()

    # --- protocol -----------------------------------------------------------------------
    def _pending_size(self) -> int:
        """Bytes the message at `start` needs in all, as far as its header tells (0: unknown)."""
        avail = self.end - self.start
        if not self.greeted or avail < 8:
            return 0
        kind, length = HEADER.unpack_from(self.buf, self.start)
        if length > MAX_FIELD:
            return 0
        if kind != PUBLISH:
            return 8 + length
        if avail < 12 + length:
            return 12 + length
        (size,) = U32.unpack_from(self.buf, self.start + 8 + length)
        return 12 + length + min(size, MAX_FIELD)

    def _parse(self) -> None:
        buf = self.buf
        while True:
            avail = self.end - self.start
            if not self.greeted:
                if avail < 8:
                    return
                magic, _version = HEADER.unpack_from(buf, self.start)
                if magic != MAGIC_CLIENT:
                    raise ValueError(f"magic 0x{magic:08X} is not LCM tcpq")
                self.start += 8
                self.greeted = True
                assert self.transport is not None
                self.transport.write(HEADER.pack(MAGIC_SERVER, VERSION))
                self.hub.clients.append(self)
                continue
            if avail < 8:
                return
            kind, length = HEADER.unpack_from(buf, self.start)
            if length > MAX_FIELD:
                raise ValueError(f"a {length}-byte field")
            if kind == PUBLISH:
                if avail < 12 + length:
                    return
                (size,) = U32.unpack_from(buf, self.start + 8 + length)
                if size > MAX_FIELD:
                    raise ValueError(f"a {size}-byte message")
                total = 12 + length + size
                if avail < total:
                    return
                channel = bytes(buf[self.start + 8:self.start + 8 + length])
                # the received bytes are the relayed message already: same layout both ways
                self.hub.relay(channel, memoryview(buf)[self.start:self.start + total])
                self.start += total
            elif kind in (SUBSCRIBE, UNSUBSCRIBE):
                if avail < 8 + length:
                    return
                regex = bytes(buf[self.start + 8:self.start + 8 + length]).decode(
                    "utf-8", "replace")
                self.start += 8 + length
                if kind == SUBSCRIBE:
                    self.subscribe(regex)
                else:
                    self.unsubscribe(regex)
            else:
                raise ValueError(f"message type {kind}")
            if self.start == self.end:
                self.start = self.end = 0

    def wants(self, channel: str) -> bool:
        hit = self.matches.get(channel)
        if hit is None:
            hit = any(p.fullmatch(channel) for _, p in self.patterns)
            self.matches[channel] = hit
        return hit

    def subscribe(self, regex: str) -> None:
        try:
            self.patterns.append((regex, re.compile(regex)))
        except re.error as exc:
            log.warning("ignoring a subscription that is not a regex (%r): %s", regex, exc)
        self.matches.clear()

    def unsubscribe(self, regex: str) -> None:
        for i, (r, _) in enumerate(self.patterns):
            if r == regex:
                del self.patterns[i]
                break
        self.matches.clear()


class TcpHub:
    def __init__(self) -> None:
        self.clients: list[ClientConnection] = []

    def relay(self, channel: bytes, frame: memoryview) -> None:
        name = channel.decode("utf-8", "replace")
        data: bytes | None = None   # one immutable copy, shared by every receiver's buffer
        for client in list(self.clients):
            transport = client.transport
            if transport is None or transport.is_closing() or not client.wants(name):
                continue
            if transport.get_write_buffer_size() > MAX_BACKLOG:
                log.warning("dropping a client %d MB behind", MAX_BACKLOG >> 20)
                transport.abort()
                continue
            if data is None:
                data = bytes(frame)
            transport.write(data)

    async def serve(self, port: int, host: str = "127.0.0.1") -> None:
        loop = asyncio.get_running_loop()
        server = await loop.create_server(lambda: ClientConnection(self), host, port)
        stop = loop.create_future()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, lambda: stop.done() or stop.set_result(None))
        async with server:
            await stop


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    port = int(args[0]) if args else 7700
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s hub %(message)s")
    asyncio.run(TcpHub().serve(port))
    return 0


if __name__ == "__main__":
    sys.exit(main())
