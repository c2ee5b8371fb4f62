"""`cellctl report LOG`: a run's summary rebuilt from its LCM log alone.

Cycles, the state sequence, faults with their reasons, grasp masses, success per
target (as the scales judged it: grasp_result_t.success_5 / success_10), which
processes heartbeated and how they fared, and what did not decode.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from cellctl.bus import channels
from cellctl.msgs import cell_state_t, device_health_t, grasp_result_t, order_t
from cellctl.ops.logfile import LogError, events

STATUS_NAMES = {0: "OK", 1: "DEGRADED", 2: "FAULT", 3: "NO_LINK", 4: "STARTING"}


@dataclass
class ProcessSummary:
    heartbeats: int = 0
    pids: set[int] = field(default_factory=set)
    statuses: Counter = field(default_factory=Counter)
    last_message: str = ""


@dataclass
class RunReport:
    events: int = 0
    first_utime: int = 0
    last_utime: int = 0
    channels: Counter = field(default_factory=Counter)
    undecodable: Counter = field(default_factory=Counter)
    transitions: list[tuple[int, str, str, int]] = field(default_factory=list)
    faults: list[tuple[int, int, str]] = field(default_factory=list)
    estops: int = 0
    max_cycle: int = 0
    grasps: list[dict] = field(default_factory=list)
    orders: list[dict] = field(default_factory=list)
    processes: dict[str, ProcessSummary] = field(default_factory=dict)
    rejected_messages: int = 0
    samples_stored: int = 0

    @property
    def duration_s(self) -> float:
        return (self.last_utime - self.first_utime) / 1e6 if self.events else 0.0

    def state_sequence(self) -> list[str]:
        return [state for _, state, _, _ in self.transitions]

    def per_target(self) -> dict[str, dict]:
        groups: dict[str, list[dict]] = {}
        for g in self.grasps:
            if g["mode"] == "serve" and not math.isnan(g["target_g"]):
                groups.setdefault(f"{g['target_g']:g}", []).append(g)
        out = {}
        for target, items in sorted(groups.items(), key=lambda kv: float(kv[0])):
            n = len(items)
            masses = [g["measured_g"] for g in items]
            out[target] = {
                "grasps": n,
                "success_5": sum(g["success_5"] for g in items) / n,
                "success_10": sum(g["success_10"] for g in items) / n,
                "mean_g": statistics.fmean(masses),
                "rules": sorted({g["rule"] for g in items}),
            }
        return out

    def as_dict(self) -> dict:
        masses = [g["measured_g"] for g in self.grasps]
        return {
            "events": self.events,
            "duration_s": round(self.duration_s, 3),
            "cycles": self.max_cycle,
            "grasps": len(self.grasps),
            "samples_stored": self.samples_stored,
            "mass_mean_g": statistics.fmean(masses) if masses else None,
            "mass_std_g": statistics.pstdev(masses) if len(masses) > 1 else None,
            "spills": sum(g["spill"] for g in self.grasps),
            "faults": [{"cycle": c, "reason": r} for _, c, r in self.faults],
            "estops": self.estops,
            "states": self.state_sequence(),
            "success_per_target": self.per_target(),
            "orders": self.orders,
            "rejected_messages": self.rejected_messages,
            "processes": {
                name: {"heartbeats": p.heartbeats, "starts": len(p.pids),
                       "statuses": {STATUS_NAMES.get(s, str(s)): n
                                    for s, n in sorted(p.statuses.items())},
                       "last_message": p.last_message}
                for name, p in sorted(self.processes.items())},
            "undecodable": dict(self.undecodable),
            "channels": dict(self.channels),
        }


def _grasp(msg: grasp_result_t) -> dict:
    return {"cycle": msg.cycle, "sample_id": msg.sample_id, "mode": msg.mode, "food": msg.food,
            "order_id": msg.order_id, "rule": msg.rule, "pick_tray": msg.pick_tray,
            "x_mm": msg.x_mm, "y_mm": msg.y_mm, "target_g": msg.target_g,
            "predicted_g": msg.predicted_g, "measured_g": msg.measured_g,
            "pick_delta_g": msg.pick_delta_g, "place_delta_g": msg.place_delta_g,
            "spill": bool(msg.spill), "success_5": bool(msg.success_5),
            "success_10": bool(msg.success_10)}


def build_report(paths: list[Path]) -> RunReport:
    report = RunReport()
    last_state = ""
    for utime, channel, data in events(paths):
        report.events += 1
        report.first_utime = report.first_utime or utime
        report.last_utime = utime
        report.channels[channel] += 1
        try:
            if channel == channels.CELL_STATE:
                msg = cell_state_t.decode(data)
                report.max_cycle = max(report.max_cycle, msg.cycle)
                report.rejected_messages = max(report.rejected_messages, msg.rejected_messages)
                report.samples_stored = max(report.samples_stored, msg.samples_stored)
                if msg.state != last_state:
                    report.transitions.append((utime, msg.state, msg.reason, msg.cycle))
                    if msg.state == "FAULT":
                        report.faults.append((utime, msg.cycle, msg.reason))
                    if msg.state == "ESTOP":
                        report.estops += 1
                    last_state = msg.state
            elif channel == channels.GRASP_RESULT:
                report.grasps.append(_grasp(grasp_result_t.decode(data)))
            elif channel == channels.ORDER:
                o = order_t.decode(data)
                report.orders.append({"order_id": o.order_id, "target_g": o.target_g,
                                      "count": o.count, "rule": o.rule, "food": o.food})
            elif channel.startswith(channels.HEALTH_PREFIX):
                h = device_health_t.decode(data)
                name = channel.removeprefix(channels.HEALTH_PREFIX).lower()
                proc = report.processes.setdefault(name, ProcessSummary())
                proc.heartbeats += 1
                proc.pids.add(h.pid)
                proc.statuses[h.status] += 1
                proc.last_message = h.message
        except Exception:  # a message that does not decode is counted, never fatal
            report.undecodable[channel] += 1
    return report


def format_report(report: RunReport) -> str:
    d = report.as_dict()
    lines = [f"{d['events']} messages over {d['duration_s']:.1f} s; "
             f"{d['cycles']} cycles, {d['grasps']} grasps weighed, "
             f"{d['samples_stored']} samples stored, {d['spills']} spills"]
    if d["mass_mean_g"] is not None:
        std = d["mass_std_g"] or 0.0
        lines.append(f"grasped mass {d['mass_mean_g']:.1f} ± {std:.1f} g")
    seq = d["states"]
    shown = " > ".join(seq[:40]) + (f" ... ({len(seq)} transitions)" if len(seq) > 40 else "")
    lines.append(f"states: {shown or '(no CELL_STATE)'}")
    lines.append(f"faults: {len(d['faults'])}, estops: {d['estops']}, "
                 f"rejected messages: {d['rejected_messages']}")
    for f in d["faults"][:20]:
        lines.append(f"  cycle {f['cycle']}: {f['reason']}")
    for target, s in d["success_per_target"].items():
        lines.append(f"target {target} g: {s['grasps']} grasps, success "
                     f"{100 * s['success_5']:.0f} % at 5 %, {100 * s['success_10']:.0f} % at "
                     f"10 %, mean {s['mean_g']:.1f} g ({', '.join(s['rules'])})")
    for name, p in d["processes"].items():
        statuses = ", ".join(f"{k} {v}" for k, v in p["statuses"].items())
        lines.append(f"process {name}: {p['heartbeats']} heartbeats, started "
                     f"{p['starts']}x, {statuses}; last: {p['last_message']}")
    if d["undecodable"]:
        lines.append("undecodable: " + ", ".join(f"{c} {n}" for c, n in d["undecodable"].items()))
    return "\n".join(lines)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", nargs="+", type=Path, help="log file(s) or a log directory")
    parser.add_argument("--json", type=Path, help="also write the summary as JSON")


def run(args: argparse.Namespace) -> int:
    try:
        report = build_report(args.log)
    except LogError as exc:
        print(f"report: {exc}", file=sys.stderr)
        return 1
    print(format_report(report))
    if args.json:
        args.json.write_text(json.dumps(report.as_dict(), indent=2, default=str))
    return 0
