"""What an order must be to be queued, and the queue's file across a controller restart.

An order is checked in full before it is queued:
- order_id: 1 to 64 of letters, digits and ._:- (re.fullmatch: no trailing newline);
- food: a food profile the cell knows: a built-in one (cellctl/foods) or NAME.toml in the
  site's `orders.foods_dir`; and, for a rule that needs a model (`orders.model_rules`), a
  food the planner has a bundle for. The controller learns the planner's foods from its
  heartbeat (device_health_t.foods on HEALTH_PLANNER); until it has heard one, the
  planner checks the bundle when it plans (and answers with an error if it has none);
- target: from `orders.min_target_g` (0: five display steps of the scales,
  5 x `weigh.scale_resolution_g`) to what one grasp can hold: `orders.max_target_g`, and
  the gripper's `capacity_cm3` (cell.toml [gripper.fingers]) times the food's density.

The queue is written to `orders.json` in the state directory (atomically, by a background
writer, never in the control tick) and read back when the controller starts; the orders
wait there until an explicit START serve. A new order is written at once, so an order the
controller has logged as queued survives a crash after the few milliseconds of one write;
progress (a grasp done, an order finished) is written within SAVE_PERIOD_S, so a crash in
that time can serve one grasp of an order again after the restart.
"""

from __future__ import annotations

import json
import logging
import math
import re
import time
from collections.abc import Iterable
from dataclasses import asdict
from pathlib import Path

from cellctl.bus.refusals import clip
from cellctl.controller.auth import StateWriter
from cellctl.controller.config import ControllerConfig
from cellctl.controller.context import Order
from cellctl.msgs import order_t

log = logging.getLogger("controller.orders")

ORDER_ID = re.compile(r"[A-Za-z0-9_.:\-]{1,64}")
FOOD_NAME = re.compile(r"[a-z0-9_\-]{1,40}")
MAX_QUEUED_ORDERS = 100
MAX_ORDERS_FILE_BYTES = 1024 * 1024
NAMES_REFRESH_S = 10.0


class FoodCatalogue:
    """The food profiles this cell knows, with their density (for the grasp capacity)."""

    def __init__(self, foods_dir: str = "") -> None:
        from cellctl.config.food import builtin_foods

        self.foods_dir = Path(foods_dir) if foods_dir else None
        self.builtin = set(builtin_foods())
        self._density: dict[str, float] = {}
        self._names: tuple[float, list[str]] = (-math.inf, [])

    def names(self) -> list[str]:
        """Known food names, for refusal messages (the site directory read at most every
        NAMES_REFRESH_S, so a flood of unknown foods does not list it each time)."""
        now = time.monotonic()
        if now - self._names[0] >= NAMES_REFRESH_S:
            site = sorted(p.stem for p in self.foods_dir.glob("*.toml")) if self.foods_dir \
                and self.foods_dir.is_dir() else []
            names = sorted(self.builtin | {n for n in site if FOOD_NAME.fullmatch(n)})
            self._names = (now, names[:50])
        return self._names[1]

    def density(self, name: str) -> float | None:
        """g/cm3 of a known food; None when the cell knows no profile of that name."""
        if name in self._density:
            return self._density[name]
        from cellctl.config.food import FoodProfileError, load_food

        source: str | None = None
        if self.foods_dir is not None and (self.foods_dir / f"{name}.toml").is_file():
            source = str(self.foods_dir / f"{name}.toml")
        elif name in self.builtin:
            source = name
        if source is None:
            return None
        try:
            density = float(load_food(source).density_g_cm3)
        except FoodProfileError as exc:
            log.error("food profile %s cannot be used: %s", source, exc)
            return None
        self._density[name] = density
        return density


class OrderRules:
    """order_problem(msg): why an order cannot be queued, in words ('' when it can)."""

    def __init__(self, config: ControllerConfig, capacity_cm3: float | None) -> None:
        self.config = config
        self.capacity_cm3 = capacity_cm3
        self.catalogue = FoodCatalogue(config.foods_dir)
        self.planner_foods: set[str] | None = None      # None: not heard from the planner

    @property
    def min_target_g(self) -> float:
        cfg = self.config
        return cfg.min_target_g if cfg.min_target_g > 0 else 5.0 * cfg.scale_resolution_g

    def max_target_g(self, density: float) -> tuple[float, str]:
        cfg = self.config
        limit, why = cfg.max_target_g, "orders.max_target_g"
        if self.capacity_cm3 is not None and self.capacity_cm3 * density < limit:
            limit = self.capacity_cm3 * density
            why = f"the gripper holds {self.capacity_cm3:g} cm3 at {density:g} g/cm3"
        return limit, why

    def problem(self, msg: order_t, queued: Iterable[Order]) -> str:
        cfg = self.config
        queued = list(queued)
        if not ORDER_ID.fullmatch(msg.order_id or ""):
            return "order_id must be 1 to 64 letters, digits or ._:-"
        if any(o.order_id == msg.order_id for o in queued):
            return "an order with this id is already queued"
        if len(queued) >= MAX_QUEUED_ORDERS:
            return f"{MAX_QUEUED_ORDERS} orders are already queued"
        if not FOOD_NAME.fullmatch(msg.food or ""):
            return f"food name {clip(msg.food, 40)!r} is not a food profile name"
        density = self.catalogue.density(msg.food)
        if density is None:
            return (f"unknown food {msg.food!r}: the cell knows "
                    f"{', '.join(self.catalogue.names())}")
        if msg.rule not in cfg.rules:
            return f"unknown rule {clip(msg.rule, 32)!r} (known: {', '.join(cfg.rules)})"
        if msg.rule in cfg.model_rules and self.planner_foods is not None \
                and msg.food not in self.planner_foods:
            have = ", ".join(sorted(self.planner_foods)) or "none"
            return (f"rule {msg.rule!r} needs a model bundle for {msg.food}, and the planner "
                    f"has none (it has: {have})")
        low = self.min_target_g
        high, why = self.max_target_g(density)
        if not math.isfinite(msg.target_g) or msg.target_g <= 0:
            return f"target {msg.target_g} g must be above 0 g"
        if msg.target_g < low:
            return (f"target {msg.target_g:g} g is below {low:g} g, the least the scales "
                    "weigh reliably")
        if msg.target_g > high:
            return (f"target {msg.target_g:g} g is more than one grasp can hold "
                    f"(at most {high:g} g: {why})")
        if msg.count < 1 or msg.count > cfg.max_count:
            return f"count {msg.count} must be 1 to {cfg.max_count}"
        if not math.isfinite(msg.tolerance_pct) or msg.tolerance_pct < 0 \
                or msg.tolerance_pct > 100:
            return f"tolerance {msg.tolerance_pct} % must be 0 (default) to 100 %"
        return ""


class OrderFile:
    """The order queue on disk: orders.json in the state directory."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.writer = StateWriter(path)
        self._last: list[tuple] | None = None

    def load(self) -> list[Order]:
        if not self.path.exists():
            return []
        try:
            size = self.path.stat().st_size
            if size > MAX_ORDERS_FILE_BYTES:
                raise ValueError(f"{size} bytes, more than {MAX_ORDERS_FILE_BYTES}")
            rows = json.loads(self.path.read_text())["orders"]
            orders = [Order(**row) for row in rows[:MAX_QUEUED_ORDERS]]
            for o in orders:
                if not ORDER_ID.fullmatch(o.order_id) or not FOOD_NAME.fullmatch(o.food) \
                        or o.remaining < 1:
                    raise ValueError(f"order {clip(o.order_id)!r} is not a valid order")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.error("the order queue file %s is unreadable (%s): starting with no orders",
                      self.path, exc)
            return []
        self._last = [self._key(o) for o in orders]
        return orders

    @staticmethod
    def _key(order: Order) -> tuple:
        return (order.order_id, order.remaining, order.done)

    def note(self, orders: Iterable[Order]) -> None:
        """Write the queue if it changed since the last write (cheap when it has not); at
        once when it holds an order the last write did not."""
        orders = list(orders)
        key = [self._key(o) for o in orders]
        if key == self._last:
            return
        known = {k[0] for k in self._last or ()}
        self._last = key
        self.writer.submit({"version": 1, "orders": [asdict(o) for o in orders]},
                           urgent=any(k[0] not in known for k in key))

    def flush(self, timeout_s: float = 5.0) -> bool:
        return self.writer.flush(timeout_s)

    def close(self) -> None:
        self.writer.close()
