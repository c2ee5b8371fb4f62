"""Grasp-mass histograms: a one-line sparkline for progress bars, a PNG for people."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

BARS = " ▁▂▃▄▅▆▇█"


def sparkline(values: Sequence[float], bins: int = 16) -> str:
    if len(values) < 2:
        return ""
    counts, edges = np.histogram(np.asarray(values, float), bins=bins)
    peak = counts.max() or 1
    bars = "".join(BARS[int(round(c / peak * (len(BARS) - 1)))] for c in counts)
    return f"{edges[0]:.0f}g {bars} {edges[-1]:.0f}g"


def text_histogram(values: Sequence[float], bins: int = 12, width: int = 40) -> list[str]:
    if not len(values):
        return ["(no grasps)"]
    counts, edges = np.histogram(np.asarray(values, float), bins=bins)
    peak = counts.max() or 1
    return [f"{lo:6.1f}–{hi:6.1f} g |{'#' * int(round(c / peak * width)):<{width}}| {c}"
            for lo, hi, c in zip(edges[:-1], edges[1:], counts, strict=True)]


def save_histogram(values: Sequence[float], path: str | Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    data = np.asarray(values, float)
    ax.hist(data, bins=max(5, min(40, len(data) // 8)), color="#8a5a2b", edgecolor="white")
    ax.set_xlabel("grasped mass, g (by the scales)")
    ax.set_ylabel("grasps")
    if len(data):
        title += f"  (n = {len(data)}, {data.mean():.1f} ± {data.std():.1f} g)"
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
