"""Fixtures for the scripted controller tests: the controller and mock cell on memq."""

from __future__ import annotations

import pytest

from cellctl.mocks.rig import Rig
from cellctl.mocks.script import Rule

CYCLE = ["HOME", "SELECT_TRAY", "CAPTURE", "FILL", "PLAN", "PICK", "PLACE", "WEIGH"]


@pytest.fixture
def make_rig(tmp_path):
    """make_rig(rules=[...], config=..., key=..., **world) -> a Rig, settled for 0.3 s."""
    made: list[Rig] = []

    def make(rules: list[Rule] | None = None, **kwargs) -> Rig:
        rig = Rig(tmp_path / f"rig{len(made)}", rules, **kwargs)
        rig.run_for(0.3)
        made.append(rig)
        return rig

    yield make
    for rig in made:
        if rig.controller.cell._store is not None:
            rig.controller.cell._store.close()
