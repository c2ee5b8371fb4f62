"""`InProcessCell`: the product's controller, its devices and its planner in one process.

    cell = InProcessCell(seed=1001, food="coffee", store_path="samples.db")
    collected = cell.collect(20)                 # 20 collect cycles (random grasp points)
    cell.load_bundle("bundle_dir")               # a trained bundle for the planner
    served = cell.serve(22.0, 10, "baseline")    # an order of 10 grasps of 22 g

The real `Controller` (states, decisions, device proxies, timeouts, retries, LCM encode
and decode) runs on `memq://` against the in-process devices of `cellctl.sim.devices`
(backed by `SimCell`) and the real planner service (`PlannerService`, answering
PLAN_REQUEST; the oracle rules get their answers from `cellctl.sim.truth` over
SIM_ORACLE_REQUEST, scored by `cellctl.sim.oracle`), on the event-driven fake clock of
`EventLoop`. `collect` and `serve` return one `CycleRecord` per grasp result the
controller published: what it chose (pick tray, grasp point, insertion height, rule,
prediction), what its scales read (both deltas, the mass, the spill flag), and beside it
the plant's truth of that grasp (never used by a decision). With `key=` (a site key) the
controller signs its device commands and the devices refuse any that are not signed, as on
the line; the in-process cell signs the commands and orders it sends the controller.

The planner's networks run in this process on torch's threads: a script that runs cells
beside other busy processes should call `torch.set_num_threads(1)` first, as `cellctl eval`'s
workers do (with torch's default, one thread per core, its convolutions contend with the
other processes and a plan can take ten times as long).

Nothing here chooses a tray, a point or a height or settles a reading: the controller
does. `snapshot()` / `InProcessCell.restore()` save and resume the plant and the
controller's direction (the tray it picks from), so several runs can start from one state.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import pickle
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.controller.clock import FakeClock
from cellctl.controller.config import ControllerConfig, load_cell, load_controller
from cellctl.controller.controller import Controller
from cellctl.controller.devices import PLANNER_REFUSED
from cellctl.mocks.script import FaultScript, Rule
from cellctl.msgs import grasp_result_t, plan_response_t
from cellctl.ops.send import make_command, make_order
from cellctl.sim.cell import SimCell
from cellctl.sim.devices.cell import DeviceCell
from cellctl.sim.devices.loop import EventLoop
from cellctl.sim.devices.plant import Plant
from cellctl.sim.food import Food, load_food

log = logging.getLogger("sim.inprocess")

CYCLE_LIMIT_S = 300.0      # simulated seconds one cycle may take before the run is given up
MAX_FAULTS_IN_A_ROW = 5


class CellError(RuntimeError):
    """The in-process cell could not carry on (the controller faulted again and again)."""


@dataclass
class CycleRecord:
    """One cycle as the controller published it (grasp_result_t), plus the plant's truth."""

    cycle: int
    mode: str
    rule: str
    pick_tray: int
    x_mm: float
    y_mm: float
    z_mm: float
    pick_delta_g: float
    place_delta_g: float
    measured_g: float
    spill: bool
    target_g: float = math.nan
    predicted_g: float = math.nan
    uncertainty: float = math.nan
    success_5: bool = False
    success_10: bool = False
    sample_id: int = -1
    refused: str = ""                 # why no grasp was made (a FAULT), '' for a grasp
    true_g: float = math.nan          # the plant: what the gripper held
    expected_g: float = math.nan      # the plant: its noise-free expectation
    noise_std_g: float = math.nan     # the plant: the aleatoric noise there
    n_candidates: int = 0             # the plan's (serve mode): candidates scored
    n_in_window: int = -1             # ... candidates within the window
    outside_window: bool = False      # ... none in the window: the closest taken

    @classmethod
    def refusal(cls, reason: str, mode: str, rule: str, target_g: float) -> CycleRecord:
        nan = math.nan
        return cls(-1, mode, rule, -1, nan, nan, nan, nan, nan, nan, False, target_g,
                   refused=reason)


def planner_rules() -> tuple[str, ...]:
    """Every rule name the planner knows (cellctl/planner/selection.py)."""
    from cellctl.planner.selection import RULES

    return tuple(RULES)


def eval_config(config: ControllerConfig | None = None, food: str = "coffee",
                **changes: object) -> ControllerConfig:
    """The line's controller settings for an in-process run: its food, every planner rule
    allowed in orders, and the given changes (e.g. switch_below_g)."""
    config = config or load_controller()
    fields = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(changes) - fields)
    if unknown:
        raise ValueError(f"the controller has no setting(s) {', '.join(unknown)}")
    return dataclasses.replace(config, food=food, rules=planner_rules(), **changes)


class InProcessCell:
    def __init__(self, seed: int, food: str | Food = "coffee", *,
                 store_path: str | Path | None = None, config: ControllerConfig | None = None,
                 sim: SimCell | None = None, rules: list[Rule] | None = None,
                 bundle: str | Path | None = None, controller_seed: int | None = None,
                 current_tray: str | None = None, food_name: str | None = None,
                 tray_a_g: float | None = None, tray_b_g: float | None = None,
                 quiet: bool = True, key: str = "") -> None:
        self._levels = {name: logging.getLogger(name).level for name in ("controller", "planner")}
        if quiet:
            # thousands of cycles: the controller's and planner's per-transition INFO lines
            # would be most of the output; warnings and faults still show (until close())
            for name in self._levels:
                logging.getLogger(name).setLevel(logging.WARNING)
        profile = load_food(food) if isinstance(food, str) else food
        self.food = food_name or (profile.name if not isinstance(food, str) or
                                  not food.endswith(".toml") else Path(food).stem)
        self._tmp = tempfile.TemporaryDirectory(prefix="cellctl-inprocess-")
        work = Path(self._tmp.name)
        self.store_path = Path(store_path) if store_path else work / "samples.db"
        self.bus = Bus("memq://")
        self.clock = FakeClock()
        self.key = key          # the site key: the controller signs, the devices check
        self.geometry = load_cell()
        g = self.geometry
        home = (g.home_x_mm, g.home_y_mm, g.home_z_mm)
        if sim is None:
            from cellctl.sim.devices.plant import food_with_fill

            sim = SimCell(food_with_fill(profile, tray_a_g, tray_b_g), seed=seed)
        self.faults = FaultScript(rules, start=self.clock.monotonic())
        self.plant = Plant(sim, self.clock, self.faults, home)
        self.devices = DeviceCell(self.bus, self.plant, home_xyz=home, key=key)
        self.config = config if config is not None else eval_config(food=self.food)
        if isinstance(food, str) and food.endswith(".toml") and not self.config.foods_dir:
            # orders name foods the cell knows: a profile file's folder is the site's
            self.config = dataclasses.replace(
                self.config, foods_dir=str(Path(food).resolve().parent))
        self.controller = Controller(self.bus, self.config, self.geometry, self.clock,
                                     store_path=self.store_path, state_dir=work / "state",
                                     key=key, seed=seed if controller_seed is None
                                     else controller_seed)
        self.controller.cell.current_tray = current_tray
        from cellctl.planner.process import PlannerService
        from cellctl.sim.truth import TruthChannels

        self.truth = TruthChannels(self.bus, sim, threading.RLock(),
                                   grasp_depth_mm=g.grasp_depth_mm,
                                   min_grasp_z_mm=self.config.min_grasp_z_mm)
        self.truth.subscribe()
        self.planner = PlannerService(self.bus, Path(bundle) if bundle else work / "bundles",
                                      oracle_timeout_s=2.0, store_path=self.store_path)
        self.planner.reload()
        self.planner.heartbeat.tick(force=True)   # the foods it serves, for the controller
        self.loop = EventLoop(self.bus, self.clock, self.devices, self.controller,
                              [self._serve_plans])
        self.results: list[grasp_result_t] = []
        self.bus.subscribe(ch.GRASP_RESULT, grasp_result_t, self._on_result)
        self._plan: plan_response_t | None = None
        self.bus.subscribe(ch.PLAN_RESPONSE, plan_response_t, self._on_plan)
        self._seq = int(time.time() * 1e6)
        self._grasps_seen = 0
        self.records: list[CycleRecord] = []
        self.cycles = 0
        self.wall_s = 0.0
        self.loop.run_for(0.3)     # every device heard once

    # ---------------------------------------------------------------- the planner

    def _serve_plans(self) -> None:
        """The planner process's loop body, when a request waits (it answers at once: its
        latency is wall time, not cell time)."""
        if self.planner.queue:
            self.planner.step(0.0)

    def load_bundle(self, bundle_dir: str | Path) -> None:
        """The planner serves this bundle from now on, as when a bundle appears in its
        directory: it reloads and says so in its heartbeat (the controller checks orders
        against the foods the planner reports)."""
        from cellctl.planner.bundles import BundleDirectory

        self.planner.directory = BundleDirectory(Path(bundle_dir))
        self.planner.reload()
        self.planner.heartbeat.tick(force=True)
        self.loop.step()

    # ---------------------------------------------------------------- results

    def _on_plan(self, _channel: str, msg: plan_response_t) -> None:
        self._plan = msg

    def _on_result(self, _channel: str, msg: grasp_result_t) -> None:
        self.results.append(msg)
        outcomes = self.plant.outcomes[self._grasps_seen:]
        self._grasps_seen = len(self.plant.outcomes)
        last = outcomes[-1] if outcomes else None
        self.records.append(CycleRecord(
            int(msg.cycle), msg.mode, msg.rule, int(msg.pick_tray), float(msg.x_mm),
            float(msg.y_mm), float(msg.z_mm), float(msg.pick_delta_g),
            float(msg.place_delta_g), float(msg.measured_g), bool(msg.spill),
            float(msg.target_g), float(msg.predicted_g), float(msg.uncertainty),
            bool(msg.success_5), bool(msg.success_10), int(msg.sample_id),
            true_g=last.mass_g if last else 0.0,
            expected_g=last.expected_g if last else math.nan,
            noise_std_g=last.noise_std_g if last else math.nan))
        plan, self._plan = self._plan, None
        if plan is not None and msg.mode == "serve":
            rec = self.records[-1]
            rec.n_candidates, rec.n_in_window = int(plan.n_candidates), int(plan.n_in_window)
            rec.outside_window = bool(plan.outside_window)

    # ---------------------------------------------------------------- commands

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def command(self, command: str, mode: str = "", cycles: int = 0) -> None:
        """A cell command (`cellctl order`'s word: start, stop, reset, ...) on the fake clock."""
        self.bus.publish(ch.CELL_COMMAND, make_command(
            command, mode, cycles, sender="inprocess", key=self.key,
            utime=self.clock.utime(), seq=self._next_seq()))
        self.loop.step()

    def order(self, target_g: float, count: int, rule: str, tolerance_pct: float = 0.0,
              order_id: str = "") -> str:
        seq = self._next_seq()
        msg = make_order(float(target_g), int(count), self.food, rule, float(tolerance_pct),
                         order_id=order_id or f"o{seq}", sender="inprocess", key=self.key,
                         utime=self.clock.utime(), seq=seq)
        self.bus.publish(ch.ORDER, msg)
        self.loop.step()
        return msg.order_id

    @property
    def state(self) -> str:
        return self.controller.state

    # ---------------------------------------------------------------- runs

    def _run(self, want: int, start, progress: bool, desc: str) -> list[CycleRecord]:
        """Run until `want` more grasp results came, restarting after a FAULT (RESET, then
        `start(left)` again); a fault counts as one refused cycle."""
        t0 = time.perf_counter()
        first = len(self.records)
        out: list[CycleRecord] = []
        faults_in_a_row = 0
        bar = tqdm(total=want, desc=desc, unit="cycle", disable=not progress, leave=False)
        while len(out) < want:
            left = want - len(out)
            mark = len(self.records)
            start(left)
            self.loop.run_until(lambda: self.state in ("IDLE", "FAULT", "ESTOP"),
                                CYCLE_LIMIT_S * left)
            new = self.records[mark:]
            out += new
            bar.update(len(new))
            if self.state == "IDLE" and new:
                faults_in_a_row = 0
                continue
            if self.state in ("FAULT", "ESTOP"):
                reason = self.controller.fsm.reason
                log.warning("%s: the controller faulted: %s; reset, counted as a cycle "
                            "without a grasp", desc, reason)
                out.append(self._refused(reason))
                bar.update(1)
                # A planner that refuses the order (e.g. a target outside the masses its
                # model was trained on) is an answer, not a broken cell: each refusal is one
                # failed attempt, and the run goes on. Other faults in a row end the run.
                refused_by_planner = PLANNER_REFUSED in reason
                faults_in_a_row = 0 if new or refused_by_planner else faults_in_a_row + 1
                self.command("reset")
                self.loop.run_until(lambda: self.state == "IDLE", 5.0)
                if faults_in_a_row >= MAX_FAULTS_IN_A_ROW:
                    raise CellError(f"{desc}: {faults_in_a_row} faults in a row, the last: "
                                    f"{reason}")
                continue
            if self.state != "IDLE":
                raise CellError(f"{desc}: no result within {CYCLE_LIMIT_S * left:.0f} s of "
                                f"cell time (state {self.state}: {self.controller.fsm.reason})")
            if not new:
                raise CellError(f"{desc}: the run ended without a cycle "
                                f"({self.controller.fsm.reason})")
        bar.close()
        self.cycles += len(self.records) - first
        self.wall_s += time.perf_counter() - t0
        return out

    def _refused(self, reason: str) -> CycleRecord:
        run = self._last_run
        return CycleRecord.refusal(reason, run[0], run[1], run[2])

    def collect(self, n: int, progress: bool = False) -> list[CycleRecord]:
        """`n` collect cycles: the controller's random grasp points (its collect policy)."""
        def start(left: int) -> None:
            self._last_run = ("collect", "random", math.nan)
            self.command("start", "collect", left)
        return self._run(n, start, progress, f"collect {self.food}")

    def serve(self, target_g: float, count: int, rule: str, tolerance_pct: float = 0.0,
              progress: bool = False) -> list[CycleRecord]:
        """An order of `count` grasps of `target_g` by `rule`, served by the controller."""
        def start(left: int) -> None:
            self._last_run = ("serve", rule, float(target_g))
            self.order(target_g, left, rule, tolerance_pct)
            self.command("start", "serve")
        return self._run(count, start, progress, f"serve {rule} {target_g:g} g")

    @property
    def cycles_per_s(self) -> float:
        return self.cycles / self.wall_s if self.wall_s > 0 else 0.0

    # ---------------------------------------------------------------- state

    def snapshot(self) -> bytes:
        """The plant and the controller's direction, to resume from later (never a dataset)."""
        return pickle.dumps({"sim": self.plant.sim,
                             "current_tray": self.controller.cell.current_tray},
                            protocol=pickle.HIGHEST_PROTOCOL)

    @classmethod
    def restore(cls, data: bytes, seed: int, food: str | Food, **kwargs) -> InProcessCell:
        state = pickle.loads(data)
        return cls(seed, food, sim=state["sim"], current_tray=state["current_tray"], **kwargs)

    def close(self) -> None:
        self.controller.close()     # its state writers first: they write into the temp dir
        store = self.controller.cell._store
        if store is not None:
            store.close()
        self._tmp.cleanup()
        # The LCM instance holds every subscriber's handler, and through them this cell;
        # it is a C object the garbage collector cannot see into, so without this the
        # whole cell (plant, frames, planner models) would outlive every run of a worker.
        self.bus.close()
        for name, level in self._levels.items():
            logging.getLogger(name).setLevel(level)
