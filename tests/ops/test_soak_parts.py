"""The soak's bookkeeping: fault choice, the store check, the JSON the issue asks for."""

from __future__ import annotations

import random
import sqlite3

from cellctl.ops.soak import (
    ALL_FAULTS,
    KILL_FAULTS,
    SIM_FAULTS,
    SoakResult,
    check_store,
    choose_fault,
)


def make_db(path, rows):
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE samples (id INTEGER PRIMARY KEY, run_id TEXT, cycle INTEGER)")
    con.executemany("INSERT INTO samples (id, run_id, cycle) VALUES (?, ?, ?)", rows)
    con.commit()
    con.close()


def test_every_fault_kind_of_the_issue_is_in_the_catalogue():
    words = {(f.device, f.fault) for f in SIM_FAULTS}
    assert {("scale_a", "unplug"), ("scale_b", "unplug"), ("gripper", "overload"),
            ("gantry", "drive_fault"), ("camera", "nan_storm")} <= words
    assert any(f.fault == "garbage" for f in SIM_FAULTS)
    assert {f.kill for f in KILL_FAULTS} >= {"controller", "scale_a", "gripper", "gantry"}


def test_fault_choice_is_seeded_and_covers_the_catalogue():
    a = [choose_fault(random.Random(3)).name for _ in range(1)]
    b = [choose_fault(random.Random(3)).name for _ in range(1)]
    assert a == b
    rng = random.Random(0)
    seen = {choose_fault(rng).name for _ in range(500)}
    assert seen == {f.name for f in ALL_FAULTS}


def test_check_store_counts_lost_and_doubled_grasps(tmp_path):
    db = tmp_path / "s.db"
    make_db(db, [(1, "r1", 1), (2, "r1", 2), (3, "r1", 2), (4, "r2", 1)])
    rows, lost, dup, integrity = check_store(db, announced={1, 2, 4, 9})
    assert (rows, lost, dup, integrity) == (4, 1, 1, "ok")


def test_check_store_without_a_database_loses_everything(tmp_path):
    assert check_store(tmp_path / "none.db", {1, 2}) == (0, 2, 0, "no database")


def test_the_json_has_exactly_the_issues_keys_first():
    result = SoakResult(cycles=10, faults_injected=2, faults_recovered=2, grasps=10,
                        samples_stored=10, lost=0)
    keys = list(result.as_json())
    assert keys[:6] == ["cycles", "faults_injected", "faults_recovered", "grasps",
                        "samples_stored", "lost"]
    text = "\n".join(result.lines())
    assert "samples stored:   10" in text and "lost:             0" in text
