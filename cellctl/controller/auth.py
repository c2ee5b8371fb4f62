"""Replay protection for cell_command_t and order_t (issue 7.3).

A message is refused when
- its timestamp is outside a window around the controller's clock (a replayed log is old),
- its seq is not greater than the last one accepted from the same sender (a replay within
  the window), or
- a shared key is configured (CELLCTL_COMMAND_KEY) and its HMAC-SHA256 signature over the
  canonical fields is missing or wrong (a forged message).

The last accepted seq per sender is kept in a small JSON state file, written atomically
before the message is acted on, so a restarted controller does not accept a replay of
what it accepted before the restart. Senders use the wall clock in microseconds as seq
(`cellctl order` does), so their numbers keep growing across their own restarts.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import math
import os
import tempfile
from pathlib import Path

from cellctl.msgs import cell_command_t, order_t

log = logging.getLogger("controller.auth")


def canonical(msg: cell_command_t | order_t) -> bytes:
    """The signed bytes: every field but the signature, in a fixed order and format."""
    if isinstance(msg, cell_command_t):
        fields = ["cell_command_t", msg.utime, msg.sender_id, msg.seq, msg.command, msg.mode,
                  msg.cycles]
    else:
        fields = ["order_t", msg.utime, msg.sender_id, msg.seq, msg.order_id, msg.food,
                  repr(float(msg.target_g)), msg.count, repr(float(msg.tolerance_pct)), msg.rule]
    return "|".join(str(f) for f in fields).encode()


def sign(msg: cell_command_t | order_t, key: str) -> str:
    return hmac.new(key.encode(), canonical(msg), hashlib.sha256).hexdigest()


def key_from_env(env_name: str = "CELLCTL_COMMAND_KEY") -> str:
    return os.environ.get(env_name, "")


class ReplayGuard:
    def __init__(self, state_file: str | Path | None, window_s: float, key: str = "") -> None:
        self.state_file = Path(state_file) if state_file else None
        self.window_s = window_s
        self.key = key
        self.last_seq: dict[str, int] = self._load()

    def _load(self) -> dict[str, int]:
        if self.state_file is None or not self.state_file.exists():
            return {}
        try:
            data = json.loads(self.state_file.read_text())
            return {str(k): int(v) for k, v in data.get("last_seq", {}).items()}
        except (OSError, ValueError, AttributeError, TypeError) as exc:
            # A damaged file is reported loudly; the timestamp window still refuses a
            # replayed log, only replays within the window would pass until the next save.
            log.error("replay state file %s is unreadable (%s): starting without it; "
                      "the timestamp window still refuses old messages", self.state_file, exc)
            return {}

    def _save(self) -> None:
        if self.state_file is None:
            return
        self.state_file.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.state_file.parent, prefix=".replay-")
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump({"last_seq": self.last_seq}, fh)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.state_file)
        except OSError:
            Path(tmp).unlink(missing_ok=True)
            raise

    def check(self, msg: cell_command_t | order_t, now_wall_s: float) -> str:
        """'' when the message may be acted on (and its seq is recorded), else the reason."""
        sender = msg.sender_id
        if not sender:
            return "no sender_id"
        age = now_wall_s - msg.utime / 1e6
        if not math.isfinite(age) or abs(age) > self.window_s:
            return (f"timestamp {age:+.1f} s from now is outside the {self.window_s:g} s window "
                    "(stale or replayed)")
        if self.key:
            if not msg.signature:
                return "unsigned, but this site requires a signature"
            if not hmac.compare_digest(msg.signature, sign(msg, self.key)):
                return "bad signature"
        last = self.last_seq.get(sender)
        if last is not None and msg.seq <= last:
            return f"seq {msg.seq} from {sender!r} is not above the last accepted {last} " \
                   "(replayed)"
        self.last_seq[sender] = int(msg.seq)
        try:
            self._save()
        except OSError as exc:
            log.error("could not persist the replay state to %s: %s", self.state_file, exc)
        return ""
