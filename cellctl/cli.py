"""The `cellctl` command: one subcommand per job, each implemented in its own module.

A subcommand module exposes `configure(parser)` to add its arguments and
`run(args) -> int`. Modules are imported only when their subcommand runs, so
`cellctl --help` stays fast and a process imports only what it needs.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from cellctl.logs import setup_logging

# name -> (module, one-line help). The table is the single list of subcommands.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "controller": ("cellctl.controller.process", "run the cell controller (the FSM)"),
    "planner": ("cellctl.planner.process", "run the inference process serving grasp plans"),
    "bridge": ("firmware_bridge.cli", "run one device bridge (scale, gripper, gantry, camera)"),
    "mock": ("cellctl.mocks.process", "run scriptable mock devices on LCM"),
    "sim": ("cellctl.sim.cli", "the simulated cell: run it, snapshot it, measure its statistics"),
    "hub": ("cellctl.bus.hub", "run the LCM TCP hub on loopback"),
    "launch": ("cellctl.launcher", "start the whole cell for development, stop it cleanly"),
    "collect": ("cellctl.ops.collect", "collect random-grasp samples through the whole stack"),
    "train": ("cellctl.training.cli", "train the mass, EE and RND models into a bundle"),
    "plan": ("cellctl.planner.explain", "plan one grasp offline and draw the heatmaps"),
    "calibration": ("cellctl.training.calibration",
                    "model error and interval calibration on later grasps of a store"),
    "order": ("cellctl.ops.send", "send an order or a cell command to a running cell"),
    "demo": ("cellctl.ops.demo", "the end-to-end demo on the simulated cell"),
    "eval": ("cellctl.evaluation.cli", "the paper's Table I/II on the simulated cell"),
    "eval-summary": ("cellctl.evaluation.summary",
                     "each rule's rate over the targets and as a share of the oracle's"),
    "eval-curve": ("cellctl.evaluation.curve",
                   "learning curve: success against samples, random vs explore collection"),
    "bench": ("cellctl.bench.cli", "benchmarks that print speed and memory figures"),
    "diagram": ("cellctl.controller.diagram", "draw the controller FSM from the machine itself"),
    "install-systemd": ("cellctl.deploy.systemd", "install the systemd units for a venv"),
    "spy": ("cellctl.ops.spy", "build the message jar and launch lcm-spy"),
    "replay": ("cellctl.ops.replay", "replay an LCM log into a separate LCM URL"),
    "report": ("cellctl.ops.report", "summarise a run from its LCM log alone"),
    "soak": ("cellctl.ops.soak", "run the simulated cell for many cycles under random faults"),
    "status": ("cellctl.ops.status", "live health of a running cell in the terminal"),
    "logger": ("cellctl.ops.logger", "record every LCM channel to rotating log files"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cellctl",
        description="Cell controller for target-mass grasping of granular food.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    top, rest = parser.parse_known_args(argv)
    if top.command is None:
        parser.print_help()
        return 2
    module_name, help_text = SUBCOMMANDS[top.command]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            print(f"cellctl {top.command}: not available in this build ({exc})", file=sys.stderr)
            return 2
        raise
    sub = argparse.ArgumentParser(prog=f"cellctl {top.command}", description=help_text)
    module.configure(sub)
    args = sub.parse_args(rest)
    args.verbose = top.verbose or getattr(args, "verbose", False)
    setup_logging(top.command, verbose=args.verbose)
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (ValueError, OSError) as exc:
        # what a user can cause (a missing file, a store without the samples asked for, a
        # broken profile or bundle: the project's errors are ValueErrors) is answered in
        # one line and exit code 2 (as the subcommands' own refusals), never with a
        # traceback; -v logs the traceback too
        logging.getLogger("cellctl").debug("%s failed", top.command, exc_info=True)
        print(f"cellctl {top.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
