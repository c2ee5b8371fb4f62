"""The process table (`processes.toml`): load, validate, expand command lines.

Both the systemd units (`cellctl.deploy.systemd`) and the development launcher
(`cellctl.launcher`) read this one table, so a process runs with the same command
line under systemd and under `cellctl launch`. Expansion follows systemd: `%i` is the
instance name (done when the unit is loaded), then `${VAR}` is the environment
variable VAR as one whole argument (done when the process starts).
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

TABLE_PATH = Path(__file__).with_name("processes.toml")
PROFILES = ("line", "dev", "sim")
RESTART_POLICIES = ("no", "always", "on-failure", "on-abnormal")
_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")
_KNOWN_FIELDS = {"description", "command", "health", "instances", "profiles", "notify",
                 "watchdog_s", "restart", "restart_s", "after", "start_timeout_s"}


class ProcessTableError(ValueError):
    """The process table is malformed; the message names the process and field."""


class ExpansionError(ValueError):
    """A command line names a site setting that is not set."""


@dataclass(frozen=True)
class ProcessSpec:
    name: str
    description: str
    command: tuple[str, ...]
    health: str = ""
    instances: tuple[str, ...] = ()
    profiles: tuple[str, ...] = ("line",)
    notify: bool = False
    watchdog_s: float = 0.0
    restart: str = "on-failure"
    restart_s: float = 1.0
    after: tuple[str, ...] = ()
    start_timeout_s: float = 30.0

    @property
    def templated(self) -> bool:
        return bool(self.instances)

    def unit_name(self, instance: str | None = None) -> str:
        """`cellctl-gantry.service`, `cellctl-scale@a.service`, `cellctl-scale@.service`."""
        if not self.templated:
            return f"cellctl-{self.name}.service"
        return f"cellctl-{self.name}@{instance or ''}.service"

    def instance_names(self) -> list[str]:
        """Names the launcher uses: `scale_a`, `scale_b`, `gantry`."""
        if not self.templated:
            return [self.name]
        return [f"{self.name}_{i}" for i in self.instances]

    def command_for(self, instance: str | None) -> list[str]:
        """The command with `%i` resolved (as systemd does when it loads a unit)."""
        if self.templated and instance is None:
            raise ValueError(f"{self.name} is templated: say which instance")
        return [arg.replace("%i", instance or "") for arg in self.command]

    def health_channel(self, instance: str | None) -> str:
        if not self.health:
            return ""
        return "HEALTH_" + self.health.replace("%i", instance or "").upper()

    def variables(self) -> set[str]:
        names: set[str] = set()
        for instance in self.instances or (None,):
            for arg in self.command_for(instance):
                names.update(_VAR.findall(arg))
        return names


@dataclass(frozen=True)
class ProcessTable:
    processes: dict[str, ProcessSpec]
    dev_env: dict[str, str] = field(default_factory=dict)
    sim_run_file: dict[str, str] = field(default_factory=dict)

    def in_profile(self, profile: str) -> list[ProcessSpec]:
        return [p for p in self.processes.values() if profile in p.profiles]

    def start_order(self, profile: str) -> list[ProcessSpec]:
        """Processes of a profile, each after everything it names in `after`."""
        chosen = {p.name: p for p in self.in_profile(profile)}
        order: list[ProcessSpec] = []
        seen: set[str] = set()

        def visit(name: str, path: tuple[str, ...]) -> None:
            if name in seen or name not in chosen:
                return
            if name in path:
                raise ProcessTableError(f"start order has a cycle: {' -> '.join(path + (name,))}")
            for dep in chosen[name].after:
                visit(dep, path + (name,))
            seen.add(name)
            order.append(chosen[name])

        for name in chosen:
            visit(name, ())
        return order

    def variables(self) -> set[str]:
        names: set[str] = set()
        for spec in self.processes.values():
            names |= spec.variables()
        return names


def expand(args: list[str], env: dict[str, str]) -> list[str]:
    """Replace each `${VAR}` with env[VAR]; an unset VAR is an error naming it.

    systemd would pass an empty argument for an unset variable; the launcher refuses,
    because `--port ""` only fails later with a vaguer message.
    """
    out = []
    for arg in args:
        def sub(match: re.Match[str], arg: str = arg) -> str:
            name = match.group(1)
            if name not in env:
                raise ExpansionError(f"setting {name} (used in {arg!r}) is not set")
            return env[name]

        out.append(_VAR.sub(sub, arg))
    return out


def _tuple_of_str(name: str, key: str, value: object) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ProcessTableError(f"process {name}: {key} must be a list of strings")
    return tuple(value)


def _number(name: str, key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or value < 0:
        raise ProcessTableError(f"process {name}: {key} must be a number >= 0, got {value!r}")
    return float(value)


def _spec(name: str, raw: object) -> ProcessSpec:
    if not isinstance(raw, dict):
        raise ProcessTableError(f"process {name}: must be a table")
    unknown = set(raw) - _KNOWN_FIELDS
    if unknown:
        raise ProcessTableError(f"process {name}: unknown field(s) {', '.join(sorted(unknown))}")
    for key in ("description", "command"):
        if key not in raw:
            raise ProcessTableError(f"process {name}: {key} is missing")
    if not isinstance(raw["description"], str):
        raise ProcessTableError(f"process {name}: description must be a string")
    command = _tuple_of_str(name, "command", raw["command"])
    if not command:
        raise ProcessTableError(f"process {name}: command is empty")
    profiles = _tuple_of_str(name, "profiles", raw.get("profiles", ["line"]))
    for profile in profiles:
        if profile not in PROFILES:
            raise ProcessTableError(f"process {name}: unknown profile {profile!r}")
    restart = raw.get("restart", "on-failure")
    if restart not in RESTART_POLICIES:
        raise ProcessTableError(f"process {name}: restart must be one of {RESTART_POLICIES}")
    notify = raw.get("notify", False)
    if not isinstance(notify, bool):
        raise ProcessTableError(f"process {name}: notify must be true or false")
    health = raw.get("health", "")
    if not isinstance(health, str):
        raise ProcessTableError(f"process {name}: health must be a string")
    instances = _tuple_of_str(name, "instances", raw.get("instances", []))
    spec = ProcessSpec(
        name=name, description=raw["description"], command=command, health=health,
        instances=instances, profiles=profiles, notify=notify,
        watchdog_s=_number(name, "watchdog_s", raw.get("watchdog_s", 0)),
        restart=restart, restart_s=_number(name, "restart_s", raw.get("restart_s", 1)),
        after=_tuple_of_str(name, "after", raw.get("after", [])),
        start_timeout_s=_number(name, "start_timeout_s", raw.get("start_timeout_s", 30)),
    )
    if spec.watchdog_s and not spec.notify:
        raise ProcessTableError(f"process {name}: watchdog_s needs notify = true")
    if "%i" in " ".join(command) and not instances:
        raise ProcessTableError(f"process {name}: command uses %i but instances is empty")
    return spec


def _str_table(section: str, raw: object) -> dict[str, str]:
    if not isinstance(raw, dict) or not all(isinstance(v, str) for v in raw.values()):
        raise ProcessTableError(f"[{section}] must map names to strings")
    return dict(raw)


def load_table(path: Path | str = TABLE_PATH) -> ProcessTable:
    try:
        raw = tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ProcessTableError(f"{path}: not valid TOML: {exc}") from exc
    unknown = set(raw) - {"dev", "sim_run_file", "process"}
    if unknown:
        raise ProcessTableError(f"{path}: unknown section(s) {', '.join(sorted(unknown))}")
    processes = {name: _spec(name, body) for name, body in raw.get("process", {}).items()}
    for spec in processes.values():
        for dep in spec.after:
            if dep not in processes:
                raise ProcessTableError(f"process {spec.name}: after names unknown {dep!r}")
    table = ProcessTable(processes, _str_table("dev", raw.get("dev", {})),
                         _str_table("sim_run_file", raw.get("sim_run_file", {})))
    for profile in PROFILES:
        table.start_order(profile)  # raises on a cycle
    return table
