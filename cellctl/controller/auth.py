"""Replay protection for cell_command_t and order_t (issue 7.3), with bounded state.

A message is refused when
- its sender_id is empty, longer than MAX_SENDER_CHARS or holds control characters,
- its timestamp is outside a window around the controller's clock (a replayed log is old),
- a shared key is configured (the variable named by `security.key_env`) and its
  HMAC-SHA256 signature (cellctl/bus/signing.py's digest) over the canonical fields is
  missing or wrong (a forged message),
- its timestamp is before the controller's start (`started_wall_s`: a message recorded
  before a restart and replayed after it, whatever the state file says),
- its seq is not greater than the last one accepted from the same sender (a replay within
  the window), or, for a sender the guard does not remember, its timestamp is not after
  the newest entry it had to forget (see below).

The state is bounded: one entry per sender (its last seq and that message's timestamp);
an entry whose message is older than the window is dropped (any replay of it is refused by
the window already); at most MAX_SENDERS entries, and when a flood of senders fills the
table the least recently used entry is forgotten and its timestamp becomes a floor for
unknown senders, so a forgotten sender's old messages still cannot be replayed.

The state is written to a small JSON file by a background thread (atomic replace, at most
every SAVE_PERIOD_S), never inside the control tick. A message accepted less than that
before a crash may be missing from the file; the start floor refuses its replay after the
restart. Senders use the wall clock in microseconds as seq (`cellctl order` does), so
their numbers keep growing across their own restarts.
"""

from __future__ import annotations

import hmac
import json
import logging
import math
import os
import tempfile
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

from cellctl.bus.refusals import clip
from cellctl.bus.signing import digest
from cellctl.msgs import cell_command_t, order_t

log = logging.getLogger("controller.auth")

MAX_SENDER_CHARS = 64
MAX_SENDERS = 256
SAVE_PERIOD_S = 0.5
MAX_STATE_FILE_BYTES = 1024 * 1024
IDLE_EXIT_S = 5.0


def canonical(msg: cell_command_t | order_t) -> bytes:
    """The signed bytes: every field but the signature, in a fixed order and format."""
    if isinstance(msg, cell_command_t):
        fields = ["cell_command_t", msg.utime, msg.sender_id, msg.seq, msg.command, msg.mode,
                  msg.cycles]
        if msg.order_id:                      # CANCEL names an order
            fields.append(msg.order_id)
    else:
        fields = ["order_t", msg.utime, msg.sender_id, msg.seq, msg.order_id, msg.food,
                  repr(float(msg.target_g)), msg.count, repr(float(msg.tolerance_pct)), msg.rule]
    return "|".join(str(f) for f in fields).encode()


def sign(msg: cell_command_t | order_t, key: str) -> str:
    """The signature of a command or order: the site HMAC (cellctl/bus/signing.py) of its
    canonical bytes. Device commands sign their LCM encoding with the same digest."""
    return digest(key, canonical(msg))


def sender_problem(sender: str) -> str:
    """Why a sender id is refused ('' when it is fine)."""
    if not sender:
        return "no sender_id"
    if len(sender) > MAX_SENDER_CHARS:
        return f"sender_id of {len(sender)} characters (at most {MAX_SENDER_CHARS})"
    if not sender.isprintable():
        return "sender_id holds control characters"
    return ""


class StateWriter:
    """Writes a JSON document atomically from a background thread, coalescing requests:
    the first write after a quiet period goes at once, later ones at most every period_s."""

    def __init__(self, path: Path, period_s: float = SAVE_PERIOD_S) -> None:
        self.path = path
        self.period_s = period_s
        self._cond = threading.Condition()
        self._pending: dict | None = None
        self._busy = False
        self._urgent = False
        self._closed = False
        self.writes = 0
        self.errors = 0
        self._thread: threading.Thread | None = None

    def submit(self, document: dict | Callable[[], dict], urgent: bool = False) -> None:
        """Queue the newest state (or a function the writer thread calls to take it);
        returns at once. `urgent`: write it without waiting out the period (something the
        caller must not lose, e.g. a new order). The thread starts on demand and ends after
        IDLE_EXIT_S without work."""
        with self._cond:
            self._pending = document
            self._urgent = self._urgent or urgent
            if self._thread is None and not self._closed:
                self._thread = threading.Thread(target=self._run, daemon=True,
                                                name=f"state-writer {self.path.name}")
                self._thread.start()
            self._cond.notify_all()

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until everything submitted is on disk (for tests and shutdown)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._pending is not None or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def close(self) -> None:
        self.flush()
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def _run(self) -> None:
        last = -math.inf
        while True:
            with self._cond:
                if self._pending is None and not self._closed:
                    self._cond.wait(IDLE_EXIT_S)
                if self._pending is None:
                    self._thread = None
                    self._cond.notify_all()
                    return
                # coalesce: later submits replace the document; an urgent one ends the wait
                wait = last + self.period_s - time.monotonic()
                while wait > 0 and not self._urgent and not self._closed:
                    self._cond.wait(wait)
                    wait = last + self.period_s - time.monotonic()
                document, self._pending = self._pending, None
                self._urgent = False
                self._busy = document is not None
            if document is not None:
                try:
                    self._write(document() if callable(document) else document)
                    self.writes += 1
                except OSError as exc:
                    self.errors += 1
                    log.error("could not persist %s: %s", self.path, exc)
                last = time.monotonic()
            with self._cond:
                self._busy = False
                self._cond.notify_all()

    def _write(self, document: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=".replay-")
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(json.dumps(document))    # one C call: the tick's GIL waits less
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except OSError:
            Path(tmp).unlink(missing_ok=True)
            raise


class ReplayGuard:
    def __init__(self, state_file: str | Path | None, window_s: float, key: str = "",
                 started_wall_s: float | None = None, max_senders: int = MAX_SENDERS) -> None:
        self.state_file = Path(state_file) if state_file else None
        self.window_s = window_s
        self.key = key
        self.max_senders = max_senders
        self.started_wall_s = started_wall_s
        # sender -> (last accepted seq, that message's timestamp in wall seconds), LRU order
        self.entries: OrderedDict[str, tuple[int, float]] = OrderedDict()
        self.forgotten_until_s = -math.inf    # newest timestamp of an entry forgotten when full
        self.forgotten = 0
        self._lock = threading.Lock()            # the tick changes entries, the writer reads
        self._load()
        self.writer = StateWriter(self.state_file) if self.state_file else None

    @property
    def last_seq(self) -> dict[str, int]:
        return {sender: seq for sender, (seq, _) in self.entries.items()}

    # ------------------------------------------------------------ persistence

    def _load(self) -> None:
        if self.state_file is None or not self.state_file.exists():
            return
        try:
            size = self.state_file.stat().st_size
            if size > MAX_STATE_FILE_BYTES:
                raise ValueError(f"{size} bytes, more than the {MAX_STATE_FILE_BYTES} a "
                                 "bounded state can take")
            data = json.loads(self.state_file.read_text())
            if "senders" in data:
                raw = {str(k): (int(v[0]), float(v[1])) for k, v in data["senders"].items()}
            else:                            # the first format: last seq only
                mtime = self.state_file.stat().st_mtime
                raw = {str(k): (int(v), mtime) for k, v in data.get("last_seq", {}).items()}
            until = data.get("forgotten_until_s")
            self.forgotten_until_s = -math.inf if until is None else float(until)
        except (OSError, ValueError, AttributeError, TypeError, IndexError, KeyError) as exc:
            # A damaged file is reported loudly; the timestamp window and the start floor
            # still refuse replays of what was accepted before the restart.
            log.error("replay state file %s is unreadable (%s): starting without it; "
                      "the timestamp window still refuses old messages", self.state_file, exc)
            return
        kept = sorted(((ts, s, seq) for s, (seq, ts) in raw.items() if not sender_problem(s)),
                      reverse=True)[: self.max_senders]
        for ts, sender, seq in reversed(kept):
            self.entries[sender] = (seq, ts)

    def document(self) -> dict:
        """The state as written to the file (called by the writer thread: under the lock)."""
        with self._lock:
            entries = list(self.entries.items())
            until = self.forgotten_until_s
        return {"version": 2, "senders": {s: [seq, ts] for s, (seq, ts) in entries},
                "forgotten_until_s": until if math.isfinite(until) else None}

    def flush(self, timeout_s: float = 5.0) -> bool:
        return self.writer.flush(timeout_s) if self.writer is not None else True

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()

    # ------------------------------------------------------------ the check

    def _expire(self, now_wall_s: float) -> None:
        horizon = now_wall_s - self.window_s
        with self._lock:
            while self.entries:
                sender, (_, ts) = next(iter(self.entries.items()))
                # LRU order is not time order in general; stop at the first live entry: the
                # rest are dropped when they come to the front (the table stays bounded)
                if ts >= horizon:
                    break
                del self.entries[sender]

    def check(self, msg: cell_command_t | order_t, now_wall_s: float) -> str:
        """'' when the message may be acted on (and its seq is recorded), else the reason."""
        sender = msg.sender_id
        problem = sender_problem(sender)
        if problem:
            return problem
        stamp = msg.utime / 1e6
        age = now_wall_s - stamp
        if not math.isfinite(age) or abs(age) > self.window_s:
            return (f"timestamp {age:+.1f} s from now is outside the {self.window_s:g} s window "
                    "(stale or replayed)")
        if self.key:
            if not msg.signature:
                return "unsigned, but this site requires a signature"
            if not hmac.compare_digest(msg.signature, sign(msg, self.key)):
                return "bad signature"
        if self.started_wall_s is not None and stamp < self.started_wall_s:
            return ("sent before this controller started (replayed, or in flight during the "
                    "restart): send it again")
        self._expire(now_wall_s)
        entry = self.entries.get(sender)
        if entry is not None and msg.seq <= entry[0]:
            return f"seq {msg.seq} from {clip(sender)!r} is not above the last accepted " \
                   f"{entry[0]} (replayed)"
        if entry is None and stamp <= self.forgotten_until_s:
            return ("from a sender not remembered, and not newer than the senders forgotten "
                    "in a flood (possibly replayed): send it again")
        with self._lock:
            self.entries[sender] = (int(msg.seq), stamp)
            self.entries.move_to_end(sender)
            forgot = []
            while len(self.entries) > self.max_senders:
                old, (_, ts) = self.entries.popitem(last=False)
                self.forgotten_until_s = max(self.forgotten_until_s, ts)
                forgot.append((old, ts))
        for old, ts in forgot:
            self.forgotten += 1
            if self.forgotten == 1 or self.forgotten % 100 == 0:
                log.warning("replay state holds %d senders: forgot %r (%d forgotten so far); "
                            "unknown senders' messages older than %.1f s ago are refused",
                            self.max_senders, clip(old), self.forgotten, now_wall_s - ts)
        if self.writer is not None:
            self.writer.submit(self.document)     # taken by the writer thread, not here
        return ""
