"""Configuration files, read and validated one way: a pydantic model per file.

Each file (cell.toml, controller.toml, a food profile, processes.toml) has a model that
mirrors its tables; `validate` turns a pydantic error into one `ConfigError` line that
names the file and the field, e.g. `cell.toml: gripper.fingers.span_mm: must be > 0
(got -3)`. The packaged files sit beside this module.

A bridge may import this package (it imports neither the simulator nor the controller).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import AllowInfNan, BaseModel, ConfigDict, Field, Strict, ValidationError

CONFIG_DIR = Path(__file__).resolve().parent
DEFAULT_CELL = CONFIG_DIR / "cell.toml"
DEFAULT_CONTROLLER = CONFIG_DIR / "controller.toml"

# TOML values taken as they are written: a number is never a string or true/false, a
# whole number never 1.5, and inf/nan are refused.
Number = Annotated[float, Strict(), AllowInfNan(False)]
Whole = Annotated[int, Strict()]
Text = Annotated[str, Strict()]
Flag = Annotated[bool, Strict()]
Positive = Annotated[Number, Field(gt=0)]
NonNegative = Annotated[Number, Field(ge=0)]


class ConfigError(ValueError):
    """A configuration file that does not hold what it must; the message names the field."""


class Section(BaseModel):
    """A table of a configuration file: unknown keys are errors, values are read-only."""

    model_config = ConfigDict(extra="forbid", frozen=True)


M = TypeVar("M", bound=BaseModel)

_WORDS = {
    "greater_than": "must be > {gt}",
    "greater_than_equal": "must be >= {ge}",
    "less_than": "must be < {lt}",
    "less_than_equal": "must be <= {le}",
    "float_type": "must be a number",
    "float_parsing": "must be a number",
    "finite_number": "must be a finite number",
    "int_type": "must be a whole number",
    "int_from_float": "must be a whole number",
    "string_type": "must be a string",
    "bool_type": "must be true or false",
    "literal_error": "must be one of {expected}",
    "missing": "is missing",
    "extra_forbidden": "is not a known field",
    "unexpected_keyword_argument": "is not a known field",
    "model_type": "must be a table",
    "dataclass_type": "must be a table",
    "dict_type": "must be a table",
    "list_type": "must be a list",
    "tuple_type": "must be a list",
    "too_short": "must have at least {min_length} entries",   # 1: "must not be empty"
    "too_long": "must have at most {max_length} entries",
    "string_too_short": "must not be empty",
    "string_pattern_mismatch": "must not be blank",
}


def _shown(value: Any) -> Any:
    return f"{value:g}" if isinstance(value, float) else value


def describe(exc: ValidationError, source: str) -> str:
    """The first error of `exc` as `source: field.path: what it must be (got value)`."""
    err = exc.errors(include_url=False)[0]
    loc = [p for p in err["loc"] if not str(p).startswith("function-") and p != "[key]"]
    kind, value = err["type"], err.get("input")
    if kind == "missing" and loc and isinstance(loc[-1], int):   # a list one entry short
        kind, words = "short", f"has too few entries (entry {loc.pop() + 1} is missing)"
    else:
        words = _WORDS.get(kind, "")
        if kind == "too_short" and (err.get("ctx") or {}).get("min_length") == 1:
            words = "must not be empty"
        elif words:
            words = words.format(**{k: _shown(v) for k, v in (err.get("ctx") or {}).items()})
        else:   # a check of our own (ValueError in a validator) or a rare one
            words = str(err["msg"]).removeprefix("Value error, ")
    where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc).lstrip(".")
    quiet = kind in ("missing", "extra_forbidden", "unexpected_keyword_argument",
                     "value_error") or not where   # our own checks say what they got
    got = "" if quiet else f" (got {value!r})"
    head = f"{source}: {where}: " if where else f"{source}: "
    return f"{head}{words}{got}"


def validate(model: type[M], data: Any, source: str,
             error: type[ValueError] = ConfigError) -> M:
    """`model` from parsed TOML `data`; a bad field raises `error` naming source and field."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise error(describe(exc, source)) from None


def read_toml(path: str | Path, source: str | None = None,
              error: type[ValueError] = ConfigError) -> dict[str, Any]:
    """The parsed file; a missing or malformed one raises `error` naming it."""
    path = Path(path)
    source = source or path.name
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise error(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: not valid TOML ({exc})") from exc
