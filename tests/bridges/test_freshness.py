"""Device commands are acted on only while fresh and only once (issue 7.3)."""

from __future__ import annotations

import pytest

from firmware_bridge.freshness import FreshCommands

NOW = 1_800_000_000.0


def clock():
    t = {"now": NOW}
    return t, (lambda: t["now"])


def started_at(t, wall, at: float) -> FreshCommands:
    """A checker whose bridge started at `at`, with the clock then set back to NOW."""
    t["now"] = at
    fresh = FreshCommands(5.0, wall)
    t["now"] = NOW
    return fresh


def test_fresh_new_commands_pass_old_future_and_repeated_ones_do_not():
    t, wall = clock()
    fresh = started_at(t, wall, NOW - 60.0)
    assert fresh.check(int(NOW * 1e6), 1) == ""
    assert fresh.check(int(NOW * 1e6), 2) == ""                       # another seq
    assert fresh.check(int((NOW - 1) * 1e6), 1) == ""                 # another time
    assert "already accepted" in fresh.check(int(NOW * 1e6), 1)
    assert "outside the 5 s window" in fresh.check(int((NOW - 6) * 1e6), 3)
    assert "outside the 5 s window" in fresh.check(int((NOW + 6) * 1e6), 3)
    assert "outside" in fresh.check(0, 4)
    assert fresh.refused == 4


def test_remembered_keys_are_forgotten_once_they_could_only_be_stale():
    t, wall = clock()
    fresh = started_at(t, wall, NOW - 60.0)
    for seq in range(100):
        assert fresh.check(int(NOW * 1e6), seq) == ""
    t["now"] = NOW + 11.0
    assert "outside" in fresh.check(int(NOW * 1e6), 0)
    assert fresh.check(int(t["now"] * 1e6), 0) == ""
    assert len(fresh._keys) == 1


def test_a_restarted_bridge_refuses_what_was_sent_to_its_previous_run():
    t, wall = clock()
    before = started_at(t, wall, NOW - 60.0)
    recorded = [(int((NOW - 0.5) * 1e6), 7), (int((NOW - 0.1) * 1e6), 8)]
    assert [before.check(*c) for c in recorded] == ["", ""]
    after = FreshCommands(5.0, wall)            # the bridge restarts at NOW and forgets
    reasons = [after.check(*c) for c in recorded]
    assert all("before this bridge started" in r and "restart" in r for r in reasons)
    assert after.refused == 2
    t["now"] = NOW + 0.2
    assert after.check(int(t["now"] * 1e6), 1) == ""     # what the controller sends now


@pytest.mark.parametrize("window", [0.0, -1.0, float("nan"), float("inf")])
def test_a_nonsense_window_is_refused(window):
    with pytest.raises(ValueError, match="positive number of seconds"):
        FreshCommands(window)
