"""`Planner`: candidates -> scorers -> selection rule, in-process.

The planner process (`cellctl planner`) and the evaluation harness both call
`Planner.plan(frame, tray_region, target_g, rule, ...)`. A request it cannot serve raises
`PlanError` with the reason in words; nothing is guessed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cellctl.config.cell import load_cell
from cellctl.planner.candidates import Candidates, candidates_for
from cellctl.planner.feedback import ScaleFeedback
from cellctl.planner.scorers import ModelScorer, OracleFn, OracleScorer, ScoreContext, ScoreSet
from cellctl.planner.selection import RULES
from cellctl.vision.frames import Frame
from cellctl.vision.inputs import fill_remaining_holes
from models.bundle import Bundle
from models.fcn import CENTRE_PX

DEFAULT_WINDOW_G = 0.5
DEFAULT_TOLERANCE_PCT = 10.0
WIDE_STRIDE_PX = 5      # p-success's wider search when no grid point is likely to succeed
REGION_PAD_PX = CENTRE_PX + 5   # image kept around the tray: every candidate's whole patch


class PlanError(ValueError):
    """A plan request that cannot be served; the message says why, for the error reply."""


@dataclass
class Plan:
    u_px: float
    v_px: float
    x_mm: float
    y_mm: float
    predicted_g: float
    uncertainty: float
    uncertainty_kind: str
    n_candidates: int
    n_in_window: int
    outside_window: bool
    model_version: str
    latency_ms: float
    rule: str
    target_g: float
    window_g: float
    candidates: Candidates | None = None
    scores: ScoreSet | None = None
    region: tuple[int, int] = (0, 0)
    extra: dict = field(default_factory=dict)
    predicted_std_g: float = float("nan")
    p_success: float = float("nan")
    fallback: str = ""
    tolerance_pct: float = DEFAULT_TOLERANCE_PCT
    feedback: str = ""       # the scale feedback applied, in words ("" when none)


def tray_corners(tray_region) -> np.ndarray:
    """TrayRegion (cellctl.vision.aruco), or 4 x 2 corners clockwise from top-left."""
    corners = getattr(tray_region, "corners_px", tray_region)
    c = np.asarray(corners, np.float64)
    if c.shape != (4, 2) or not np.all(np.isfinite(c)):
        raise PlanError(f"tray region must be 4 finite (u, v) corners, got shape {c.shape}")
    return c


class Planner:
    def __init__(self, bundles: Mapping[str, Bundle] | None = None, dense: bool = True,
                 edge_margin_mm: float | None = None, oracle: OracleFn | None = None,
                 seed: int = 0, feedback: ScaleFeedback | None = None) -> None:
        self.bundles: dict[str, Bundle] = dict(bundles or {})
        self.dense = dense
        # grasp points stay this far from the walls: the cell file's motion.edge_margin_mm
        # unless the caller says otherwise (the controller's random points use the same)
        self.edge_margin_mm = (load_cell().edge_margin_mm if edge_margin_mm is None
                               else float(edge_margin_mm))
        self.oracle = oracle
        self.rng = np.random.default_rng(seed)
        self._scorers: dict[str, ModelScorer] = {}
        # rules that bring their own scorer (the explore collection rule): rule -> scorer
        # with score(ctx, candidates, food) -> {score name: per-candidate array}
        self.rule_scorers: dict[str, Any] = {}
        # the scales' verdict on recent plans (rules with uses_feedback); None: off
        self.feedback = feedback

    def set_bundle(self, bundle: Bundle) -> None:
        self.bundles[bundle.food] = bundle
        self._scorers.pop(bundle.food, None)
        if self.feedback is not None:
            self.feedback.forget(bundle.food)

    def _bundle(self, food: str | None) -> Bundle | None:
        if food:
            return self.bundles.get(food)
        return next(iter(self.bundles.values())) if len(self.bundles) == 1 else None

    def _scorer(self, bundle: Bundle) -> ModelScorer:
        scorer = self._scorers.get(bundle.food)
        if scorer is None or scorer.models is not bundle.models:
            scorer = self._scorers[bundle.food] = ModelScorer(bundle.models, self.dense)
        return scorer

    def _check(self, rule: str, target_g: float, window_g: float, food: str | None,
               oracle: OracleFn | None) -> tuple[Bundle | None, float]:
        spec = RULES.get(rule)
        if spec is None:
            raise PlanError(f"unknown rule {rule!r}: the rules are {', '.join(RULES)}")
        if not spec.needs_target and rule not in self.rule_scorers:
            raise PlanError(f"rule {rule!r} needs the sample store, and this planner has none "
                            "(cellctl planner --store)")
        if spec.needs_target and (not math.isfinite(target_g) or target_g <= 0):
            raise PlanError(f"target mass {target_g} g is not a positive number")
        if window_g == 0:
            window_g = DEFAULT_WINDOW_G
        if not math.isfinite(window_g) or window_g < 0:
            raise PlanError(f"window {window_g} g is not a positive number")
        bundle = self._bundle(food)
        if spec.needs_model and bundle is None:
            have = ", ".join(sorted(self.bundles)) or "none"
            raise PlanError(f"no model bundle for food {food!r} (loaded: {have})")
        if spec.needs_model and bundle is not None and spec.predicted == "pred_mean" \
                and bundle.models.physics is None:
            raise PlanError(f"rule {rule!r} needs the prior + correction model, and the "
                            f"{bundle.food} bundle ({bundle.version}) has none: retrain it")
        if spec.needs_model and bundle is not None and spec.range_check:
            lo, hi = bundle.mass_range
            if not lo <= target_g <= hi:
                raise PlanError(f"target {target_g:.1f} g is outside {lo:.1f}-{hi:.1f} g, the "
                                f"masses the {bundle.food} model ({bundle.version}) was trained "
                                "on")
        if spec.needs_oracle and oracle is None:
            raise PlanError(f"rule {rule!r} needs the simulator's oracle, and none is connected")
        return bundle, window_g

    def plan(self, frame: Frame, tray_region, target_g: float, rule: str,
             window_g: float = DEFAULT_WINDOW_G, stride_px: int = 0, food: str | None = None,
             pick_tray: int = 0, oracle: OracleFn | None = None,
             rng: np.random.Generator | None = None, keep_scores: bool = False,
             tolerance_pct: float = 0.0) -> Plan:
        """tolerance_pct: the order's tolerance (rule p-success); 0 = DEFAULT_TOLERANCE_PCT."""
        start = time.perf_counter()
        oracle = oracle or self.oracle
        bundle, window_g = self._check(rule, float(target_g), float(window_g), food, oracle)
        tolerance_pct = float(tolerance_pct) or DEFAULT_TOLERANCE_PCT
        if not math.isfinite(tolerance_pct) or not 0 < tolerance_pct <= 100:
            raise PlanError(f"tolerance {tolerance_pct} % is not in (0, 100]")
        spec = RULES[rule]
        rng = rng or self.rng
        corners = tray_corners(tray_region)
        ctx, offset, cands = self._prepare(frame, corners, stride_px, pick_tray)
        values: dict[str, np.ndarray] = {}
        if bundle is not None and (spec.needs_model or keep_scores or rule == "random"):
            want = None if keep_scores else {spec.predicted or "mass", spec.uncertainty or "mass"}
            values.update(self._scorer(bundle).score(ctx, cands, want).values)
        if spec.needs_oracle:
            assert oracle is not None
            try:
                values.update(OracleScorer(oracle).score(ctx, cands).values)
            except (TimeoutError, ValueError) as exc:
                raise PlanError(f"oracle failed: {exc}") from exc
        if rule in self.rule_scorers:
            values.update(self.rule_scorers[rule].score(ctx, cands, food or ""))
        n = len(cands)
        raw_mean, feedback = None, ""
        if (self.feedback is not None and getattr(spec.rule, "uses_feedback", False)
                and bundle is not None and "pred_mean" in values):
            raw_mean = values["pred_mean"]
            corr = self.feedback.correction(food or bundle.food, pick_tray)
            if corr.n:
                values["pred_mean"], values["pred_std"] = corr.apply(raw_mean,
                                                                     values["pred_std"])
                feedback = corr.words(pick_tray)
        predicted = values.get(spec.predicted or "", np.full(n, np.nan))
        uncertainty = values.get(spec.uncertainty or "", np.full(n, np.nan))
        extra = {"tolerance_pct": tolerance_pct} if getattr(spec.rule, "uses_tolerance",
                                                              False) else {}
        choice = spec.rule.choose(predicted, uncertainty, float(target_g), window_g, rng,
                                  **extra)
        if choice.low and stride_px == 0 and bundle is not None:
            # no grid point is likely to succeed: look between them too (4 dense passes);
            # the wider search's own rule decides (and says) whether to fall back further
            best = float(np.nanmax(choice.p_success)) if choice.fallback == "" else None
            wide = self.plan(frame, tray_region, target_g, rule, window_g, WIDE_STRIDE_PX,
                             food, pick_tray, oracle, rng, keep_scores, tolerance_pct)
            grid = f"best P(success) {best:.2f}" if best is not None else "no useful P(success)"
            wide.fallback = (f"{grid} on the grid: widened the search to every "
                             f"{WIDE_STRIDE_PX} px" + (f"; {wide.fallback}" if wide.fallback
                                                       else f" (best there {wide.p_success:.2f})"))
            wide.latency_ms = (time.perf_counter() - start) * 1e3
            return wide
        u = float(cands.u[choice.index] + offset[0])
        v = float(cands.v[choice.index] + offset[1])
        x, y = frame.px_to_mm(u, v)
        if raw_mean is not None:
            self.feedback.planned(food or bundle.food, pick_tray, float(x), float(y),
                                  float(raw_mean[choice.index]))
        return Plan(
            u_px=u, v_px=v, x_mm=float(x), y_mm=float(y),
            predicted_g=float(predicted[choice.index]),
            uncertainty=float(uncertainty[choice.index]), uncertainty_kind=spec.kind,
            n_candidates=n, n_in_window=choice.n_in_window,
            outside_window=choice.outside_window,
            model_version=bundle.version if bundle is not None else "",
            latency_ms=(time.perf_counter() - start) * 1e3, rule=rule, target_g=float(target_g),
            window_g=window_g, candidates=cands if keep_scores else None,
            scores=ScoreSet(values) if keep_scores else None, region=offset,
            predicted_std_g=float(values["pred_std"][choice.index])
            if "pred_std" in values else float("nan"),
            p_success=choice.p_success, fallback=choice.fallback, tolerance_pct=tolerance_pct,
            feedback=feedback)

    def _prepare(self, frame: Frame, corners: np.ndarray, stride_px: int,
                 pick_tray: int) -> tuple[ScoreContext, tuple[int, int], Candidates]:
        """Cut the image around the tray, fill its depth holes, sample candidates in it."""
        h_img, w_img = frame.shape
        if frame.rgb.shape[:2] != (h_img, w_img):
            raise PlanError(f"frame RGB {frame.rgb.shape[:2]} and depth {(h_img, w_img)} differ")
        if not (np.all(corners[:, 0] >= 0) and np.all(corners[:, 0] < w_img)
                and np.all(corners[:, 1] >= 0) and np.all(corners[:, 1] < h_img)):
            raise PlanError(f"tray corners {corners.tolist()} lie outside the "
                            f"{w_img} x {h_img} px frame")
        u0 = max(0, int(np.floor(corners[:, 0].min())) - REGION_PAD_PX)
        v0 = max(0, int(np.floor(corners[:, 1].min())) - REGION_PAD_PX)
        u1 = min(w_img, int(np.ceil(corners[:, 0].max())) + REGION_PAD_PX)
        v1 = min(h_img, int(np.ceil(corners[:, 1].max())) + REGION_PAD_PX)
        depth = frame.depth_mm[v0:v1, u0:u1]
        valid = np.isfinite(depth)
        if valid.mean() < 0.2:
            raise PlanError(f"the depth image sees only {100 * valid.mean():.0f} % of the tray: "
                            "too many holes to plan on")
        height = fill_remaining_holes(np.float32(frame.camera_z_mm) - depth)
        rgb = np.ascontiguousarray(frame.rgb[v0:v1, u0:u1])
        margin_px = self.edge_margin_mm / frame.mm_per_px
        local = corners - np.array([u0, v0], np.float64)
        try:
            cands = candidates_for(local, margin_px, stride_px, valid if stride_px else None)
        except ValueError as exc:
            raise PlanError(str(exc)) from exc
        if len(cands) == 0:
            raise PlanError("no candidate grasp point inside the tray")

        def px_to_mm(u: np.ndarray, v: np.ndarray):
            return frame.px_to_mm(u + u0, v + v0)

        return ScoreContext(rgb, height, px_to_mm, pick_tray), (u0, v0), cands
