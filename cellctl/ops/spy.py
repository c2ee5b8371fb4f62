"""`cellctl spy` / `make spy`: a jar of every message type, then lcm-spy on the cell's bus.

lcm-spy decodes a channel only when a class with the message's fingerprint is on its
classpath. We build that jar from the same `lcmtypes/*.lcm` the Python code is
generated from: `lcm-gen --java` (the lcm wheel's), `javac` against the wheel's
lcm.jar, `jar`. `cellctl spy --check` compiles a tiny Java program that prints each
class's LCM_FINGERPRINT and compares it with the Python type's.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cellctl.bus.hub import lcm_jar

log = logging.getLogger("spy")

ROOT = Path(__file__).resolve().parents[2]
LCM_DIR = ROOT / "lcmtypes"
BUILD_DIR = ROOT / "build" / "lcm-java"
JAR_NAME = "cellctl_msgs.jar"
JAVA_PACKAGE = "msgs"  # the `package` of every .lcm file

FINGERPRINT_DUMP = """\
public class FingerprintDump {
    public static void main(String[] args) throws Exception {
        for (String name : args) {
            Class<?> c = Class.forName(name);
            System.out.println(name + " " + c.getField("LCM_FINGERPRINT").getLong(null));
        }
    }
}
"""


class SpyError(RuntimeError):
    """A tool is missing or a build step failed; the message says which and how to fix it."""


def _tool(name: str, hint: str) -> str:
    found = shutil.which(name)
    if not found:
        raise SpyError(f"{name} not found on PATH: {hint}")
    return found


def lcm_gen() -> str:
    import lcm

    candidate = Path(lcm.__file__).resolve().parent.parent / "bin" / "lcm-gen"
    return str(candidate) if candidate.exists() else _tool("lcm-gen", "reinstall the lcm wheel")


def lcm_spy_script() -> str:
    import lcm

    candidate = Path(lcm.__file__).resolve().parent.parent / "bin" / "lcm-spy"
    return str(candidate) if candidate.exists() else _tool("lcm-spy", "reinstall the lcm wheel")


def type_names(lcm_dir: Path = LCM_DIR) -> list[str]:
    """One struct per file, named after the file."""
    return sorted(p.stem for p in lcm_dir.glob("*.lcm"))


def _run(cmd: list[str], what: str) -> None:
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise SpyError(f"{what} failed ({result.returncode}):\n{result.stdout}{result.stderr}")


def build_jar(out_dir: Path = BUILD_DIR, lcm_dir: Path = LCM_DIR, force: bool = False) -> Path:
    """Build (or reuse, when newer than every .lcm file) the jar of every message type."""
    jar = out_dir / JAR_NAME
    sources = sorted(lcm_dir.glob("*.lcm"))
    if not sources:
        raise SpyError(f"no .lcm files in {lcm_dir}")
    newest = max(p.stat().st_mtime for p in sources)
    if jar.exists() and jar.stat().st_mtime >= newest and not force:
        return jar
    javac = _tool("javac", "install a JDK (make system-deps installs default-jdk-headless)")
    jar_tool = _tool("jar", "install a JDK (make system-deps installs default-jdk-headless)")
    src, classes = out_dir / "src", out_dir / "classes"
    for d in (src, classes):
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir(parents=True)
    _run([lcm_gen(), "--java", "--jpath", str(src), *map(str, sources)], "lcm-gen --java")
    java_files = sorted(str(p) for p in src.rglob("*.java"))
    _run([javac, "-nowarn", "-cp", str(lcm_jar()), "-d", str(classes), *java_files], "javac")
    tmp = jar.with_suffix(".tmp")
    _run([jar_tool, "cf", str(tmp), "-C", str(classes), "."], "jar")
    os.replace(tmp, jar)
    log.info("built %s with %d message types", jar, len(java_files))
    return jar


def java_fingerprints(jar: Path, names: list[str]) -> dict[str, int]:
    """LCM_FINGERPRINT of each named type as the Java classes in the jar have it."""
    javac = _tool("javac", "install a JDK")
    java = _tool("java", "install a Java runtime")
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / "FingerprintDump.java"
        source.write_text(FINGERPRINT_DUMP)
        _run([javac, "-d", tmp, str(source)], "javac FingerprintDump")
        classpath = os.pathsep.join([tmp, str(jar), str(lcm_jar())])
        result = subprocess.run([java, "-cp", classpath, "FingerprintDump",
                                 *[f"{JAVA_PACKAGE}.{n}" for n in names]],
                                capture_output=True, text=True)
        if result.returncode != 0:
            raise SpyError(f"reading fingerprints from {jar} failed:\n{result.stderr}")
    out = {}
    for line in result.stdout.splitlines():
        name, value = line.split()
        out[name.removeprefix(JAVA_PACKAGE + ".")] = int(value)
    return out


def python_fingerprint(name: str) -> int:
    cls = getattr(importlib.import_module(f"cellctl.msgs.{name}"), name)
    return struct.unpack(">q", cls._get_packed_fingerprint())[0]


def check_jar(jar: Path) -> list[str]:
    """Types whose fingerprint differs between the jar and cellctl.msgs, in words."""
    names = type_names()
    java = java_fingerprints(jar, names)
    problems = []
    for name in names:
        py = python_fingerprint(name)
        if name not in java:
            problems.append(f"{name}: not in {jar.name}")
        elif java[name] != py:
            problems.append(f"{name}: jar has {java[name]:#x}, Python has {py:#x}")
    return problems


def spy_command(jar: Path, url: str) -> tuple[list[str], dict[str, str]]:
    env = dict(os.environ)
    env["CLASSPATH"] = os.pathsep.join(p for p in (str(jar), env.get("CLASSPATH", "")) if p)
    return [lcm_spy_script(), f"--lcm-url={url}"], env


def screenshot(jar: Path, url: str, png: Path, seconds: float = 6.0) -> Path:
    """Run lcm-spy under Xvfb on url for `seconds`, then save the screen as a PNG."""
    xvfb = _tool("Xvfb", "apt-get install xvfb")
    grab = _tool("import", "apt-get install imagemagick")
    # -displayfd: Xvfb picks a free display number and writes it to the pipe when ready
    read_fd, write_fd = os.pipe()
    server = subprocess.Popen([xvfb, "-displayfd", str(write_fd), "-screen", "0",
                               "1000x420x24", "-nolisten", "tcp"], pass_fds=(write_fd,),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_fd)
    spy = None
    try:
        with os.fdopen(read_fd) as pipe:
            number = pipe.readline().strip()
        if not number.isdigit():
            raise SpyError("Xvfb did not start (no display number on -displayfd)")
        display = f":{number}"
        cmd, env = spy_command(jar, url)
        env["DISPLAY"] = display
        spy = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
        time.sleep(seconds)
        png.parent.mkdir(parents=True, exist_ok=True)
        _run([grab, "-display", display, "-window", "root", "-crop", "800x330+0+0",
              str(png)], "screen grab")
    finally:
        for proc in (spy, server):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    return png


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", default=os.environ.get("LCM_DEFAULT_URL", ""),
                        help="LCM URL of the cell (default $LCM_DEFAULT_URL)")
    parser.add_argument("--build-only", action="store_true", help="build the jar and stop")
    parser.add_argument("--check", action="store_true",
                        help="build, then compare every type's fingerprint with Python's")
    parser.add_argument("--out", type=Path, default=BUILD_DIR, help="build directory")
    parser.add_argument("--force", action="store_true", help="rebuild even if up to date")
    parser.add_argument("--screenshot", type=Path, metavar="PNG",
                        help="run lcm-spy under Xvfb for --seconds and save the screen")
    parser.add_argument("--seconds", type=float, default=6.0)


def run(args: argparse.Namespace) -> int:
    try:
        jar = build_jar(args.out, force=args.force)
        print(f"message jar: {jar}")
        if args.check:
            problems = check_jar(jar)
            for problem in problems:
                print(problem, file=sys.stderr)
            print(f"{len(type_names()) - len(problems)} of {len(type_names())} types match")
            return 1 if problems else 0
        if args.build_only:
            return 0
        if not args.url:
            print("spy: no LCM URL: pass --url or set LCM_DEFAULT_URL "
                  "(`cellctl launch --sim` prints it)", file=sys.stderr)
            return 2
        if args.screenshot:
            print(f"saved {screenshot(jar, args.url, args.screenshot, args.seconds)}")
            return 0
        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            log.warning("no DISPLAY: lcm-spy is a GUI; run it under X11 or xvfb-run")
        cmd, env = spy_command(jar, args.url)
        log.info("launching lcm-spy on %s", args.url)
        return subprocess.call(cmd, env=env)
    except SpyError as exc:
        print(f"spy: {exc}", file=sys.stderr)
        return 1
