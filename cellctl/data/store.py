"""The sample store: one SQLite row per grasp, committed before its cycle counts as done.

WAL mode with synchronous=FULL: a committed sample survives a crash or power loss
at any moment; a grasp in flight is the most that can be lost. (run_id, cycle) is
unique, so a grasp retried after a crash is never stored twice.

The controller never commits inside its control tick: `SampleWriter` owns a connection in
a thread of its own with a bounded queue; WEIGH submits the sample, keeps ticking, and
counts the cycle only once the writer reports the commit durable (or faults with the
writer's reason).
"""

from __future__ import annotations

import hashlib
import logging
import math
import queue
import sqlite3
import threading
import time
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from cellctl.vision.patches import PATCH_SIZE

log = logging.getLogger("store")

SCHEMA_VERSION = 1

SCHEMA = """
CREATE TABLE IF NOT EXISTS samples (
    id             INTEGER PRIMARY KEY AUTOINCREMENT,
    utime          INTEGER NOT NULL,
    food           TEXT    NOT NULL,
    mode           TEXT    NOT NULL,
    run_id         TEXT    NOT NULL,
    cycle          INTEGER NOT NULL,
    pick_tray      INTEGER NOT NULL,
    x_mm           REAL    NOT NULL,
    y_mm           REAL    NOT NULL,
    z_mm           REAL    NOT NULL,
    u_px           REAL    NOT NULL,
    v_px           REAL    NOT NULL,
    pick_delta_g   REAL    NOT NULL,
    place_delta_g  REAL    NOT NULL,
    mass_g         REAL    NOT NULL,
    spill          INTEGER NOT NULL,
    target_g       REAL,
    predicted_g    REAL,
    uncertainty    REAL,
    rule           TEXT    NOT NULL DEFAULT '',
    order_id       TEXT    NOT NULL DEFAULT '',
    mm_per_px      REAL    NOT NULL,
    patch_size     INTEGER NOT NULL,
    patch_rgb_png  BLOB    NOT NULL,
    patch_height   BLOB    NOT NULL,
    UNIQUE (run_id, cycle)
);
CREATE INDEX IF NOT EXISTS samples_food ON samples (food, id);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""

COLUMNS = ("utime", "food", "mode", "run_id", "cycle", "pick_tray", "x_mm", "y_mm", "z_mm",
           "u_px", "v_px", "pick_delta_g", "place_delta_g", "mass_g", "spill", "target_g",
           "predicted_g", "uncertainty", "rule", "order_id", "mm_per_px", "patch_size",
           "patch_rgb_png", "patch_height")


class StoreError(ValueError):
    """A sample that cannot be stored, or a store that cannot be used; the message says why
    (a ValueError: what a user hands over, so `cellctl` answers it in one line)."""


@dataclass
class Sample:
    food: str
    mode: str
    run_id: str
    cycle: int
    pick_tray: int
    x_mm: float
    y_mm: float
    z_mm: float
    u_px: float
    v_px: float
    pick_delta_g: float
    place_delta_g: float
    mass_g: float
    spill: bool
    patch_rgb: np.ndarray
    patch_height: np.ndarray
    mm_per_px: float = 1.0
    target_g: float = math.nan
    predicted_g: float = math.nan
    uncertainty: float = math.nan
    rule: str = ""
    order_id: str = ""
    utime: int = field(default_factory=lambda: int(time.time() * 1e6))
    id: int | None = None

    def validate(self) -> None:
        if self.patch_rgb.shape != (PATCH_SIZE, PATCH_SIZE, 3) or self.patch_rgb.dtype != np.uint8:
            raise StoreError(f"patch_rgb must be {PATCH_SIZE}x{PATCH_SIZE}x3 uint8, "
                             f"got {self.patch_rgb.shape} {self.patch_rgb.dtype}")
        if self.patch_height.shape != (PATCH_SIZE, PATCH_SIZE):
            raise StoreError(f"patch_height must be {PATCH_SIZE}x{PATCH_SIZE}, "
                             f"got {self.patch_height.shape}")
        if not np.all(np.isfinite(self.patch_height)):
            raise StoreError("patch_height has NaN or infinite values: fill the depth first")
        for name in ("x_mm", "y_mm", "z_mm", "pick_delta_g", "place_delta_g", "mass_g"):
            if not math.isfinite(getattr(self, name)):
                raise StoreError(f"{name} must be finite, got {getattr(self, name)}")
        if not self.food or not self.run_id:
            raise StoreError("food and run_id must not be empty")


def _encode(sample: Sample) -> tuple:
    sample.validate()
    ok, png = cv2.imencode(".png", np.ascontiguousarray(sample.patch_rgb[:, :, ::-1]))
    if not ok:
        raise StoreError("could not PNG-encode the RGB patch")
    # level 1: float heights compress to within a tenth of level 6's size at a fifth of
    # its time (1.2 ms against 6 ms a patch), and the commit is on every cycle's path
    height = zlib.compress(np.ascontiguousarray(sample.patch_height, dtype="<f4").tobytes(), 1)

    def opt(value: float) -> float | None:
        return None if value is None or not math.isfinite(value) else float(value)

    return (sample.utime, sample.food, sample.mode, sample.run_id, int(sample.cycle),
            int(sample.pick_tray), float(sample.x_mm), float(sample.y_mm), float(sample.z_mm),
            float(sample.u_px), float(sample.v_px), float(sample.pick_delta_g),
            float(sample.place_delta_g), float(sample.mass_g), int(bool(sample.spill)),
            opt(sample.target_g), opt(sample.predicted_g), opt(sample.uncertainty), sample.rule,
            sample.order_id, float(sample.mm_per_px), PATCH_SIZE, png.tobytes(), height)


def _decode(row: sqlite3.Row) -> Sample:
    size = int(row["patch_size"])
    rgb = cv2.imdecode(np.frombuffer(row["patch_rgb_png"], np.uint8), cv2.IMREAD_COLOR)
    if rgb is None:
        raise StoreError(f"sample {row['id']}: stored RGB patch does not decode")
    height = np.frombuffer(zlib.decompress(row["patch_height"]), "<f4").reshape(size, size)

    def nan(value: float | None) -> float:
        return math.nan if value is None else float(value)

    return Sample(
        food=row["food"], mode=row["mode"], run_id=row["run_id"], cycle=row["cycle"],
        pick_tray=row["pick_tray"], x_mm=row["x_mm"], y_mm=row["y_mm"], z_mm=row["z_mm"],
        u_px=row["u_px"], v_px=row["v_px"], pick_delta_g=row["pick_delta_g"],
        place_delta_g=row["place_delta_g"], mass_g=row["mass_g"], spill=bool(row["spill"]),
        patch_rgb=np.ascontiguousarray(rgb[:, :, ::-1]), patch_height=height.astype(np.float32),
        mm_per_px=row["mm_per_px"], target_g=nan(row["target_g"]),
        predicted_g=nan(row["predicted_g"]), uncertainty=nan(row["uncertainty"]),
        rule=row["rule"], order_id=row["order_id"], utime=row["utime"], id=row["id"],
    )


class SampleStore:
    """Samples of every food in one SQLite file. Safe to open from several processes."""

    def __init__(self, path: str | Path, timeout_s: float = 30.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(str(self.path), timeout=timeout_s, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        try:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(SCHEMA)
            self._db.execute("INSERT OR IGNORE INTO meta (key, value) VALUES "
                             "('schema_version', ?)", (str(SCHEMA_VERSION),))
        except sqlite3.DatabaseError as exc:    # not SQLite, or another program's database
            self._db.close()
            raise StoreError(f"{self.path} is not a usable sample store ({exc})") from exc

    @classmethod
    def existing(cls, path: str | Path, timeout_s: float = 30.0) -> SampleStore:
        """A store to read: refused when there is no file (opening one creates it empty)."""
        if not Path(path).is_file():
            raise StoreError(f"sample store {path} does not exist")
        return cls(path, timeout_s)

    def add(self, sample: Sample) -> int:
        """Store one sample durably and return its id; the same (run_id, cycle) again
        returns the id already stored and writes nothing."""
        values = _encode(sample)
        placeholders = ", ".join("?" for _ in COLUMNS)
        with self._transaction():
            existing = self._db.execute("SELECT id FROM samples WHERE run_id = ? AND cycle = ?",
                                        (sample.run_id, int(sample.cycle))).fetchone()
            if existing is not None:
                sample.id = int(existing["id"])
                return sample.id
            cur = self._db.execute(
                f"INSERT INTO samples ({', '.join(COLUMNS)}) VALUES ({placeholders})", values)
            sample.id = int(cur.lastrowid)
        return sample.id

    def _transaction(self):
        db = self._db

        class _Tx:
            def __enter__(self) -> None:
                db.execute("BEGIN IMMEDIATE")

            def __exit__(self, exc_type, *_: object) -> None:
                db.execute("ROLLBACK" if exc_type else "COMMIT")

        return _Tx()

    def count(self, food: str | None = None) -> int:
        if food is None:
            return int(self._db.execute("SELECT COUNT(*) FROM samples").fetchone()[0])
        return int(self._db.execute("SELECT COUNT(*) FROM samples WHERE food = ?",
                                    (food,)).fetchone()[0])

    def foods(self) -> list[str]:
        return [r[0] for r in self._db.execute("SELECT DISTINCT food FROM samples ORDER BY food")]

    def iter(self, food: str | None = None, limit: int | None = None, offset: int = 0,
             mode: str | None = None) -> Iterator[Sample]:
        clauses, params = [], []
        if food is not None:
            clauses.append("food = ?")
            params.append(food)
        if mode is not None:
            clauses.append("mode = ?")
            params.append(mode)
        where = f"WHERE {' AND '.join(clauses)}" if clauses else ""
        sql = f"SELECT * FROM samples {where} ORDER BY id LIMIT ? OFFSET ?"
        params += [-1 if limit is None else int(limit), int(offset)]
        for row in self._db.execute(sql, params):
            yield _decode(row)

    def load(self, food: str | None = None, limit: int | None = None, offset: int = 0,
             mode: str | None = None) -> list[Sample]:
        return list(self.iter(food, limit, offset, mode))

    def get(self, sample_id: int) -> Sample:
        row = self._db.execute("SELECT * FROM samples WHERE id = ?", (sample_id,)).fetchone()
        if row is None:
            raise KeyError(f"no sample with id {sample_id}")
        return _decode(row)

    def arrays(self, food: str, limit: int | None = None, offset: int = 0,
               mode: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        samples = self.load(food, limit, offset, mode)
        if not samples:
            empty = np.zeros((0, PATCH_SIZE, PATCH_SIZE), np.float32)
            return np.zeros((0, PATCH_SIZE, PATCH_SIZE, 3), np.uint8), empty, np.zeros(0)
        rgb = np.stack([s.patch_rgb for s in samples])
        height = np.stack([s.patch_height for s in samples]).astype(np.float32)
        mass = np.array([s.mass_g for s in samples], dtype=np.float64)
        return rgb, height, mass

    def ids(self, food: str | None = None) -> list[int]:
        if food is None:
            return [r[0] for r in self._db.execute("SELECT id FROM samples ORDER BY id")]
        return [r[0] for r in self._db.execute("SELECT id FROM samples WHERE food = ? ORDER BY id",
                                               (food,))]

    def dataset_hash(self, ids: Iterable[int]) -> str:
        """A content hash of the given samples (labels and patches), for model bundles."""
        digest = hashlib.sha256()
        for sample_id in ids:
            row = self._db.execute("SELECT mass_g, patch_rgb_png, patch_height FROM samples "
                                   "WHERE id = ?", (int(sample_id),)).fetchone()
            if row is None:
                raise KeyError(f"no sample with id {sample_id}")
            digest.update(repr(float(row[0])).encode())
            digest.update(row[1])
            digest.update(row[2])
        return digest.hexdigest()[:16]

    def integrity_check(self) -> str:
        """SQLite's own check: 'ok' when the file is sound."""
        return str(self._db.execute("PRAGMA integrity_check").fetchone()[0])

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> SampleStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PendingSample:
    """A sample handed to a SampleWriter: `done` once committed (sample_id) or failed
    (error, in words)."""

    def __init__(self, sample: Sample) -> None:
        self.sample = sample
        self.sample_id: int | None = None
        self.error = ""
        self._done = threading.Event()

    @property
    def done(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout_s: float | None = None) -> bool:
        return self._done.wait(timeout_s)

    def _finish(self, sample_id: int | None, error: str = "") -> None:
        self.sample_id, self.error = sample_id, error
        self._done.set()


class SampleWriter:
    """Commits samples from a thread of its own, so that the caller never waits on the disk.

    submit() returns at once: a PendingSample, or None when `max_queue` samples are
    already waiting (the caller tries again on its next tick). The thread opens its own
    connection on demand and ends after `idle_s` without work.
    """

    def __init__(self, path: str | Path, max_queue: int = 4, idle_s: float = 5.0) -> None:
        self.path = Path(path)
        self.idle_s = idle_s
        self._queue: queue.Queue[PendingSample] = queue.Queue(maxsize=max_queue)
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self.committed = 0
        self.failed = 0

    def submit(self, sample: Sample) -> PendingSample | None:
        pending = PendingSample(sample)
        try:
            self._queue.put_nowait(pending)
        except queue.Full:
            return None
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="sample-writer",
                                                daemon=True)
                self._thread.start()
        return pending

    def _run(self) -> None:
        store: SampleStore | None = None
        try:
            while True:
                try:
                    pending = self._queue.get(timeout=self.idle_s)
                except queue.Empty:
                    with self._lock:
                        if self._queue.empty():
                            self._thread = None
                            return
                    continue
                try:
                    if store is None:
                        store = SampleStore(self.path)
                    pending._finish(store.add(pending.sample))
                    self.committed += 1
                except Exception as exc:  # StoreError, sqlite3, OSError: the caller decides
                    self.failed += 1
                    log.error("could not store the sample of run %s cycle %d: %s",
                              pending.sample.run_id, pending.sample.cycle, exc)
                    pending._finish(None, f"{type(exc).__name__}: {exc}")
                    if store is not None and not isinstance(exc, StoreError):
                        store.close()            # reopen on the next sample
                        store = None
        finally:
            if store is not None:
                store.close()
