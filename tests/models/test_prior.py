"""The physical prior: swept volume above the controller's insertion tip, the same on the
per-patch path and at candidates of a whole image; its fit; the predictive distribution."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.controller.decisions import grasp_height, insertion_z
from cellctl.training.synthetic import synthetic_frame
from cellctl.vision.inputs import fill_remaining_holes
from cellctl.vision.patches import crop
from models.fcn import NetConfig
from models.physics import PhysicsModel, interval, p_within
from models.prior import (
    GripperGeometry,
    PriorParams,
    smin,
    surface_features_patches,
    swept_volume_at,
    swept_volume_patches,
    volume_and_surface_at,
)


@pytest.fixture(scope="module")
def scene():
    frame = synthetic_frame(seed=2)
    height = fill_remaining_holes(frame.camera_z_mm - frame.depth_mm)
    return frame, height


def test_volume_at_candidates_equals_the_patch_computation(scene):
    _, height = scene
    rng = np.random.default_rng(0)
    # inside the trays, and at the image border (edge-replicated on both paths)
    us = np.concatenate([rng.integers(100, 1300, 200), [0, 3, 1439, 700]])
    vs = np.concatenate([rng.integers(100, 420, 200), [0, 519, 2, 517]])
    for geo in (GripperGeometry(), GripperGeometry(prior_scale_footprint=1.25,
                                                   prior_scale_hold=0.75)):
        v_img, tip_img = swept_volume_at(height, us, vs, geo)
        patches = np.stack([crop(height, u, v) for u, v in zip(us, vs, strict=True)])
        v_patch, tip_patch = swept_volume_patches(patches, geo)
        np.testing.assert_array_equal(tip_img, tip_patch)
        np.testing.assert_allclose(v_img, v_patch, rtol=0, atol=1e-9)
        assert np.std(v_img) > 1.0


def test_surface_features_at_candidates_equal_the_patch_computation(scene):
    _, height = scene
    rng = np.random.default_rng(3)
    us = np.concatenate([rng.integers(100, 1300, 200), [0, 3, 1439, 700]])
    vs = np.concatenate([rng.integers(100, 420, 200), [0, 519, 2, 517]])
    for geo in (GripperGeometry(), GripperGeometry(prior_scale_footprint=0.8)):
        v_img, tip_img, f_img = volume_and_surface_at(height, us, vs, geo)
        v_alone, tip_alone = swept_volume_at(height, us, vs, geo)
        np.testing.assert_array_equal(v_img, v_alone)
        np.testing.assert_array_equal(tip_img, tip_alone)
        patches = np.stack([crop(height, u, v) for u, v in zip(us, vs, strict=True)])
        np.testing.assert_allclose(f_img, surface_features_patches(patches, geo), rtol=0,
                                   atol=1e-4)   # float32 sums: 1e-4 cm is a micron
        assert np.all(np.std(f_img[:, :3], axis=0) > 0)   # slope, roughness, floor vary
        assert np.all((f_img[:, 3] >= 0) & (f_img[:, 3] <= 1))


def test_surface_features_read_slope_roughness_and_the_floor():
    geo = GripperGeometry(grasp_depth_mm=20.0, min_grasp_z_mm=3.0)
    x = np.arange(150, dtype=np.float32)
    plane = np.broadcast_to(40.0 + 0.5 * x[None, :], (150, 150)).copy()   # 0.5 mm per mm
    f = surface_features_patches(plane[None], geo)[0]
    assert f[0] == pytest.approx(0.5, rel=1e-6) and f[1] == pytest.approx(0.0, abs=1e-5)
    assert f[2] == 0.0                                  # 77.5 mm of food: deep
    ridges = plane.copy()
    ridges[::6, :] += 30.0                              # rows of ridges on the slope
    assert surface_features_patches(ridges[None], geo)[0, 1] > 0.5    # cm RMS
    for centre, share in ((23.0, 0.0), (13.0, 0.5), (3.0, 1.0), (0.0, 1.0)):
        flat = np.full((1, 150, 150), centre, np.float32)
        assert surface_features_patches(flat, geo)[0, 2] == pytest.approx(share)
    # a tray wall's rim (at the tray's depth) 10 mm beyond the footprint's left edge: part
    # of the band around the footprint; 30 mm beyond it: outside the band
    near, far = plane.copy(), plane.copy()
    near[:, :75 - 35 - 10] = geo.tray_depth_mm
    far[:, :75 - 35 - 30] = geo.tray_depth_mm
    walls = surface_features_patches(np.stack([plane, near, far]), geo)[:, 3]
    assert walls[0] == 0.0 and walls[2] == 0.0 and 0.05 < walls[1] < 0.2


def test_the_tip_is_the_controllers_insertion_height(scene):
    frame, _ = scene
    geo = GripperGeometry(grasp_depth_mm=20.0, min_grasp_z_mm=3.0)
    height = (frame.camera_z_mm - frame.depth_mm).astype(np.float32)
    us, vs = np.array([300, 900, 1000]), np.array([200, 300, 150])
    filled = np.where(np.isfinite(height), height, np.nanmedian(height))
    _, tip = swept_volume_at(filled, us, vs, geo)
    for u, v, t in zip(us, vs, tip, strict=True):
        x, y = frame.px_to_mm(float(u), float(v))
        window = frame.depth_mm[v - 2:v + 3, u - 2:u + 3]
        if np.all(np.isfinite(window)):   # the controller's median skips holes
            want = insertion_z(grasp_height(frame, x, y), 20.0, 3.0)
            assert t == pytest.approx(want, abs=1e-3)


def test_volume_is_the_clipped_food_above_the_tip():
    geo = GripperGeometry(hold_mm=45.0)
    flat = np.full((1, 150, 150), 50.0, np.float32)       # tip at 30 mm: 20 mm column
    v, tip = swept_volume_patches(flat, geo)
    assert tip[0] == pytest.approx(30.0)
    assert v[0] == pytest.approx(70 * 64 * 20 / 1000.0, rel=1e-6)   # 89.6 cm3
    deep = flat.copy()
    deep[0, :, :40] = 200.0                              # a wall of food: clipped at hold
    v2, _ = swept_volume_patches(deep, geo)
    assert v2[0] < v[0] + 70 * 64 * 45 / 1000.0
    shallow = np.full((1, 150, 150), 2.0, np.float32)    # below min_z: nothing swept
    assert swept_volume_patches(shallow, geo)[0][0] == 0.0
    scaled = GripperGeometry(prior_scale_footprint=1.25)
    assert swept_volume_patches(flat, scaled)[0][0] == pytest.approx(89.6 * 1.25 ** 2, rel=0.03)


def test_smin_is_linear_below_and_flat_above_the_capacity():
    v = np.array([0.0, 10.0, 50.0, 140.0, 400.0])
    s = smin(v, 140.0)
    assert s[0] == pytest.approx(0.0, abs=1e-3) and s[1] == pytest.approx(10.0, rel=1e-3)
    assert s[2] == pytest.approx(50.0, rel=1e-2)
    assert s[3] < 140.0 and s[4] == pytest.approx(140.0, rel=1e-3)
    assert np.all(np.diff(s) > 0) and np.all(s >= 0)


def test_the_prior_fit_recovers_bulk_and_capacity_from_20_samples():
    rng = np.random.default_rng(1)
    v = rng.uniform(10, 160, 20)
    m = 0.45 * smin(v, 1.0 * 140.0) * np.exp(rng.normal(0, 0.03, 20))
    p = PriorParams.fit(v, m, 140.0)
    assert p.bulk == pytest.approx(0.45, rel=0.05)
    assert 0.8 <= p.cap_scale <= 1.25
    assert np.all(p.predict(np.array([0.0, -5.0, 1e4]), 140.0) >= 0)


def test_the_prior_fit_recovers_the_slope_loss_and_a_level_food_keeps_none():
    rng = np.random.default_rng(2)
    v = rng.uniform(10, 160, 50)
    g = rng.uniform(0.0, 0.7, 50)
    noise = np.exp(rng.normal(0, 0.03, 50))
    m = 0.45 * smin(v, 140.0) * np.exp(-0.8 * g ** 2) * noise
    p = PriorParams.fit(v, m, 140.0, g)
    assert p.slope_loss == pytest.approx(0.8, abs=0.2) and p.bulk == pytest.approx(0.45, rel=0.05)
    assert p.slope_max == pytest.approx(g.max())
    # a food that loses nothing on a slope: the prior's pull keeps the loss near 0
    level = PriorParams.fit(v, 0.45 * smin(v, 140.0) * noise, 140.0, g)
    assert abs(level.slope_loss) <= 0.2
    # steeper than any training grasp: the loss stops growing at the steepest seen
    steep = p.predict(np.array([80.0, 80.0]), 140.0, np.array([g.max(), 3.0]))
    assert steep[0] == pytest.approx(steep[1])
    with pytest.raises(ValueError, match="slope"):
        p.predict(np.array([80.0]), 140.0)
    # without slopes: the two-number prior, and a bundle's params from before the term
    assert PriorParams.fit(v, m, 140.0).slope_loss == 0.0
    old = PriorParams.from_dict({"bulk": 0.4, "cap_scale": 1.0})
    assert not old.reads_slope and old.predict(np.array([50.0]), 140.0)[0] > 0
    assert PriorParams.from_dict(p.to_dict()) == p


def test_the_predictive_mean_is_never_negative_and_the_intervals_cover():
    model = PhysicsModel(NetConfig(), GripperGeometry(), PriorParams(0.4, 1.0),
                         [PriorParams(0.39, 1.0), PriorParams(0.41, 0.9)], gate=1.0)
    pred = model.predictive(np.array([0.0, 50.0, 500.0]), np.array([-0.7, 0.3, 0.0]),
                            np.array([1.0, 1.0, 1.0]))
    assert np.all(pred.mean >= 0) and np.all(pred.std > 0)
    assert pred.epistemic[2] > pred.epistemic[1]         # folds disagree at saturation
    lo, hi = interval(np.array([10.0]), np.array([1.0]), 0.68)
    assert lo[0] == pytest.approx(10 - 0.994, abs=1e-3) and hi[0] == pytest.approx(10.994,
                                                                                   abs=1e-3)
    p = p_within(np.array([10.0, 20.0]), np.array([1.0, 1.0]), 9.0, 11.0)
    assert p[0] == pytest.approx(0.6827, abs=1e-3) and p[1] < 1e-6
