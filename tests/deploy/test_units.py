"""The systemd units: rendered from the process table, verified by systemd-analyze."""

from __future__ import annotations

import configparser
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cellctl.cli import SUBCOMMANDS
from cellctl.deploy import systemd as deploy
from cellctl.deploy.processes import load_table

VENV = Path(sys.executable).parent.parent


def parse_unit(text: str) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(interpolation=None, strict=True)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string(text)
    return parser


def test_repository_units_match_the_process_table():
    rendered = deploy.render_all()
    for rel, content in rendered.items():
        path = deploy.REPO_UNITS_DIR / rel
        assert path.exists(), f"{path} missing: run `cellctl install-systemd --write-repo`"
        assert path.read_text() == content, (
            f"{path} differs from processes.toml: run `cellctl install-systemd --write-repo`")
    on_disk = {str(p.relative_to(deploy.REPO_UNITS_DIR))
               for p in deploy.REPO_UNITS_DIR.rglob("*") if p.is_file()}
    assert on_disk == set(rendered)


def test_one_unit_per_process_and_a_target_grouping_them():
    files = deploy.render_all()
    for name in ("controller", "planner", "gripper", "gantry", "camera", "logger"):
        assert f"cellctl-{name}.service" in files
    assert "cellctl-scale@.service" in files
    target = parse_unit(files["cellctl.target"])
    wants = target["Unit"]["Wants"].split()
    assert "cellctl-scale@a.service" in wants and "cellctl-scale@b.service" in wants
    assert "cellctl-controller.service" in wants and "cellctl-planner.service" in wants
    assert "cellctl-sim.service" not in wants  # the simulator is for development only


@pytest.mark.parametrize("name", ["controller", "planner"])
def test_controller_and_planner_are_notify_with_watchdog(name):
    unit = parse_unit(deploy.render_all()[f"cellctl-{name}.service"])
    assert unit["Service"]["Type"] == "notify"
    assert float(unit["Service"]["WatchdogSec"]) > 0
    assert unit["Service"]["Restart"] in ("on-failure", "always")


def test_every_unit_runs_a_real_subcommand_with_site_settings():
    files = deploy.render_all(venv="/srv/venv")
    defined = set(re.findall(r"^#?([A-Za-z_][A-Za-z0-9_]*)=", files["site.env.example"], re.M))
    for rel, text in files.items():
        if not rel.endswith(".service"):
            continue
        service = parse_unit(text)["Service"]
        assert service["EnvironmentFile"] == deploy.SITE_ENV
        argv = service["ExecStart"].split()
        assert argv[0] == "/srv/venv/bin/cellctl"
        assert argv[1] in SUBCOMMANDS, f"{rel} runs unknown subcommand {argv[1]}"
        used = set(re.findall(r"\$\{([^}]+)\}", service["ExecStart"]))
        for instance in ("a", "b"):
            names = {u.replace("%i", instance) for u in used}
            assert names <= defined, f"{rel}: {names - defined} missing from site.env.example"
        assert "Restart" in service and "RestartSec" in service


def test_sysctl_drop_in_raises_lcm_receive_buffers():
    text = deploy.render_all()[deploy.SYSCTL_NAME]
    values = dict(re.findall(r"^(net\.core\.rmem_(?:max|default)) = (\d+)$", text, re.M))
    assert int(values["net.core.rmem_max"]) >= 2 * 1024 * 1024
    assert int(values["net.core.rmem_default"]) >= 2 * 1024 * 1024


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze missing")
def test_systemd_analyze_verify(tmp_path):
    files = deploy.render_all(venv=str(VENV))
    deploy.install(files, tmp_path / "units", tmp_path / "etc", dry_run=False)
    units = tmp_path / "units"
    shutil.copy(units / "cellctl-scale@.service", units / "cellctl-scale@a.service")
    paths = sorted(str(p) for p in units.iterdir())
    result = subprocess.run(["systemd-analyze", "verify", "--recursive-errors=no", *paths],
                            capture_output=True, text=True, timeout=60)
    ours = [line for line in (result.stdout + result.stderr).splitlines() if "cellctl" in line]
    assert result.returncode == 0, result.stderr
    assert ours == [], "\n".join(ours)


def test_install_keeps_an_existing_site_env(tmp_path):
    site = tmp_path / "etc" / "cellctl" / "site.env"
    site.parent.mkdir(parents=True)
    site.write_text("CELLCTL_FOOD=rice\n")
    deploy.install(deploy.render_all(venv="/v"), tmp_path / "u", tmp_path / "etc", dry_run=False)
    assert site.read_text() == "CELLCTL_FOOD=rice\n"
    assert (tmp_path / "etc" / "cellctl" / "site.env.example").exists()
    assert (tmp_path / "u" / "cellctl.target").exists()


def test_install_dry_run_writes_nothing(tmp_path, capsys):
    from cellctl.cli import main

    assert main(["install-systemd", "--venv", str(VENV), "--dest", str(tmp_path / "u"),
                 "--etc", str(tmp_path / "e"), "--dry-run"]) == 0
    assert not (tmp_path / "u").exists()
    assert "ExecStart=" in capsys.readouterr().out


def test_install_writes_the_venv_into_exec_start(tmp_path):
    from cellctl.cli import main

    assert main(["install-systemd", "--venv", str(VENV), "--dest", str(tmp_path / "u"),
                 "--etc", str(tmp_path / "e")]) == 0
    unit = parse_unit((tmp_path / "u" / "cellctl-controller.service").read_text())
    assert unit["Service"]["ExecStart"].startswith(f"{VENV.resolve()}/bin/cellctl controller")


def test_units_and_launcher_share_command_lines():
    table = load_table()
    files = deploy.render_all(venv="/v", table=table)
    for spec in table.in_profile("line"):
        exec_start = parse_unit(files[spec.unit_name()])["Service"]["ExecStart"]
        assert exec_start == " ".join(["/v/bin/cellctl", *spec.command])
