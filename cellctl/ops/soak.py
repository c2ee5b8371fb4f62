"""`cellctl soak --cycles N --faults RATE`: the simulated cell for many cycles under faults.

The whole cell runs under the launcher (`cellctl.launcher.Cell`: hub, simulator, every
bridge, controller, with the systemd units' command lines). The soak starts a collect
run and, after each weighed cycle, with probability RATE schedules one fault at a
random moment of the next cycle, so faults land in every state:

- through the simulator (SIM_FAULT): scale a/b unplugged, garbage on a scale line,
  gripper overload, gantry drive fault, camera NaN storm;
- a process killed with SIGKILL (a bridge or the controller); the launcher restarts it.

After a fault it does what the line engineer does: waits for the processes to be back,
RESETs the controller if it is in FAULT (a restarted controller comes back in IDLE by
itself and must never move on its own), and STARTs again. A fault counts as recovered
when the cell weighs another grasp after it.

At the end it checks the sample store against the grasps the controller announced
(GRASP_RESULT with a sample id): every announced grasp must be stored exactly once,
the store must pass SQLite's integrity check; `lost` counts what is not.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import random
import signal
import sqlite3
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from cellctl.bus import Bus, channels
from cellctl.launcher import Cell, LaunchError
from cellctl.msgs import cell_command_t, cell_state_t, grasp_result_t, sim_fault_t
from cellctl.ops.send import make_command, operator_key

log = logging.getLogger("soak")

SENDER = "soak"
RUNNING_STATES = ("HOME", "SELECT_TRAY", "CAPTURE", "FILL", "PLAN", "PICK", "PLACE", "WEIGH")
SOAK_PROCESSES = ["sim", "scale", "gripper", "gantry", "camera", "controller"]
KILLABLE = ["controller", "scale_a", "scale_b", "gripper", "gantry", "camera"]


@dataclass(frozen=True)
class Fault:
    name: str
    device: str = ""        # SIM_FAULT device, or "" for a kill
    fault: str = ""         # SIM_FAULT fault word
    duration_s: float = 0.0
    kill: str = ""          # process to SIGKILL

    def describe(self) -> str:
        return self.name


SIM_FAULTS = [
    Fault("scale a unplugged", "scale_a", "unplug", 2.0),
    Fault("scale b unplugged", "scale_b", "unplug", 2.0),
    Fault("garbage on scale a's line", "scale_a", "garbage", 1.0),
    Fault("garbage on scale b's line", "scale_b", "garbage", 1.0),
    Fault("gripper overload", "gripper", "overload", 0.0),
    Fault("gantry drive fault", "gantry", "drive_fault", 0.0),
    Fault("camera NaN storm", "camera", "nan_storm", 2.0),
]
KILL_FAULTS = [Fault(f"{name} killed (SIGKILL)", kill=name) for name in KILLABLE]
ALL_FAULTS = SIM_FAULTS + KILL_FAULTS


def choose_fault(rng: random.Random, kinds: list[Fault] = ALL_FAULTS) -> Fault:
    return rng.choice(kinds)


@dataclass
class SoakResult:
    cycles: int = 0
    faults_injected: int = 0
    faults_recovered: int = 0
    grasps: int = 0
    samples_stored: int = 0
    lost: int = 0
    duplicates: int = 0
    integrity: str = ""
    wall_s: float = 0.0
    by_fault: Counter = field(default_factory=Counter)
    unrecovered: list[str] = field(default_factory=list)
    restarts: dict[str, int] = field(default_factory=dict)

    def as_json(self) -> dict:
        """The keys the issue asks for, then the detail."""
        return {"cycles": self.cycles, "faults_injected": self.faults_injected,
                "faults_recovered": self.faults_recovered, "grasps": self.grasps,
                "samples_stored": self.samples_stored, "lost": self.lost,
                "duplicates": self.duplicates, "integrity": self.integrity,
                "wall_s": round(self.wall_s, 1), "by_fault": dict(self.by_fault),
                "unrecovered": self.unrecovered, "restarts": self.restarts}

    def lines(self) -> list[str]:
        return [
            f"cycles done:      {self.cycles}",
            f"faults injected:  {self.faults_injected}",
            f"faults recovered: {self.faults_recovered}",
            f"grasps made:      {self.grasps}",
            f"samples stored:   {self.samples_stored}",
            f"lost:             {self.lost}",
            f"stored twice:     {self.duplicates}",
            f"store integrity:  {self.integrity}",
            f"wall time:        {self.wall_s:.0f} s",
        ]


def check_store(db: Path, announced: set[int]) -> tuple[int, int, int, str]:
    """(rows, lost, duplicates, integrity) of the sample store against announced sample ids.

    Read with sqlite3 directly (read-only) so the check does not depend on the writer's
    classes; the schema has one row per grasp, unique on (run_id, cycle).
    """
    if not db.exists():
        return 0, len(announced), 0, "no database"
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30)
    try:
        integrity = con.execute("PRAGMA integrity_check").fetchone()[0]
        ids = {row[0] for row in con.execute("SELECT id FROM samples")}
        dup = con.execute("SELECT COUNT(*) - COUNT(DISTINCT run_id || ':' || cycle) "
                          "FROM samples").fetchone()[0]
    finally:
        con.close()
    return len(ids), len(announced - ids), int(dup), integrity


class SoakAborted(RuntimeError):
    """The cell stopped making progress and resets did not bring it back."""


class Soak:
    """Drives a running simulated cell through cycles and faults over its bus."""

    def __init__(self, cell: Cell, cycles: int, rate: float, seed: int = 0,
                 faults: list[Fault] | None = None, stall_s: float = 90.0,
                 progress: bool = True, checkpoint: Path | None = None,
                 db: Path | None = None, checkpoint_every: int = 25) -> None:
        assert cell.url is not None
        self.cell, self.target, self.rate = cell, cycles, rate
        self.rng = random.Random(seed)
        self.kinds = faults or ALL_FAULTS
        self.stall_s = stall_s
        self.progress = progress
        self.bus = Bus(cell.url)
        self.checkpoint_path, self.db, self.checkpoint_every = checkpoint, db, checkpoint_every
        self.state: cell_state_t | None = None
        self.announced: set[int] = set()
        self.result = SoakResult()
        self._seq = time.time_ns() // 1000
        self._key = operator_key()   # the variable controller.toml's security.key_env names
        self._pending: tuple[float, Fault] | None = None
        self._open_faults: list[Fault] = []
        self.bus.subscribe(channels.CELL_STATE, cell_state_t, self._on_state)
        self.bus.subscribe(channels.GRASP_RESULT, grasp_result_t, self._on_grasp)
        self._new_grasp = False
        self.failed_recoveries = 0
        self.max_failed_recoveries = 10
        self._fault_until = 0.0
        self.aborted = ""

    # -- bus -------------------------------------------------------------------------

    def _on_state(self, _ch: str, msg: cell_state_t) -> None:
        self.state = msg

    def _on_grasp(self, _ch: str, msg: grasp_result_t) -> None:
        if msg.sample_id >= 0:
            if msg.sample_id in self.announced:
                return  # the same grasp announced twice is one grasp
            self.announced.add(msg.sample_id)
        self.result.grasps = len(self.announced)
        self.result.cycles += 1
        self._new_grasp = True
        self.failed_recoveries = 0

    def command(self, command: int, mode: str = "", cycles: int = 0) -> None:
        self._seq += 1
        self.bus.publish(channels.CELL_COMMAND,
                         make_command(command, mode, cycles, SENDER, self._key, seq=self._seq))

    def sim_fault(self, device: str, fault: str, duration_s: float) -> None:
        msg = sim_fault_t()
        msg.utime, msg.device, msg.fault, msg.duration_s = (time.time_ns() // 1000, device,
                                                            fault, duration_s)
        self.bus.publish(channels.SIM_FAULT, msg)

    def wait_state(self, states: tuple[str, ...], timeout_s: float) -> bool:
        return self.bus.spin_until(lambda: self.state is not None and
                                   self.state.state in states, timeout_s)

    # -- faults ----------------------------------------------------------------------

    def inject(self, fault: Fault) -> None:
        where = self.state.state if self.state else "?"
        log.warning("injecting: %s (controller in %s, cycle %d)", fault.name, where,
                    self.result.cycles)
        if fault.kill:
            try:
                old = self.cell.kill(fault.kill)
            except LaunchError as exc:
                log.warning("could not kill %s: %s", fault.kill, exc)
                return
            self.result.faults_injected += 1
            self.result.by_fault[fault.name] += 1
            self._open_faults.append(fault)
            try:
                self.cell.wait_restarted(fault.kill, old, timeout_s=60)
            except LaunchError as exc:
                raise SoakAborted(f"{exc}; see {self.cell.children[fault.kill].log_path}:\n"
                                  f"{self.cell.log_tail(fault.kill, 4)}") from exc
            return
        self.sim_fault(fault.device, fault.fault, fault.duration_s)
        self._fault_until = time.monotonic() + fault.duration_s
        self.result.faults_injected += 1
        self.result.by_fault[fault.name] += 1
        self._open_faults.append(fault)

    def wait_processes(self, timeout_s: float = 60.0) -> None:
        """Every process running and heartbeating again, then a few seconds for the
        devices to report healthy. A device may well stay in FAULT (a latched overload)
        until the controller's RESET clears it: that is what the RESET is for."""
        names = list(self.cell.children)
        if not self.bus.spin_until(lambda: all(self.cell.is_alive(n) for n in names),
                                   timeout_s):
            dead = [n for n in names if not self.cell.is_alive(n)]
            log.warning("still not heard from %s after %.0f s", ", ".join(dead), timeout_s)
        devices = [n for n in names if n != "controller"]
        self.bus.spin_until(lambda: all(self.cell.is_healthy(n) for n in devices), 5.0)

    def recover(self) -> None:
        """One attempt to bring the cell from FAULT (or an unexpected IDLE) back to a
        running collect; the main loop calls it again while the cell is not running."""
        self.failed_recoveries += 1
        if self.failed_recoveries > self.max_failed_recoveries:
            raise SoakAborted(f"no grasp after {self.max_failed_recoveries} recoveries in a "
                              f"row; last state {self.state.state if self.state else '?'}: "
                              f"{self.state.reason if self.state else ''}")
        # let a timed fault run out, and back off a little more on each failed attempt
        wait = max(0.0, self._fault_until - time.monotonic()) + \
            min(self.failed_recoveries - 1, 5) * 1.0
        if wait:
            self.bus.spin_until(lambda: False, wait)  # keep handling messages meanwhile
        self.wait_processes()
        if self.failed_recoveries >= 4 and self._open_faults:
            for fault in self._open_faults:
                if fault.device:
                    log.warning("the cell did not recover from %s after %d resets: clearing "
                                "the fault at the device (the operator removes the cause)",
                                fault.name, self.failed_recoveries - 1)
                    self.sim_fault(fault.device, "clear", 0.0)
            self.bus.spin_until(lambda: False, 1.0)
        if self.state is not None and self.state.state in ("FAULT", "ESTOP"):
            log.info("controller in %s (%s): RESET", self.state.state, self.state.reason)
            self.command(cell_command_t.RESET)
            self.wait_state(("IDLE",), 10)
        if self.state is not None and self.state.state == "IDLE":
            self.command(cell_command_t.START, "collect", 0)
            self.wait_state(RUNNING_STATES, 10)

    # -- main loop -------------------------------------------------------------------

    def run(self) -> SoakResult:
        started = time.monotonic()
        self.bus.drain(0.5)
        self.recover()
        bar = tqdm(total=self.target, unit="cycle", desc="soak", disable=not self.progress)
        last_progress = time.monotonic()
        cycle_s = 1.0
        last_cycle_at = time.monotonic()
        try:
            while self.result.cycles < self.target:
                self.bus.handle(0.05)
                now = time.monotonic()
                if self._new_grasp:
                    self._new_grasp = False
                    bar.update(self.result.cycles - bar.n)
                    cycle_s = 0.8 * cycle_s + 0.2 * (now - last_cycle_at)
                    last_cycle_at = last_progress = now
                    if self._open_faults:
                        self.result.faults_recovered += len(self._open_faults)
                        self._open_faults.clear()
                    if self.checkpoint_path and self.result.cycles % self.checkpoint_every == 0:
                        self.write_checkpoint(started)
                    if self._pending is None and self.rng.random() < self.rate:
                        self._pending = (now + self.rng.uniform(0, cycle_s),
                                         choose_fault(self.rng, self.kinds))
                if self._pending is not None and now >= self._pending[0]:
                    fault = self._pending[1]
                    self._pending = None
                    self.inject(fault)
                    self.bus.spin_until(lambda: False, 0.5)
                    last_progress = time.monotonic()
                state = self.state.state if self.state else ""
                if state in ("FAULT", "ESTOP", "IDLE"):
                    self.recover()
                    last_progress = time.monotonic()
                elif now - last_progress > self.stall_s:
                    log.error("no grasp for %.0f s (controller in %s: %s); resetting",
                              self.stall_s, state, self.state.reason if self.state else "")
                    self.command(cell_command_t.ESTOP)
                    self.wait_state(("ESTOP",), 10)
                    self.recover()
                    last_progress = time.monotonic()
            self.command(cell_command_t.STOP)
            self.wait_state(("IDLE",), 60)
        finally:
            bar.close()
            self.result.unrecovered = [f.name for f in self._open_faults]
            self.result.wall_s = time.monotonic() - started
        return self.result

    def write_checkpoint(self, started: float) -> None:
        """The result so far (store checked too), so a long soak cut short still reports."""
        assert self.checkpoint_path is not None
        if self.db is not None:
            rows, lost, dup, integrity = check_store(self.db, self.announced)
            self.result.samples_stored, self.result.lost = rows, lost
            self.result.duplicates, self.result.integrity = dup, integrity
        self.result.wall_s = time.monotonic() - started
        data = {**self.result.as_json(), "partial": True, "target_cycles": self.target}
        tmp = self.checkpoint_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=2) + "\n")
        os.replace(tmp, self.checkpoint_path)

    def finish(self, db: Path) -> SoakResult:
        rows, lost, dup, integrity = check_store(db, self.announced)
        self.result.samples_stored, self.result.lost = rows, lost
        self.result.duplicates, self.result.integrity = dup, integrity
        self.result.restarts = {name: self.cell.restarts(name) for name in self.cell.children}
        return self.result


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cycles", type=int, default=100, help="weighed cycles to run")
    parser.add_argument("--faults", type=float, default=0.05,
                        help="chance of a fault after each cycle (0.05: one every ~20 cycles)")
    parser.add_argument("--json", type=Path, help="write the result as JSON")
    parser.add_argument("--food", default="coffee")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--speedup", type=float, default=50.0,
                        help="simulated motion speed-up")
    parser.add_argument("--workdir", type=Path,
                        help="where the run's database and logs go (default: a temp dir)")
    parser.add_argument("--no-kill", action="store_true",
                        help="inject only device faults, never kill a process")
    parser.add_argument("--spare", default="",
                        help="comma-separated processes never to kill (e.g. scale_a,scale_b)")


def run(args: argparse.Namespace) -> int:
    if args.cycles < 1 or not 0 <= args.faults <= 1:
        print("soak: --cycles must be >= 1 and --faults within 0..1", file=sys.stderr)
        return 2
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="cellctl-soak-"))
    workdir.mkdir(parents=True, exist_ok=True)
    db = workdir / "runs" / "soak.db"
    env = {"CELLCTL_DB": str(db), "CELLCTL_SIM_SEED": str(args.seed),
           "CELLCTL_SIM_SPEEDUP": f"{args.speedup:g}"}
    spare = {n for n in args.spare.split(",") if n}
    unknown = spare - set(KILLABLE)
    if unknown:
        print(f"soak: --spare names unknown processes {sorted(unknown)} (known: {KILLABLE})",
              file=sys.stderr)
        return 2
    kinds = SIM_FAULTS if args.no_kill else [f for f in ALL_FAULTS if f.kill not in spare]
    log.info("soak: %d cycles, fault chance %.3f per cycle, in %s", args.cycles, args.faults,
             workdir)
    def on_sigterm(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt  # unwinds through Cell.__exit__, which stops every process

    signal.signal(signal.SIGTERM, on_sigterm)
    with Cell(sim=True, food=args.food, env=env, only=SOAK_PROCESSES, workdir=workdir,
              health_timeout_s=60) as cell:
        soak = Soak(cell, args.cycles, args.faults, seed=args.seed, faults=kinds,
                    checkpoint=args.json, db=db)
        try:
            soak.run()
        except SoakAborted as exc:
            log.error("soak aborted: %s", exc)
            soak.aborted = str(exc)
        finally:
            result = soak.finish(db)
    for line in result.lines():
        print(line)
    if result.by_fault:
        print("faults: " + ", ".join(f"{n} x{k}" for n, k in sorted(result.by_fault.items())))
    if args.json:
        args.json.write_text(json.dumps(result.as_json(), indent=2) + "\n")
    if soak.aborted:
        print(f"ABORTED: {soak.aborted}")
    ok = (not soak.aborted and result.lost == 0 and result.duplicates == 0
          and result.integrity == "ok" and result.samples_stored >= result.grasps)
    return 0 if ok else 1
