"""The sample store keeps every committed sample, once, intact."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from cellctl.data.store import Sample, SampleStore, StoreError


def make_sample(cycle: int, run_id: str = "run-1", food: str = "coffee") -> Sample:
    rng = np.random.default_rng(cycle)
    return Sample(
        food=food, mode="collect", run_id=run_id, cycle=cycle, pick_tray=cycle % 2,
        x_mm=100.0 + cycle, y_mm=200.0, z_mm=40.0, u_px=100.0 + cycle, v_px=200.0,
        pick_delta_g=21.0 + cycle, place_delta_g=21.0 + cycle, mass_g=21.0 + cycle, spill=False,
        patch_rgb=rng.integers(0, 255, (150, 150, 3), dtype=np.uint8),
        patch_height=rng.normal(60, 5, (150, 150)).astype(np.float32),
    )


def test_round_trip_is_exact(tmp_path: Path) -> None:
    store = SampleStore(tmp_path / "s.db")
    original = make_sample(3)
    sample_id = store.add(original)
    loaded = store.get(sample_id)
    assert np.array_equal(loaded.patch_rgb, original.patch_rgb)
    assert np.array_equal(loaded.patch_height, original.patch_height)
    assert loaded.mass_g == original.mass_g and loaded.cycle == 3
    assert math.isnan(loaded.target_g)
    assert store.integrity_check() == "ok"


def test_same_grasp_is_stored_once(tmp_path: Path) -> None:
    store = SampleStore(tmp_path / "s.db")
    first = store.add(make_sample(1))
    again = store.add(make_sample(1))
    assert first == again
    assert store.count() == 1
    store.add(make_sample(1, run_id="run-2"))
    assert store.count() == 2


def test_invalid_sample_is_refused_and_nothing_written(tmp_path: Path) -> None:
    store = SampleStore(tmp_path / "s.db")
    bad = make_sample(1)
    bad.patch_height[0, 0] = np.nan
    with pytest.raises(StoreError, match="NaN"):
        store.add(bad)
    wrong = make_sample(2)
    wrong.patch_rgb = wrong.patch_rgb[:100]
    with pytest.raises(StoreError, match="patch_rgb"):
        store.add(wrong)
    assert store.count() == 0


def test_arrays_and_hash(tmp_path: Path) -> None:
    store = SampleStore(tmp_path / "s.db")
    for cycle in range(5):
        store.add(make_sample(cycle))
    store.add(make_sample(0, run_id="r", food="rice"))
    rgb, height, mass = store.arrays("coffee", limit=3)
    assert rgb.shape == (3, 150, 150, 3) and height.shape == (3, 150, 150)
    assert list(mass) == [21.0, 22.0, 23.0]
    ids = store.ids("coffee")
    assert store.dataset_hash(ids[:3]) == store.dataset_hash(ids[:3])
    assert store.dataset_hash(ids[:3]) != store.dataset_hash(ids[1:4])


def _writer(path: str, ready) -> None:
    store = SampleStore(path)
    cycle = 0
    while True:
        store.add(make_sample(cycle))
        cycle += 1
        if cycle == 5:
            ready.set()


def test_kill_during_writes_loses_nothing_committed(tmp_path: Path) -> None:
    path = str(tmp_path / "s.db")
    ready = mp.get_context("fork").Event()
    proc = mp.get_context("fork").Process(target=_writer, args=(path, ready))
    proc.start()
    assert ready.wait(30)
    time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    store = SampleStore(path)
    assert store.integrity_check() == "ok"
    cycles = [s.cycle for s in store.iter()]
    assert cycles == list(range(len(cycles))) and len(cycles) >= 5
    for sample in store.iter():
        assert sample.patch_height.shape == (150, 150)


def test_the_writer_commits_off_the_callers_thread_and_reports_each_sample(tmp_path: Path) -> None:
    from cellctl.data.store import SampleWriter

    writer = SampleWriter(tmp_path / "s.db", max_queue=2, idle_s=0.2)
    first = writer.submit(make_sample(1))
    assert first is not None and first.wait(10) and first.error == ""
    assert first.sample_id is not None
    bad = make_sample(2)
    bad.mass_g = math.nan                          # refused by the store: reported, not raised
    pending = writer.submit(bad)
    assert pending is not None and pending.wait(10)
    assert pending.sample_id is None and "mass_g must be finite" in pending.error
    again = writer.submit(make_sample(1))          # the same (run_id, cycle): stored once
    assert again is not None and again.wait(10) and again.sample_id == first.sample_id
    with SampleStore(tmp_path / "s.db") as store:
        assert store.count() == 1


def test_the_writers_queue_is_bounded(tmp_path: Path, monkeypatch) -> None:
    from cellctl.data import store as store_mod

    gate = __import__("threading").Event()
    real_add = store_mod.SampleStore.add

    def slow_add(self, sample):
        gate.wait(10)
        return real_add(self, sample)

    monkeypatch.setattr(store_mod.SampleStore, "add", slow_add)
    writer = store_mod.SampleWriter(tmp_path / "s.db", max_queue=2)
    accepted = [writer.submit(make_sample(i)) for i in range(6)]
    assert accepted.count(None) >= 3               # full: the caller tries again later
    gate.set()
    assert all(p.wait(10) and not p.error for p in accepted if p is not None)


def test_a_store_to_read_is_refused_when_missing_and_not_created(tmp_path):
    path = tmp_path / "nothing.sqlite"
    with pytest.raises(StoreError, match="does not exist"):
        SampleStore.existing(path)
    assert not path.exists()
    SampleStore(path).close()
    with SampleStore.existing(path) as store:
        assert store.count() == 0
