"""The trained model set of one food: mass estimator, EE (paper), EE (out-of-fold), RND pair.

`ModelSet.patch_scores` runs the per-patch computation over cropped candidates;
`ModelSet.dense_scores` runs one dense pass per lattice phase over the tray image and reads
the maps at the candidates. Both return the same `Scores` (tested equal within 1e-4).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from cellctl.vision.inputs import (
    InputNorm,
    crop_patches,
    dense_tensor,
    pad_region,
    patch_tensor,
)
from models.fcn import (
    CENTRE_PX,
    LATTICE_PX,
    PATCH_PX,
    ErrorHead,
    FCNet,
    NetConfig,
    block_means,
    centre_heights,
    dense_output_shape,
    frozen,
    patch_height_inputs,
)
from models.physics import PhysicsModel
from models.prior import (
    SURFACE_FEATURES,
    surface_features_patches,
    swept_volume_at,
    swept_volume_patches,
    volume_and_surface_at,
)

RND_DIM = 16
RND_CLIP = 5.0


def rnd_config(cfg: NetConfig) -> NetConfig:
    """The RND pair: half the mass net's channels (it only has to tell seen inputs from
    unseen ones, and it is two of the dense pass's three networks), a 16-d embedding."""
    return NetConfig(**{**cfg.to_dict(), "c1": max(2, cfg.c1 // 2), "c2": max(2, cfg.c2 // 2),
                        "c3": max(2, cfg.c3 // 2), "hidden": max(2, cfg.hidden // 2),
                        "out_dim": RND_DIM, "dropout": 0.0})


@dataclass
class Scores:
    """Per-candidate model outputs, in grams (mass, ee, ee_oof) and RND error units (rnd);
    with the prior + correction model also its prior, predictive mean and std (grams)."""

    mass: np.ndarray
    ee: np.ndarray
    ee_oof: np.ndarray
    rnd: np.ndarray
    prior: np.ndarray | None = None
    pred_mean: np.ndarray | None = None
    pred_std: np.ndarray | None = None

    def select(self, index: np.ndarray) -> Scores:
        return Scores(*(None if getattr(self, k) is None else getattr(self, k)[index]
                        for k in SCORE_FIELDS))


SCORE_FIELDS = ("mass", "ee", "ee_oof", "rnd", "prior", "pred_mean", "pred_std")
# raw columns: mass, ee, ee_oof, rnd, swept volume, correction r, noise q, and the surface
# features (models.prior.SURFACE_FEATURES)
N_RAW = 7 + len(SURFACE_FEATURES)


class ModelSet:
    """All networks of one food plus the normalisation they were trained with."""

    def __init__(self, cfg: NetConfig, norm: InputNorm, rnd_norm: InputNorm,
                 mass_mean: float, mass_std: float, seed: int = 0) -> None:
        torch.manual_seed(seed)
        self.cfg = cfg
        self.norm = norm
        self.rnd_norm = rnd_norm
        self.mass_mean = float(mass_mean)
        self.mass_std = float(mass_std)
        self.mass = FCNet(cfg)
        self.ee = ErrorHead(cfg)
        self.ee_oof = ErrorHead(cfg)
        rnd_cfg = rnd_config(cfg)
        self.rnd_target = frozen(FCNet(rnd_cfg))
        self.rnd_predictor = FCNet(rnd_cfg)
        for net, n in ((self.mass, norm), (self.rnd_target, rnd_norm),
                       (self.rnd_predictor, rnd_norm)):
            net.set_height_norm(n.height_mean, n.height_std)
        self.ref = self.mass.ref
        # the prior + correction model (rule p-success); its heads sit on the mass stem
        self.physics: PhysicsModel | None = None

    # -- persistence ---------------------------------------------------------------------
    def state_dict(self) -> dict:
        state = {"mass": self.mass.state_dict(), "ee": self.ee.state_dict(),
                 "ee_oof": self.ee_oof.state_dict(), "rnd_target": self.rnd_target.state_dict(),
                 "rnd_predictor": self.rnd_predictor.state_dict()}
        if self.physics is not None:
            state["physics"] = self.physics.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        for name in ("mass", "ee", "ee_oof", "rnd_target", "rnd_predictor"):
            getattr(self, name).load_state_dict(state[name])
        if self.physics is not None:
            self.physics.load_state_dict(state["physics"])

    def meta(self) -> dict:
        meta = {"net": self.cfg.to_dict(), "norm": self.norm.to_dict(),
                "rnd_norm": self.rnd_norm.to_dict(), "mass_mean": self.mass_mean,
                "mass_std": self.mass_std}
        if self.physics is not None:
            meta["physics"] = self.physics.meta()
        return meta

    @classmethod
    def from_meta(cls, meta: dict, state: dict) -> ModelSet:
        ms = cls(NetConfig.from_dict(meta["net"]), InputNorm.from_dict(meta["norm"]),
                 InputNorm.from_dict(meta["rnd_norm"]), meta["mass_mean"], meta["mass_std"])
        if "physics" in meta:   # bundles from before the prior model have none
            ms.physics = PhysicsModel.from_meta(ms.cfg, meta["physics"])
        ms.load_state_dict(state)
        ms.eval()
        return ms

    def eval(self) -> ModelSet:
        for net in (self.mass, self.ee, self.ee_oof, self.rnd_target, self.rnd_predictor):
            net.eval()
        if self.physics is not None:
            self.physics.eval()
        return self

    @property
    def dense_capable(self) -> bool:
        return self.cfg.height_mode == "relative"

    # -- scoring -------------------------------------------------------------------------
    @torch.no_grad()
    def patch_scores(self, rgb: np.ndarray, height: np.ndarray, batch: int = 128) -> Scores:
        """Score patches (N x 150 x 150 x 3 uint8, N x 150 x 150 absolute height mm)."""
        parts = []
        for start in range(0, len(rgb), batch):
            r, h = rgb[start:start + batch], height[start:start + batch]
            x = patch_tensor(r, h, self.norm)
            xr = patch_tensor(r, h, self.rnd_norm)
            feat = self.mass.features(x)
            blocks, centre = (patch_height_inputs(x, self.ref) if self.dense_capable
                              else (None, None))
            mass = self.mass.head(feat, blocks, centre).flatten(1)[:, 0]
            ee = self.ee.forward_features(feat, blocks, centre)[:, 0]
            ee_oof = self.ee_oof.forward_features(feat, blocks, centre)[:, 0]
            rnd = ((self.rnd_predictor(xr) - self.rnd_target(xr)) ** 2).mean(1)
            cols = [mass, ee, ee_oof, rnd]
            raw = torch.stack(cols, 1).double().numpy()
            extra = np.zeros((len(raw), N_RAW - 4))
            if self.physics is not None:
                extra[:, 0] = swept_volume_patches(h, self.physics.geo)[0]
                extra[:, 1:3] = self.physics.head_outputs(feat, blocks, centre).double().numpy()
                if self.physics.reads_surface:
                    extra[:, 3:] = surface_features_patches(h, self.physics.geo)
            parts.append(np.concatenate([raw, extra], 1))
        out = np.concatenate(parts) if parts else np.zeros((0, N_RAW))
        return self._to_units(out)

    def patch_scores_at(self, rgb_img: np.ndarray, height_img: np.ndarray, us: np.ndarray,
                        vs: np.ndarray, batch: int = 128) -> Scores:
        """Crop every candidate from the image and score the patches (the reference path)."""
        parts = []
        for start in range(0, len(us), batch):
            r, h = crop_patches(rgb_img, height_img, us[start:start + batch],
                                vs[start:start + batch])
            parts.append(self.patch_scores(r, h, batch))
        return concat_scores(parts)

    @torch.no_grad()
    def dense_scores(self, rgb_img: np.ndarray, height_img: np.ndarray, us: np.ndarray,
                     vs: np.ndarray, want: set[str] | None = None) -> Scores:
        """One dense pass per 10 px lattice phase, read at the integer candidates (us, vs).

        want: the score names a rule reads (None: all). The paper's uncertainties (ee and
        ee_oof: two heads; rnd: the RND pair) and the prior + correction model (prior,
        pred_mean, pred_std) are only computed when asked for; the others come back None.
        """
        us = np.asarray(us, np.int64)
        vs = np.asarray(vs, np.int64)
        if not self.dense_capable:
            return self.patch_scores_at(rgb_img, height_img, us, vs)
        ee = want is None or bool(want & {"ee", "ee_oof"})
        rnd = want is None or "rnd" in want
        physics = self.physics is not None and (
            want is None or bool(want & {"prior", "pred_mean", "pred_std"}))
        out = np.zeros((len(us), N_RAW))
        phases = (us % LATTICE_PX) * LATTICE_PX + (vs % LATTICE_PX)
        for phase in np.unique(phases):
            idx = np.flatnonzero(phases == phase)
            u0, v0 = int(us[idx].min()), int(vs[idx].min())
            width = int(us[idx].max()) - u0 + PATCH_PX
            height = int(vs[idx].max()) - v0 + PATCH_PX
            r = pad_region(rgb_img, u0 - CENTRE_PX, v0 - CENTRE_PX, width, height)
            h = pad_region(height_img, u0 - CENTRE_PX, v0 - CENTRE_PX, width, height)
            maps = self._dense_maps(r, h, ee, rnd, physics)
            rows = (vs[idx] - v0) // LATTICE_PX
            cols = (us[idx] - u0) // LATTICE_PX
            out[idx, :len(maps)] = maps[:, rows, cols].T
        if physics:
            assert self.physics is not None
            if not self.physics.reads_surface:
                out[:, 4] = swept_volume_at(height_img, us, vs, self.physics.geo)[0]
            else:
                out[:, 4], _, out[:, 7:] = volume_and_surface_at(height_img, us, vs,
                                                                 self.physics.geo)
        scores = self._to_units(out, physics)
        if not ee:
            scores.ee = scores.ee_oof = None
        if not rnd:
            scores.rnd = None
        return scores

    def _dense_maps(self, rgb: np.ndarray, height: np.ndarray, ee: bool = True,
                    rnd: bool = True, physics: bool = True) -> np.ndarray:
        """Raw maps (normalised mass, ee, ee_oof, rnd[, 0, r, q]) over one image region;
        rows not asked for (ee: ee and ee_oof; rnd; physics: r, q) are NaN."""
        x = dense_tensor(rgb, height, self.norm)
        same_whitening = replace(self.rnd_norm, clip=None) == replace(self.norm, clip=None)
        if not rnd:
            xr = None
        elif same_whitening:
            xr = x.clone()   # same whitening: only the RND clip differs (cheaper than a redo)
            if self.rnd_norm.clip is not None:
                xr[:, :3].clamp_(-self.rnd_norm.clip, self.rnd_norm.clip)
        else:
            xr = dense_tensor(rgb, height, self.rnd_norm)
        rows, cols = dense_output_shape(x.shape[2], x.shape[3])
        feat = self.mass.features(x, dense=True)
        hc = x[:, 3:4]
        blocks = block_means(hc)
        centre = centre_heights(hc, rows, cols, self.ref)
        mass = self.mass.head(feat, blocks, centre, dense=True)[:, :, :rows, :cols]
        nan = torch.full_like(mass, float("nan"))
        if ee:
            ee_map = self.ee.dense_features(feat, blocks, centre, rows, cols)
            ee_oof = self.ee_oof.dense_features(feat, blocks, centre, rows, cols)
        else:
            ee_map = ee_oof = nan
        if xr is not None:
            # the RND pair sees the mass net's heights (the clip touches colour only): with
            # the same reference, its block means and tip heights are these, computed once
            shared = ((blocks, centre) if same_whitening and self.rnd_target.ref == self.ref
                      and self.rnd_predictor.ref == self.ref else None)
            rnd_map = (self.rnd_predictor.dense(xr, shared)
                       - self.rnd_target.dense(xr, shared)) ** 2
            rnd_map = rnd_map.mean(1, keepdim=True)
        else:
            rnd_map = nan
        maps = [mass, ee_map, ee_oof, rnd_map]
        if self.physics is not None:   # row 4 (the swept volume) is filled in by the caller
            maps += [torch.zeros_like(mass),
                     self.physics.dense_head_outputs(feat, blocks, centre, rows, cols)
                     if physics else torch.cat([nan, nan], 1)]
        return torch.cat(maps, 1)[0].double().numpy()

    def _to_units(self, raw: np.ndarray, physics: bool = True) -> Scores:
        """Raw columns -> grams; a mass is never negative."""
        scores = Scores(mass=np.maximum(raw[:, 0] * self.mass_std + self.mass_mean, 0.0),
                        ee=raw[:, 1] * self.mass_std, ee_oof=raw[:, 2] * self.mass_std,
                        rnd=raw[:, 3].copy())
        if self.physics is not None and physics:
            pred = self.physics.predictive(raw[:, 4], raw[:, 5], raw[:, 6], raw[:, 7:])
            scores.prior, scores.pred_mean, scores.pred_std = pred.prior, pred.mean, pred.std
        return scores


def concat_scores(parts: list[Scores]) -> Scores:
    if not parts:
        empty = np.zeros(0)
        return Scores(empty, empty, empty, empty)
    return Scores(*(None if getattr(parts[0], k) is None
                    else np.concatenate([getattr(p, k) for p in parts]) for k in SCORE_FIELDS))
