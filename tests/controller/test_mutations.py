"""The scripted checks notice a broken machine: each mutation of the transition table makes
the full-cycle / e-stop / reset scenario deviate from what the tests expect."""

from __future__ import annotations

import pytest

import cellctl.controller.machine as machine
from cellctl.controller.table import CYCLE, TRANSITIONS
from cellctl.msgs import cell_command_t

INTACT = ["IDLE", *CYCLE, "HOME", "IDLE", "HOME", "SELECT_TRAY", "CAPTURE", "FILL", "PLAN",
          "PICK", "ESTOP", "IDLE", *CYCLE, "HOME", "IDLE"]


def _mutated(kind: str) -> list[dict[str, object]]:
    table = [list(t) for t in TRANSITIONS]
    for t in table:
        if kind == "place-skips-weigh" and t[0] == "placed":
            t[2] = "HOME"
        if kind == "reset-to-home" and t[0] == "reset":
            t[2] = "HOME"
        if kind == "no-estop-from-pick" and t[0] == "estop":
            t[1] = [s for s in t[1] if s != "PICK"]
        if kind == "weigh-back-to-capture" and t[0] == "weighed":
            t[2] = "CAPTURE"
    return [{"trigger": a, "source": b, "dest": c} for a, b, c in table]


def _scenario(rig) -> list[str]:
    rig.start("collect", 1)
    rig.run_until(lambda: rig.state == "IDLE" and rig.results, 15)
    rig.start("collect", 1)
    rig.run_until(lambda: rig.state == "PICK", 15)
    rig.command(cell_command_t.ESTOP)
    rig.run_for(0.5)
    rig.command(cell_command_t.RESET)
    rig.run_for(0.5)
    rig.start("collect", 1)
    rig.run_until(lambda: rig.state == "IDLE" and len(rig.results) == 2, 15)
    return rig.transitions()


def test_the_intact_machine_passes_the_scenario(make_rig):
    rig = make_rig()
    seq = _scenario(rig)
    assert seq == INTACT


@pytest.mark.parametrize("kind", ["place-skips-weigh", "reset-to-home", "no-estop-from-pick",
                                  "weigh-back-to-capture"])
def test_a_broken_machine_fails_the_scenario(make_rig, monkeypatch, kind):
    monkeypatch.setattr(machine, "transition_dicts", lambda: _mutated(kind))
    rig = make_rig()
    seq = _scenario(rig)
    assert seq != INTACT
