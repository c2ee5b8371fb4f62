"""Input processing: relative height, pseudo-colour, flips, whitening, hole filling."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.vision.inputs import (
    InputNorm,
    colorize,
    dense_tensor,
    fill_remaining_holes,
    flip_augment,
    patch_tensor,
    relative_height,
)


def test_relative_height_is_zero_at_the_patch_centre():
    h = np.random.default_rng(0).uniform(20, 120, (3, 150, 150)).astype(np.float32)
    rel = relative_height(h)
    assert np.all(rel[:, 75, 75] == 0)
    np.testing.assert_allclose(rel[1] + h[1, 75, 75], h[1], rtol=1e-6)


def test_colormap_maps_low_to_blue_and_high_to_red():
    rel = np.array([[-60.0, 0.0, 60.0]], np.float32)
    rgb = colorize(rel)
    assert rgb.shape == (1, 3, 3) and rgb.dtype == np.uint8
    assert rgb[0, 0, 2] > rgb[0, 0, 0]      # low: blue
    assert rgb[0, 2, 0] > rgb[0, 2, 2]      # high: red


def test_flips_each_axis_with_probability_one_half():
    n = 4000
    rgb = np.zeros((n, 16, 16, 3), np.uint8)     # small patches: the rule is the same
    h = np.zeros((n, 16, 16), np.float32)
    h[:, 0, 0] = 1.0                         # a marker in the top-left corner
    rgb[:, 0, 0] = 255
    rf, hf = flip_augment(rgb, h, np.random.default_rng(1))
    lr = hf[:, 0, 15] + hf[:, 15, 15]
    ud = hf[:, 15, 0] + hf[:, 15, 15]
    assert abs(lr.mean() - 0.5) < 0.03 and abs(ud.mean() - 0.5) < 0.03
    assert abs(hf[:, 15, 15].mean() - 0.25) < 0.03            # independent
    np.testing.assert_array_equal(rf[..., 0] == 255, hf == 1.0)  # colour and height together


def test_whitening_lut_equals_the_arithmetic_and_clips():
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (2, 150, 150, 3), dtype=np.uint8)
    h = rng.uniform(0, 100, (2, 150, 150)).astype(np.float32)
    norm = InputNorm.fit(rgb, h)
    x = patch_tensor(rgb, h, norm).numpy()
    ref = (rgb / 255.0 - np.array(norm.rgb_mean)) / np.array(norm.rgb_std)
    np.testing.assert_allclose(x[:, :3], np.moveaxis(ref, -1, 1), atol=1e-5)
    clipped = InputNorm(rgb_mean=[0, 0, 0], rgb_std=[0.01, 0.01, 0.01], clip=5.0)
    assert patch_tensor(rgb, h, clipped)[:, :3].abs().max() <= 5.0
    d = dense_tensor(rgb[0], h[0], norm).numpy()
    np.testing.assert_allclose(d[0, :3], x[0, :3], atol=0)   # same table, same numbers


def test_fill_remaining_holes_fills_from_neighbours():
    h = np.full((50, 60), 40.0, np.float32)
    h[10:14, 20:30] = np.nan
    out = fill_remaining_holes(h)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, 40.0, atol=1e-4)
    with pytest.raises(ValueError):
        fill_remaining_holes(np.full((5, 5), np.nan, np.float32))


def test_input_norm_rejects_an_unknown_height_mode():
    with pytest.raises(ValueError, match="height_mode"):
        InputNorm.fit(np.zeros((1, 150, 150, 3), np.uint8), np.zeros((1, 150, 150)),
                      height_mode="depth")
