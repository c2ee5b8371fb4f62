"""The process table: validation names the field, expansion follows systemd's rules."""

from __future__ import annotations

import pytest

from cellctl.deploy.processes import (
    ExpansionError,
    ProcessTableError,
    expand,
    load_table,
)


def write(tmp_path, text):
    path = tmp_path / "p.toml"
    path.write_text(text)
    return path


def test_the_shipped_table_loads_and_orders_the_controller_last():
    table = load_table()
    order = [p.name for p in table.start_order("sim")]
    assert order[0] == "sim"
    assert order.index("controller") > max(order.index(n) for n in
                                           ("scale", "gripper", "gantry", "camera", "planner"))
    assert table.processes["scale"].instance_names() == ["scale_a", "scale_b"]


def test_instance_and_settings_expand_like_systemd():
    spec = load_table().processes["scale"]
    argv = spec.command_for("b")
    assert "--id" in argv and argv[argv.index("--id") + 1] == "b"
    env = {"CELLCTL_SCALE_PORT_b": "/dev/pts/7", "CELLCTL_SCALE_BAUD": "2400"}
    expanded = expand(argv, env)
    assert expanded[expanded.index("--port") + 1] == "/dev/pts/7"
    assert spec.health_channel("b") == "HEALTH_SCALE_B"


def test_an_unset_setting_is_named():
    with pytest.raises(ExpansionError, match="CELLCTL_GRIPPER_PORT"):
        expand(["--port", "${CELLCTL_GRIPPER_PORT}"], {})


@pytest.mark.parametrize("body, field", [
    ('[process.x]\ncommand = ["a"]\n', "description"),
    ('[process.x]\ndescription = "d"\ncommand = "a"\n', "command"),
    ('[process.x]\ndescription = "d"\ncommand = ["a"]\nrestart = "sometimes"\n', "restart"),
    ('[process.x]\ndescription = "d"\ncommand = ["a"]\nprofiles = ["moon"]\n', "profile"),
    ('[process.x]\ndescription = "d"\ncommand = ["a"]\nafter = ["y"]\n', "after"),
    ('[process.x]\ndescription = "d"\ncommand = ["a"]\ncolour = 1\n', "colour"),
    ('[process.x]\ndescription = "d"\ncommand = ["a"]\nwatchdog_s = 5\n', "watchdog_s"),
    ('[process.x]\ndescription = "d"\ncommand = ["a", "%i"]\n', "instances"),
    ('[process.x]\ndescription = "d"\ncommand = ["a"]\nrestart_s = -1\n', "restart_s"),
])
def test_bad_tables_name_the_field(tmp_path, body, field):
    with pytest.raises(ProcessTableError, match=field):
        load_table(write(tmp_path, body))


def test_a_start_order_cycle_is_refused(tmp_path):
    body = ('[process.x]\ndescription = "d"\ncommand = ["a"]\nafter = ["y"]\n'
            '[process.y]\ndescription = "d"\ncommand = ["a"]\nafter = ["x"]\n')
    with pytest.raises(ProcessTableError, match="cycle"):
        load_table(write(tmp_path, body))


def test_garbled_toml_is_a_table_error(tmp_path):
    with pytest.raises(ProcessTableError, match="not valid TOML"):
        load_table(write(tmp_path, "[process.x\n"))


def test_the_bridges_read_the_key_from_the_variable_the_controller_reads():
    """One key name: every bridge that moves, actuates or captures something is told, by the table
    that both systemd and the launcher use, to read the variable named in controller.toml."""
    from cellctl.controller.config import load_controller
    from cellctl.deploy.systemd import OPTIONAL_SETTINGS

    key_env = load_controller().key_env
    table = load_table()
    for name in ("scale", "gripper", "gantry", "camera"):
        command = list(table.processes[name].command)
        assert "--key-env" in command, f"{name} is not told which variable holds the key"
        assert command[command.index("--key-env") + 1] == key_env, name
    assert key_env in {setting for setting, _ in OPTIONAL_SETTINGS}   # site.env names it
