"""The small fully convolutional network behind the mass, EE and RND models.

One architecture, two ways to run it:

* **patch** — input N x C x 150 x 150, one patch per candidate, output N x out_dim.
* **dense** — input 1 x C x H x W, the whole tray image, output out_dim x H' x W' on a
  lattice of pitch `LATTICE_PX` (10 px): output (i, j) is exactly the patch result for the
  patch whose top-left pixel is (10 j, 10 i) of the input, i.e. the candidate centred at
  (10 j + 75, 10 i + 75).

Receptive field = the 150 px patch, and no layer pads, so the dense pass sees exactly the
pixels a patch would. Strided layers are turned into dilated ones in the dense pass
("shift and stitch"), which keeps the output on the 10 px lattice.

The patch's height is relative to its centre pixel (the paper). That subtraction is a
per-candidate constant, which a shared dense pass cannot apply before a non-linearity, so
height enters the network by two routes that are both invariant to — or linear in — it:

1. the first conv's height kernels are constrained to sum to zero (each output channel's
   height weights have their mean removed in the forward pass), so conv(h - h_c) = conv(h)
   exactly: this route sees slopes, edges and holes, never the absolute level;
2. the 10 x 10 block means of the height map (15 x 15 per patch) go *linearly* into the
   head's first layer (and, through a linear skip, straight to the output); there
   conv(b - h_r) = conv(b) - h_r * sum(kernel) per output, which the dense pass applies
   with the reference height h_r of each output's own candidate. This route gives the head
   the height profile under and around the gripper relative to h_r.

The reference h_r (`HeightRef`) is by default the gripper's insertion tip as the controller
computes it from the same depth, max(median of the 5 x 5 px at the grasp point - grasp
depth, min_z): the fingers take what lies above the tip, and on shallow food the tip stops
at min_z, so "height above the tip" is what the grasped mass follows (the paper's centre
pixel, `height_ref="centre"`, left the network to learn the floor clamp from 50 samples).

Shapes, patch path: 150 -conv1 k10 s10-> 15 -conv2 k4-> 12 -maxpool 2-> 6 -conv3 k3-> 4
-head k4-> 1; block means 15 -head k15-> 1. Dense: the same, with the pool at stride 1 and
conv3 / head at dilation 2.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812  (the PyTorch convention)
from torch import nn

PATCH_PX = 150
CENTRE_PX = PATCH_PX // 2          # the centre pixel of an even patch, as vision.patches.crop
LATTICE_PX = 10                    # conv1 stride: the dense output pitch in pixels
BLOCKS = PATCH_PX // LATTICE_PX    # 15 blocks across a patch
TIP_RADIUS_PX = 2                  # the controller's grasp-height window: 5 x 5 px median
HEIGHT_REFS = ("tip", "centre")
SKIP_CELLS = 5                     # the linear skip's kernel: 5 x 5 cells of 3 x 3 blocks


@dataclass(frozen=True)
class NetConfig:
    """Sizes of one network. Few channels on purpose: 50-200 samples is the regime."""

    c1: int = 8
    c2: int = 16
    c3: int = 16
    hidden: int = 16
    out_dim: int = 1
    # 0: with the tip-relative inputs the fit is limited by its data, not by co-adaptation;
    # dropout 0.2 cost 0.1-0.4 g validation MAE at 50-200 coffee samples (docs/models.md)
    dropout: float = 0.0
    # "relative": RGB + one height channel (zero-sum first-layer height kernels and a linear
    # block-mean route; dense path exact). "colormap": RGB + the pseudo-coloured relative
    # height as 3 more channels (the paper's input); per-patch only, no dense path.
    height_mode: str = "relative"
    # The food's own height at the grasp point (above the tray floor) as one more input of the
    # head. The paper's relative heights cannot see the floor; a tray that empties makes
    # shallow grasps whose fingers stop on it (see docs/models.md). False: the paper exactly.
    absolute_centre: bool = True
    # What the linear height route (and the grasp-point scalar) is relative to.
    # "tip" (default): the gripper's insertion tip, computed from the depth image exactly as
    # the controller's PICK does it: max(median of the 5 x 5 px around the grasp point -
    # grasp_depth_mm, min_grasp_z_mm). The fingers take what lies above the tip, and on a
    # shallow tray the tip stops at min_grasp_z_mm, so the relevant profile is the height
    # above the tip, not above the centre (docs/models.md: 3.4 -> ~1 g MAE at 200 coffee
    # samples). "centre": relative to the centre pixel (the paper; bundles before format 3).
    height_ref: str = "tip"
    # the packaged cell.toml [motion] grasp_depth_mm and controller.toml min_grasp_z_mm;
    # training takes them from those files (cellctl.training.pipeline.site_net_config)
    grasp_depth_mm: float = 20.0
    min_grasp_z_mm: float = 3.0
    # A linear route from the tip-relative block means straight to the outputs (beside the
    # hidden layer): the mass is close to linear in the food above the tip, and a linear
    # path fits that from 50 samples where a ReLU layer alone does not.
    linear_skip: bool = True

    def __post_init__(self) -> None:
        if self.height_ref not in HEIGHT_REFS:
            raise ValueError(f"height_ref must be one of {HEIGHT_REFS}, got {self.height_ref!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> NetConfig:
        data = dict(data)
        # bundles written before these fields existed used the centre pixel, no skip
        data.setdefault("height_ref", "centre")
        data.setdefault("linear_skip", False)
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})

    @property
    def in_channels(self) -> int:
        return 4 if self.height_mode == "relative" else 6


class Stem(nn.Module):
    """conv1 (10 x 10, stride 10) -> conv2 (4 x 4) -> max-pool 2 -> conv3 (3 x 3): C3 x 4 x 4."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.relative = cfg.height_mode == "relative"
        self.conv1 = nn.Conv2d(cfg.in_channels, cfg.c1, LATTICE_PX, stride=LATTICE_PX)
        self.conv2 = nn.Conv2d(cfg.c1, cfg.c2, 4)
        self.conv3 = nn.Conv2d(cfg.c2, cfg.c3, 3)

    def conv1_weight(self) -> torch.Tensor:
        w = self.conv1.weight
        if not self.relative:
            return w
        height = w[:, 3:4] - w[:, 3:4].mean(dim=(2, 3), keepdim=True)  # zero-sum height kernels
        return torch.cat([w[:, :3], height], dim=1)

    def first(self, x: torch.Tensor, codes: torch.Tensor | None = None) -> torch.Tensor:
        """conv1, optionally on flipped patches without flipping the (large) input.

        Because 150 = 15 x 10 exactly, conv1(flip(x)) = flip(conv1 with the flipped kernel
        (x)) on the 15 x 15 block grid: each flip group is convolved with its flipped kernel
        and only the small 15 x 15 output is flipped. Sorted codes (as the trainer makes
        them) need no copy of the input.
        codes: per patch, bit 0 = left-right flip, bit 1 = up-down flip.
        """
        w = self.conv1_weight()
        if codes is None:
            return F.conv2d(x, w, self.conv1.bias, stride=LATTICE_PX)
        order = torch.argsort(codes, stable=True)
        is_sorted = bool(torch.all(codes[1:] >= codes[:-1])) if len(codes) > 1 else True
        xs, cs = (x, codes) if is_sorted else (x[order], codes[order])
        y = _by_flip_group(w, cs, lambda rows, kernel: F.conv2d(
            xs[rows], kernel, self.conv1.bias, stride=LATTICE_PX))
        if not is_sorted:
            y = y[torch.argsort(order)]
        return y

    def first_blocks(self, u: torch.Tensor, codes: torch.Tensor | None = None) -> torch.Tensor:
        """conv1 on patches in block layout (`to_blocks`): N x 225 x C*100 -> N x C1 x 15 x 15.

        conv1's stride equals its kernel, so it sees every 10 x 10 block once and is a matrix
        product of the blocks with the flattened kernel; on CPU its backward is several times
        faster than the strided convolution's (the training hot path). Flips as in `first`.
        """
        w = self.conv1_weight()
        n = len(u)
        codes = codes if codes is not None else torch.zeros(n, dtype=torch.long)
        if n > 1 and not bool(torch.all(codes[1:] >= codes[:-1])):
            raise ValueError("first_blocks needs sorted flip codes (random_codes makes them)")

        def product(rows: slice, kernel: torch.Tensor) -> torch.Tensor:
            flat = kernel.reshape(len(kernel), -1)
            y = torch.addmm(self.conv1.bias, u[rows].reshape(-1, flat.shape[1]), flat.t())
            return y.view(-1, BLOCKS, BLOCKS, len(kernel)).permute(0, 3, 1, 2)

        return _by_flip_group(w, codes, product)

    def forward(self, x: torch.Tensor, dense: bool = False,
                codes: torch.Tensor | None = None) -> torch.Tensor:
        return self.rest(self.first(x, codes), dense)

    def rest(self, y: torch.Tensor, dense: bool = False) -> torch.Tensor:
        """Everything after conv1 (its output before the ReLU)."""
        y = F.relu(y)
        y = F.relu(self.conv2(y))
        if dense:
            # 2 x 2 max at stride 1 as three element-wise maxima: same values as max_pool2d,
            # several times faster on these small maps
            y = torch.maximum(torch.maximum(y[:, :, :-1, :-1], y[:, :, 1:, :-1]),
                              torch.maximum(y[:, :, :-1, 1:], y[:, :, 1:, 1:]))
            return F.relu(F.conv2d(y, self.conv3.weight, self.conv3.bias, dilation=2))
        y = F.max_pool2d(y, 2, stride=2)
        return F.relu(self.conv3(y))


def _by_flip_group(w: torch.Tensor, codes: torch.Tensor,
                   conv: Callable[[slice, torch.Tensor], torch.Tensor]) -> torch.Tensor:
    """conv1 per flip group of a batch with sorted codes: each group's rows convolved with
    the kernel flipped as its code says, then the 15 x 15 output flipped back."""
    parts, start = [], 0
    for code, count in enumerate(torch.bincount(codes, minlength=4).tolist()):
        if count == 0:
            continue
        dims = [d for bit, d in ((1, 3), (2, 2)) if code & bit]
        y = conv(slice(start, start + count), w.flip(dims) if dims else w)
        parts.append(y.flip(dims) if dims else y)
        start += count
    return torch.cat(parts)


class Head(nn.Module):
    """Stem features (4 x 4) + relative block-mean heights (15 x 15) -> hidden -> out_dim."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.relative = cfg.height_mode == "relative"
        self.conv_f = nn.Conv2d(cfg.c3, cfg.hidden, 4)
        self.conv_h = nn.Conv2d(1, cfg.hidden, BLOCKS, bias=False) if self.relative else None
        self.w_abs = (nn.Parameter(torch.zeros(1, cfg.hidden, 1, 1))
                      if self.relative and cfg.absolute_centre else None)
        self.drop = nn.Dropout(cfg.dropout)
        self.fc = nn.Conv2d(cfg.hidden, cfg.hidden, 1)
        self.out = nn.Conv2d(cfg.hidden, cfg.out_dim, 1)
        skip = self.relative and cfg.linear_skip
        # the skip's 15 x 15 kernel is a 5 x 5 one spread over 3 x 3 blocks each (25 weights,
        # not 225: smooth by construction, which 50 samples need); zero at the start
        self.skip_w = (nn.Parameter(torch.zeros(cfg.out_dim, 1, SKIP_CELLS, SKIP_CELLS))
                       if skip else None)
        self.skip_abs = (nn.Parameter(torch.zeros(1, cfg.out_dim, 1, 1))
                         if skip and cfg.absolute_centre else None)

    def forward(self, feat: torch.Tensor, blocks: torch.Tensor | None,
                centre: torch.Tensor | None = None, dense: bool = False) -> torch.Tensor:
        """blocks: block means of the (whitened, absolute) height; centre: the height at each
        output's own grasp point (N x 1 x 1 x 1 per patch, N x 1 x H' x W' dense)."""
        if dense:
            z = F.conv2d(feat, self.conv_f.weight, self.conv_f.bias, dilation=2)
        else:
            z = self.conv_f(feat)
        skip = None
        if self.conv_h is not None:
            assert blocks is not None and centre is not None
            # conv(b - h_c) = conv(b) - h_c * sum(w): relative heights, exactly, on both paths
            # (h_c: the reference of each output's own candidate, the tip or the centre)
            zh = _relative_conv(self.conv_h, blocks, centre, self.w_abs)
            rows, cols = min(z.shape[2], zh.shape[2]), min(z.shape[3], zh.shape[3])
            z = z[:, :, :rows, :cols] + zh[:, :, :rows, :cols]
            if self.skip_w is not None:
                skip = _relative_conv(_spread(self.skip_w), blocks, centre, self.skip_abs)
        z = self.drop(F.relu(z))
        z = self.drop(F.relu(self.fc(z)))
        out = self.out(z)
        if skip is not None:
            rows, cols = min(out.shape[2], skip.shape[2]), min(out.shape[3], skip.shape[3])
            out = out[:, :, :rows, :cols] + skip[:, :, :rows, :cols]
        return out


def _spread(cells: torch.Tensor) -> torch.Tensor:
    """A 5 x 5 cell kernel as the 15 x 15 block kernel it stands for (3 x 3 blocks a cell)."""
    rep = BLOCKS // SKIP_CELLS
    return cells.repeat_interleave(rep, 2).repeat_interleave(rep, 3)


def _relative_conv(conv: nn.Conv2d | torch.Tensor, blocks: torch.Tensor, ref: torch.Tensor,
                   w_abs: torch.Tensor | None) -> torch.Tensor:
    """conv(blocks - ref) [+ ref * w_abs], with ref one value per output (exact, both paths).
    conv: a bias-free conv module or its kernel."""
    weight = conv if isinstance(conv, torch.Tensor) else conv.weight
    zh = F.conv2d(blocks, weight)
    rows, cols = zh.shape[2], zh.shape[3]
    c = ref[:, :, :rows, :cols]
    zh = zh - c * weight.sum(dim=(1, 2, 3)).view(1, -1, 1, 1)
    if w_abs is not None:
        zh = zh + c * w_abs
    return zh


def flip_by_codes(y: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
    """Flip each item of N x C x H x W left-right (code bit 0) and up-down (code bit 1)."""
    lr = (codes & 1).bool().view(-1, 1, 1, 1)
    ud = (codes & 2).bool().view(-1, 1, 1, 1)
    y = torch.where(lr, y.flip(3), y)
    return torch.where(ud, y.flip(2), y)


def random_codes(n: int, rng) -> torch.Tensor:
    """Flip codes for augmentation: each axis flipped with probability 0.5, independently.

    Sorted, so that FCNet can convolve each flip group as a slice of the batch; the batch's
    order carries no meaning (the trainer shuffles which samples go into it).
    """
    codes = rng.integers(0, 2, n) + 2 * rng.integers(0, 2, n)
    return torch.from_numpy(np.sort(codes)).long()


def block_means(height: torch.Tensor) -> torch.Tensor:
    """Mean of each 10 x 10 block (patch: N x 1 x 15 x 15; dense: on the 10 px lattice)."""
    return F.avg_pool2d(height, LATTICE_PX, stride=LATTICE_PX)


@dataclass(frozen=True)
class HeightRef:
    """The per-candidate height the linear route is made relative to, in whitened units.

    "centre": the patch's centre pixel. "tip": the controller's insertion height
    max(median of the 5 x 5 px window - grasp depth, min_z) (decisions.grasp_height and
    insertion_z); whitening is monotonic, so the median of whitened heights is the whitened
    median. Computed from the same pixels on the patch and the dense path.
    """

    mode: str = "centre"
    depth: float = 0.0            # grasp depth / height_std
    floor: float = float("-inf")  # (min_z - height_mean) / height_std

    @classmethod
    def of(cls, cfg: NetConfig, height_mean: float, height_std: float) -> HeightRef:
        if cfg.height_ref == "centre":
            return cls()
        return cls("tip", float(np.float32(cfg.grasp_depth_mm) / np.float32(height_std)),
                   float((np.float32(cfg.min_grasp_z_mm) - np.float32(height_mean))
                         / np.float32(height_std)))

    def _tip(self, med: torch.Tensor) -> torch.Tensor:
        return torch.clamp(med - np.float32(self.depth), min=np.float32(self.floor))

    def patch(self, h: torch.Tensor) -> torch.Tensor:
        """N x 1 x 150 x 150 whitened heights -> N x 1 x 1 x 1."""
        if self.mode == "centre":
            return h[:, :, CENTRE_PX:CENTRE_PX + 1, CENTRE_PX:CENTRE_PX + 1]
        r = TIP_RADIUS_PX
        return self.window(h[:, 0, CENTRE_PX - r:CENTRE_PX + r + 1,
                             CENTRE_PX - r:CENTRE_PX + r + 1])

    def window(self, win: torch.Tensor) -> torch.Tensor:
        """The tip reference from each patch's 5 x 5 px window at its grasp point."""
        med = win.reshape(len(win), -1).median(dim=1).values
        return self._tip(med).view(-1, 1, 1, 1)

    def dense(self, height: torch.Tensor, rows: int, cols: int) -> torch.Tensor:
        """1 x 1 x H x W whitened heights -> the reference behind each dense output (i, j)."""
        if self.mode == "centre":
            c = height[:, :, CENTRE_PX::LATTICE_PX, CENTRE_PX::LATTICE_PX]
            return c[:, :, :rows, :cols]
        r = TIP_RADIUS_PX
        span = LATTICE_PX * (rows - 1) + 1
        spanc = LATTICE_PX * (cols - 1) + 1
        shifted = [height[:, 0, CENTRE_PX + dy:CENTRE_PX + dy + span:LATTICE_PX,
                          CENTRE_PX + dx:CENTRE_PX + dx + spanc:LATTICE_PX]
                   for dy in range(-r, r + 1) for dx in range(-r, r + 1)]
        med = torch.stack(shifted, dim=-1).median(dim=-1).values
        return self._tip(med)[:, None]


def patch_height_inputs(x: torch.Tensor, ref: HeightRef | None = None
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Block means (N x 1 x 15 x 15) and reference height (N x 1 x 1 x 1) of patches."""
    h = x[:, 3:4]
    return block_means(h), (ref or HeightRef()).patch(h)


def to_blocks(x: torch.Tensor) -> torch.Tensor:
    """Patches N x C x 150 x 150 -> block layout N x 225 x C*100: row i*15 + j holds the
    C x 10 x 10 pixels of block (i, j). `FCNet.forward_blocks` trains on it."""
    n, c = x.shape[:2]
    return (x.reshape(n, c, BLOCKS, LATTICE_PX, BLOCKS, LATTICE_PX)
            .permute(0, 2, 4, 1, 3, 5).reshape(n, BLOCKS * BLOCKS, c * LATTICE_PX ** 2))


def block_height_inputs(u: torch.Tensor, ref: HeightRef | None = None
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """`patch_height_inputs` of patches in block layout: the height is channel 3, and the
    grasp point's 5 x 5 px window lies inside block (7, 7) (pixels 73-77 of block 70-79)."""
    n = len(u)
    h = u.view(n, BLOCKS, BLOCKS, -1, LATTICE_PX, LATTICE_PX)[:, :, :, 3]
    means = h.mean(dim=(3, 4)).view(n, 1, BLOCKS, BLOCKS)
    ref = ref or HeightRef()
    mid, off = CENTRE_PX // LATTICE_PX, CENTRE_PX % LATTICE_PX
    if ref.mode == "centre":
        return means, h[:, mid, mid, off, off].view(-1, 1, 1, 1)
    r = TIP_RADIUS_PX
    return means, ref.window(h[:, mid, mid, off - r:off + r + 1, off - r:off + r + 1])


def centre_heights(height: torch.Tensor, rows: int, cols: int,
                   ref: HeightRef | None = None) -> torch.Tensor:
    """The reference height of the candidate behind each dense output (i, j)."""
    return (ref or HeightRef()).dense(height, rows, cols)


def dense_output_shape(height_px: int, width_px: int) -> tuple[int, int]:
    """Rows and columns of the dense map for an input of this size (patches fully inside)."""
    return ((height_px - PATCH_PX) // LATTICE_PX + 1, (width_px - PATCH_PX) // LATTICE_PX + 1)


class FCNet(nn.Module):
    """Stem + head: the mass estimator, the RND target and the RND predictor."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.stem = Stem(cfg)
        self.head = Head(cfg)
        self.ref = HeightRef()

    def set_height_norm(self, height_mean: float, height_std: float) -> FCNet:
        """The inputs' height whitening, which the tip reference needs (not a weight)."""
        self.ref = HeightRef.of(self.cfg, height_mean, height_std)
        return self

    def features(self, x: torch.Tensor, dense: bool = False) -> torch.Tensor:
        return self.stem(x, dense=dense)

    def forward(self, x: torch.Tensor, codes: torch.Tensor | None = None) -> torch.Tensor:
        """Patch path: N x C x 150 x 150 -> N x out_dim.

        The height channel is the whitened absolute height; the network makes it relative
        to the patch centre itself (the same computation as the dense path).
        codes: optional per-patch flip codes (augmentation), equal to flipping x about its
        grasp point (whose height, the centre, a flip does not change).
        """
        blocks, centre = patch_height_inputs(x, self.ref) if self.head.relative else (None, None)
        if blocks is not None and codes is not None:
            blocks = flip_by_codes(blocks, codes)
        return self.head(self.stem(x, codes=codes), blocks, centre).flatten(1)

    def forward_blocks(self, u: torch.Tensor, codes: torch.Tensor | None = None
                       ) -> torch.Tensor:
        """`forward` on patches in block layout (`to_blocks(x)`): the same outputs, with conv1
        as a matrix product (`Stem.first_blocks`). codes must be sorted (`random_codes`)."""
        blocks, centre = (block_height_inputs(u, self.ref) if self.head.relative
                          else (None, None))
        if blocks is not None and codes is not None:
            blocks = flip_by_codes(blocks, codes)
        return self.head(self.stem.rest(self.stem.first_blocks(u, codes)), blocks,
                         centre).flatten(1)

    def dense(self, x: torch.Tensor,
              height_inputs: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """Dense path: 1 x C x H x W (whitened absolute height) -> 1 x out_dim x H' x W'.
        height_inputs: (block means, reference heights) of this x's height channel and this
        network's reference, when another network on the same heights computed them."""
        if not self.head.relative:
            raise ValueError("a colormap-input network has no dense path; score per patch")
        rows, cols = dense_output_shape(x.shape[2], x.shape[3])
        if height_inputs is None:
            height = x[:, 3:4]
            height_inputs = (block_means(height), centre_heights(height, rows, cols, self.ref))
        out = self.head(self.stem(x, dense=True), *height_inputs, dense=True)
        return out[:, :, :rows, :cols]


class ErrorHead(nn.Module):
    """EE: its own head on the mass model's (frozen) stem; predicts |y - y_hat| >= 0.

    Sharing the stem (a) keeps EE as cheap as one head in the dense pass and (b) is a
    strong regulariser at 50-200 samples: only the head's few hundred weights fit the
    residuals, on features already shaped by the mass task.
    """

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.head = Head(NetConfig(**{**cfg.to_dict(), "out_dim": 1}))

    def forward_features(self, feat: torch.Tensor, blocks: torch.Tensor | None,
                         centre: torch.Tensor | None) -> torch.Tensor:
        return F.softplus(self.head(feat, blocks, centre)).flatten(1)

    def dense_features(self, feat: torch.Tensor, blocks: torch.Tensor,
                       centre: torch.Tensor, rows: int, cols: int) -> torch.Tensor:
        out = F.softplus(self.head(feat, blocks, centre, dense=True))
        return out[:, :, :rows, :cols]


def frozen(module: nn.Module) -> nn.Module:
    for p in module.parameters():
        p.requires_grad_(False)
    return module.eval()
