"""`cellctl order`: the messages it builds are accepted by the controller's replay guard."""

from __future__ import annotations

import time

from cellctl.controller.auth import ReplayGuard
from cellctl.msgs import cell_command_t
from cellctl.ops.send import make_command, make_order


def test_commands_get_growing_seqs_and_a_fresh_timestamp():
    a, b = make_command("start", "collect", 5), make_command("stop")
    assert b.seq > a.seq and a.command == cell_command_t.START and a.cycles == 5
    assert abs(a.utime / 1e6 - time.time()) < 5 and a.signature == ""
    guard = ReplayGuard(None, window_s=30.0)
    assert guard.check(a, time.time()) == "" and guard.check(b, time.time()) == ""
    assert "replayed" in guard.check(a, time.time())


def test_signed_orders_pass_a_keyed_guard_and_tampering_is_caught():
    guard = ReplayGuard(None, window_s=30.0, key="k")
    order = make_order(22.0, 3, "coffee", "ee", key="k", sender="line")
    assert order.signature and guard.check(order, time.time()) == ""
    forged = make_order(22.0, 3, "coffee", "ee", key="k", sender="line")
    forged.target_g = 90.0
    assert guard.check(forged, time.time()) == "bad signature"
    unsigned = make_order(22.0, 3, "coffee", "ee", sender="line")
    assert "unsigned" in guard.check(unsigned, time.time())


def test_the_operator_signs_with_the_variable_the_controller_reads(tmp_path, monkeypatch):
    # a site that renames security.key_env: `cellctl order` and sessions follow it, so
    # their orders pass the controller's guard instead of going out unsigned
    from cellctl.controller.config import DEFAULT_CONTROLLER, load_controller
    from cellctl.ops.send import operator_key

    config = tmp_path / "controller.toml"
    text = DEFAULT_CONTROLLER.read_text()
    config.write_text(text.replace('key_env = "CELLCTL_COMMAND_KEY"', 'key_env = "LINE7_KEY"'))
    assert load_controller(config).key_env == "LINE7_KEY"
    monkeypatch.setenv("CELLCTL_COMMAND_KEY", "not-this-one")
    monkeypatch.setenv("LINE7_KEY", "line-7")
    assert operator_key(str(config)) == "line-7"
    monkeypatch.delenv("CELLCTL_COMMAND_KEY")
    assert operator_key() == ""
