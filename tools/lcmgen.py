"""Generate cellctl.msgs (Python) from lcmtypes/*.lcm with the lcm-gen of the lcm wheel.

`python tools/lcmgen.py` rewrites cellctl/msgs/; `python tools/lcmgen.py --check` exits 1
when the committed code differs from what lcm-gen makes of the .lcm files.
"""

from __future__ import annotations

import argparse
import filecmp
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LCM_DIR = ROOT / "lcmtypes"
OUT_DIR = ROOT / "cellctl" / "msgs"
PACKAGE_PREFIX = "cellctl"


def lcm_gen_binary() -> str:
    import lcm

    candidate = Path(lcm.__file__).resolve().parent.parent / "bin" / "lcm-gen"
    if candidate.exists():
        return str(candidate)
    found = shutil.which("lcm-gen")
    if not found:
        raise SystemExit("lcm-gen not found: install the lcm wheel (make venv)")
    return found


def generate(dest: Path) -> Path:
    sources = sorted(str(p) for p in LCM_DIR.glob("*.lcm"))
    subprocess.run(
        [lcm_gen_binary(), "--python", "--ppath", str(dest), "--package-prefix", PACKAGE_PREFIX,
         *sources],
        check=True,
    )
    return dest / PACKAGE_PREFIX / "msgs"


def differences(generated: Path, committed: Path) -> list[str]:
    if not committed.exists():
        return [f"{committed} is missing"]
    cmp = filecmp.dircmp(generated, committed, ignore=["__pycache__"])
    problems = [f"missing from {committed.name}: {n}" for n in cmp.left_only]
    problems += [f"not generated from any .lcm: {n}" for n in cmp.right_only]
    problems += [
        f"differs from lcm-gen output: {n}"
        for n in cmp.common_files
        if (generated / n).read_bytes() != (committed / n).read_bytes()
    ]
    return problems


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        generated = generate(Path(tmp))
        if args.check:
            problems = differences(generated, OUT_DIR)
            for problem in problems:
                print(problem, file=sys.stderr)
            if problems:
                print("cellctl/msgs is out of step with lcmtypes/: run `make lcmtypes`",
                      file=sys.stderr)
            return 1 if problems else 0
        if OUT_DIR.exists():
            shutil.rmtree(OUT_DIR)
        shutil.copytree(generated, OUT_DIR)
    print(f"generated {len(list(OUT_DIR.glob('*_t.py')))} message types into {OUT_DIR}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
