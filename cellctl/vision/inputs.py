"""Model inputs: patches (training, per-patch scoring) and the dense whole-image transform.

The paper's input processing: a 150 x 150 px (~150 mm) patch centred on the grasp point,
height made relative to the patch centre, then pseudo-coloured with OpenCV's
`applyColorMap`. Both height encodings are offered:

* ``relative`` (**default**): the height in mm as one float channel, made relative to the
  patch centre inside the network (zero-sum first-layer kernels and an exact centre
  subtraction, models/fcn.py). It keeps the millimetre resolution that the 8-bit colour
  map throws away, and it is linear in the height, which is what lets the dense
  whole-image pass reproduce the per-patch centre subtraction exactly. Dense scoring
  needs it.
* ``colormap``: the paper's pseudo-colouring (JET over +-`COLORMAP_RANGE_MM`) as three
  more channels; scored per patch only, because colouring after subtracting each
  candidate's own centre height is not something one shared pass can do.

Colours and heights are whitened with per-channel statistics of the training set
(`InputNorm`); the RND networks also clip the whitened colours to +-5 as the RND paper does.
Flip augmentation (p = 0.5 per axis, independently) exploits the gripper's symmetry.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
import torch

from cellctl.vision.patches import PATCH_SIZE, crop

CENTRE = PATCH_SIZE // 2
COLORMAP_RANGE_MM = 50.0
HEIGHT_MODES = ("relative", "colormap")


@dataclass
class InputNorm:
    """Per-channel whitening of the inputs, fitted on the training patches, stored in bundles."""

    rgb_mean: list[float] = field(default_factory=lambda: [0.5, 0.5, 0.5])
    rgb_std: list[float] = field(default_factory=lambda: [0.25, 0.25, 0.25])
    height_mean: float = 0.0      # mean surface height (mm) of the training patches
    height_std: float = 10.0      # spread of their heights relative to the centre (mm)
    clip: float | None = None     # RND: clip whitened colours to +-clip
    height_mode: str = "relative"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> InputNorm:
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})

    @classmethod
    def fit(cls, rgb: np.ndarray, height: np.ndarray, clip: float | None = None,
            height_mode: str = "relative") -> InputNorm:
        if height_mode not in HEIGHT_MODES:
            raise ValueError(f"height_mode must be one of {HEIGHT_MODES}, got {height_mode!r}")
        # mean and std of the colours from each channel's histogram of uint8 values: the
        # same figures as over the pixels, without a float64 copy of every patch
        values = np.arange(256, dtype=np.float64) / 255.0
        means, stds = [], []
        for c in range(3):
            counts = np.bincount(np.ascontiguousarray(rgb[..., c]).ravel(), minlength=256)
            total = max(int(counts.sum()), 1)
            mean = float(counts @ values) / total
            means.append(mean)
            stds.append(float(np.sqrt(counts @ (values - mean) ** 2 / total)))
        rel_std = float(np.std(relative_height(height), dtype=np.float64))
        return cls(rgb_mean=means, rgb_std=[max(s, 1e-3) for s in stds],
                   height_mean=float(np.mean(height, dtype=np.float64)),
                   height_std=max(rel_std, 1.0),
                   clip=clip, height_mode=height_mode)

    def rgb_lut(self) -> np.ndarray:
        """3 x 256 table: uint8 value -> whitened (and clipped) float, per colour channel."""
        lut = (np.arange(256, dtype=np.float32)[None] / np.float32(255.0)
               - np.asarray(self.rgb_mean, np.float32)[:, None]) \
            / np.asarray(self.rgb_std, np.float32)[:, None]
        if self.clip is not None:
            lut = np.clip(lut, -self.clip, self.clip)
        return lut.astype(np.float32)

    def rgb_channels(self, rgb: np.ndarray) -> np.ndarray:
        """... x H x W x 3 uint8 -> ... x 3 x H x W float32, whitened (and clipped).

        A lookup table instead of float arithmetic: one pass per channel, and bit-identical
        for the patch and the dense path.
        """
        lut = self.rgb_lut()
        if rgb.ndim == 3:
            return _lut_planes(rgb, lut)
        return np.stack([lut[c][rgb[..., c]] for c in range(3)], axis=-3)


def _lut_planes(rgb: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """H x W x 3 uint8 -> 3 x H x W float32 through one table per channel (cv2.LUT: fast)."""
    planes = cv2.split(np.ascontiguousarray(rgb))
    return np.stack([cv2.LUT(planes[c], np.ascontiguousarray(lut[c].reshape(1, 256)))
                     for c in range(3)])


def fill_remaining_holes(height: np.ndarray, max_rounds: int = 20) -> np.ndarray:
    """Fill NaN pixels left in an already filled frame by normalised 5 x 5 box averaging.

    The controller fills a frame's depth before it asks for a plan (Algorithm 1: running
    average of captures, then cv2.inpaint, in cellctl.vision.fill); what arrives here has at
    most a few holes. Averaging the valid neighbours (cv2.blur, a few ms) fills those; the
    slower inpainting would dominate the plan latency for no better a grasp.
    """
    h = np.asarray(height, np.float32)
    holes = ~np.isfinite(h)
    if not holes.any():
        return h
    if holes.all():
        raise ValueError("the depth image has no valid pixel")
    h = np.where(holes, np.float32(0), h).astype(np.float32)
    weight = (~holes).astype(np.float32)
    for _ in range(max_rounds):
        num = cv2.blur(h * weight, (5, 5))
        den = cv2.blur(weight, (5, 5))
        grow = (weight == 0) & (den > 0)
        h[grow] = num[grow] / den[grow]
        weight[grow] = 1.0
        if not (weight == 0).any():
            return h
    h[weight == 0] = float(np.median(h[weight > 0]))
    return h


def relative_height(height: np.ndarray) -> np.ndarray:
    """Patch heights (... x 150 x 150) minus each patch's centre pixel."""
    h = np.asarray(height, np.float32)
    return h - h[..., CENTRE:CENTRE + 1, CENTRE:CENTRE + 1]


def colorize(rel_height: np.ndarray, range_mm: float = COLORMAP_RANGE_MM) -> np.ndarray:
    """The paper's pseudo-colouring: relative height over +-range_mm -> JET, RGB uint8."""
    scaled = np.clip((rel_height + range_mm) / (2 * range_mm) * 255.0, 0, 255).astype(np.uint8)
    bgr = cv2.applyColorMap(scaled, cv2.COLORMAP_JET)
    return bgr[..., ::-1].copy()


def flip_augment(rgb: np.ndarray, height: np.ndarray,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Flip each patch horizontally and vertically, each with probability 0.5, independently."""
    rgb, height = rgb.copy(), height.copy()
    n = rgb.shape[0]
    flip_h = rng.random(n) < 0.5
    flip_v = rng.random(n) < 0.5
    rgb[flip_h] = rgb[flip_h][:, :, ::-1]
    height[flip_h] = height[flip_h][:, :, ::-1]
    rgb[flip_v] = rgb[flip_v][:, ::-1]
    height[flip_v] = height[flip_v][:, ::-1]
    return rgb, height


def patch_tensor(rgb: np.ndarray, height: np.ndarray, norm: InputNorm) -> torch.Tensor:
    """Patches (N x 150 x 150 x 3 uint8, N x 150 x 150 absolute mm) -> N x C x 150 x 150.

    relative: the height channel is the whitened *absolute* height, exactly as in the dense
    transform; the network subtracts the centre itself (models/fcn.py). colormap: the
    paper's pseudo-coloured relative height as three channels.
    """
    colours = norm.rgb_channels(rgb)
    if norm.height_mode == "colormap":
        rel = relative_height(height)
        extra = norm.rgb_channels(np.stack([colorize(r) for r in rel])) if len(rel) else \
            np.zeros((0, 3) + rel.shape[1:], np.float32)
    else:
        extra = ((np.asarray(height, np.float32) - np.float32(norm.height_mean))
                 / np.float32(norm.height_std))[:, None].astype(np.float32)
    return torch.from_numpy(np.ascontiguousarray(np.concatenate([colours, extra], axis=1)))


def dense_tensor(rgb: np.ndarray, height: np.ndarray, norm: InputNorm) -> torch.Tensor:
    """A whole image region (H x W x 3, H x W absolute mm, holes filled) -> 1 x 4 x H x W.

    The same whitened absolute height as `patch_tensor`; the network removes each
    candidate's centre height itself (models/fcn.py), exactly.
    """
    if norm.height_mode != "relative":
        raise ValueError("the dense transform needs height_mode 'relative'")
    x = np.empty((1, 4) + height.shape, np.float32)
    x[0, :3] = _lut_planes(rgb, norm.rgb_lut())
    np.subtract(height, np.float32(norm.height_mean), out=x[0, 3], dtype=np.float32)
    x[0, 3] /= np.float32(norm.height_std)
    return torch.from_numpy(x)


def crop_patches(rgb: np.ndarray, height: np.ndarray, us: np.ndarray,
                 vs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Crop one 150 x 150 patch per candidate (edge-replicated at the image border)."""
    rgbs = np.stack([crop(rgb, u, v) for u, v in zip(us, vs, strict=True)]) if len(us) else \
        np.zeros((0, PATCH_SIZE, PATCH_SIZE, 3), np.uint8)
    hs = np.stack([crop(height, u, v) for u, v in zip(us, vs, strict=True)]) if len(us) else \
        np.zeros((0, PATCH_SIZE, PATCH_SIZE), np.float32)
    return rgbs, hs


def pad_region(image: np.ndarray, u0: int, v0: int, width: int, height: int) -> np.ndarray:
    """The window [v0, v0+height) x [u0, u0+width), edge-replicated where it leaves the image
    (the same border rule as vision.patches.crop, so dense and per-patch see equal pixels)."""
    h, w = image.shape[:2]
    if u0 >= 0 and v0 >= 0 and u0 + width <= w and v0 + height <= h:
        return image[v0:v0 + height, u0:u0 + width]
    rows = np.clip(np.arange(v0, v0 + height), 0, h - 1)
    cols = np.clip(np.arange(u0, u0 + width), 0, w - 1)
    return image[np.ix_(rows, cols)]
