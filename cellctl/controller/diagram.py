"""`cellctl diagram --out docs/fsm`: draw the controller FSM from the machine's own table.

transitions' GraphMachine is built from the same states and transitions as the running
controller (cellctl.controller.table), so the picture cannot drift from the code.
Writes OUT.dot always, and OUT.svg / OUT.png when Graphviz's `dot` is installed.
"""

from __future__ import annotations

import argparse
import logging
import shutil
from pathlib import Path

from cellctl.controller.table import STATES, transition_dicts

log = logging.getLogger("diagram")


class _Model:
    pass


def build_graph(title: str = "cellctl controller FSM"):
    from transitions.extensions import GraphMachine

    model = _Model()
    GraphMachine(model=model, states=list(STATES), transitions=transition_dicts(),
                 initial="IDLE", auto_transitions=False, title=title, show_conditions=False,
                 graph_engine="graphviz")
    return model.get_graph()  # type: ignore[attr-defined]


def write_diagram(out: str | Path, formats: tuple[str, ...] = ("svg", "png")) -> list[Path]:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    graph = build_graph()
    written = [out.with_suffix(".dot")]
    written[0].write_text(graph.source)
    if shutil.which("dot") is None:
        log.warning("Graphviz `dot` is not installed: wrote %s only (apt-get install graphviz)",
                    written[0])
        return written
    for fmt in formats:
        path = out.with_suffix(f".{fmt}")
        path.write_bytes(graph.pipe(format=fmt))
        written.append(path)
    return written


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="docs/fsm", help="output path without extension")
    parser.add_argument("--format", action="append", choices=("svg", "png", "pdf"),
                        help="image formats (default: svg and png)")


def run(args: argparse.Namespace) -> int:
    for path in write_diagram(args.out, tuple(args.format or ("svg", "png"))):
        print(f"wrote {path}")
    return 0
