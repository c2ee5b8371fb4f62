"""The FSM diagram is drawn from the machine's own table; the issue-2 mock demo runs."""

from __future__ import annotations

import io
import shutil
from pathlib import Path

import pytest

from cellctl.controller.diagram import write_diagram
from cellctl.controller.table import STATES, TRANSITIONS

DOCS = Path(__file__).resolve().parents[2] / "docs"


def test_diagram_has_every_state_and_transition(tmp_path):
    written = write_diagram(tmp_path / "fsm")
    dot = (tmp_path / "fsm.dot").read_text()
    for state in STATES:
        assert f"\t{state} [" in dot
    for trigger, _, dest in TRANSITIONS:
        assert f"-> {dest} [label={trigger}]" in dot
    if shutil.which("dot"):
        assert (tmp_path / "fsm.svg").read_text().lstrip().startswith("<?xml")
        assert len(written) == 3


def test_shipped_diagram_matches_the_machine(tmp_path):
    write_diagram(tmp_path / "fsm", formats=())
    shipped = DOCS / "fsm.dot"
    assert shipped.exists(), "run `cellctl diagram --out docs/fsm`"
    assert shipped.read_text() == (tmp_path / "fsm.dot").read_text(), \
        "docs/fsm.dot is out of date: run `cellctl diagram --out docs/fsm`"


@pytest.mark.hub
@pytest.mark.slow
def test_mock_demo_runs_cycles_between_processes(tmp_path):
    from cellctl.mocks.demo import run_mock_demo

    out = io.StringIO()
    summary = run_mock_demo(2, workdir=tmp_path, out=out)
    assert summary["cycles"] == 2 and summary["samples_stored"] == 2
    assert summary["states"].count("WEIGH") == 2 and summary["states"][-1] == "IDLE"
    assert all(10.0 < m < 40.0 for m in summary["masses_g"])
    assert "grasped masses" in out.getvalue()
