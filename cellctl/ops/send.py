"""`cellctl order ...`: send an order or a cell command to a running cell.

    cellctl order start --mode collect --cycles 5
    cellctl order serve --target-g 22 --count 5 --rule ee --food coffee   # order, then START
    cellctl order stop | pause | resume | reset | estop
    cellctl order cancel ID          # drop a queued order (the one being served: after the
                                     # grasp in flight)

Every message carries this sender's id, a sequence number (the wall clock in
microseconds, so it keeps growing across runs of this command) and a timestamp; it is
signed with HMAC-SHA256 when the site sets its key: the variable that controller.toml's
`security.key_env` names (CELLCTL_COMMAND_KEY unless the site renamed it), the same one
the controller reads.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time
import uuid

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.controller.auth import sign
from cellctl.msgs import cell_command_t, cell_state_t, order_t

COMMANDS = {"start": cell_command_t.START, "stop": cell_command_t.STOP,
            "pause": cell_command_t.PAUSE, "resume": cell_command_t.RESUME,
            "reset": cell_command_t.RESET, "estop": cell_command_t.ESTOP,
            "cancel": cell_command_t.CANCEL}

_last_seq = 0


def default_sender() -> str:
    return f"cli@{socket.gethostname()}:{os.getpid()}"


def next_seq() -> int:
    """Microseconds of the wall clock, strictly increasing within this process."""
    global _last_seq
    _last_seq = max(_last_seq + 1, int(time.time() * 1e6))
    return _last_seq


def make_command(command: str | int, mode: str = "", cycles: int = 0, sender: str | None = None,
                 key: str = "", order_id: str = "", utime: int | None = None,
                 seq: int | None = None) -> cell_command_t:
    """A cell command, signed when a key is given; stamped with the wall clock and this
    process's next seq unless a caller on another clock (the in-process cell) gives them.
    command: a name of COMMANDS, or a cell_command_t code."""
    msg = cell_command_t()
    msg.utime = int(time.time() * 1e6) if utime is None else utime
    msg.sender_id = sender or default_sender()
    msg.seq = next_seq() if seq is None else seq
    msg.command = COMMANDS[command] if isinstance(command, str) else int(command)
    msg.mode = mode
    msg.cycles = cycles
    msg.order_id = order_id
    msg.signature = sign(msg, key) if key else ""
    return msg


def make_order(target_g: float, count: int, food: str, rule: str, tolerance_pct: float = 0.0,
               order_id: str | None = None, sender: str | None = None, key: str = "",
               utime: int | None = None, seq: int | None = None) -> order_t:
    """An order, signed when a key is given; utime and seq as for make_command."""
    msg = order_t()
    msg.utime = int(time.time() * 1e6) if utime is None else utime
    msg.sender_id = sender or default_sender()
    msg.seq = next_seq() if seq is None else seq
    msg.order_id = order_id or f"order-{uuid.uuid4().hex[:8]}"
    msg.food = food
    msg.target_g = target_g
    msg.count = count
    msg.tolerance_pct = tolerance_pct
    msg.rule = rule
    msg.signature = sign(msg, key) if key else ""
    return msg


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=[*COMMANDS, "serve"],
                        help="a cell command, `serve`: send an order and START serve, or "
                             "`cancel ID`: drop a queued order")
    parser.add_argument("id", nargs="?", default=None, help="with cancel: the order id")
    parser.add_argument("--url", default=None, help="LCM URL (default: $LCM_DEFAULT_URL)")
    parser.add_argument("--mode", choices=("collect", "serve"), default="collect")
    parser.add_argument("--cycles", type=int, default=0, help="collect cycles (0: until stop)")
    parser.add_argument("--target-g", type=float, default=None)
    parser.add_argument("--count", type=int, default=1)
    parser.add_argument("--food", default="coffee")
    parser.add_argument("--rule", default="baseline")
    parser.add_argument("--tolerance-pct", type=float, default=0.0,
                        help="0: the controller's default")
    parser.add_argument("--order-id", default=None)
    parser.add_argument("--no-start", action="store_true", help="serve: queue the order only")
    parser.add_argument("--sender", default=None, help="sender id (default: cli@host:pid)")
    parser.add_argument("--config", default=None,
                        help="the controller.toml whose security.key_env names the key "
                             "variable (default: packaged)")
    parser.add_argument("--wait-s", type=float, default=2.0,
                        help="wait this long for the cell's state after sending (0: don't)")


def operator_key(config: str | None = None) -> str:
    """The site key as the controller reads it: the variable named by controller.toml's
    security.key_env ('' when unset: an unsigned development cell)."""
    from cellctl.bus.signing import key_from_env
    from cellctl.controller.config import load_controller

    return key_from_env(load_controller(config).key_env)


def run(args: argparse.Namespace) -> int:
    key = operator_key(args.config)
    bus = Bus(args.url)
    messages: list[tuple[str, object]] = []
    if args.action == "serve":
        if args.target_g is None:
            print("cellctl order serve: --target-g is required", file=sys.stderr)
            return 2
        order = make_order(args.target_g, args.count, args.food, args.rule, args.tolerance_pct,
                           args.order_id, args.sender, key)
        messages.append((ch.ORDER, order))
        if not args.no_start:
            messages.append((ch.CELL_COMMAND, make_command("start", "serve", 0, args.sender,
                                                           key)))
    elif args.action == "cancel":
        order_id = args.id or args.order_id
        if not order_id:
            print("cellctl order cancel: which order? (cellctl order cancel ID)",
                  file=sys.stderr)
            return 2
        messages.append((ch.CELL_COMMAND, make_command("cancel", sender=args.sender, key=key,
                                                       order_id=order_id)))
    else:
        messages.append((ch.CELL_COMMAND, make_command(args.action, args.mode, args.cycles,
                                                       args.sender, key)))
    states: list[cell_state_t] = []
    bus.subscribe(ch.CELL_STATE, cell_state_t, lambda _c, m: states.append(m))
    for channel, msg in messages:
        bus.publish(channel, msg)  # type: ignore[arg-type]
        print(f"sent {type(msg).__name__} on {channel}"
              + (" (signed)" if key else ""))
        time.sleep(0.05)
    if args.wait_s > 0:
        bus.spin_until(lambda: len(states) >= 2, args.wait_s)
        if states:
            s = states[-1]
            print(f"cell: {s.state} (cycle {s.cycle}, {s.rejected_messages} rejected): {s.reason}")
        else:
            print("no cell state heard: is the controller running on this LCM URL?")
    return 0
