"""Orchestration of one evaluation: collect, train per size, attempt, aggregate.

Every grasp is made by the product's controller: `cellctl.sim.devices.InProcessCell` runs
the real `Controller` (its FSM, decisions, device proxies, timeouts, LCM messages) on
`memq://` against in-process devices backed by the simulator's plant, with the real
planner service answering its plan requests. Per food and seed: a collect run of 1300
cycles (the first 1000 samples of its SQLite store are the training pool, nested subsets
of 50, 100, ...; the last 300 are held out), one bundle trained per size from that store
(one training serves every method and target), the targets set from the 1000 scale-
measured masses (pooled over seeds, so every seed attempts the same targets), then for
every method x target one order of `attempts` grasps served by the controller with that
rule. Every cell (method x size x target) starts from the same plant state (the one after
collection, with the controller's direction), so methods face the same trays and the same
noise stream (common random numbers: differences are the methods', not luck's).

The work is split into tasks (collections, trainings, cells) that `jobs` worker processes
share; every finished task is a file (see `cache`), so an interrupted run resumes.
"""

from __future__ import annotations

import logging
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from cellctl.evaluation.cache import RunLayout, atomic_write_json, fingerprint, read_json
from cellctl.evaluation.judging import Target, data_targets, paper_targets
from cellctl.evaluation.records import SIZE_INDEPENDENT, Attempt, CellResult, aggregate
from cellctl.evaluation.reference import reference_index

log = logging.getLogger("eval")

HARNESS_VERSION = 2
# what the served orders' cells depend on beyond their configuration, in each cell's
# fingerprint (a cached cell of another is served again): 2 = the controller switches
# direction when the pick tray's plan is out of reach (controller.toml switch_out_of_reach)
SERVE_VERSION = 2
# ... and per rule, where its plans changed without its bundle: p-success 2 = with the
# planner's scale feedback (cellctl/planner/feedback.py)
RULE_VERSIONS = {"p-success": 2}
PAPER_METHODS = ("random", "baseline", "ee", "ee-oof", "rnd", "oracle", "oracle-u")
# rules that read only the paper's networks of a bundle: their cells are keyed on those
# (learning_api.paper_key), every other learned rule's on the bundle's version
PAPER_NET_RULES = ("baseline", "ee", "ee-oof", "rnd")
ALL_METHODS = PAPER_METHODS     # the default of --methods: the paper's seven


def known_methods() -> tuple[str, ...]:
    """Every rule the planner knows (cellctl/planner/selection.py), 'random' included."""
    from cellctl.planner.selection import RULES

    return tuple(RULES)


def tolerance_aware_methods() -> frozenset[str]:
    """The planner's rules that plan with the order's tolerance (p-success)."""
    from cellctl.planner.selection import RULES

    return frozenset(n for n, spec in RULES.items()
                     if getattr(spec.rule, "uses_tolerance", False))


@dataclass
class EvalConfig:
    foods: list[str]
    sizes: list[int] = field(default_factory=lambda: [50, 100, 200, 500, 1000])
    methods: list[str] = field(default_factory=lambda: list(ALL_METHODS))
    attempts: int = 50
    seeds: int = 3
    first_seed: int = 0
    tolerances: tuple[float, ...] = (5.0, 10.0)
    collect_n: int = 1300
    train_n: int = 1000
    targets: str = "data"           # "data": mean-std/mean/mean+std; "paper": fixed grams
    workdir: Path = Path("eval_runs")
    train_options: dict[str, Any] = field(default_factory=dict)
    progress: bool = True
    attempts_by_method: dict[str, int] = field(default_factory=dict)   # overrides `attempts`
    # Switch direction when the pick tray holds less than this (g). None: the controller's
    # own settings (controller.toml: switch_below_g, or switch_below_fraction of the food in
    # both trays when that is more).
    switch_below_g: float | None = None
    # Training subsets of the pool: "first" = the first N grasps (chronological, nested), as
    # a cell that trains on what it has collected so far; "random" = N drawn (seeded) from
    # the whole 1000-grasp pool, which covers every tray state the collection went through.
    subsets: str = "first"
    collect_policy: str = "random"  # the controller's collect-mode policy
    # the orders' tolerance; 0: a rule that plans with the tolerance (p-success) gets one
    # order per judged tolerance, carrying that tolerance, and is judged at it alone
    tolerance_pct: float = 0.0
    jobs: int = 2                   # worker processes (1: all in this process)

    def __post_init__(self) -> None:
        known = known_methods()
        unknown = [m for m in self.methods if m not in known]
        if unknown:
            raise ValueError(f"unknown method(s) {', '.join(unknown)}; "
                             f"known: {', '.join(known)}")
        if any(s <= 0 for s in self.sizes) or max(self.sizes) > self.train_n:
            raise ValueError(f"sizes must be in 1..{self.train_n}, got {self.sizes}")
        if self.collect_n < self.train_n:
            raise ValueError(f"collect_n ({self.collect_n}) must be >= train_n ({self.train_n})")
        if self.attempts <= 0 or self.seeds <= 0:
            raise ValueError("attempts and seeds must be positive")
        if self.subsets not in ("first", "random"):
            raise ValueError(f"subsets must be 'first' or 'random', got {self.subsets!r}")
        if self.targets not in ("data", "paper"):
            raise ValueError(f"targets must be 'data' or 'paper', got {self.targets!r}")
        if self.jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {self.jobs}")
        self.workdir = Path(self.workdir)

    def order_tolerances(self, method: str) -> list[float]:
        """The tolerances (%) this method's orders carry, one cell each; [0.0] for a rule
        that does not plan with the tolerance (the controller's default is sent)."""
        if method not in tolerance_aware_methods():
            return [0.0]
        return [self.tolerance_pct] if self.tolerance_pct else list(self.tolerances)

    def attempts_for(self, method: str) -> int:
        return int(self.attempts_by_method.get(method, self.attempts))

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.first_seed, self.first_seed + self.seeds))


@dataclass
class Collection:
    food: str
    seed: int
    masses_g: np.ndarray      # scale-measured grasp masses, collection order
    true_g: np.ndarray        # the plant's captured masses (diagnostic)
    wall_s: float
    spill: np.ndarray         # the two scales disagreed (no clean label)
    cycles_per_s: float = 0.0

    def training_masses(self, n: int) -> np.ndarray:
        """The first n usable masses: the training pool, as the training side reads it."""
        return self.masses_g[~self.spill][:n]


# --------------------------------------------------------------------- the cell

def food_key(spec: str) -> str:
    """The name a food is filed under: a built-in name, or a profile file's stem."""
    return Path(spec).stem if spec.endswith(".toml") else spec


def _plant_seed(seed: int) -> int:
    return 1000 + seed


def controller_settings(food: str, switch_below_g: float | None = None,
                        collect_policy: str = "random"):
    """controller.toml as the line runs it, for this food, every planner rule allowed; the
    direction-switch threshold and the collect policy when the run asks for them."""
    from cellctl.sim.devices.inprocess import eval_config

    changes: dict[str, Any] = {}
    if switch_below_g is not None:
        changes["switch_below_g"] = float(switch_below_g)
    config = eval_config(food=food, **changes)
    if collect_policy != "random":
        if not hasattr(config, "collect_policy"):
            raise ValueError(f"collect policy {collect_policy!r}: this controller collects "
                             "only at random points")
        import dataclasses

        config = dataclasses.replace(config, collect_policy=collect_policy)
    return config


def make_cell(spec: str, seed: int, switch_below_g: float | None = None,
              collect_policy: str = "random", **kwargs: Any):
    """The in-process cell (controller, devices, planner) of a food and evaluation seed."""
    from cellctl.sim.devices.inprocess import InProcessCell

    food = food_key(spec)
    return InProcessCell(_plant_seed(seed), spec, food_name=food,
                         config=controller_settings(food, switch_below_g, collect_policy),
                         **kwargs)


# --------------------------------------------------------------------- collection

def _read_collection(layout: RunLayout, food: str, seed: int, n: int,
                     switch_below_g: float | None, policy: str) -> Collection | None:
    summary = read_json(layout.collection_summary(food, seed))
    if (summary and summary.get("n") == n and summary.get("switch_below_g") == switch_below_g
            and summary.get("policy", "random") == policy
            and summary.get("version") == HARNESS_VERSION
            and layout.plant_state(food, seed).exists()):
        return Collection(food, seed, np.array(summary["masses_g"], float),
                          np.array(summary["true_g"], float), float(summary["wall_s"]),
                          np.array(summary["spill"], bool),
                          float(summary.get("cycles_per_s", 0.0)))
    return None


def collect(food: str, seed: int, layout: RunLayout, n: int, progress: bool = True,
            spec: str | None = None, switch_below_g: float | None = None,
            policy: str = "random") -> Collection:
    """A collect run of n cycles by the controller, its samples in the store; reused when
    done. The plant's state after it (and the controller's direction) is saved."""
    done = _read_collection(layout, food, seed, n, switch_below_g, policy)
    if done is not None:
        return done
    t0 = time.perf_counter()
    db = layout.samples_db(food, seed)
    for stale in (db, db.with_name(db.name + "-wal"), db.with_name(db.name + "-shm")):
        stale.unlink(missing_ok=True)   # a half-finished collection starts again
    db.parent.mkdir(parents=True, exist_ok=True)
    cell = make_cell(spec or food, seed, switch_below_g, policy, store_path=db)
    try:
        records = cell.collect(n, progress=progress)
        state_path = layout.plant_state(food, seed)
        tmp = state_path.with_suffix(".tmp")
        tmp.write_bytes(cell.snapshot())
        tmp.replace(state_path)
        rate = cell.cycles_per_s
    finally:
        cell.close()
    masses = [r.measured_g for r in records]
    true = [r.true_g for r in records]
    spill = [r.spill or bool(r.refused) for r in records]
    wall = time.perf_counter() - t0
    atomic_write_json(layout.collection_summary(food, seed), {
        "food": food, "seed": seed, "n": n, "masses_g": masses, "true_g": true,
        "spill": spill, "wall_s": wall, "switch_below_g": switch_below_g, "policy": policy,
        "cycles_per_s": rate, "version": HARNESS_VERSION})
    log.info("collected %d grasps of %s (seed %d) in %.0f s (%.1f cycles/s): %.1f ± %.1f g "
             "by the scales", n, food, seed, wall, rate, np.nanmean(masses),
             np.nanstd(masses, ddof=1))
    return Collection(food, seed, np.array(masses, float), np.array(true, float), wall,
                      np.array(spill, bool), rate)


# --------------------------------------------------------------------- targets

def food_targets(cfg: EvalConfig, food: str, collections: list[Collection]) -> list[Target]:
    if cfg.targets == "paper":
        return paper_targets(food)
    pool = np.concatenate([c.training_masses(cfg.train_n) for c in collections])
    return data_targets(pool)


# --------------------------------------------------------------------- attempts

def attempt_from(rec) -> Attempt:
    """An evaluation attempt from what the controller published for one served cycle."""
    if rec.refused:
        return Attempt(math.nan, math.nan, math.nan, refused=True)
    return Attempt(x_mm=rec.x_mm, y_mm=rec.y_mm, measured_g=rec.measured_g,
                   predicted_g=rec.predicted_g, uncertainty=rec.uncertainty,
                   true_g=rec.true_g, expected_g=rec.expected_g, in_window=rec.n_in_window,
                   candidates=rec.n_candidates, fallback=rec.outside_window, spill=rec.spill)


def run_attempts(cell, method: str, target_g: float, attempts: int,
                 tolerance_pct: float = 0.0) -> list[Attempt]:
    """One order of `attempts` grasps of `target_g` by rule `method`, served by the
    controller on the evolving tray; each judged later from its scale reading. A cycle the
    controller faulted on (e.g. the planner refused a target outside its model's masses)
    is a failed attempt with no grasp, and is logged."""
    records = cell.serve(target_g, attempts, method, tolerance_pct)
    refused = [r.refused for r in records if r.refused]
    if refused:
        log.warning("%s, target %.0f g: %d of %d attempts without a grasp (%s)", method,
                    target_g, len(refused), attempts, refused[-1])
    return [attempt_from(r) for r in records]


# --------------------------------------------------------------------- tasks

@dataclass(frozen=True)
class CellTask:
    spec: str
    seed: int
    method: str
    size: int
    t_index: int
    target: Target
    bundle: str          # '' for a model-free rule
    bundle_version: str  # what its rule reads of the bundle: `bundle_keys`
    order_tol: float = 0.0   # the orders' tolerance (%); 0: the controller's default


def bundle_keys(methods: list[str], bundle_dir: str, version: str) -> dict[str, str]:
    """Per rule, what its cells depend on in the bundle (`CellTask.bundle_version`)."""
    paper = None
    if any(m in PAPER_NET_RULES for m in methods):
        from cellctl.evaluation import learning_api

        paper = learning_api.paper_key(Path(bundle_dir))
    return {m: paper if m in PAPER_NET_RULES else version for m in methods}


def _cell_fingerprint(cfg: EvalConfig, task: CellTask, food: str) -> str:
    return fingerprint({"v": HARNESS_VERSION, "serve": SERVE_VERSION, "food": food,
                        "seed": task.seed,
                        "method": task.method, "size": task.size,
                        "target": asdict(task.target), "attempts": cfg.attempts_for(task.method),
                        "collect_n": cfg.collect_n, "switch": cfg.switch_below_g,
                        "policy": cfg.collect_policy, "tolerance": task.order_tol,
                        "bundle": task.bundle_version,
                        **({"rule_version": RULE_VERSIONS[task.method]}
                           if task.method in RULE_VERSIONS else {})})


def _cell_path(cfg: EvalConfig, layout: RunLayout, task: CellTask, food: str) -> Path:
    stored_as = task.method if (cfg.subsets == "first" or task.method in SIZE_INDEPENDENT) \
        else f"{task.method}.{cfg.subsets}"
    if task.order_tol:
        stored_as += f"@{task.order_tol:g}pct"
    return layout.cell_file(food, task.seed, stored_as, task.size, task.target.label)


def cached_cell(cfg: EvalConfig, task: CellTask) -> CellResult | None:
    food = food_key(task.spec)
    cached = read_json(_cell_path(cfg, RunLayout(cfg.workdir), task, food))
    if cached and cached.get("fingerprint") == _cell_fingerprint(cfg, task, food):
        return CellResult.from_json(cached)
    return None


def run_cell(cfg: EvalConfig, task: CellTask) -> tuple[CellResult, int, float]:
    """One cell: the plant after collection, the bundle, one order served. Returns the
    result, the cycles run and their wall time."""
    from cellctl.sim.devices.inprocess import InProcessCell

    done = cached_cell(cfg, task)
    if done is not None:
        return done, 0, 0.0
    food = food_key(task.spec)
    layout = RunLayout(cfg.workdir)
    t0 = time.perf_counter()
    cell = InProcessCell.restore(layout.plant_state(food, task.seed).read_bytes(),
                                 _plant_seed(task.seed), task.spec, food_name=food,
                                 config=controller_settings(food, cfg.switch_below_g),
                                 bundle=task.bundle or None)
    try:
        attempts = run_attempts(cell, task.method, task.target.grams,
                                cfg.attempts_for(task.method), task.order_tol)
        cycles, cycle_wall = cell.cycles, cell.wall_s
    finally:
        cell.close()
    result = CellResult(food, task.seed, task.size, task.method, task.target.label,
                        task.t_index, task.target.grams, attempts, time.perf_counter() - t0,
                        _cell_fingerprint(cfg, task, food), task.order_tol)
    atomic_write_json(_cell_path(cfg, layout, task, food), result.to_json())
    return result, cycles, cycle_wall


def train_bundle(cfg: EvalConfig, food: str, seed: int, size: int) -> tuple[str, str, float]:
    """The bundle of (food, seed, size), trained on the collection's store when not there."""
    from cellctl.evaluation import learning_api

    t0 = time.perf_counter()
    layout = RunLayout(cfg.workdir)
    options = dict(cfg.train_options)
    spec = next((s for s in cfg.foods if food_key(s) == food), food)
    if spec.endswith(".toml"):
        # A food outside the built-ins: its bundle carries the profile, so that the bundle
        # alone serves it again (`cellctl plan --bundle B`).
        options.setdefault("food_profile", str(Path(spec).resolve()))
    bundle = learning_api.ensure_bundle(
        layout.samples_db(food, seed), food, size,
        layout.bundle_dir(food, seed, size, cfg.subsets), seed, options,
        subset_seed=None if cfg.subsets == "first" else 7000 + seed, pool=cfg.train_n)
    return str(bundle), learning_api.bundle_version(bundle), time.perf_counter() - t0


PARENT_CHECK_S = 2.0    # how often a worker looks whether its evaluation is still there


def _exit_with_parent(parent: int) -> None:
    """A worker whose evaluation process died (killed, not stopped) stops too, instead of
    computing and writing cells for nobody: its parent pid changes when it is re-parented."""
    while True:
        time.sleep(PARENT_CHECK_S)
        if os.getppid() != parent:
            os._exit(1)


def _worker_init() -> None:
    import threading

    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True,
                     name="parent-watch").start()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(int(os.environ.get("CELLCTL_EVAL_THREADS", "1")))
    logging.getLogger("controller").setLevel(logging.WARNING)


def _collect_task(cfg: EvalConfig, spec: str, seed: int) -> Collection:
    return collect(food_key(spec), seed, RunLayout(cfg.workdir), cfg.collect_n,
                   cfg.progress and cfg.jobs == 1, spec, cfg.switch_below_g, cfg.collect_policy)


# --------------------------------------------------------------------- the run

class Evaluation:
    """One `cellctl eval` run over its foods; resumable through its work directory."""

    def __init__(self, cfg: EvalConfig) -> None:
        self.cfg = cfg
        self.layout = RunLayout(cfg.workdir)
        self.timings: dict[str, float] = {}
        self.cycles = 0
        self.cycle_wall_s = 0.0

    def run_food(self, spec: str, pool: ProcessPoolExecutor | None = None
                 ) -> tuple[list[CellResult], list[Collection], list[Target]]:
        """Collections, then trainings and cells. With a pool the work flows as it can: a
        seed's trainings start as soon as its collection is done (while another seed still
        collects), the cells once the targets (all collections) and their bundle are there."""
        cfg = self.cfg
        food = food_key(spec)
        t0 = time.perf_counter()
        learned = [m for m in cfg.methods if m not in SIZE_INDEPENDENT]
        fixed = [m for m in cfg.methods if m in SIZE_INDEPENDENT]
        train_jobs = {seed: [(cfg, food, seed, size) for size in cfg.sizes] if learned else []
                      for seed in cfg.seed_list}
        trainings: dict[tuple[int, int], Any] = {}
        if pool is None:
            collections = [_collect_task(cfg, spec, s) for s in cfg.seed_list]
        else:
            pending = {pool.submit(_collect_task, cfg, spec, s): s for s in cfg.seed_list}
            done_by_seed: dict[int, Collection] = {}
            for fut in as_completed(pending):
                seed = pending[fut]
                done_by_seed[seed] = fut.result()
                for job in train_jobs[seed]:
                    trainings[(seed, job[3])] = pool.submit(train_bundle, *job)
            collections = [done_by_seed[s] for s in cfg.seed_list]
        self.timings[f"{food}.collect_s"] = time.perf_counter() - t0
        for c in collections:
            self.cycles += cfg.collect_n
            if c.cycles_per_s > 0:
                self.cycle_wall_s += cfg.collect_n / c.cycles_per_s
        targets = food_targets(cfg, food, collections)
        log.info("%s targets: %s", food, ", ".join(f"{t.label} {t.grams:g} g" for t in targets))
        orders = {m: len(cfg.order_tolerances(m)) for m in cfg.methods}
        n_cells = len(cfg.seed_list) * len(targets) * (
            sum(orders[m] for m in fixed) + sum(orders[m] for m in learned) * len(cfg.sizes))
        bar = tqdm(total=n_cells, desc=f"eval {food}", unit="cell", disable=not cfg.progress)
        t1 = time.perf_counter()
        fixed_tasks = [CellTask(spec, seed, method, 0, t_index, target, "", "none", tol)
                       for seed in cfg.seed_list for method in fixed
                       for tol in cfg.order_tolerances(method)
                       for t_index, target in enumerate(targets)]

        def learned_tasks(seed: int, size: int, bundle: tuple[str, str, float]) -> list[CellTask]:
            path, version, _ = bundle
            keys = bundle_keys(learned, path, version)
            return [CellTask(spec, seed, method, size, t_index, target, path, keys[method], tol)
                    for method in learned for tol in cfg.order_tolerances(method)
                    for t_index, target in enumerate(targets)]

        results: list[tuple[CellResult, int, float]] = []
        train_s = 0.0      # the trainings' own wall time, summed over the workers
        if pool is None:
            for task in fixed_tasks:
                results.append(run_cell(cfg, task))
                bar.update()
            for seed in cfg.seed_list:
                for job in train_jobs[seed]:
                    bar.set_postfix_str(f"seed {seed}: training on {job[3]} samples")
                    bundle = train_bundle(*job)
                    train_s += bundle[2]
                    for task in learned_tasks(seed, job[3], bundle):
                        results.append(run_cell(cfg, task))
                        bar.update()
        else:
            cells = [pool.submit(run_cell, cfg, task) for task in fixed_tasks]
            waiting = {fut: key for key, fut in trainings.items()}
            for fut in as_completed(waiting):
                seed, size = waiting[fut]
                bundle = fut.result()
                train_s += bundle[2]
                cells += [pool.submit(run_cell, cfg, task)
                          for task in learned_tasks(seed, size, bundle)]
            for fut in as_completed(cells):
                results.append(fut.result())
                bar.update()
        bar.close()
        self.timings[f"{food}.train_and_attempts_s"] = time.perf_counter() - t1
        self.timings[f"{food}.trainings_s"] = train_s
        cells_out = sorted((c for c, _, _ in results),
                           key=lambda c: (c.seed, c.method, c.size, c.target_index,
                                          c.order_tol_pct))
        self.cycles += sum(n for _, n, _ in results)
        self.cycle_wall_s += sum(w for _, _, w in results)
        self.timings[f"{food}.total_s"] = time.perf_counter() - t0
        return cells_out, collections, targets

    def run(self) -> tuple[list[dict[str, Any]], dict[str, Any]]:
        t0 = time.perf_counter()
        all_cells: list[CellResult] = []
        meta: dict[str, Any] = {"config": {k: (str(v) if isinstance(v, Path) else v)
                                           for k, v in asdict(self.cfg).items()},
                                "foods": {}}
        pool = None
        if self.cfg.jobs > 1:
            import multiprocessing

            pool = ProcessPoolExecutor(self.cfg.jobs, initializer=_worker_init,
                                       mp_context=multiprocessing.get_context("spawn"))
        try:
            for spec in self.cfg.foods:
                food = food_key(spec)
                cells, collections, targets = self.run_food(spec, pool)
                all_cells += cells
                pool_g = np.concatenate([c.training_masses(self.cfg.train_n)
                                         for c in collections])
                held = np.concatenate([c.masses_g[self.cfg.train_n:] for c in collections])
                meta["foods"][food] = {
                    "targets": [asdict(t) for t in targets],
                    "train_mean_g": float(np.nanmean(pool_g)),
                    "train_std_g": float(np.nanstd(pool_g, ddof=1)),
                    "heldout_mean_g": float(np.nanmean(held)) if held.size else None,
                    "masses_first_seed": collections[0].masses_g.tolist(),
                }
        finally:
            if pool is not None:
                pool.shutdown()
        records = aggregate(all_cells, self.cfg.sizes, self.cfg.tolerances, reference_index())
        self.timings["wall_s"] = time.perf_counter() - t0
        meta["timings"] = self.timings
        meta["cycles"] = self.cycles
        meta["cycles_per_s"] = self.cycles / self.cycle_wall_s if self.cycle_wall_s else 0.0
        return records, meta
