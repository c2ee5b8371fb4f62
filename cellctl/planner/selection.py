"""Selection rules: pick one candidate from its scores and the target mass.

Each rule is a small object with `choose(predicted, uncertainty, target_g, window_g, rng)`
(`p-success` also takes the order's `tolerance_pct`); `RULES` says, per rule name, which
rule object and which scores it reads. Adding a rule is one line here and one class if it
is new.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.physics import p_within

# p-success: below this best P(success) the search is widened (the planner), and a model
# whose predictions vary less across the tray than this share of its predictive std is
# "nearly constant": it cannot tell the candidates apart, and a random grasp is chosen
P_USEFUL = 0.2
P_HOPELESS = 0.05
MIN_SPREAD_OF_STD = 0.25
# P(success) equal to the best within float rounding is a tie (e.g. where P saturates at 1).
# Not a wider band: the predictive std grows with the predicted mass, so "the least
# uncertain of the near-best" is the lightest of them, and a band of 0.01 steered the
# choice below the target (docs/models.md, rule p-success)
P_TIE = 1e-12


@dataclass
class Choice:
    index: int
    n_in_window: int
    outside_window: bool     # no candidate within the window: the closest was chosen
    p_success: float = float("nan")
    fallback: str = ""       # why the rule did not take its own best candidate
    low: bool = False        # p-success: no candidate reaches P_USEFUL (widen the search)


def _window(predicted: np.ndarray, target_g: float, window_g: float) -> np.ndarray:
    return np.abs(predicted - target_g) <= window_g


class RandomRule:
    """Uniformly random candidate: the data-collection policy, the null hypothesis."""

    def choose(self, predicted: np.ndarray | None, uncertainty: np.ndarray | None,
               target_g: float, window_g: float, rng: np.random.Generator) -> Choice:
        n = len(predicted) if predicted is not None else 0
        if n == 0:
            raise ValueError("no candidates to choose from")
        index = int(rng.integers(n))
        in_window = int(_window(predicted, target_g, window_g).sum()) \
            if np.all(np.isfinite(predicted)) else 0
        return Choice(index, in_window, False)


class ClosestRule:
    """The candidate whose predicted mass is closest to the target (paper's baseline)."""

    def choose(self, predicted: np.ndarray, uncertainty: np.ndarray | None, target_g: float,
               window_g: float, rng: np.random.Generator) -> Choice:
        if len(predicted) == 0:
            raise ValueError("no candidates to choose from")
        gap = np.abs(predicted - target_g)
        index = int(np.argmin(gap))
        n_in = int((gap <= window_g).sum())
        return Choice(index, n_in, n_in == 0)


class TwoStageRule:
    """Within +-window of the target, the least uncertain; none within: the closest, flagged."""

    def choose(self, predicted: np.ndarray, uncertainty: np.ndarray, target_g: float,
               window_g: float, rng: np.random.Generator) -> Choice:
        if len(predicted) == 0:
            raise ValueError("no candidates to choose from")
        in_window = _window(predicted, target_g, window_g)
        if not in_window.any():
            return Choice(int(np.argmin(np.abs(predicted - target_g))), 0, True)
        idx = np.flatnonzero(in_window)
        return Choice(int(idx[np.argmin(uncertainty[idx])]), int(len(idx)), False)


class PSuccessRule:
    """Maximise P(|m - T| <= tol * T) under the Gaussian predictive N(mean, std^2); ties (P
    equal to the best, `P_TIE`) go to the least uncertain. A nearly constant model gives a
    random candidate; a best P below P_USEFUL is flagged `low` (the planner widens the
    search), below P_HOPELESS a random candidate too: the model sees no match, so its
    ranking says nothing either."""

    uses_tolerance = True
    uses_feedback = True     # the planner's scale feedback corrects its predictive (feedback.py)

    def choose(self, predicted: np.ndarray, uncertainty: np.ndarray, target_g: float,
               window_g: float, rng: np.random.Generator, tolerance_pct: float = 10.0
               ) -> Choice:
        n = len(predicted)
        if n == 0:
            raise ValueError("no candidates to choose from")
        tol = target_g * tolerance_pct / 100.0
        p = p_within(predicted, uncertainty, target_g - tol, target_g + tol)
        n_in = int(_window(predicted, target_g, window_g).sum())
        spread = float(np.std(predicted))
        typical = float(np.median(uncertainty))
        if spread < MIN_SPREAD_OF_STD * typical:
            index = int(rng.integers(n))
            return Choice(index, n_in, n_in == 0, float(p[index]),
                          f"model nearly constant (predictions spread {spread:.2f} g, "
                          f"predictive std {typical:.2f} g): random candidate")
        best = float(p.max())
        if best < P_HOPELESS:
            index = int(rng.integers(n))
            return Choice(index, n_in, n_in == 0, float(p[index]),
                          f"no candidate has a useful P(success) (best {best:.3f} < "
                          f"{P_HOPELESS:g}): random candidate", low=True)
        ties = np.flatnonzero(p >= best - P_TIE)
        index = int(ties[np.argmin(uncertainty[ties])])
        return Choice(index, n_in, n_in == 0, float(p[index]),
                      low=best < P_USEFUL)


@dataclass(frozen=True)
class RuleSpec:
    rule: object
    predicted: str | None        # score name of the mass used for the window / closeness
    uncertainty: str | None      # score name of the uncertainty (two-stage rules)
    kind: str                    # uncertainty_kind reported in plan_response_t
    needs_model: bool
    needs_oracle: bool
    range_check: bool = True     # refuse a target outside the trained masses
    needs_target: bool = True    # False: a collection rule, no target mass (explore)


RULES: dict[str, RuleSpec] = {
    "random": RuleSpec(RandomRule(), "mass", None, "none", False, False),
    "baseline": RuleSpec(ClosestRule(), "mass", None, "none", True, False),
    "ee": RuleSpec(TwoStageRule(), "mass", "ee", "ee", True, False),
    "ee-oof": RuleSpec(TwoStageRule(), "mass", "ee_oof", "ee-oof", True, False),
    "rnd": RuleSpec(TwoStageRule(), "mass", "rnd", "rnd", True, False),
    "p-success": RuleSpec(PSuccessRule(), "pred_mean", "pred_std", "p-success", True, False,
                          range_check=False),
    "oracle": RuleSpec(ClosestRule(), "oracle", None, "none", False, True),
    "oracle-u": RuleSpec(TwoStageRule(), "oracle", "oracle_noise", "oracle", False, True),
}


def _register_explore() -> None:
    from cellctl.planner.explore import ExploreRule  # its scores come from ExploreScorer

    RULES["explore"] = RuleSpec(ExploreRule(), "explore_mass", "explore", "explore", False,
                                False, needs_target=False)


_register_explore()
