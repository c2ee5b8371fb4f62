"""The prior + correction mass model and its predictive distribution (rule `p-success`).

    mean  = max(prior(V) * exp(gate * r(x)), 0)                             grams
    std^2 = aleatoric^2 + epistemic^2 + FLOOR_G^2

- prior(V): `models.prior`, the swept volume above the controller's insertion tip inside the
  datasheet footprint, saturated at the capacity, times a learned bulk factor and a
  learned loss on sloping surfaces.
- r(x): a correction in log space from the RGB-D patch: a `Head` (the paper network's head
  architecture, r bounded to +-R_MAX) on the paper mass network's frozen stem, so it costs
  one head in the dense pass and is dense-exact the same way. Trained on the prior's
  out-of-fold residuals; `gate` in [0, 1] shrinks it (chosen on the validation split: 0
  when the correction does not help there, which is the usual case at 20 samples).
- aleatoric: a heteroscedastic head (`ErrorHead` on the same stem) predicts the relative
  absolute residual |m - prior| / (prior + M0_G) from the patch (out-of-fold residuals),
  shrunk towards one relative level at small N (`noise_weight`), scaled to a standard
  deviation and calibrated by one factor (>= 1) on the out-of-fold residuals. The level
  the head scales is one relative noise for the food, or, with `SurfaceNoise` (trained
  with `surface_noise`), a log-linear function of what the camera sees under the fingers
  (`models.prior.surface_features_patches` / `volume_and_surface_at`: slope, roughness,
  the floor's share of the insertion depth, the tray walls' share around the footprint), a
  handful of numbers fitted by maximum a posteriori where a CNN head has too little data
  to learn where grasps scatter.
- epistemic: a jackknife over the k prior fits that each left one fold out: the spread of
  their predictions at the candidate (wide where the volume lies outside what was seen,
  e.g. near the capacity with few full grasps).

The distribution is Gaussian in grams with that mean and std; P(|m - T| <= tol * T) is the
difference of two normal CDFs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from models.fcn import ErrorHead, Head, NetConfig
from models.prior import GripperGeometry, PriorParams

R_MAX = 0.7        # the correction changes the prior by at most a factor e^0.7 ~ 2
M0_G = 1.0         # the absolute part of the noise scale (grams): a few grains, the scale
FLOOR_G = 0.1      # no prediction is surer than this (scale resolution)
ABS_TO_STD = math.sqrt(math.pi / 2)   # E|e| -> std for a Gaussian


class CorrectionHead(nn.Module):
    """r(x) in log space, one channel, bounded to +-R_MAX; starts at exactly 0."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.head = Head(NetConfig(**{**cfg.to_dict(), "out_dim": 1}))
        nn.init.zeros_(self.head.out.weight)
        nn.init.zeros_(self.head.out.bias)

    def forward_features(self, feat: torch.Tensor, blocks: torch.Tensor | None,
                         centre: torch.Tensor | None) -> torch.Tensor:
        return (R_MAX * torch.tanh(self.head(feat, blocks, centre) / R_MAX)).flatten(1)

    def dense_features(self, feat: torch.Tensor, blocks: torch.Tensor,
                       centre: torch.Tensor, rows: int, cols: int) -> torch.Tensor:
        out = R_MAX * torch.tanh(self.head(feat, blocks, centre, dense=True) / R_MAX)
        return out[:, :, :rows, :cols]


@dataclass
class Predictive:
    prior: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    aleatoric: np.ndarray
    epistemic: np.ndarray


@dataclass(frozen=True)
class SurfaceNoise:
    """The relative noise std of a grasp from its surface features (`SURFACE_FEATURES`):
    exp(c0 + sum_k c_k z_k), z_k = (f_k - mu_k) / sd_k, each feature first clipped to the
    range the training grasps covered, so the model never extrapolates a slope or a
    roughness it has not seen."""

    coef: tuple[float, ...]        # c0, then one per feature
    mu: tuple[float, ...]
    sd: tuple[float, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]

    def rel_std(self, features: np.ndarray) -> np.ndarray:
        f = np.clip(np.asarray(features, np.float64), self.lo, self.hi)
        z = (f - np.asarray(self.mu)) / np.asarray(self.sd)
        return np.exp(self.coef[0] + z @ np.asarray(self.coef[1:]))

    def to_dict(self) -> dict:
        return {k: list(getattr(self, k)) for k in ("coef", "mu", "sd", "lo", "hi")}

    @classmethod
    def from_dict(cls, data: dict) -> SurfaceNoise:
        return cls(*(tuple(float(v) for v in data[k]) for k in ("coef", "mu", "sd", "lo", "hi")))


@dataclass
class PhysicsModel:
    cfg: NetConfig
    geo: GripperGeometry
    params: PriorParams
    fold_params: list[PriorParams] = field(default_factory=list)
    gate: float = 0.0
    noise_scale: float = 0.05     # the noise head's target normalisation (relative |e|)
    calib: float = 1.0            # aleatoric calibration factor
    noise_weight: float = 1.0     # the noise head's say: q_eff = w q + (1 - w)
    surface: SurfaceNoise | None = None   # None: one relative noise level for the food
    corr: CorrectionHead = field(init=False)
    noise: ErrorHead = field(init=False)

    def __post_init__(self) -> None:
        self.corr = CorrectionHead(self.cfg)
        self.noise = ErrorHead(self.cfg)

    def modules(self) -> tuple[nn.Module, nn.Module]:
        return self.corr, self.noise

    def eval(self) -> PhysicsModel:
        self.corr.eval()
        self.noise.eval()
        return self

    def state_dict(self) -> dict:
        return {"corr": self.corr.state_dict(), "noise": self.noise.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.corr.load_state_dict(state["corr"])
        self.noise.load_state_dict(state["noise"])

    def meta(self) -> dict:
        meta = {"geometry": self.geo.to_dict(), "params": self.params.to_dict(),
                "fold_params": [p.to_dict() for p in self.fold_params], "gate": self.gate,
                "noise_scale": self.noise_scale, "calib": self.calib,
                "noise_weight": self.noise_weight}
        if self.surface is not None:
            meta["surface_noise"] = self.surface.to_dict()
        return meta

    @classmethod
    def from_meta(cls, cfg: NetConfig, meta: dict) -> PhysicsModel:
        return cls(cfg, GripperGeometry.from_dict(meta["geometry"]),
                   PriorParams.from_dict(meta["params"]),
                   [PriorParams.from_dict(p) for p in meta.get("fold_params", [])],
                   float(meta.get("gate", 0.0)), float(meta.get("noise_scale", 0.05)),
                   float(meta.get("calib", 1.0)), float(meta.get("noise_weight", 1.0)),
                   SurfaceNoise.from_dict(meta["surface_noise"]) if "surface_noise" in meta
                   else None)

    @property
    def reads_surface(self) -> bool:
        """Whether `predictive` needs the surface features: the noise model reads them, or
        the prior's slope term does."""
        return self.surface is not None or any(
            p.reads_slope for p in (self.params, *self.fold_params))

    def noise_level(self, surface: np.ndarray | None, n: int) -> np.ndarray:
        """The relative noise std the noise head scales, per candidate (n of them)."""
        if self.surface is None:
            return np.full(n, ABS_TO_STD * self.noise_scale)
        if surface is None:
            raise ValueError("this model's noise reads the surface features: pass them")
        return self.surface.rel_std(surface)

    def head_outputs(self, feat: torch.Tensor, blocks: torch.Tensor | None,
                     centre: torch.Tensor | None) -> torch.Tensor:
        """Patch path: N x 2 (r, normalised relative |e|)."""
        return torch.cat([self.corr.forward_features(feat, blocks, centre),
                          self.noise.forward_features(feat, blocks, centre)], 1)

    def dense_head_outputs(self, feat: torch.Tensor, blocks: torch.Tensor,
                           centre: torch.Tensor, rows: int, cols: int) -> torch.Tensor:
        return torch.cat([self.corr.dense_features(feat, blocks, centre, rows, cols),
                          self.noise.dense_features(feat, blocks, centre, rows, cols)], 1)

    def predictive(self, volume: np.ndarray, r: np.ndarray, q: np.ndarray,
                   surface: np.ndarray | None = None) -> Predictive:
        """Per candidate: swept volume (cm3), correction r, noise head output q, and the
        surface features (N x 4, `SURFACE_FEATURES`; read by a model with `SurfaceNoise`
        and by a prior with a slope term, `reads_surface`)."""
        cap = self.geo.capacity_cm3
        factor = np.exp(self.gate * np.asarray(r, np.float64))
        slope = None if surface is None else np.asarray(surface, np.float64)[:, 0]
        prior = self.params.predict(volume, cap, slope)
        mean = np.maximum(prior * factor, 0.0)
        if len(self.fold_params) >= 2:
            folds = np.stack([p.predict(volume, cap, slope) for p in self.fold_params]) * factor
            k = len(self.fold_params)
            epi = np.sqrt((k - 1) / k * np.sum((folds - folds.mean(0)) ** 2, axis=0))
        else:
            epi = np.zeros_like(mean)
        q_eff = self.noise_weight * np.maximum(q, 0.0) + (1.0 - self.noise_weight)
        ale = self.calib * self.noise_level(surface, len(mean)) * q_eff * (mean + M0_G)
        std = np.sqrt(ale ** 2 + epi ** 2 + FLOOR_G ** 2)
        return Predictive(prior, mean, std, ale, epi)


def normal_cdf(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + torch.erf(torch.from_numpy(np.asarray(z, np.float64))
                                  / math.sqrt(2.0)).numpy())


def p_within(mean: np.ndarray, std: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """P(lo <= m <= hi) for m ~ N(mean, std^2)."""
    std = np.maximum(np.asarray(std, np.float64), 1e-9)
    return normal_cdf((hi - mean) / std) - normal_cdf((lo - mean) / std)


def interval(mean: np.ndarray, std: np.ndarray, coverage: float) -> tuple[np.ndarray, np.ndarray]:
    """The central interval of the predictive Gaussian holding `coverage`."""
    z = math.sqrt(2.0) * float(torch.erfinv(torch.tensor(coverage, dtype=torch.float64)))
    return mean - z * std, mean + z * std


def softplus_inverse(y: float) -> float:
    return float(y + math.log(-math.expm1(-y)))


