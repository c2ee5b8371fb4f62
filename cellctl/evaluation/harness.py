"""Orchestration of one evaluation: collect, train per size, attempt, aggregate.

Per food and seed: collect 1300 random-grasp samples on the fast path (the first 1000
are the training pool, nested subsets of 50, 100, ...; the last 300 are held out), train
one bundle per size (one training serves every method and target), set the targets from
the 1000-sample masses (pooled over seeds, so every seed attempts the same targets), then
for every method x target run the attempts on the evolving tray: each attempt starts from
where the previous one left the tray, and every cell (method x size x target) starts from
the same plant state (the state after collection), so methods face the same trays and
the same noise stream (common random numbers: differences are the methods', not luck's).

Every finished piece is a file (see `cache`), so an interrupted run resumes.
"""

from __future__ import annotations

import logging
import math
import pickle
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from cellctl.evaluation.cache import RunLayout, atomic_write_json, fingerprint, read_json
from cellctl.evaluation.judging import Target, data_targets, paper_targets
from cellctl.evaluation.plant import FastCell
from cellctl.evaluation.records import SIZE_INDEPENDENT, Attempt, CellResult, aggregate
from cellctl.evaluation.reference import reference_index

log = logging.getLogger("eval")

HARNESS_VERSION = 1
ALL_METHODS = ("random", "baseline", "ee", "ee-oof", "rnd", "oracle", "oracle-u")
LEARNED_METHODS = ("baseline", "ee", "ee-oof", "rnd")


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
    # Switch direction when the pick tray holds less than this (g). None: SWITCH_FRACTION of
    # the food in the cell. The controller.toml default (200 g) never triggers on the
    # simulated 2600 g fill: the last ~200 g lie too thin (< min_grasp_z) to be grasped, so
    # the cell would grasp nothing for ever (measured: 0.0 g per grasp after ~250 cycles).
    switch_below_g: float | None = None
    # Training subsets of the pool: "first" = the first N grasps (chronological, nested), as
    # a cell that trains on what it has collected so far; "random" = N drawn (seeded) from
    # the whole 1000-grasp pool, which covers every tray state the collection went through.
    subsets: str = "first"

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in ALL_METHODS]
        if unknown:
            raise ValueError(f"unknown method(s) {', '.join(unknown)}; "
                             f"known: {', '.join(ALL_METHODS)}")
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
        self.workdir = Path(self.workdir)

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

    def training_masses(self, n: int) -> np.ndarray:
        """The first n usable masses: the training pool, as the training side reads it."""
        return self.masses_g[~self.spill][:n]


# --------------------------------------------------------------------- plant factory

def make_sim(food: str, seed: int):
    from cellctl.sim.cell import SimCell
    from cellctl.sim.food import load_food

    return SimCell(load_food(food), seed=seed)


def _plant_seed(seed: int) -> int:
    return 1000 + seed


SWITCH_FRACTION = 0.3   # as the plant's own calibration (cellctl.sim.collect) assumes


def make_cell(sim, seed: int, switch_below_g: float | None) -> FastCell:
    """The fast-path cell with the controller's settings (controller.toml), except the
    direction-switch threshold, which is scaled to the food in the cell."""
    from cellctl.evaluation import controller_api

    settings = controller_api.load_settings()
    total = float(sim.tray_mass_g(0) + sim.tray_mass_g(1))
    threshold = SWITCH_FRACTION * total if switch_below_g is None else float(switch_below_g)
    settings = replace(settings, switch_below_g=threshold)
    log.info("switching direction when the pick tray holds less than %.0f g (of %.0f g)",
             threshold, total)
    return FastCell(sim, seed=seed, settings=settings)


# --------------------------------------------------------------------- collection

def food_key(spec: str) -> str:
    """The name a food is filed under: a built-in name, or a profile file's stem."""
    return Path(spec).stem if spec.endswith(".toml") else spec


def collect(food: str, seed: int, layout: RunLayout, n: int, progress: bool = True,
            sim_factory: Callable = make_sim, spec: str | None = None,
            switch_below_g: float | None = None) -> Collection:
    """n random-grasp cycles on the fast path, each stored as a sample; reused when done."""
    summary_path = layout.collection_summary(food, seed)
    summary = read_json(summary_path)
    state_path = layout.plant_state(food, seed)
    if (summary and summary.get("n") == n and summary.get("switch_below_g") == switch_below_g
            and state_path.exists()):
        return Collection(food, seed, np.array(summary["masses_g"], float),
                          np.array(summary["true_g"], float), float(summary["wall_s"]),
                          np.array(summary["spill"], bool))
    from cellctl.data.store import Sample, SampleStore
    from cellctl.vision.patches import crop

    t0 = time.perf_counter()
    sim = sim_factory(spec or food, _plant_seed(seed))
    cell = make_cell(sim, _plant_seed(seed), switch_below_g)
    run_id = f"eval-{food}-seed{seed}"
    masses, true, spill = [], [], []
    with SampleStore(layout.samples_db(food, seed)) as store:
        bar = tqdm(range(n), desc=f"collect {food} seed {seed}", unit="grasp",
                   disable=not progress, leave=False)
        for _ in bar:
            out, _info = cell.run_cycle(cell.random_point)
            height = out.frame.height_mm()
            store.add(Sample(
                food=food, mode="collect", run_id=run_id, cycle=out.cycle,
                pick_tray=out.pick_tray, x_mm=out.x_mm, y_mm=out.y_mm, z_mm=out.z_mm,
                u_px=out.u_px, v_px=out.v_px, pick_delta_g=out.pick_delta_g,
                place_delta_g=out.place_delta_g, mass_g=out.mass_g, spill=out.spill,
                patch_rgb=crop(out.frame.rgb, out.u_px, out.v_px),
                patch_height=crop(height, out.u_px, out.v_px).astype(np.float32),
                mm_per_px=out.frame.mm_per_px, utime=int(cell.clock_s * 1e6)))
            masses.append(out.mass_g)
            true.append(out.true_g)
            spill.append(out.spill)
    state_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = state_path.with_suffix(".tmp")
    with open(tmp, "wb") as fh:
        # the plant's own state (numpy arrays and RNG streams), never a dataset
        pickle.dump(cell, fh, protocol=pickle.HIGHEST_PROTOCOL)
    tmp.replace(state_path)
    wall = time.perf_counter() - t0
    atomic_write_json(summary_path, {"food": food, "seed": seed, "n": n, "masses_g": masses,
                                     "true_g": true, "spill": spill, "wall_s": wall,
                                     "switch_below_g": switch_below_g})
    log.info("collected %d grasps of %s (seed %d) in %.0f s: %.1f ± %.1f g by the scales",
             n, food, seed, wall, np.mean(masses), np.std(masses, ddof=1))
    return Collection(food, seed, np.array(masses, float), np.array(true, float), wall,
                      np.array(spill, bool))


def restore_plant(layout: RunLayout, food: str, seed: int) -> FastCell:
    with open(layout.plant_state(food, seed), "rb") as fh:
        return pickle.load(fh)


# --------------------------------------------------------------------- targets

def food_targets(cfg: EvalConfig, food: str, collections: list[Collection]) -> list[Target]:
    if cfg.targets == "paper":
        return paper_targets(food)
    pool = np.concatenate([c.training_masses(cfg.train_n) for c in collections])
    return data_targets(pool)


# --------------------------------------------------------------------- attempts

def _choose_with_planner(planner, rule: str, target_g: float, cell: FastCell):
    from cellctl.evaluation import learning_api

    def choose(frame, region, tray, rng):
        plan = learning_api.plan(planner, frame, region, target_g, rule, cell, tray, rng,
                                 cell.settings.window_g)
        return plan.x_mm, plan.y_mm, plan
    return choose


def run_attempts(cell: FastCell, method: str, target_g: float, attempts: int,
                 planner=None) -> list[Attempt]:
    """`attempts` grasps on the evolving tray; each judged later from its scale reading.

    A plan the planner refuses (e.g. a target outside the masses its model saw) is what the
    cell would fault on: it counts as a failed attempt with no grasp, and is logged.
    """
    from cellctl.planner.planner import PlanError

    if method == "random":
        choose = cell.random_point
    else:
        choose = _choose_with_planner(planner, method, target_g, cell)
    out: list[Attempt] = []
    for _ in range(attempts):
        try:
            outcome, plan = cell.run_cycle(choose)
        except PlanError as exc:
            log.warning("%s, target %.0f g: the planner refused (%s); counted as a failure",
                        method, target_g, exc)
            out.append(Attempt(math.nan, math.nan, math.nan, refused=True))
            continue
        out.append(Attempt(
            x_mm=outcome.x_mm, y_mm=outcome.y_mm, measured_g=outcome.mass_g,
            predicted_g=float(getattr(plan, "predicted_g", math.nan)),
            uncertainty=float(getattr(plan, "uncertainty", math.nan)),
            true_g=outcome.true_g, expected_g=outcome.expected_g,
            in_window=int(getattr(plan, "n_in_window", -1)),
            candidates=int(getattr(plan, "n_candidates", 0)),
            fallback=bool(getattr(plan, "outside_window", False)), spill=outcome.spill))
    return out


# --------------------------------------------------------------------- the run

class Evaluation:
    """One `cellctl eval` run over its foods; resumable through its work directory."""

    def __init__(self, cfg: EvalConfig, sim_factory: Callable = make_sim) -> None:
        self.cfg = cfg
        self.layout = RunLayout(cfg.workdir)
        self.sim_factory = sim_factory
        self.timings: dict[str, float] = {}

    def _cell_fingerprint(self, food: str, seed: int, method: str, size: int,
                          target: Target, bundle_version: str) -> str:
        c = self.cfg
        return fingerprint({"v": HARNESS_VERSION, "food": food, "seed": seed, "method": method,
                            "size": size, "target": asdict(target),
                            "attempts": c.attempts_for(method),
                            "collect_n": c.collect_n, "switch": c.switch_below_g,
                            "bundle": bundle_version})

    def _cell(self, food: str, seed: int, method: str, size: int, t_index: int, target: Target,
              planner=None, bundle_version: str = "") -> CellResult:
        stored_as = method if (self.cfg.subsets == "first" or method in SIZE_INDEPENDENT) \
            else f"{method}.{self.cfg.subsets}"
        path = self.layout.cell_file(food, seed, stored_as, size, target.label)
        fp = self._cell_fingerprint(food, seed, method, size, target, bundle_version)
        cached = read_json(path)
        if cached and cached.get("fingerprint") == fp:
            return CellResult.from_json(cached)
        t0 = time.perf_counter()
        plant = restore_plant(self.layout, food, seed)
        attempts = run_attempts(plant, method, target.grams, self.cfg.attempts_for(method),
                                planner)
        result = CellResult(food, seed, size, method, target.label, t_index, target.grams,
                            attempts, time.perf_counter() - t0, fp)
        atomic_write_json(path, result.to_json())
        return result

    def run_food(self, spec: str) -> tuple[list[CellResult], list[Collection], list[Target]]:
        from cellctl.evaluation import learning_api

        cfg = self.cfg
        food = food_key(spec)
        t0 = time.perf_counter()
        collections = [collect(food, s, self.layout, cfg.collect_n, cfg.progress,
                               self.sim_factory, spec, cfg.switch_below_g)
                       for s in cfg.seed_list]
        self.timings[f"{food}.collect_s"] = time.perf_counter() - t0
        targets = food_targets(cfg, food, collections)
        log.info("%s targets: %s", food, ", ".join(f"{t.label} {t.grams:g} g" for t in targets))
        learned = [m for m in cfg.methods if m not in SIZE_INDEPENDENT]
        fixed = [m for m in cfg.methods if m in SIZE_INDEPENDENT]
        n_cells = len(cfg.seed_list) * len(targets) * (len(fixed) + len(learned) * len(cfg.sizes))
        bar = tqdm(total=n_cells, desc=f"eval {food}", unit="cell", disable=not cfg.progress)
        cells: list[CellResult] = []
        train_s = 0.0
        margin = restore_plant(self.layout, food, cfg.seed_list[0]).geometry.edge_margin_mm
        for seed in cfg.seed_list:
            for method in fixed:
                planner = (learning_api.oracle_planner(margin) if method != "random" else None)
                for t_index, target in enumerate(targets):
                    cells.append(self._cell(food, seed, method, 0, t_index, target, planner,
                                            "none"))
                    bar.update()
            for size in cfg.sizes if learned else []:
                bar.set_postfix_str(f"seed {seed}: training on {size} samples")
                t_train = time.perf_counter()
                bundle = learning_api.ensure_bundle(
                    self.layout.samples_db(food, seed), food, size,
                    self.layout.bundle_dir(food, seed, size, cfg.subsets), seed,
                    cfg.train_options,
                    subset_seed=None if cfg.subsets == "first" else 7000 + seed,
                    pool=cfg.train_n)
                train_s += time.perf_counter() - t_train
                planner = learning_api.load_planner(bundle, margin)
                version = learning_api.bundle_version(bundle)
                for method in learned:
                    for t_index, target in enumerate(targets):
                        cells.append(self._cell(food, seed, method, size, t_index, target,
                                                planner, version))
                        bar.set_postfix_str(f"seed {seed} n={size} {method} {target.grams:g} g")
                        bar.update()
        bar.close()
        self.timings[f"{food}.train_s"] = train_s
        self.timings[f"{food}.total_s"] = time.perf_counter() - t0
        return cells, collections, targets

    def run(self) -> tuple[list[dict[str, Any]], dict[str, Any]]:
        t0 = time.perf_counter()
        all_cells: list[CellResult] = []
        meta: dict[str, Any] = {"config": {k: (str(v) if isinstance(v, Path) else v)
                                           for k, v in asdict(self.cfg).items()},
                                "foods": {}}
        for spec in self.cfg.foods:
            food = food_key(spec)
            cells, collections, targets = self.run_food(spec)
            all_cells += cells
            pool = np.concatenate([c.training_masses(self.cfg.train_n) for c in collections])
            held = np.concatenate([c.masses_g[self.cfg.train_n:] for c in collections])
            meta["foods"][food] = {
                "targets": [asdict(t) for t in targets],
                "train_mean_g": float(pool.mean()), "train_std_g": float(pool.std(ddof=1)),
                "heldout_mean_g": float(held.mean()) if held.size else None,
                "masses_first_seed": collections[0].masses_g.tolist(),
            }
        records = aggregate(all_cells, self.cfg.sizes, self.cfg.tolerances, reference_index())
        self.timings["wall_s"] = time.perf_counter() - t0
        meta["timings"] = self.timings
        return records, meta
