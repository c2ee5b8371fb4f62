"""`cellctl launch`: the whole cell for development, with the systemd units' command lines.

The launcher reads the same process table as `cellctl install-systemd`
(`cellctl/deploy/processes.toml`) and does what systemd does on a line PC; the work is
split by job:

    cellctl/deploy/supervisor.py  Cell: start in order, wait for health, restart, stop
    cellctl/deploy/policy.py      Restart= / StartLimit decisions, who follows whom
    cellctl/deploy/envfile.py     site.env and --set NAME=VALUE
    cellctl/deploy/runfile.py     the simulator's run file (device paths)

This module is the command line. `Cell`, `LaunchError` and `cellctl_program` are the
Python API, used by `cellctl collect`, the demo, the soak and the crash-safety tests.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from cellctl.deploy.envfile import EnvFileError, parse_settings, read_env_file
from cellctl.deploy.processes import load_table
from cellctl.deploy.supervisor import Cell, LaunchError, cellctl_program
from cellctl.notify import stop_on_signals

__all__ = ["Cell", "LaunchError", "cellctl_program", "configure", "run"]

log = logging.getLogger("launcher")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sim", action="store_true",
                        help="run the simulated cell (the only mode without hardware)")
    parser.add_argument("--food", help="food in the trays (default from the table: coffee)")
    parser.add_argument("--url", help="use this LCM URL instead of starting a TCP hub")
    parser.add_argument("--only", help="comma-separated processes to start (table names)")
    parser.add_argument("--env-file", type=Path,
                        help="site settings file (e.g. /etc/cellctl/site.env) under --set")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="override a site setting, e.g. CELLCTL_SIM_SPEEDUP=50")
    parser.add_argument("--record", action="store_true",
                        help="also run the logger unit (LCM logs into runs/lcmlog)")
    parser.add_argument("--workdir", type=Path, default=Path.cwd(),
                        help="where runs/ (database, logs, run file) goes")
    parser.add_argument("--table", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--program", help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    try:
        env = read_env_file(args.env_file) if args.env_file else {}
        env.update(parse_settings(args.set))
    except (EnvFileError, OSError) as exc:
        log.error("bad site settings: %s", exc)
        return 2
    stop = stop_on_signals("cell launcher")
    cell = Cell(sim=args.sim, food=args.food, url=args.url, env=env,
                table=load_table(args.table) if args.table else None,
                only=args.only.split(",") if args.only else None, workdir=args.workdir,
                program=args.program.split() if args.program else None, record=args.record)
    if not args.sim and not args.url:
        log.warning("without --sim the bridges talk to real hardware; check site settings")
    try:
        cell.start()
    except Exception as exc:
        log.error("the cell did not come up: %s", exc)
        cell.stop()
        return 1
    print(f"cell is up on {cell.url}  (export LCM_DEFAULT_URL={cell.url})", flush=True)
    for line in cell.summary():
        print("  " + line, flush=True)
    try:
        while not stop.wait(5.0):
            pass
    finally:
        cell.stop()
        print("cell stopped", flush=True)
    return 0
