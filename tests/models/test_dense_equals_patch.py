"""The dense whole-image pass equals the per-patch crop computation at every candidate."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from cellctl.planner.candidates import paper_grid, strided
from cellctl.training.synthetic import synthetic_frame
from cellctl.vision.inputs import InputNorm, fill_remaining_holes
from models.estimator import ModelSet
from models.fcn import FCNet, NetConfig, random_codes, to_blocks

torch.set_num_threads(1)


def _models(seed: int = 3, **net) -> ModelSet:
    norm = InputNorm(rgb_mean=[0.4, 0.3, 0.2], rgb_std=[0.2, 0.15, 0.1], height_mean=51.5,
                     height_std=9.0)
    ms = ModelSet(NetConfig(**net), norm, replace(norm, clip=5.0), 22.0, 5.0, seed=seed)
    # make every head non-trivial: random biases so no ReLU region is dead everywhere
    with torch.no_grad():
        for net in (ms.mass, ms.ee, ms.ee_oof, ms.rnd_predictor):
            for p in net.parameters():
                p.add_(0.05 * torch.randn_like(p))
    return ms.eval()


@pytest.fixture(scope="module")
def scene():
    frame = synthetic_frame(seed=5)
    rgb = frame.rgb[20:500, 10:720]
    height = fill_remaining_holes(frame.camera_z_mm - frame.depth_mm[20:500, 10:720])
    corners = np.array([[50, 50], [653, 50], [653, 427], [50, 427]], float)
    return rgb, height, corners


def _assert_equal(a, b, tol=1e-4):
    for key in ("mass", "ee", "ee_oof", "rnd"):
        da, db = getattr(a, key), getattr(b, key)
        assert np.all(np.isfinite(da)) and np.std(da) > 0, key
        np.testing.assert_allclose(da, db, atol=tol, rtol=0, err_msg=key)


def test_dense_equals_patch_on_the_paper_grid(scene):
    rgb, height, corners = scene
    cands = paper_grid(corners, 35)
    assert len(cands) == 900
    ms = _models()
    dense = ms.dense_scores(rgb, height, cands.u, cands.v)
    patch = ms.patch_scores_at(rgb, height, cands.u, cands.v)
    _assert_equal(dense, patch)


def test_dense_equals_patch_at_several_lattice_phases_and_borders(scene):
    rgb, height, corners = scene
    cands = strided(corners, 35, 7)           # many phases (7 is coprime to the 10 px lattice)
    pick = np.random.default_rng(0).choice(len(cands), 60, replace=False)
    # plus candidates whose patches leave the image (edge-replicated on both paths)
    u = np.concatenate([cands.u[pick], [3, 700, 40]])
    v = np.concatenate([cands.v[pick], [4, 470, 250]])
    ms = _models(seed=4)
    _assert_equal(ms.dense_scores(rgb, height, u, v), ms.patch_scores_at(rgb, height, u, v))


def test_only_the_grasp_point_height_sees_the_absolute_level(scene):
    rgb, height, corners = scene
    cands = paper_grid(corners, 35)
    # the paper: heights relative to the centre
    paper = _models(absolute_centre=False, height_ref="centre", linear_skip=False)
    a = paper.dense_scores(rgb, height, cands.u, cands.v)
    b = paper.dense_scores(rgb, height + 37.0, cands.u, cands.v)
    _assert_equal(a, b, tol=2e-4)
    ours = _models()                            # plus the food's height at the grasp point
    lifted = ours.dense_scores(rgb, height + 37.0, cands.u, cands.v)
    base = ours.dense_scores(rgb, height, cands.u, cands.v)
    assert np.abs(lifted.mass - base.mass).max() > 0.01


def test_dense_equals_patch_with_the_tip_on_the_floor(scene):
    """Shallow food: the tip reference clamps at min_grasp_z for part of the candidates."""
    rgb, height, corners = scene
    cands = paper_grid(corners, 35)
    shallow = np.maximum(height - 40.0, 0.0).astype(np.float32)   # 0-40 mm of food
    ms = _models(seed=6)
    tip = ms.patch_scores_at(rgb, shallow, cands.u, cands.v)
    _assert_equal(ms.dense_scores(rgb, shallow, cands.u, cands.v), tip)


def test_the_tip_reference_is_the_controllers_insertion_height(scene):
    from cellctl.controller import decisions
    from cellctl.vision.inputs import crop_patches, patch_tensor
    from models.fcn import HeightRef

    rgb, height, corners = scene
    cands = paper_grid(corners, 35)
    shallow = np.maximum(height - 40.0, 0.0).astype(np.float32)   # 0-40 mm of food
    norm = InputNorm(height_mean=20.0, height_std=7.0)
    ref = HeightRef.of(NetConfig(), norm.height_mean, norm.height_std)
    pick = np.arange(0, 900, 37)
    r, h = crop_patches(rgb, shallow, cands.u[pick], cands.v[pick])
    got = ref.patch(patch_tensor(r, h, norm)[:, 3:4]).flatten().numpy() * 7.0 + 20.0
    want = [decisions.insertion_z(float(np.median(shallow[v - 2:v + 3, u - 2:u + 3])), 20.0, 3.0)
            for u, v in zip(cands.u[pick], cands.v[pick], strict=True)]
    assert min(want) == 3.0 < max(want)          # some clamped at the floor, some not
    np.testing.assert_allclose(got, want, atol=1e-4)


def test_flip_codes_equal_flipping_the_input():
    torch.manual_seed(0)
    net = FCNet(NetConfig(out_dim=3)).eval()
    x = torch.randn(16, 4, 150, 150)
    # a flip is about the grasp point, whose height it keeps: make the 2 x 2 middle equal so
    # flipping the tensor itself keeps the centre pixel's value too
    x[:, 3, 74:76, 74:76] = x[:, 3, 75:76, 75:76]
    codes = random_codes(16, np.random.default_rng(1))
    flipped = x.clone()
    for i, c in enumerate(codes.tolist()):
        if c & 1:
            flipped[i] = flipped[i].flip(2)   # per-item dims: C, H, W -> W is 2
        if c & 2:
            flipped[i] = flipped[i].flip(1)
    with torch.no_grad():
        torch.testing.assert_close(net(x, codes), net(flipped), atol=1e-5, rtol=0)
        shuffled = codes[torch.randperm(16)]       # unsorted codes take the copying path
        ref = torch.stack([net(flipped_i[None])[0] for flipped_i in
                           [_flip(x[i], int(shuffled[i])) for i in range(16)]])
        torch.testing.assert_close(net(x, shuffled), ref, atol=1e-5, rtol=0)


@pytest.mark.parametrize("height_ref", ["tip", "centre"])
def test_the_block_layout_the_trainer_uses_equals_the_patch_path(height_ref):
    """Training runs FCNet on to_blocks(x) with conv1 as a matrix product; the outputs and
    the weight gradients are those of the patch path, flip codes included."""
    torch.manual_seed(0)
    net = FCNet(NetConfig(out_dim=2, height_ref=height_ref)).set_height_norm(50.0, 9.0)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    x = torch.randn(12, 4, 150, 150)
    codes = random_codes(12, np.random.default_rng(2))
    assert len(set(codes.tolist())) > 1
    grads = []
    for out in (net(x, codes), net.forward_blocks(to_blocks(x), codes)):
        net.zero_grad()
        (out ** 2).sum().backward()
        grads.append([p.grad.clone() for p in net.parameters()])
        grads[-1].insert(0, out.detach())
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="sorted"):
        net.forward_blocks(to_blocks(x), codes.flip(0))


def _flip(x: torch.Tensor, code: int) -> torch.Tensor:
    if code & 1:
        x = x.flip(2)
    if code & 2:
        x = x.flip(1)
    return x


def test_colormap_networks_score_per_patch_only(scene):
    rgb, height, corners = scene
    norm = InputNorm(height_mode="colormap")
    ms = ModelSet(NetConfig(height_mode="colormap"), norm, replace(norm, clip=5.0), 20, 4)
    ms.eval()
    with pytest.raises(ValueError, match="dense"):
        ms.mass.dense(torch.zeros(1, 6, 200, 200))
    cands = paper_grid(corners, 35)
    u, v = cands.u[:10], cands.v[:10]
    # dense_scores falls back to the per-patch path for such a bundle
    np.testing.assert_allclose(ms.dense_scores(rgb, height, u, v).mass,
                               ms.patch_scores_at(rgb, height, u, v).mass)


def _with_physics(ms: ModelSet, surface: bool = False, slope: float = 0.0) -> ModelSet:
    from models.physics import PhysicsModel, SurfaceNoise
    from models.prior import GripperGeometry, PriorParams

    noise = SurfaceNoise((-3.0, 0.2, 0.1, 0.3, 0.3), (0.3, 0.5, 0.4, 0.05),
                         (0.2, 0.3, 0.4, 0.1), (0.0,) * 4, (1.5, 3.0, 1.0, 1.0)) \
        if surface else None
    ms.physics = PhysicsModel(ms.cfg, GripperGeometry(), PriorParams(0.4, 1.0, slope, 2.0),
                              [PriorParams(0.38, 1.1, slope * 0.8, 2.0),
                               PriorParams(0.42, 0.9, slope * 1.2, 2.0)], gate=1.0,
                              surface=noise)
    with torch.no_grad():
        for head in ms.physics.modules():
            for p in head.parameters():
                p.add_(0.05 * torch.randn_like(p))
    return ms.eval()


@pytest.mark.parametrize(("surface", "slope"), [(False, 0.0), (False, 1.5), (True, 1.5)],
                         ids=["one-noise-level", "slope-prior", "surface-noise"])
def test_dense_equals_patch_for_the_prior_and_correction_model(scene, surface, slope):
    rgb, height, corners = scene
    cands = paper_grid(corners, 35)
    ms = _with_physics(_models(seed=6), surface, slope)
    dense = ms.dense_scores(rgb, height, cands.u, cands.v)
    patch = ms.patch_scores_at(rgb, height, cands.u, cands.v)
    _assert_equal(dense, patch)
    for key in ("prior", "pred_mean", "pred_std"):
        da, db = getattr(dense, key), getattr(patch, key)
        assert np.all(np.isfinite(da)) and np.std(da) > 0, key
        np.testing.assert_allclose(da, db, atol=1e-4, rtol=0, err_msg=key)
    assert np.all(dense.pred_mean >= 0) and np.all(dense.mass >= 0)
    assert not np.allclose(dense.pred_mean, dense.prior)     # the correction acts
    if slope:       # the prior reads the footprint's slope: the same volume, less mass
        flat = _with_physics(_models(seed=6), surface, 0.0)
        level = flat.dense_scores(rgb, height, cands.u, cands.v)
        assert np.all(dense.prior <= level.prior + 1e-9)
        assert np.any(dense.prior < 0.99 * level.prior)
    if surface:     # the noise level follows the surface: not one relative level
        rel = dense.pred_std / (dense.pred_mean + 1.0)
        assert np.std(rel) / np.mean(rel) > 0.05


def test_the_dense_pass_computes_only_the_scores_a_rule_reads(scene):
    rgb, height, corners = scene
    cands = paper_grid(corners, 35)
    ms = _with_physics(_models(seed=7))
    full = ms.dense_scores(rgb, height, cands.u, cands.v)
    paper = ms.dense_scores(rgb, height, cands.u, cands.v, want={"mass", "rnd"})
    ours = ms.dense_scores(rgb, height, cands.u, cands.v, want={"pred_mean", "pred_std"})
    np.testing.assert_array_equal(paper.rnd, full.rnd)
    np.testing.assert_array_equal(paper.mass, full.mass)
    assert paper.pred_mean is None and ours.ee is None and ours.rnd is None
    assert paper.ee is None and paper.ee_oof is None        # rule rnd reads mass and rnd
    heads = ms.dense_scores(rgb, height, cands.u, cands.v, want={"mass", "ee"})
    np.testing.assert_array_equal(heads.ee, full.ee)
    np.testing.assert_array_equal(heads.ee_oof, full.ee_oof)
    assert heads.rnd is None
    np.testing.assert_array_equal(ours.pred_mean, full.pred_mean)
    np.testing.assert_array_equal(ours.pred_std, full.pred_std)
