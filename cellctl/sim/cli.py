"""`cellctl sim`: run the simulated cell behind its wires, or look at its physics."""

from __future__ import annotations

import argparse

from cellctl.subcommands import add_table, run_table

TABLE = {
    "run": ("cellctl.sim.runner", "serve the simulated cell on pseudo-terminals, slcan and LCM"),
    "stats": ("cellctl.sim.stats", "grasp-mass statistics of random grasps for a food"),
    "snapshot": ("cellctl.sim.snapshot", "write RGB, depth, height field and histograms as PNGs"),
}


def configure(parser: argparse.ArgumentParser) -> None:
    add_table(parser, TABLE)


def run(args: argparse.Namespace) -> int:
    return run_table(args, TABLE)
