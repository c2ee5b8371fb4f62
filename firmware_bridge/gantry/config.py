"""Gantry configuration: axis scaling, travel limits, safe height, home, profile.

Read from the `[gantry]` and `[motion]` tables of the cell file (cellctl/config/cell.toml
by default); every field has a default so an older cell file still loads. Errors name
the field.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

DEFAULT_CELL_FILE = Path(__file__).resolve().parents[2] / "cellctl" / "config" / "cell.toml"
AXES = ("x", "y", "z")


class ConfigError(ValueError):
    """A gantry setting that is missing, of the wrong type or out of range; says which."""


@dataclass(frozen=True)
class GantryConfig:
    node_ids: tuple[int, int, int] = (1, 2, 3)
    counts_per_mm: tuple[float, float, float] = (1000.0, 1000.0, 1000.0)
    min_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_mm: tuple[float, float, float] = (1440.0, 650.0, 400.0)
    safe_z_mm: float = 220.0
    home_mm: tuple[float, float, float] = (716.0, 600.0, 300.0)
    start_mm: tuple[float, float, float] = (716.0, 600.0, 300.0)   # where the sim drives power up
    speed_mm_s: float = 800.0           # profile velocity when a command gives none (NaN)
    max_speed_mm_s: float = 1500.0
    acceleration_mm_s2: float = 4000.0
    position_window_mm: float = 0.05    # "there" when within this of the target
    heartbeat_ms: int = 100             # producer heartbeat the bridge asks the drives for
    heartbeat_timeout_s: float = 0.6    # a drive silent this long is NO_LINK

    def mm_to_counts(self, axis: int, mm: float) -> int:
        return int(round(mm * self.counts_per_mm[axis]))

    def counts_to_mm(self, axis: int, counts: int) -> float:
        return counts / self.counts_per_mm[axis]

    def speed_to_counts(self, axis: int, mm_s: float) -> int:
        return max(1, int(round(mm_s * self.counts_per_mm[axis])))

    def within_limits(self, point: tuple[float, float, float]) -> str:
        """Empty if the point is inside the travel limits, else why not, in words."""
        for i, axis in enumerate(AXES):
            v = point[i]
            if not math.isfinite(v):
                return f"{axis} = {v} is not a number"
            if v < self.min_mm[i] - 1e-9 or v > self.max_mm[i] + 1e-9:
                return (f"{axis} = {v:.1f} mm is outside the travel limits "
                        f"{self.min_mm[i]:.0f}..{self.max_mm[i]:.0f} mm")
        return ""


def _triple(table: dict, key: str, default: tuple[float, float, float]) -> tuple[float, ...]:
    value = table.get(key, default)
    if (not isinstance(value, list | tuple) or len(value) != 3
            or not all(isinstance(v, int | float) for v in value)):
        raise ConfigError(f"[gantry] {key} must be a list of three numbers (x, y, z), "
                          f"got {value!r}")
    return tuple(float(v) for v in value)


def _number(table: dict, key: str, default: float, section: str = "gantry") -> float:
    value = table.get(key, default)
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise ConfigError(f"[{section}] {key} must be a number, got {value!r}")
    return float(value)


def load_gantry_config(path: str | Path | None = None) -> GantryConfig:
    path = Path(path) if path else DEFAULT_CELL_FILE
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read the cell file {path}: {exc}") from exc
    g = data.get("gantry", {})
    m = data.get("motion", {})
    d = GantryConfig()
    nodes = g.get("node_ids", list(d.node_ids))
    if (not isinstance(nodes, list) or len(nodes) != 3
            or not all(isinstance(n, int) and 1 <= n <= 127 for n in nodes)):
        raise ConfigError(f"[gantry] node_ids must be three CANopen node ids 1..127, got {nodes!r}")
    home = (_number(m, "home_x_mm", d.home_mm[0], "motion"),
            _number(m, "home_y_mm", d.home_mm[1], "motion"),
            _number(m, "home_z_mm", d.home_mm[2], "motion"))
    cfg = GantryConfig(
        node_ids=tuple(nodes),  # type: ignore[arg-type]
        counts_per_mm=_triple(g, "counts_per_mm", d.counts_per_mm),  # type: ignore[arg-type]
        min_mm=_triple(g, "min_mm", d.min_mm),  # type: ignore[arg-type]
        max_mm=_triple(g, "max_mm", d.max_mm),  # type: ignore[arg-type]
        safe_z_mm=_number(m, "safe_z_mm", d.safe_z_mm, "motion"),
        home_mm=home,
        start_mm=_triple(g, "start_mm", home),  # type: ignore[arg-type]
        speed_mm_s=_number(g, "speed_mm_s", d.speed_mm_s),
        max_speed_mm_s=_number(g, "max_speed_mm_s", d.max_speed_mm_s),
        acceleration_mm_s2=_number(g, "acceleration_mm_s2", d.acceleration_mm_s2),
        position_window_mm=_number(g, "position_window_mm", d.position_window_mm),
        heartbeat_ms=int(_number(g, "heartbeat_ms", d.heartbeat_ms)),
        heartbeat_timeout_s=_number(g, "heartbeat_timeout_s", d.heartbeat_timeout_s),
    )
    for i, axis in enumerate(AXES):
        if cfg.counts_per_mm[i] <= 0:
            raise ConfigError(f"[gantry] counts_per_mm for {axis} must be positive")
        if cfg.min_mm[i] >= cfg.max_mm[i]:
            raise ConfigError(f"[gantry] min_mm must be below max_mm for {axis}")
    if not cfg.min_mm[2] <= cfg.safe_z_mm <= cfg.max_mm[2]:
        raise ConfigError("[motion] safe_z_mm must lie inside the z travel limits")
    for name, value in (("speed_mm_s", cfg.speed_mm_s), ("max_speed_mm_s", cfg.max_speed_mm_s),
                        ("acceleration_mm_s2", cfg.acceleration_mm_s2),
                        ("heartbeat_timeout_s", cfg.heartbeat_timeout_s)):
        if value <= 0:
            raise ConfigError(f"[gantry] {name} must be positive")
    return cfg
