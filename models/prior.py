"""The physical prior of the grasped mass: what the fingers sweep above the insertion tip.

From the camera's height map alone (no simulator quantity) and the gripper's datasheet
geometry (`GripperGeometry`: finger span along x, finger width along y, the height above the
tip the closed fingers hold, the closed capacity), at the tip height the controller's PICK
will use (`decisions.grasp_height` + `insertion_z`: the median of the 5 x 5 px at the grasp
point minus the grasp depth, never below min_z):

    V     = sum over the finger footprint of clip(h - z_tip, 0, hold) dA        (cm3)
    prior = bulk * smin(V, cap_scale * capacity) * exp(-slope_loss * g^2)      (g)

`smin` is a smooth minimum (a soft-plus style log-sum-exp of the two, `SMOOTH` of the
capacity wide): linear in V well below the capacity, flat at it. g is the slope of the
footprint's best-fit plane (mm per mm, `surface_features_patches`' first column): grains on
a tilted surface slide off the closing fingers, whichever way it tilts, so the loss is even
in g and its lowest order is g^2. `bulk` (g/cm3 on a level surface: the food's bulk
density times the share the fingers keep), `cap_scale` and `slope_loss` are the learned
numbers (`PriorParams.fit`: closed form in `bulk` on a grid of `cap_scale` with a
log-normal prior around the datasheet's 1.0 and a grid of `slope_loss` with a normal prior
around 0): robust at 20 samples. The slope is clipped to the steepest the fit saw.

What the surface under the fingers looks like (`surface_features_patches` /
`volume_and_surface_at`, the inputs of the noise model `models.physics.SurfaceNoise`): the
slope of the footprint's best-fit plane (mm per mm), the RMS of the surface about that
plane (cm: hole rims, pile edges, ridges), the share of the insertion depth the tray
floor takes from the fingers (0 on deep food, 1 where the grasp point is at the floor
clamp: fingers that scrape the floor) and the share of the footprint, grown by
`WALL_BAND_MM` on every side, that is a tray wall's rim (the camera sees the rims at the
tray's depth, `cell.toml` `depth_mm`, far above any food: fingers against a wall).

The footprint is sampled every `STRIDE_PX` pixels, and the same samples are taken on the
per-patch path (`swept_volume_patches`, a 150 px patch centred at pixel 75) and at
candidates of a whole image (`swept_volume_at`, edge-replicated as `vision.patches.crop`):
the two are the same computation on the same pixels (tests/models/test_prior.py).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

CENTRE_PX = 75          # a patch's centre pixel (vision.patches.crop, models.fcn)
TIP_RADIUS_PX = 2       # the controller's grasp-height window: 5 x 5 px median
STRIDE_PX = 3           # footprint sample pitch (px): 1/9 of the pixels keeps the dense pass fast
SMOOTH = 0.08           # width of the smooth minimum as a share of the capacity
CAP_PRIOR_SIGMA = 0.3   # log-normal prior of cap_scale around 1 (the datasheet)
CAP_GRID = np.exp(np.linspace(np.log(0.5), np.log(2.0), 41))
# slope_loss (per (mm/mm)^2) tried, and its normal prior's std around 0: a loss of 1 - e^-1
# at a slope of 1 (45 degrees) before the data speak; the grid reaches a loss of 95 % there
SLOPE_GRID = np.arange(-5, 31) / 10.0
SLOPE_PRIOR_SIGMA = 1.0
SURFACE_FEATURES = ("slope", "roughness_cm", "floor_share", "wall_share")
WALL_BAND_MM = 20.0     # how far beyond the footprint a tray wall counts as close
WALL_LEVEL = 0.9        # a pixel this high (share of the tray depth) is a wall's rim, not food


@dataclass(frozen=True)
class GripperGeometry:
    """The gripper as its datasheet gives it, and the controller's insertion rule.

    prior_scale_footprint / prior_scale_hold: multiply span and width / the hold height, to
    run the model with a deliberately wrong prior (the robustness evaluation); 1.0 normally.
    """

    span_mm: float = 70.0          # fingers open, along x
    width_mm: float = 64.0         # finger width, along y
    hold_mm: float = 45.0          # height above the tip the closed fingers keep
    capacity_cm3: float = 140.0    # what the closed fingers hold
    grasp_depth_mm: float = 20.0   # insertion below the surface (cell.toml)
    min_grasp_z_mm: float = 3.0    # never lower than this (controller.toml)
    mm_per_px: float = 1.0         # camera scale (cell.toml)
    tray_depth_mm: float = 145.0   # the trays' wall height (cell.toml [tray] depth_mm)
    prior_scale_footprint: float = 1.0
    prior_scale_hold: float = 1.0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> GripperGeometry:
        return cls(**{k: float(data[k]) for k in cls.__dataclass_fields__ if k in data})

    @property
    def hold(self) -> float:
        return self.hold_mm * self.prior_scale_hold

    def offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """Footprint sample offsets from the grasp pixel: rows (y) and columns (x), px."""
        def axis(length_mm: float) -> np.ndarray:
            length_px = length_mm * self.prior_scale_footprint / self.mm_per_px
            n = max(1, int(round(length_px / STRIDE_PX)))
            off = np.arange(n, dtype=np.int64) * STRIDE_PX - (STRIDE_PX * (n - 1)) // 2
            if np.abs(off).max() > CENTRE_PX - 1:
                raise ValueError(f"a {length_mm:g} mm footprint does not fit a 150 px patch")
            return off
        return axis(self.width_mm), axis(self.span_mm)

    def wall_band(self) -> tuple[int, int]:
        """Half height (rows) and half width (columns), px, of the footprint grown by
        WALL_BAND_MM: the region `wall_share` reads (inside a 150 px patch)."""
        s = self.prior_scale_footprint
        half_y = int(round((self.width_mm * s / 2 + WALL_BAND_MM) / self.mm_per_px))
        half_x = int(round((self.span_mm * s / 2 + WALL_BAND_MM) / self.mm_per_px))
        return min(half_y, CENTRE_PX - 1), min(half_x, CENTRE_PX - 1)

    def sample_area_mm2(self) -> float:
        dy, dx = self.offsets()
        s = self.prior_scale_footprint
        return self.span_mm * s * self.width_mm * s / (len(dx) * len(dy))


def _tip_from(centre: np.ndarray, geo: GripperGeometry) -> np.ndarray:
    """The grasp point's height (the window's median) -> the insertion height."""
    return np.maximum(centre - geo.grasp_depth_mm, geo.min_grasp_z_mm)


def _volume(foot: np.ndarray, tip: np.ndarray, geo: GripperGeometry) -> np.ndarray:
    """N x ny x nx footprint heights (float32, overwritten) and N tip heights -> swept
    volume, cm3. In place: the dense pass's budget is a few ms."""
    foot -= tip.astype(np.float32)[:, None, None]
    np.clip(foot, np.float32(0.0), np.float32(geo.hold), out=foot)
    return foot.sum(axis=(1, 2), dtype=np.float64) * (geo.sample_area_mm2() / 1000.0)


def _footprint_patches(h: np.ndarray, geo: GripperGeometry) -> tuple[np.ndarray, np.ndarray]:
    """The footprint samples (N x ny x nx, a copy) and the grasp points' heights (the 5 x 5
    median) of N x 150 x 150 float32 patches: `_footprint_at`'s pixels on the patch path."""
    r = TIP_RADIUS_PX
    win = h[:, CENTRE_PX - r:CENTRE_PX + r + 1, CENTRE_PX - r:CENTRE_PX + r + 1]
    dy, dx = geo.offsets()
    foot = h[:, CENTRE_PX + dy[:, None], CENTRE_PX + dx[None, :]]
    return foot, np.median(win.reshape(len(h), -1), axis=1)


def swept_volume_patches(height: np.ndarray, geo: GripperGeometry
                         ) -> tuple[np.ndarray, np.ndarray]:
    """N x 150 x 150 absolute heights (mm) -> swept volume (cm3) and tip height (mm)."""
    foot, centre = _footprint_patches(np.asarray(height, np.float32), geo)
    tip = _tip_from(centre, geo)
    return _volume(foot, tip, geo), tip


def _footprint_at(height_img: np.ndarray, us: np.ndarray, vs: np.ndarray,
                  geo: GripperGeometry, wall: bool = False
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The footprint samples (N x ny x nx), the grasp points' heights (the 5 x 5 median)
    and, with `wall`, the wall shares, at integer candidates (us, vs) of an H x W height
    image, edge-replicated as `vision.patches.crop`."""
    h = np.asarray(height_img, np.float32)
    us, vs = np.asarray(us, np.int64), np.asarray(vs, np.int64)
    dy, dx = geo.offsets()
    pad = int(max(np.abs(dy).max(), np.abs(dx).max(), TIP_RADIUS_PX,
                  *(geo.wall_band() if wall else ()))) + 1
    hp = np.pad(h, pad, mode="edge")
    rows = np.clip(vs, -pad, h.shape[0] + pad - 1) + pad
    cols = np.clip(us, -pad, h.shape[1] + pad - 1) + pad
    r = TIP_RADIUS_PX
    win = _blocks(hp, rows - r, cols - r, 2 * r + 1, 2 * r + 1, 1)
    foot = _blocks(hp, rows + dy[0], cols + dx[0], len(dy), len(dx), STRIDE_PX)
    walls = None
    if wall:
        # an integral image of the rim mask: every candidate's count in four lookups
        half_y, half_x = geo.wall_band()
        rims = (hp >= WALL_LEVEL * geo.tray_depth_mm).astype(np.uint8)
        cum = cv2.integral(rims, sdepth=cv2.CV_32S)      # (H + 1) x (W + 1), exact counts
        r0, r1, c0, c1 = rows - half_y, rows + half_y + 1, cols - half_x, cols + half_x + 1
        count = cum[r1, c1] - cum[r0, c1] - cum[r1, c0] + cum[r0, c0]
        walls = count / float((2 * half_y + 1) * (2 * half_x + 1))
    return foot, np.median(win.reshape(len(us), -1), axis=1), walls


def swept_volume_at(height_img: np.ndarray, us: np.ndarray, vs: np.ndarray,
                    geo: GripperGeometry) -> tuple[np.ndarray, np.ndarray]:
    """The same at integer candidates (us, vs) of an H x W height image, edge-replicated."""
    foot, centre, _ = _footprint_at(height_img, us, vs, geo)
    tip = _tip_from(centre, geo)
    return _volume(foot, tip, geo), tip


def volume_and_surface_at(height_img: np.ndarray, us: np.ndarray, vs: np.ndarray,
                          geo: GripperGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Swept volume, tip height and surface features from one read of the footprints (the
    dense pass of a model with surface noise)."""
    foot, centre, walls = _footprint_at(height_img, us, vs, geo, wall=True)
    surface = _surface(foot, centre, walls, geo)   # before _volume overwrites the samples
    tip = _tip_from(centre, geo)
    return _volume(foot, tip, geo), tip, surface


def _surface(foot: np.ndarray, centre: np.ndarray, walls: np.ndarray, geo: GripperGeometry
             ) -> np.ndarray:
    """N x ny x nx footprint heights, N grasp-point heights (the 5 x 5 median) and N wall
    shares -> N x 4 (SURFACE_FEATURES). The plane is a least-squares fit over the
    footprint samples; their offsets are centred, so its three coefficients are
    independent sums, and the residual's sum of squares is the heights' less the plane's
    (no residual is formed).
    Heights are taken relative to the grasp point (float32 keeps its precision there) and
    summed by einsum, not BLAS, whose threads would compete with the planner's own."""
    dy, dx = geo.offsets()
    x = ((dx - dx.mean()) * geo.mm_per_px).astype(np.float32)
    y = ((dy - dy.mean()) * geo.mm_per_px).astype(np.float32)
    n_s = len(y) * len(x)
    centre = np.asarray(centre, np.float32)
    f = np.asarray(foot, np.float32) - centre[:, None, None]
    level = np.einsum("nij->n", f).astype(np.float64) / n_s
    gx = np.einsum("nij,j->n", f, x).astype(np.float64) / (len(y) * float(x @ x))
    gy = np.einsum("nij,i->n", f, y).astype(np.float64) / (len(x) * float(y @ y))
    sq = np.einsum("nij,nij->n", f, f).astype(np.float64)
    resid2 = sq - n_s * level ** 2 - len(y) * float(x @ x) * gx ** 2 \
        - len(x) * float(y @ y) * gy ** 2
    rough_cm = np.sqrt(np.maximum(resid2, 0.0) / n_s) / 10.0
    unclamped = centre.astype(np.float64) - geo.grasp_depth_mm
    floor = np.clip((geo.min_grasp_z_mm - unclamped) / max(geo.grasp_depth_mm, 1e-9), 0.0, 1.0)
    return np.stack([np.hypot(gx, gy), rough_cm, floor, np.asarray(walls, np.float64)],
                    axis=1)


def surface_features_patches(height: np.ndarray, geo: GripperGeometry) -> np.ndarray:
    """N x 150 x 150 absolute heights (mm) -> N x 4 surface features (SURFACE_FEATURES)."""
    h = np.asarray(height, np.float32)
    foot, centre = _footprint_patches(h, geo)
    half_y, half_x = geo.wall_band()
    band = h[:, CENTRE_PX - half_y:CENTRE_PX + half_y + 1,
             CENTRE_PX - half_x:CENTRE_PX + half_x + 1]
    walls = (band >= WALL_LEVEL * geo.tray_depth_mm).mean(axis=(1, 2))
    return _surface(foot, centre, walls, geo)


def _blocks(img: np.ndarray, r0: np.ndarray, c0: np.ndarray, ny: int, nx: int,
            step: int) -> np.ndarray:
    """img[r0 + step * i, c0 + step * j] for i < ny, j < nx, per candidate: N x ny x nx.

    A sliding window over each of the step x step sub-sampled images (one per parity of the
    first row and column) copies contiguous blocks, several times faster than a gather of
    every sample's index (the dense pass's budget is a few ms)."""
    out = np.empty((len(r0), ny, nx), img.dtype)
    for pr in range(step):
        for pc in range(step):
            sel = np.flatnonzero((r0 % step == pr) & (c0 % step == pc))
            if len(sel) == 0:
                continue
            view = np.lib.stride_tricks.sliding_window_view(img[pr::step, pc::step], (ny, nx))
            out[sel] = view[(r0[sel] - pr) // step, (c0[sel] - pc) // step]
    return out


def smin(volume: np.ndarray, cap: float | np.ndarray) -> np.ndarray:
    """Smooth minimum of the swept volume and the capacity (>= 0): V well below cap, cap
    well above, a log-sum-exp blend SMOOTH * cap wide in between."""
    cap = np.asarray(cap, np.float64)
    k = SMOOTH * cap
    v = np.asarray(volume, np.float64)
    out = -k * np.logaddexp(-v / k, -cap / k)
    return np.maximum(out, 0.0)


@dataclass(frozen=True)
class PriorParams:
    """bulk (g per cm3 swept on a level surface), cap_scale (capacity = cap_scale * datasheet
    capacity) and slope_loss (the log-mass lost per (mm/mm)^2 of footprint slope, the slope
    clipped to slope_max, the steepest the fit saw; 0: a prior fitted without slopes)."""

    bulk: float
    cap_scale: float
    slope_loss: float = 0.0
    slope_max: float = 0.0

    @property
    def reads_slope(self) -> bool:
        return self.slope_loss != 0.0

    def predict(self, volume: np.ndarray, capacity_cm3: float,
                slope: np.ndarray | None = None) -> np.ndarray:
        base = np.maximum(self.bulk * smin(volume, self.cap_scale * capacity_cm3), 0.0)
        if not self.reads_slope:
            return base
        if slope is None:
            raise ValueError("this prior reads the footprint's slope: pass it")
        g = np.clip(np.asarray(slope, np.float64), 0.0, self.slope_max)
        return base * np.exp(-self.slope_loss * g ** 2)

    def to_dict(self) -> dict:
        return {"bulk": self.bulk, "cap_scale": self.cap_scale,
                "slope_loss": self.slope_loss, "slope_max": self.slope_max}

    @classmethod
    def from_dict(cls, data: dict) -> PriorParams:
        return cls(float(data["bulk"]), float(data["cap_scale"]),
                   float(data.get("slope_loss", 0.0)), float(data.get("slope_max", 0.0)))

    @classmethod
    def fit(cls, volume: np.ndarray, mass: np.ndarray, capacity_cm3: float,
            slope: np.ndarray | None = None) -> PriorParams:
        """Least squares in `bulk` (closed form) for each (cap_scale, slope_loss) of the
        grids; the grid point of the highest profile likelihood times the priors wins.
        slope None: no slope term (slope_loss 0)."""
        return cls.fit_scored(volume, mass, capacity_cm3, slope)[0]

    @classmethod
    def fit_scored(cls, volume: np.ndarray, mass: np.ndarray, capacity_cm3: float,
                   slope: np.ndarray | None = None) -> tuple[PriorParams, float]:
        """`fit` and its score (negative log profile likelihood plus priors; lower is
        better), to compare geometries."""
        v = np.asarray(volume, np.float64)
        m = np.asarray(mass, np.float64)
        n = max(len(m), 1)
        base = np.stack([smin(v, c * capacity_cm3) for c in CAP_GRID])      # caps x n
        if slope is None:
            losses, g_max = np.zeros(1), 0.0
            keep = np.ones((1, len(m)))
        else:
            g = np.clip(np.asarray(slope, np.float64), 0.0, None)
            g_max = float(g.max()) if len(g) else 0.0
            losses = SLOPE_GRID
            keep = np.exp(-losses[:, None] * g[None, :] ** 2)                # losses x n
        s = base[:, None, :] * keep[None, :, :]                               # caps x losses x n
        ss = np.einsum("cln,cln->cl", s, s)
        sm = np.einsum("cln,n->cl", s, m)
        bulk = np.where(ss > 0, np.maximum(sm / np.where(ss > 0, ss, 1.0), 0.0), 0.0)
        sse = (m @ m - 2.0 * bulk * sm + bulk ** 2 * ss).clip(0.0) + 1e-9
        score = (0.5 * n * np.log(sse / n)
                 + 0.5 * (np.log(CAP_GRID)[:, None] / CAP_PRIOR_SIGMA) ** 2
                 + 0.5 * (losses[None, :] / SLOPE_PRIOR_SIGMA) ** 2)
        ci, li = np.unravel_index(int(np.argmin(score)), score.shape)
        loss = float(losses[li])
        return (cls(float(bulk[ci, li]), float(CAP_GRID[ci]), loss, g_max if loss else 0.0),
                float(score[ci, li]))
