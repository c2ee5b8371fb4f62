"""The generated message code is in step with lcmtypes/*.lcm, and every type round-trips."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LCM_FILES = sorted((ROOT / "lcmtypes").glob("*.lcm"))


def test_generated_code_matches_definitions() -> None:
    result = subprocess.run([sys.executable, str(ROOT / "tools" / "lcmgen.py"), "--check"],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_drift_is_detected(tmp_path: Path) -> None:
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        lcmgen = importlib.import_module("lcmgen")
    finally:
        sys.path.pop(0)
    generated = lcmgen.generate(tmp_path)
    stale = tmp_path / "stale"
    stale.mkdir()
    for f in generated.glob("*.py"):
        (stale / f.name).write_bytes(f.read_bytes())
    (stale / "cell_state_t.py").write_text("# edited by hand\n")
    assert any("cell_state_t.py" in p for p in lcmgen.differences(generated, stale))


@pytest.mark.parametrize("lcm_file", LCM_FILES, ids=[p.stem for p in LCM_FILES])
def test_one_struct_per_file_with_utime_first(lcm_file: Path) -> None:
    text = lcm_file.read_text()
    assert text.count("struct ") == 1
    assert "package msgs;" in text
    body = text.split("{", 1)[1]
    first_field = next(line.strip() for line in body.splitlines()
                       if line.strip() and not line.strip().startswith("//"))
    assert first_field == "int64_t utime;"
    module = importlib.import_module(f"cellctl.msgs.{lcm_file.stem}")
    msg_type = getattr(module, lcm_file.stem)
    msg = msg_type()
    assert msg_type.decode(msg.encode()).encode() == msg.encode()
