"""Train the prior + correction model (`models.physics`) on the mass network's frozen stem.

0. The footprint and hold height the grasps measured (`fit_geometry`: a grid around the
   datasheet, moved only when it pays for itself), which absorbs a gripper that is not
   its datasheet.
1. The prior's three numbers (bulk, cap_scale, slope_loss) in closed form on grids, on every
   sample, and again with each of k folds left out (the out-of-fold prior of each sample,
   and the jackknife ensemble behind the epistemic spread).
2. The correction head on the stem features (all four flips), fitted to the grams with the
   out-of-fold prior as its base, an L2 pull of r towards 0 and early stopping on the
   validation split; then the gate in [0, 1] from the validation split, shrunk by its
   standard error (`shrunk_gate`; 0 = prior only: a correction that has not shown that it
   helps on grasps it was not fitted to stays off).
3. The noise head on the relative absolute out-of-fold residuals of the prior, shrunk
   towards one relative noise level at small N, then one calibration factor. With
   `surface_noise`, that level is itself a function of the surface under the fingers
   (`fit_surface_noise`: slope, roughness, the floor's share of the insertion depth and
   the tray walls' share around the footprint, a log-linear std fitted by maximum a
   posteriori on the same residuals), and the head learns what is left.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import torch

from cellctl.training.fit import Curve, FitOptions, fit
from models.fcn import NetConfig
from models.physics import (
    ABS_TO_STD,
    FLOOR_G,
    M0_G,
    PhysicsModel,
    SurfaceNoise,
    softplus_inverse,
)
from models.prior import (
    GripperGeometry,
    PriorParams,
    surface_features_patches,
    swept_volume_patches,
)

log = logging.getLogger("training")

R_PENALTY = 0.3      # weight of mean(r^2) against the normalised mass MSE
NOISE_N0 = 50        # samples at which the noise head gets half its say
# validation samples at which the correction's gate is halved: they come from the training
# grasps' own tray states, so they vouch for little about the later ones the cell serves
# (docs/models.md, "Correction")
GATE_N0 = 200
# footprint and hold-height scales tried around the datasheet (0.7-1.43), and how far the
# data must pull before they move (log-normal prior)
GEOMETRY_GRID = tuple(float(v) for v in np.exp(np.linspace(np.log(0.7), np.log(1 / 0.7), 9)))
assert 1.0 in GEOMETRY_GRID
GEOMETRY_SIGMA = 0.15
# prior std of each standardised surface feature's coefficient in the log noise: one
# standard deviation of a feature changes the noise by e^0.3 = 1.35 x before the data speak
SURFACE_PRIOR_SIGMA = 0.3


def geometry_from_config(prior_scale: float | tuple[float, float] = 1.0,
                         net: NetConfig | None = None, cell: object | None = None
                         ) -> GripperGeometry:
    """The datasheet gripper of the site's cell.toml ([gripper.fingers]; GripperGeometry's
    defaults where it does not say), with
    the insertion rule of the network's configuration; prior_scale (footprint, hold) makes
    the prior's geometry deliberately wrong for the robustness evaluation. cell: a loaded
    cell.toml (default: the packaged one)."""
    from cellctl.controller.config import load_cell

    cell = cell if cell is not None else load_cell()
    fingers = getattr(getattr(cell, "gripper", None), "fingers", None)   # cell.toml
    fields = {}
    for ours, theirs in (("span_mm", "span_mm"), ("width_mm", "width_mm"),
                         ("hold_mm", "hold_height_mm"), ("capacity_cm3", "capacity_cm3")):
        value = getattr(fingers, theirs, None)
        if value is not None:
            fields[ours] = float(value)
    scale = (prior_scale, prior_scale) if isinstance(prior_scale, int | float) else prior_scale
    net = net or NetConfig()
    return GripperGeometry(**fields, grasp_depth_mm=net.grasp_depth_mm,
                           min_grasp_z_mm=net.min_grasp_z_mm,
                           mm_per_px=float(getattr(cell, "mm_per_px", 1.0)),
                           tray_depth_mm=float(getattr(getattr(cell, "tray", None),
                                                       "depth_mm", 145.0)),
                           prior_scale_footprint=float(scale[0]),
                           prior_scale_hold=float(scale[1]))


def fit_geometry(height: np.ndarray, mass: np.ndarray, geo: GripperGeometry,
                 slope: np.ndarray | None = None) -> GripperGeometry:
    """The gripper's footprint and hold height as the grasps measured them: a real gripper
    is never exactly its datasheet. Each (footprint, hold) scale of a grid around the
    given geometry gets its prior fitted; the best profile likelihood times a log-normal
    prior (sigma GEOMETRY_SIGMA) around the given geometry wins, if it beats the given
    geometry by more than log n (BIC for the two numbers; at 20-50 grasps a chance gain
    would otherwise move a right datasheet). The scales multiply the given ones, so a
    deliberately wrong prior (prior_scale) is absorbed here. slope: each grasp's footprint
    slope, for the prior's slope term (None: a prior without one)."""
    best: tuple[float, GripperGeometry] | None = None
    given = float("inf")
    for fs in GEOMETRY_GRID:
        for hs in GEOMETRY_GRID:
            cand = replace(geo, prior_scale_footprint=geo.prior_scale_footprint * fs,
                           prior_scale_hold=geo.prior_scale_hold * hs)
            try:
                volume, _ = swept_volume_patches(height, cand)
            except ValueError:      # a footprint wider than the patch: not a candidate
                continue
            _, score = PriorParams.fit_scored(volume, mass, cand.capacity_cm3, slope)
            score += 0.5 * ((np.log(fs) / GEOMETRY_SIGMA) ** 2
                            + (np.log(hs) / GEOMETRY_SIGMA) ** 2)
            if fs == 1.0 and hs == 1.0:
                given = score
            if best is None or score < best[0]:
                best = (score, cand)
    assert best is not None
    # two more numbers must pay for themselves (BIC: log n nats), or the given one stays
    return best[1] if best[0] < given - np.log(max(len(mass), 2)) else geo


def shrunk_gate(prior: np.ndarray, r: np.ndarray, mass: np.ndarray, noise_var: float
                ) -> float:
    """How much of the correction to apply, from the validation split: the least-squares
    gate g of prior * (1 + g r) ~ mass, shrunk towards 0 by its standard error (positive-
    part James-Stein: g (1 - se^2 / g^2)+, se from the out-of-fold noise variance of the
    prior over all samples, steadier than a few validation residuals) and by
    n_val / (n_val + GATE_N0): the validation grasps come from the same tray states as the
    training ones, so even a few dozen of them prove little about later states (10 of 50
    samples open it to about 0.05 at most, 40 of 200 to 0.17, 200 of 1000 to 0.5: the
    least-squares g can exceed 1 before the clip). In [0, 1]."""
    x = prior * r
    sxx = float(x @ x)
    if len(mass) < 3 or sxx <= 1e-12:
        return 0.0
    g = float(x @ (mass - prior)) / sxx
    if g <= 0:
        return 0.0
    se2 = noise_var / sxx
    trust = len(mass) / (len(mass) + GATE_N0)
    return float(np.clip(g * max(0.0, 1.0 - se2 / g ** 2) * trust, 0.0, 1.0))


def fit_surface_noise(features: np.ndarray, rel: np.ndarray,
                      sigma: float = SURFACE_PRIOR_SIGMA) -> SurfaceNoise:
    """The relative noise std as exp(c0 + z c) of the standardised surface features z, from
    signed relative residuals rel ~ N(0, std^2): maximum a posteriori with a normal prior of
    std `sigma` on every coefficient but c0. The negative log posterior is convex in c, so
    Newton's method from the constant-noise start converges in a few steps; written here
    because four parameters do not justify a SciPy dependency."""
    f = np.asarray(features, np.float64)
    e2 = np.maximum(np.asarray(rel, np.float64) ** 2, 1e-10)
    mu, sd = f.mean(axis=0), f.std(axis=0)
    sd = np.where(sd > 1e-9, sd, 1.0)               # a constant feature: z = 0, c stays 0
    a = np.hstack([np.ones((len(f), 1)), (f - mu) / sd])
    penalty = np.diag([0.0] + [1.0 / sigma ** 2] * f.shape[1])
    c = np.zeros(a.shape[1])
    c[0] = 0.5 * np.log(e2.mean())
    for _ in range(50):
        w = e2 * np.exp(-2.0 * (a @ c))              # e^2 / std^2
        grad = a.T @ (1.0 - w) + penalty @ c
        hess = 2.0 * (a.T * w) @ a + penalty
        step = np.linalg.solve(hess + 1e-9 * np.eye(len(c)), grad)
        c -= step
        if np.abs(step).max() < 1e-9:
            break
    return SurfaceNoise(tuple(float(v) for v in c), tuple(float(v) for v in mu),
                        tuple(float(v) for v in sd), tuple(float(v) for v in f.min(axis=0)),
                        tuple(float(v) for v in f.max(axis=0)))


def fold_split(n: int, k: int, rng: np.random.Generator) -> list[np.ndarray]:
    return np.array_split(rng.permutation(n), k)


def train_physics(cfg: NetConfig, geo: GripperGeometry, height: np.ndarray, mass: np.ndarray,
                  feats: torch.Tensor, blocks: torch.Tensor | None, centre: torch.Tensor | None,
                  tr: np.ndarray, va: np.ndarray, k_folds: int, opts: FitOptions,
                  rng: np.random.Generator, progress: bool, surface_noise: bool = False
                  ) -> tuple[PhysicsModel, list[Curve], dict]:
    """feats: 4 flips x N x C x 4 x 4 of the frozen mass stem (blocks likewise).
    surface_noise: the noise level from the surface features (`fit_surface_noise`)."""
    mass = np.asarray(mass, np.float64)
    n = len(mass)
    given = geo
    # the slope under the datasheet footprint, also while its scale is being fitted (a
    # plane's slope barely depends on how wide the footprint is)
    surface = surface_features_patches(height, geo)
    geo = fit_geometry(height, mass, geo, surface[:, 0])
    if geo != given:
        surface = surface_features_patches(height, geo)
    volume, _tip = swept_volume_patches(height, geo)
    slope = surface[:, 0]
    cap = geo.capacity_cm3
    params = PriorParams.fit(volume, mass, cap, slope)
    k = max(2, min(k_folds, n // 4))
    folds = fold_split(n, k, rng)
    fold_params, prior_oof = [], np.zeros(n)
    for fold in folds:
        rest = np.setdiff1d(np.arange(n), fold)
        p = PriorParams.fit(volume[rest], mass[rest], cap, slope[rest])
        fold_params.append(p)
        prior_oof[fold] = p.predict(volume[fold], cap, slope[fold])
    model = PhysicsModel(cfg, geo, params, fold_params)
    std = float(max(mass.std(), 0.5))

    base = torch.from_numpy(prior_oof.astype(np.float32))
    target = torch.from_numpy(mass.astype(np.float32))

    def heads_input(flip: np.ndarray, idx: np.ndarray) -> tuple:
        flip_t, idx_t = torch.from_numpy(flip), torch.from_numpy(idx)
        return (feats[flip_t, idx_t], blocks[flip_t, idx_t] if blocks is not None else None,
                centre[idx_t] if centre is not None else None)

    def correction(flip: np.ndarray, idx: np.ndarray) -> torch.Tensor:
        return model.corr.forward_features(*heads_input(flip, idx))[:, 0]

    def corr_loss(idx: np.ndarray, flip: np.ndarray | None = None) -> torch.Tensor:
        flip = rng.integers(0, 4, len(idx)) if flip is None else flip
        r = correction(flip, idx)
        pred = base[idx] * torch.exp(r)
        return torch.mean(((pred - target[idx]) / std) ** 2) + R_PENALTY * torch.mean(r ** 2)

    curves = [fit(model.corr, lambda i: corr_loss(tr[i]),
                  lambda: float(corr_loss(va, np.zeros(len(va), np.int64))), len(tr), opts,
                  rng, "correction", progress)]
    with torch.no_grad():
        r_all = correction(np.zeros(n, np.int64), np.arange(n)).double().numpy()
    model.gate = shrunk_gate(prior_oof[va], r_all[va], mass[va],
                             float(np.mean((mass - prior_oof) ** 2)))
    gate_err = {g: float(np.mean(np.abs(prior_oof[va] * np.exp(g * r_all[va]) - mass[va])))
                for g in (0.0, model.gate, 1.0)}

    # the noise head: relative |residual| of the out-of-fold prior (honest: no sample's own
    # residual comes from a fit that saw it; the correction's gain is not counted, which
    # errs on the wide side)
    signed = (mass - prior_oof) / (prior_oof + M0_G)
    rel = np.abs(signed)
    model.noise_scale = float(max(rel.mean(), 1e-3))
    level = np.full(n, model.noise_scale)      # the head's target is |e| over this level
    if surface_noise:
        model.surface = fit_surface_noise(surface, signed)
        level = np.maximum(model.surface.rel_std(surface) / ABS_TO_STD, 1e-3)
    noise_target = torch.from_numpy((rel / level).astype(np.float32))
    with torch.no_grad():
        model.noise.head.out.weight.mul_(0.1)
        model.noise.head.out.bias.fill_(softplus_inverse(1.0))

    def noise_pred(flip: np.ndarray, idx: np.ndarray) -> torch.Tensor:
        return model.noise.forward_features(*heads_input(flip, idx))[:, 0]

    def noise_loss(idx: np.ndarray, flip: np.ndarray | None = None) -> torch.Tensor:
        flip = rng.integers(0, 4, len(idx)) if flip is None else flip
        return torch.mean((noise_pred(flip, idx) - noise_target[idx]) ** 2)

    curves.append(fit(model.noise, lambda i: noise_loss(tr[i]),
                      lambda: float(noise_loss(va, np.zeros(len(va), np.int64))), len(tr),
                      opts, rng, "noise", progress))
    with torch.no_grad():
        q = noise_pred(np.zeros(n, np.int64), np.arange(n)).double().numpy()
    # the head's say grows with the data: at 20 samples mostly one relative noise level
    model.noise_weight = n / (n + NOISE_N0)
    # one factor so that the out-of-fold residuals, in units of the predicted std, have unit
    # variance; never below 1 (the head has seen these residuals, so they flatter it)
    model.calib = 1.0
    zero = np.zeros(n)
    for _ in range(5):
        pred = model.predictive(volume, zero, q, surface)
        ale = np.maximum(pred.aleatoric, 1e-9)
        need = (mass - prior_oof) ** 2 - pred.epistemic ** 2 - FLOOR_G ** 2
        model.calib = float(np.clip(np.sqrt(max(np.mean(need) / np.mean(ale ** 2), 1e-4))
                                    * model.calib, 1.0, 20.0))
    model.eval()
    metrics = {"prior_bulk_g_cm3": params.bulk, "prior_cap_scale": params.cap_scale,
               "prior_slope_loss": params.slope_loss,
               "correction_gate": model.gate, "noise_calibration": model.calib,
               "prior_oof_mae_g": float(np.mean(np.abs(prior_oof - mass))),
               "gate_val_mae_g": {str(g): e for g, e in gate_err.items()},
               "geometry_given": [given.prior_scale_footprint, given.prior_scale_hold],
               "geometry_fitted": [geo.prior_scale_footprint, geo.prior_scale_hold],
               "abs_to_std": ABS_TO_STD}
    if model.surface is not None:
        metrics["surface_noise_coef"] = list(model.surface.coef)
    log.info("prior + correction: bulk %.3f g/cm3, capacity x %.2f, slope loss %.1f per "
             "(mm/mm)^2, gate %.2f, out-of-fold prior MAE %.2f g", params.bulk,
             params.cap_scale, params.slope_loss, model.gate,
             metrics["prior_oof_mae_g"])
    return model, curves, metrics
