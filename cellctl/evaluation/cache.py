"""Resumable runs: every finished cell is one JSON file, written atomically; a run that
finds a file with the same fingerprint reuses it instead of recomputing.

Layout under the work directory:

    <food>/seed<k>/samples.sqlite            the 1300 collected samples (SampleStore)
    <food>/seed<k>/collection.json           collection summary (written last)
    <food>/seed<k>/plant_after_collect.pkl   the plant's state after collection
    <food>/seed<k>/bundles/n<size>/          trained model bundle per dataset size
    <food>/seed<k>/cells/<method>/n<size>/<target_label>.json   one finished cell
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any


def fingerprint(config: dict[str, Any]) -> str:
    """A short stable hash of everything that determines a cell's outcome."""
    blob = json.dumps(config, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def atomic_write_json(path: Path, data: Any) -> None:
    """Write JSON so that a crash leaves either the old file or the new one, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as fh:
        json.dump(data, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_json(path: Path) -> Any | None:
    """The file's JSON, or None when it is missing or unreadable (a torn write)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


class RunLayout:
    """Paths of one evaluation work directory."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def seed_dir(self, food: str, seed: int) -> Path:
        return self.root / food / f"seed{seed}"

    def samples_db(self, food: str, seed: int) -> Path:
        return self.seed_dir(food, seed) / "samples.sqlite"

    def collection_summary(self, food: str, seed: int) -> Path:
        return self.seed_dir(food, seed) / "collection.json"

    def plant_state(self, food: str, seed: int) -> Path:
        return self.seed_dir(food, seed) / "plant_after_collect.pkl"

    def bundle_dir(self, food: str, seed: int, size: int, subsets: str = "first") -> Path:
        name = "bundles" if subsets == "first" else f"bundles_{subsets}"
        return self.seed_dir(food, seed) / name / f"n{size}"

    def cell_file(self, food: str, seed: int, method: str, size: int, target_label: str) -> Path:
        safe = target_label.replace("+", "plus").replace("-", "minus")
        return self.seed_dir(food, seed) / "cells" / method / f"n{size}" / f"{safe}.json"
