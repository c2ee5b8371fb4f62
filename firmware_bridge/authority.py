"""Who may command a device bridge: the holder of the site key, with a fresh command.

Every bridge passes a device command through `CommandGate.admit` before anything else is
done with it: first the signature (cellctl/bus/signing.py: an HMAC-SHA256 under the site
key, read from the variable named by `--key-env` (default CELLCTL_COMMAND_KEY; only the
controller holds it, naming it in controller.toml's security.key_env), then freshness and replay
(firmware_bridge/freshness.py). The signature comes first so that a forged command cannot
use up the (utime, seq) of the controller's next one. Without a key (development) every
signature check passes and the bridge says so once at start. Stopping needs no key: the
bridges obey STOP and ESTOP from anyone (docs/operations.md, "Who may move the cell").
"""

from __future__ import annotations

import argparse
import logging
import re
from collections.abc import Callable
from typing import Any, TypeVar

from cellctl.bus import signing
from firmware_bridge.freshness import FreshCommands

T = TypeVar("T")

log = logging.getLogger("bridge.authority")

DEVELOPMENT = "no command key set: accepting unsigned device commands (development mode)"
_ENV_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _env_name(text: str) -> str:
    if not _ENV_NAME.fullmatch(text):
        raise argparse.ArgumentTypeError(f"{text!r} is not an environment variable name")
    return text


def add_key_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--key-env", type=_env_name, default=signing.KEY_ENV, metavar="VAR",
                        help="environment variable holding the site key (default "
                             "%(default)s; unset or empty: development mode, unsigned "
                             "commands accepted)")


def key_from_args(args: argparse.Namespace) -> str:
    """The site key from the variable `--key-env` names ('' when unset)."""
    return signing.key_from_env(args.key_env)


class CommandGate:
    """`admit(msg)` gives '' for a command to act on, else why it is refused."""

    def __init__(self, device: str, key: str = "", fresh: FreshCommands | None = None,
                 announce: bool = True) -> None:
        self.device = device
        self.key = key
        self.fresh = fresh or FreshCommands()
        if announce:    # not for the in-process devices: one cell per evaluation attempt
            if key:
                log.info("%s bridge: device commands must be signed with the site key", device)
            else:
                log.warning("%s bridge: %s", device, DEVELOPMENT)

    def admit(self, msg: signing.Signable) -> str:
        unsigned = signing.verify(msg, self.key)
        if unsigned:
            return unsigned
        return self.fresh.check(msg.utime, msg.seq)  # type: ignore[attr-defined]

    def check(self, msg: signing.Signable, validate: Callable[[Any], T | str]) -> T | str:
        """The validated command to act on, or why it is refused: first who sent it
        (signature, freshness), then the device's limits (`validate`, a bridge's
        limits.py check, which returns a reason or the validated command)."""
        return self.admit(msg) or validate(msg)
