"""lcm-spy: the jar of message types decodes exactly what the Python code sends."""

from __future__ import annotations

import importlib
import shutil
import threading

import numpy as np
import pytest

from cellctl.ops import spy

pytestmark = pytest.mark.skipif(shutil.which("javac") is None, reason="needs a JDK (javac)")


@pytest.fixture(scope="module")
def jar(tmp_path_factory):
    return spy.build_jar(tmp_path_factory.mktemp("jar"), force=True)


def test_every_type_in_the_jar_has_the_python_fingerprint(jar):
    names = spy.type_names()
    assert len(names) >= 15
    java = spy.java_fingerprints(jar, names)
    assert set(java) == set(names)
    for name in names:
        assert java[name] == spy.python_fingerprint(name), name
    assert spy.check_jar(jar) == []


def test_a_type_that_drifted_is_caught(tmp_path):
    lcm_dir = tmp_path / "lcm"
    lcm_dir.mkdir()
    source = (spy.LCM_DIR / "order_t.lcm").read_text()
    (lcm_dir / "order_t.lcm").write_text(source.replace("double  target_g;",
                                                        "float   target_g;"))
    drifted = spy.build_jar(tmp_path / "out", lcm_dir=lcm_dir)
    java = spy.java_fingerprints(drifted, ["order_t"])
    assert java["order_t"] != spy.python_fingerprint("order_t")


def test_the_jar_is_reused_until_a_type_changes(jar):
    before = jar.stat().st_mtime_ns
    assert spy.build_jar(jar.parent) == jar
    assert jar.stat().st_mtime_ns == before


@pytest.mark.hub
@pytest.mark.skipif(shutil.which("Xvfb") is None or shutil.which("import") is None,
                    reason="needs Xvfb and ImageMagick's import for the screenshot")
def test_lcm_spy_runs_under_xvfb_on_the_hub(jar, hub, tmp_path):
    import cv2

    from cellctl.bus import Bus

    bus = Bus(hub.url)
    msgs = [getattr(importlib.import_module(f"cellctl.msgs.{n}"), n)()
            for n in spy.type_names()]
    stop = threading.Event()

    def publish():
        while not stop.wait(0.1):
            for msg in msgs:
                bus.publish(type(msg).__name__.upper(), msg)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        png = spy.screenshot(jar, hub.url, tmp_path / "spy.png", seconds=5.0)
    finally:
        stop.set()
        thread.join()
    image = cv2.imread(str(png))
    assert image is not None and image.shape[0] > 100
    # a table of channels, not an empty black screen
    assert float(np.std(image)) > 20
    assert (image > 200).mean() > 0.3
