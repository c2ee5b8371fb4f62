"""Train the whole model set of one food from patches and measured masses.

Order: split -> input normalisation -> mass estimator (early stopping on validation) ->
k out-of-fold mass heads on its frozen stem (for `ee-oof` targets) -> the two EE heads on
the same stem -> the RND predictor against its frozen random target -> the prior +
correction model.

`ee` is the paper's EE: trained on the mass model's residuals on its own training set.
`ee-oof` is trained on out-of-fold residuals: each training sample's error comes from a
mass head that never saw it (k heads on the mass model's frozen stem, each blind to one
fold), which is closer to the error on a new grasp; the probe showed in-sample residuals of
a small-data model collapse to the noise it memorised. The stem itself saw every training
sample, so these residuals still flatter the model a little; k whole networks, one per fold,
were 60 % of the training time for that difference.

The networks train on the patches in block layout (`models.fcn.to_blocks`), where conv1 is a
matrix product; the outputs are those of the patch path.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from cellctl.training.fit import Curve, FitOptions, batched, fit, rows
from cellctl.training.physics import geometry_from_config, train_physics
from cellctl.vision.inputs import InputNorm, patch_tensor
from models.estimator import RND_CLIP, ModelSet
from models.fcn import (
    LATTICE_PX,
    ErrorHead,
    FCNet,
    Head,
    NetConfig,
    block_height_inputs,
    flip_by_codes,
    random_codes,
    to_blocks,
)

log = logging.getLogger("training")

MIN_SAMPLES = 10
# what trained a bundle, in bundle.json's "trainer": 2 = out-of-fold mass heads on the
# frozen stem (1 and older bundles: k whole out-of-fold networks). The evaluation retrains
# a resumed bundle of another trainer, so that one table never mixes two.
TRAINER = 2


def site_net_config(**overrides: object) -> NetConfig:
    """The network configuration with the insertion geometry of the cell's configuration
    (cell.toml grasp_depth_mm, controller.toml min_grasp_z_mm), so that the tip reference
    the network learns against is the insertion height the controller's PICK will use."""
    from cellctl.controller.config import load_cell, load_controller

    return NetConfig(**{"grasp_depth_mm": load_cell().grasp_depth_mm,
                        "min_grasp_z_mm": load_controller().min_grasp_z_mm, **overrides})


# the default noise model of the prior + correction model: from the surface under the fingers
SURFACE_NOISE = True


@dataclass
class TrainConfig:
    seed: int = 0
    val_fraction: float = 0.2
    k_folds: int = 5
    net: NetConfig = field(default_factory=site_net_config)
    # at least 300 steps of patience and up to 1200 steps: at 50 samples (2 steps per epoch)
    # the epoch-only patience stopped the mass fit before it had fitted anything
    fit: FitOptions = field(
        default_factory=lambda: FitOptions(max_steps=1200, patience_steps=300))
    head_fit: FitOptions = field(
        default_factory=lambda: FitOptions(lr=3e-3, batch_size=64, max_steps=800))
    # the out-of-fold mass heads (on the frozen stem, like the EE heads)
    oof_fit: FitOptions = field(
        default_factory=lambda: FitOptions(lr=3e-3, batch_size=64, max_steps=800))
    rnd_fit: FitOptions = field(default_factory=lambda: FitOptions(max_steps=400, patience=15))
    # the prior + correction model (rule p-success): its correction and noise heads
    physics: bool = True
    physics_fit: FitOptions = field(
        default_factory=lambda: FitOptions(lr=3e-3, weight_decay=0.1, batch_size=64,
                                           max_steps=600, patience_steps=150))
    # the prior's geometry deliberately off (footprint, hold height), e.g. 1.25 or
    # (0.75, 1.25): the robustness evaluation; the plant is unchanged
    prior_scale: float | tuple[float, float] = 1.0
    # the noise level of the prior + correction model from the surface under the fingers
    # (slope, roughness, floor, rim), not one level per food (models.physics.SurfaceNoise);
    # False: one relative level per food (`--no-surface-noise`, bundles before the option)
    surface_noise: bool = SURFACE_NOISE
    # the food profile the samples were collected with (a .toml path or its text), kept in
    # the bundle so that a food outside the built-ins can be used again from the bundle alone
    food_profile: str = ""
    progress: bool = True


@dataclass
class TrainResult:
    models: ModelSet
    metrics: dict
    curves: list[Curve]
    train_index: np.ndarray
    val_index: np.ndarray
    food_profile: str = ""     # TOML text of the food profile (empty: not known)


def split(n: int, val_fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    if n < MIN_SAMPLES:
        raise ValueError(f"need at least {MIN_SAMPLES} samples to train, got {n}")
    n_val = min(n - 5, max(3, int(round(n * val_fraction))))
    order = rng.permutation(n)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def _train_mass(net: FCNet, u: torch.Tensor, y: torch.Tensor, tr: np.ndarray, va: np.ndarray,
                opts: FitOptions, rng: np.random.Generator, name: str,
                progress: bool) -> Curve:
    """u: the patches in block layout (`to_blocks`)."""
    ut, yt, uv, yv = u[tr], y[tr], u[va], y[va]

    def train_loss(idx: np.ndarray) -> torch.Tensor:
        return torch.mean((net.forward_blocks(rows(ut, idx), random_codes(len(idx), rng))[:, 0]
                           - rows(yt, idx)) ** 2)

    def val_loss() -> float:
        return float(torch.mean((batched(lambda b: net.forward_blocks(b)[:, 0], uv) - yv) ** 2))

    return fit(net, train_loss, val_loss, len(tr), opts, rng, name, progress)


def _flipped_features(models: ModelSet, u: torch.Tensor) -> tuple:
    """Frozen mass-stem features and block means of every patch (block layout) under the 4
    flip codes, and the grasp-point heights (a flip does not change them)."""
    feats, blocks = [], []
    base, centre = (block_height_inputs(u, models.ref) if models.dense_capable
                    else (None, None))
    stem = models.mass.stem
    for code in range(4):
        def features(b: torch.Tensor, code: int = code) -> torch.Tensor:
            return stem.rest(stem.first_blocks(
                b, torch.full((len(b),), code, dtype=torch.long)))
        feats.append(batched(features, u))
        if base is not None:
            blocks.append(flip_by_codes(base, torch.full((len(u),), code, dtype=torch.long)))
    return torch.stack(feats), (torch.stack(blocks) if base is not None else None), centre


def _head_output(head: ErrorHead | Head, feats: torch.Tensor, blocks: torch.Tensor | None,
                 centre: torch.Tensor | None, flip: np.ndarray, idx: np.ndarray
                 ) -> torch.Tensor:
    """A head on the frozen stem features of patches idx, each under its flip code."""
    flip_t, idx_t = torch.from_numpy(flip), torch.from_numpy(idx)
    f = feats[flip_t, idx_t]
    b = blocks[flip_t, idx_t] if blocks is not None else None
    c = centre[idx_t] if centre is not None else None
    if isinstance(head, ErrorHead):
        return head.forward_features(f, b, c)[:, 0]
    return head(f, b, c).flatten(1)[:, 0]


def _train_head(head: ErrorHead | Head, feats: torch.Tensor,
                      blocks: torch.Tensor | None, centre: torch.Tensor | None,
                      target: torch.Tensor, tr: np.ndarray, va: np.ndarray, opts: FitOptions,
                      rng: np.random.Generator, name: str, progress: bool) -> Curve:
    """feats: 4 flips x N x C x 4 x 4 (frozen mass stem); target: N normalised |residuals|
    (an ErrorHead) or masses (a Head: the out-of-fold mass heads)."""
    def run(flip: np.ndarray, idx: np.ndarray) -> torch.Tensor:
        return _head_output(head, feats, blocks, centre, flip, idx)

    def train_loss(idx: np.ndarray) -> torch.Tensor:
        rows = tr[idx]
        return torch.mean((run(rng.integers(0, 4, len(rows)), rows) - target[rows]) ** 2)

    def val_loss() -> float:
        return float(torch.mean((run(np.zeros(len(va), np.int64), va) - target[va]) ** 2))

    return fit(head, train_loss, val_loss, len(tr), opts, rng, name, progress)


def _rnd_inputs(u: torch.Tensor) -> torch.Tensor:
    """RND paper: whitened observations clipped to +-5 (the colour channels; see inputs.py).
    u: block layout, whose first 3 x 10 x 10 columns of each block are the colour channels."""
    ur = u.clone()
    ur[:, :, :3 * LATTICE_PX ** 2].clamp_(-RND_CLIP, RND_CLIP)
    return ur


def _train_rnd(models: ModelSet, u: torch.Tensor, tr: np.ndarray, va: np.ndarray,
               opts: FitOptions, rng: np.random.Generator, progress: bool) -> Curve:
    """u: the RND inputs in block layout."""
    pred, target = models.rnd_predictor, models.rnd_target
    ut, uv = u[tr], u[va]
    with torch.no_grad():
        tv = batched(target.forward_blocks, uv)

    def train_loss(idx: np.ndarray) -> torch.Tensor:
        ub, codes = rows(ut, idx), random_codes(len(idx), rng)
        with torch.no_grad():
            tb = target.forward_blocks(ub, codes)
        return torch.mean((pred.forward_blocks(ub, codes) - tb) ** 2)

    def val_loss() -> float:
        return float(torch.mean((batched(pred.forward_blocks, uv) - tv) ** 2))

    return fit(pred, train_loss, val_loss, len(tr), opts, rng, "rnd", progress)


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    if len(a) < 3 or np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def later_metrics(models: ModelSet, rgb: np.ndarray, height: np.ndarray,
                  mass: np.ndarray) -> dict:
    """Every model's error on grasps it never saw from later tray states, and how often the
    measured mass fell inside the predictive 68 % / 95 % intervals."""
    return later_figures(models.patch_scores(rgb, height), mass, models.mass_mean)


def later_figures(s, mass: np.ndarray, train_mean: float | np.ndarray) -> dict:
    """later_metrics from scores `s` (models.estimator.Scores, possibly several models'
    concatenated) and the training mean(s) behind them."""
    from models.physics import interval

    mass = np.asarray(mass, np.float64)
    out = {"n": int(len(mass)),
           "cnn_mae_g": float(np.mean(np.abs(s.mass - mass))),
           "predict_mean_mae_g": float(np.mean(np.abs(mass - train_mean)))}
    if s.pred_mean is not None:
        out["prior_mae_g"] = float(np.mean(np.abs(s.prior - mass)))
        out["physics_mae_g"] = float(np.mean(np.abs(s.pred_mean - mass)))
        for cover in (0.68, 0.95):
            lo, hi = interval(s.pred_mean, s.pred_std, cover)
            out[f"inside_{int(cover * 100)}"] = float(np.mean((mass >= lo) & (mass <= hi)))
    return out


def train_models(rgb: np.ndarray, height: np.ndarray, mass: np.ndarray,
                 cfg: TrainConfig | None = None,
                 later: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                 ) -> TrainResult:
    """Train mass, EE, EE-OOF, RND and the prior + correction model on patches; seeded and
    reproducible on CPU. later: (rgb, height, mass) of grasps from later tray states than
    the training set, scored into metrics["later"] (the honest validation)."""
    cfg = cfg or TrainConfig()
    start, cpu_start = time.perf_counter(), time.process_time()
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    mass = np.asarray(mass, np.float64)
    tr, va = split(len(mass), cfg.val_fraction, rng)
    norm = InputNorm.fit(rgb[tr], height[tr], height_mode=cfg.net.height_mode)
    rnd_norm = replace(norm, clip=RND_CLIP)
    mean, std = float(mass[tr].mean()), float(max(mass[tr].std(), 0.5))
    models = ModelSet(cfg.net, norm, rnd_norm, mean, std, seed=cfg.seed)
    u = to_blocks(patch_tensor(rgb, height, norm))
    y = torch.from_numpy(((mass - mean) / std).astype(np.float32))
    log.info("training on %d samples (%d train, %d validation), mass %.1f +- %.1f g",
             len(mass), len(tr), len(va), mean, std)

    curves = [_train_mass(models.mass, u, y, tr, va, cfg.fit, rng, "mass", cfg.progress)]
    with torch.no_grad():
        feats, blocks, centre = _flipped_features(models, u)
        # the mass model's own output: its head on the unflipped stem features
        pred = _head_output(models.mass.head, feats, blocks, centre,
                            np.zeros(len(u), np.int64), np.arange(len(u)))
    resid_in = (pred - y).abs()

    # out-of-fold residuals: k mass heads on the frozen stem, each blind to one fold
    resid_oof = resid_in.clone()
    k = max(2, min(cfg.k_folds, len(tr) // 4))
    folds = np.array_split(rng.permutation(tr), k)
    for f, fold in enumerate(folds):
        torch.manual_seed(cfg.seed * 1000 + f + 1)
        fold_head = Head(cfg.net)
        rest = np.setdiff1d(tr, fold)
        curves.append(_train_head(fold_head, feats, blocks, centre, y, rest, va,
                                        cfg.oof_fit, rng, f"mass fold {f + 1}/{k}",
                                        cfg.progress))
        with torch.no_grad():
            out = _head_output(fold_head.eval(), feats, blocks, centre,
                               np.zeros(len(fold), np.int64), fold)
        resid_oof[fold] = (out - y[fold]).abs()
    curves.append(_train_head(models.ee, feats, blocks, centre, resid_in, tr, va,
                                    cfg.head_fit, rng, "ee", cfg.progress))
    curves.append(_train_head(models.ee_oof, feats, blocks, centre, resid_oof, tr, va,
                                    cfg.head_fit, rng, "ee-oof", cfg.progress))
    curves.append(_train_rnd(models, _rnd_inputs(u), tr, va, cfg.rnd_fit, rng, cfg.progress))
    del u
    physics_metrics: dict = {}
    if cfg.physics:
        geo = geometry_from_config(cfg.prior_scale, cfg.net)
        models.physics, physics_curves, physics_metrics = train_physics(
            cfg.net, geo, height, mass, feats, blocks, centre, tr, va, cfg.k_folds,
            cfg.physics_fit, rng, cfg.progress, cfg.surface_noise)
        curves += physics_curves
    models.eval()

    scores = models.patch_scores(rgb, height)
    err = np.abs(scores.mass - mass)
    metrics = {
        "n_train": int(len(tr)), "n_val": int(len(va)), "k_folds": int(k),
        "mass_train_rmse_g": float(np.sqrt(np.mean(err[tr] ** 2))),
        "mass_val_rmse_g": float(np.sqrt(np.mean(err[va] ** 2))),
        "mass_val_mae_g": float(np.mean(err[va])),
        "predict_mean_val_rmse_g": float(np.sqrt(np.mean((mass[va] - mean) ** 2))),
        "oof_mae_g": float(resid_oof[tr].mean()) * std,
        "in_sample_mae_g": float(resid_in[tr].mean()) * std,
        "ee_val_mean_g": float(scores.ee[va].mean()),
        "ee_oof_val_mean_g": float(scores.ee_oof[va].mean()),
        "ee_val_spearman": _spearman(scores.ee[va], err[va]),
        "ee_oof_val_spearman": _spearman(scores.ee_oof[va], err[va]),
        "rnd_train_mean": float(scores.rnd[tr].mean()),
        "rnd_val_mean": float(scores.rnd[va].mean()),
        "epochs": {c.name: len(c.val) for c in curves},
        "best_epoch": {c.name: c.best_epoch for c in curves},
    }
    if scores.pred_mean is not None:
        perr = np.abs(scores.pred_mean - mass)
        metrics.update({"physics_val_mae_g": float(np.mean(perr[va])),
                        "prior_val_mae_g": float(np.mean(np.abs(scores.prior - mass)[va])),
                        "physics": physics_metrics})
    if later is not None and len(later[2]):
        metrics["later"] = later_metrics(models, *later)
    # the training's own cost, in bundle.json beside what it learned (the evaluation's and
    # the line's trainings are timed where they ran, under whatever shared the machine)
    metrics["train_s"] = time.perf_counter() - start
    metrics["train_cpu_s"] = time.process_time() - cpu_start
    log.info("trained on %d samples in %.1f s (%.1f s of CPU); mass model: validation RMSE "
             "%.2f g (predicting the mean: %.2f g), train %.2f g", len(mass),
             metrics["train_s"], metrics["train_cpu_s"], metrics["mass_val_rmse_g"],
             metrics["predict_mean_val_rmse_g"], metrics["mass_train_rmse_g"])
    return TrainResult(models, metrics, curves, tr, va, profile_text(cfg.food_profile))


def profile_text(profile: str) -> str:
    """A food profile given as a .toml path or as its text -> the text ("" stays "")."""
    from pathlib import Path

    if profile.strip().endswith(".toml") and "\n" not in profile:
        return Path(profile.strip()).read_text(encoding="utf-8")
    return profile
