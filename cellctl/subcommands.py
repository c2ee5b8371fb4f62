"""Nested subcommands (`cellctl sim stats`, `cellctl bench planner`) from a table of modules.

Each module in the table exposes `configure(parser)` and `run(args) -> int`, like the
top-level subcommands in `cellctl.cli`.
"""

from __future__ import annotations

import argparse
import importlib


def add_table(parser: argparse.ArgumentParser, table: dict[str, tuple[str, str]],
              default: str | None = None) -> None:
    sub = parser.add_subparsers(dest="subcommand", metavar="SUBCOMMAND",
                                required=default is None)
    for name, (module_name, help_text) in table.items():
        child = sub.add_parser(name, help=help_text, description=help_text)
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError:
            child.set_defaults(_unavailable=module_name)
            continue
        module.configure(child)
        child.set_defaults(_module=module)
    if default is not None:
        parser.set_defaults(subcommand=default)


def run_table(args: argparse.Namespace, table: dict[str, tuple[str, str]]) -> int:
    if getattr(args, "_unavailable", None):
        raise SystemExit(f"{args.subcommand}: not available in this build ({args._unavailable})")
    module = getattr(args, "_module", None)
    if module is None:
        module = importlib.import_module(table[args.subcommand][0])
    return int(module.run(args) or 0)
