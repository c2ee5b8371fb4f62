"""Scorers: give every candidate a predicted mass and, where the rule needs one, an uncertainty.

Swappable behind one call, `score(ctx, candidates) -> ScoreSet`, as gqcnn swaps its quality
functions: the dense and the per-patch model scorer (tested equal), and the oracle scorer
that asks the simulator for the noise-free expected mass and the true noise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cellctl.planner.candidates import Candidates
from models.estimator import ModelSet, Scores

# Oracle: (pick_tray, x_mm, y_mm) -> (expected_g, noise_std_g)
OracleFn = Callable[[int, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass
class ScoreContext:
    rgb: np.ndarray          # H x W x 3 uint8
    height: np.ndarray       # H x W float32 mm, holes filled
    px_to_mm: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
    pick_tray: int = 0


@dataclass
class ScoreSet:
    """Per-candidate arrays by name: 'mass', 'ee', 'ee_oof', 'rnd', 'prior', 'pred_mean',
    'pred_std', 'oracle', 'oracle_noise'."""

    values: dict[str, np.ndarray]

    def get(self, name: str) -> np.ndarray:
        return self.values[name]


class ModelScorer:
    """Mass, EE, EE-OOF and RND for every candidate, densely (default) or per patch."""

    def __init__(self, models: ModelSet, dense: bool = True) -> None:
        self.models = models
        self.dense = dense and models.dense_capable

    def scores(self, ctx: ScoreContext, cands: Candidates,
               want: set[str] | None = None) -> Scores:
        if self.dense:
            return self.models.dense_scores(ctx.rgb, ctx.height, cands.u, cands.v, want)
        return self.models.patch_scores_at(ctx.rgb, ctx.height, cands.u, cands.v)

    def score(self, ctx: ScoreContext, cands: Candidates,
              want: set[str] | None = None) -> ScoreSet:
        """want: the score names the rule reads (None: all); the dense path skips the rest."""
        s = self.scores(ctx, cands, want)
        values = {"mass": s.mass}
        for name in ("ee", "ee_oof", "rnd"):      # None: not computed (want)
            if getattr(s, name) is not None:
                values[name] = getattr(s, name)
        if s.pred_mean is not None:   # the prior + correction model (rule p-success)
            values.update({"prior": s.prior, "pred_mean": s.pred_mean,
                           "pred_std": s.pred_std})
        return ScoreSet(values)


class OracleScorer:
    """The simulator's noise-free expected mass and aleatoric noise (simulation only)."""

    def __init__(self, oracle: OracleFn) -> None:
        self.oracle = oracle

    def score(self, ctx: ScoreContext, cands: Candidates) -> ScoreSet:
        x, y = ctx.px_to_mm(cands.u.astype(np.float64), cands.v.astype(np.float64))
        expected, noise = self.oracle(ctx.pick_tray, np.asarray(x), np.asarray(y))
        expected, noise = np.asarray(expected, np.float64), np.asarray(noise, np.float64)
        if expected.shape != (len(cands),) or noise.shape != (len(cands),):
            raise ValueError(f"the oracle answered {expected.size} values for {len(cands)} "
                             "candidates")
        return ScoreSet({"oracle": expected, "oracle_noise": noise})
