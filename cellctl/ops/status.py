"""`cellctl status`: the cell at a glance, live in the terminal.

Subscribes to every HEALTH_* heartbeat, CELL_STATE and GRASP_RESULT and shows each
process's health (and how long since it was last heard), the controller's state and
reason, the last grasp, and the served success rate as the scales judged it.
`--once` prints one snapshot after listening for --seconds (for scripts and SSH).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field

from cellctl.bus import Bus, channels
from cellctl.msgs import cell_state_t, device_health_t, grasp_result_t

STATUS_NAMES = {device_health_t.OK: "OK", device_health_t.DEGRADED: "DEGRADED",
                device_health_t.FAULT: "FAULT", device_health_t.NO_LINK: "NO LINK",
                device_health_t.STARTING: "STARTING"}
SILENT_AFTER_S = 3.0


@dataclass
class StatusBoard:
    health: dict[str, tuple[device_health_t, float]] = field(default_factory=dict)
    state: cell_state_t | None = None
    state_at: float = 0.0
    last_grasp: grasp_result_t | None = None
    grasps: int = 0
    served: int = 0
    served_ok_5: int = 0
    served_ok_10: int = 0

    def on_health(self, channel: str, msg: device_health_t) -> None:
        name = channel.removeprefix(channels.HEALTH_PREFIX).lower()
        self.health[name] = (msg, time.monotonic())

    def on_state(self, _channel: str, msg: cell_state_t) -> None:
        self.state, self.state_at = msg, time.monotonic()

    def on_grasp(self, _channel: str, msg: grasp_result_t) -> None:
        self.last_grasp = msg
        self.grasps += 1
        if msg.mode == "serve":
            self.served += 1
            self.served_ok_5 += bool(msg.success_5)
            self.served_ok_10 += bool(msg.success_10)

    def attach(self, bus: Bus) -> None:
        bus.subscribe(channels.HEALTH_PREFIX + ".*", device_health_t, self.on_health)
        bus.subscribe(channels.CELL_STATE, cell_state_t, self.on_state)
        bus.subscribe(channels.GRASP_RESULT, grasp_result_t, self.on_grasp)

    def render(self, now: float | None = None) -> str:
        now = time.monotonic() if now is None else now
        lines = []
        s = self.state
        if s is None:
            lines.append("controller: no CELL_STATE heard")
        else:
            age = now - self.state_at
            stale = f"  (silent {age:.0f} s)" if age > SILENT_AFTER_S else ""
            lines.append(f"controller: {s.state} (mode {s.mode or '-'}, cycle {s.cycle}, "
                         f"pick tray {'ab'[s.pick_tray] if s.pick_tray in (0, 1) else '?'})"
                         f"{stale}")
            if s.reason:
                lines.append(f"  why: {s.reason}")
            order = f", order {s.order_id} ({s.order_remaining} to go)" if s.order_id else ""
            lines.append(f"  faults {s.faults}, rejected messages {s.rejected_messages}, "
                         f"samples stored {s.samples_stored}{order}")
        g = self.last_grasp
        if g is None:
            lines.append("last grasp: none yet")
        else:
            target = "" if g.target_g != g.target_g else f", target {g.target_g:.1f} g"
            flags = " SPILL" if g.spill else ""
            lines.append(f"last grasp: cycle {g.cycle}, {g.measured_g:.1f} g{target} "
                         f"(tray {'ab'[g.pick_tray] if g.pick_tray in (0, 1) else '?'}, "
                         f"rule {g.rule or '-'}){flags}")
        if self.served:
            lines.append(f"served: {self.served} grasps, success "
                         f"{100 * self.served_ok_5 / self.served:.0f} % at 5 %, "
                         f"{100 * self.served_ok_10 / self.served:.0f} % at 10 %")
        else:
            lines.append(f"served: none yet ({self.grasps} grasps in all)")
        lines.append("")
        lines.append(f"{'process':14s} {'health':9s} {'heard':>7s}  {'pid':>7s}  message")
        for name in sorted(self.health):
            msg, at = self.health[name]
            age = now - at
            word = STATUS_NAMES.get(msg.status, str(msg.status))
            if age > SILENT_AFTER_S:
                word = "SILENT"
            lines.append(f"{name:14s} {word:9s} {age:6.1f}s  {msg.pid:7d}  {msg.message}")
        if not self.health:
            lines.append("(no heartbeats heard: is the cell running on this LCM URL?)")
        return "\n".join(lines)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", default=os.environ.get("LCM_DEFAULT_URL", ""),
                        help="LCM URL of the cell (default $LCM_DEFAULT_URL)")
    parser.add_argument("--once", action="store_true", help="print one snapshot and exit")
    parser.add_argument("--seconds", type=float, default=2.0,
                        help="with --once: how long to listen first")
    parser.add_argument("--refresh", type=float, default=0.5, help="seconds between redraws")


def run(args: argparse.Namespace) -> int:
    bus = Bus(args.url or None)
    board = StatusBoard()
    board.attach(bus)
    if args.once:
        deadline = time.monotonic() + args.seconds
        while time.monotonic() < deadline:
            bus.handle(0.05)
        print(board.render())
        return 0
    tty = sys.stdout.isatty()
    next_draw = 0.0
    while True:
        bus.handle(0.05)
        if time.monotonic() >= next_draw:
            next_draw = time.monotonic() + args.refresh
            header = f"cellctl status on {bus.url or 'the default LCM URL'}  " \
                     f"{time.strftime('%H:%M:%S')}"
            if tty:
                sys.stdout.write("\x1b[H\x1b[2J")
            print(header + "\n" + board.render(), flush=True)
