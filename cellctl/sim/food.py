"""Food profiles: the physical parameters of one granular food, loaded from a TOML file.

A bare name (`coffee`) loads the built-in `cellctl/foods/NAME.toml`; anything that looks
like a path (`my/food.toml`) loads that file. Every field is checked on load: a missing
field, a wrong type, a value out of range or an unknown key raises `FoodProfileError`
naming the field, so a new food needs a file and no code.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path


class FoodProfileError(ValueError):
    """A food profile that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Food:
    name: str
    description: str
    # [bulk]
    density_g_cm3: float
    angle_of_repose_deg: float
    particle_size_mm: float
    # [capture]
    efficiency: float
    slope_loss: float
    compressibility: float
    breakage_prob: float
    breakage_loss: float
    transit_spill_prob: float
    transit_spill_fraction: float
    # [noise]
    noise_base: float
    noise_slope: float
    noise_rim: float
    noise_wall: float
    noise_shallow: float
    # [appearance]
    colour_rgb: tuple[int, int, int]
    colour_variation: float
    specular: float
    # [fill]
    fill_total_g: float
    fill_tray_a_fraction: float
    fill_piles: int
    source: str = ""

    @property
    def tan_repose(self) -> float:
        return math.tan(math.radians(self.angle_of_repose_deg))

    @property
    def density_g_mm3(self) -> float:
        return self.density_g_cm3 / 1000.0


# (section, key) -> (Food field, type, min, max). Ranges are physical sanity limits.
_FLOAT = float
_SCHEMA: dict[tuple[str, str], tuple[str, type, float, float]] = {
    ("bulk", "density_g_cm3"): ("density_g_cm3", _FLOAT, 0.05, 3.0),
    ("bulk", "angle_of_repose_deg"): ("angle_of_repose_deg", _FLOAT, 10.0, 60.0),
    ("bulk", "particle_size_mm"): ("particle_size_mm", _FLOAT, 0.1, 40.0),
    ("capture", "efficiency"): ("efficiency", _FLOAT, 0.05, 1.0),
    ("capture", "slope_loss"): ("slope_loss", _FLOAT, 0.0, 0.9),
    ("capture", "compressibility"): ("compressibility", _FLOAT, 0.0, 1.0),
    ("capture", "breakage_prob"): ("breakage_prob", _FLOAT, 0.0, 1.0),
    ("capture", "breakage_loss"): ("breakage_loss", _FLOAT, 0.0, 0.9),
    ("capture", "transit_spill_prob"): ("transit_spill_prob", _FLOAT, 0.0, 1.0),
    ("capture", "transit_spill_fraction"): ("transit_spill_fraction", _FLOAT, 0.0, 1.0),
    ("noise", "base"): ("noise_base", _FLOAT, 0.0, 0.5),
    ("noise", "slope"): ("noise_slope", _FLOAT, 0.0, 0.5),
    ("noise", "rim"): ("noise_rim", _FLOAT, 0.0, 0.5),
    ("noise", "wall"): ("noise_wall", _FLOAT, 0.0, 0.5),
    ("noise", "shallow"): ("noise_shallow", _FLOAT, 0.0, 0.5),
    ("appearance", "colour_variation"): ("colour_variation", _FLOAT, 0.0, 1.0),
    ("appearance", "specular"): ("specular", _FLOAT, 0.0, 1.0),
    ("fill", "total_g"): ("fill_total_g", _FLOAT, 100.0, 20000.0),
    ("fill", "tray_a_fraction"): ("fill_tray_a_fraction", _FLOAT, 0.0, 1.0),
    ("fill", "piles"): ("fill_piles", int, 1, 40),
}
_TOP = {"name", "description"}
_SECTIONS = {s for s, _ in _SCHEMA} | {"appearance"}


def _fail(where: str, field: str, why: str) -> FoodProfileError:
    return FoodProfileError(f"food profile {where}: field '{field}' {why}")


def _number(where: str, field: str, value: object, kind: type, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(where, field, f"must be a number, got {type(value).__name__}")
    if kind is int and not isinstance(value, int):
        raise _fail(where, field, f"must be a whole number, got {value!r}")
    if not math.isfinite(value) or not lo <= value <= hi:
        raise _fail(where, field, f"is {value!r}, outside the range {lo:g} .. {hi:g}")
    return kind(value)


def _colour(where: str, value: object) -> tuple[int, int, int]:
    field = "appearance.colour_rgb"
    ok = (
        isinstance(value, list)
        and len(value) == 3
        and all(isinstance(c, int) and not isinstance(c, bool) for c in value)
    )
    if not ok:
        raise _fail(where, field, f"must be three whole numbers [r, g, b], got {value!r}")
    if not all(0 <= c <= 255 for c in value):
        raise _fail(where, field, f"is {value!r}, each channel must be 0 .. 255")
    return (value[0], value[1], value[2])


def parse_food(data: dict, where: str = "<memory>") -> Food:
    """Validate a parsed TOML document and build the `Food`."""
    values: dict[str, object] = {"source": where}
    for key in data:
        if key not in _TOP and key not in _SECTIONS:
            raise _fail(where, key, "is not a known key or section")
    for key in ("name", "description"):
        if key not in data:
            raise _fail(where, key, "is missing")
        if not isinstance(data[key], str) or (key == "name" and not data[key].strip()):
            raise _fail(where, key, "must be a non-empty string")
        values[key] = data[key]
    for section in sorted(_SECTIONS):
        if section not in data:
            raise _fail(where, section, "is missing (a [section] of the profile)")
        if not isinstance(data[section], dict):
            raise _fail(where, section, "must be a [section] table")
        known = {k for s, k in _SCHEMA if s == section} | (
            {"colour_rgb"} if section == "appearance" else set()
        )
        for key in data[section]:
            if key not in known:
                raise _fail(where, f"{section}.{key}", "is not a known key")
    for (section, key), (attr, kind, lo, hi) in _SCHEMA.items():
        if key not in data[section]:
            raise _fail(where, f"{section}.{key}", "is missing")
        values[attr] = _number(where, f"{section}.{key}", data[section][key], kind, lo, hi)
    if "colour_rgb" not in data["appearance"]:
        raise _fail(where, "appearance.colour_rgb", "is missing")
    values["colour_rgb"] = _colour(where, data["appearance"]["colour_rgb"])
    names = {f.name for f in fields(Food)}
    assert names == set(values), names ^ set(values)
    return Food(**values)  # type: ignore[arg-type]


def builtin_foods() -> list[str]:
    """Names of the food profiles shipped with cellctl."""
    folder = resources.files("cellctl") / "foods"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_food(name_or_path: str) -> Food:
    """Load a built-in food by name, or a profile file by path."""
    text = str(name_or_path)
    looks_like_path = text.endswith(".toml") or "/" in text or "\\" in text
    if looks_like_path:
        path = Path(text)
        where = str(path)
        try:
            raw = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise FoodProfileError(f"food profile {where}: cannot be read ({exc})") from exc
    else:
        resource = resources.files("cellctl") / "foods" / f"{text}.toml"
        where = f"{text}.toml (built-in)"
        if not resource.is_file():
            known = ", ".join(builtin_foods())
            raise FoodProfileError(f"unknown food '{text}': built-in foods are {known}")
        raw = resource.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(raw)
    except tomllib.TOMLDecodeError as exc:
        raise FoodProfileError(f"food profile {where}: not valid TOML ({exc})") from exc
    return parse_food(data, where)
