"""Find and load the newest model bundle of each food in a directory, and notice new ones."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from models.bundle import META_FILE, Bundle, BundleError, load_bundle

log = logging.getLogger("planner")


@dataclass
class BundleDirectory:
    """`root/*/bundle.json` (or root itself a bundle); per food the newest `created_utc` wins."""

    root: Path
    loaded: dict[str, Bundle] = field(default_factory=dict)
    errors: int = 0
    _seen: dict[Path, float] = field(default_factory=dict)

    def candidates(self) -> list[Path]:
        if (self.root / META_FILE).exists():
            return [self.root]
        return sorted(p.parent for p in self.root.glob(f"*/{META_FILE}"))

    def changed(self) -> bool:
        paths = self.candidates()
        current = {}
        for p in paths:
            try:
                current[p] = (p / META_FILE).stat().st_mtime
            except OSError:
                continue
        return current != self._seen

    def scan(self) -> list[str]:
        """Load what is new or changed; returns the foods whose bundle changed."""
        found: dict[str, Bundle] = {}
        seen: dict[Path, float] = {}
        for path in self.candidates():
            try:
                seen[path] = (path / META_FILE).stat().st_mtime
                previous = next((b for b in self.loaded.values() if b.path == path), None)
                bundle = previous if previous is not None and \
                    self._seen.get(path) == seen[path] else load_bundle(path)
            except (BundleError, OSError) as exc:
                self.errors += 1
                log.error("cannot load model bundle %s: %s", path, exc)
                continue
            best = found.get(bundle.food)
            key = (str(bundle.meta.get("created_utc", "")), str(path))
            if best is None or key > (str(best.meta.get("created_utc", "")), str(best.path)):
                found[bundle.food] = bundle
        self._seen = seen
        changed = [food for food, b in found.items()
                   if food not in self.loaded or self.loaded[food].version != b.version
                   or self.loaded[food].path != b.path]
        for food in changed:
            log.info("serving %s with model %s from %s", food, found[food].version,
                     found[food].path)
        for food in set(self.loaded) - set(found):
            log.warning("the %s bundle disappeared from %s; keeping %s loaded", food, self.root,
                        self.loaded[food].version)
            found[food] = self.loaded[food]
        self.loaded = found
        return changed
