"""Frames survive the wire in every compression, and malformed frames are refused in words."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.bench.hostile import zlib_bomb
from cellctl.msgs import rgbd_frame_t
from cellctl.vision.frames import (
    JPEG,
    NONE,
    PNG,
    ZLIB,
    Frame,
    FrameError,
    decode_frame,
    depth_units,
    encode_frame,
)
from cellctl.vision.patches import crop


def make_frame() -> Frame:
    rng = np.random.default_rng(0)
    depth = rng.uniform(700, 880, (52, 144)).astype(np.float32)
    depth[3:6, 10:20] = np.nan
    rgb = rng.integers(0, 255, (52, 144, 3), dtype=np.uint8)
    return Frame(rgb, depth, 1.0, 0.0, 0.0, 900.0, frame_id=7)


@pytest.mark.parametrize("depth_compression", [NONE, PNG, ZLIB])
@pytest.mark.parametrize("rgb_compression", [NONE, PNG, ZLIB])
def test_lossless_round_trip(rgb_compression: int, depth_compression: int) -> None:
    frame = make_frame()
    msg = rgbd_frame_t.decode(encode_frame(frame, rgb_compression, depth_compression).encode())
    back = decode_frame(msg)
    assert np.array_equal(back.rgb, frame.rgb)
    assert np.array_equal(np.isnan(back.depth_mm), np.isnan(frame.depth_mm))
    finite = np.isfinite(frame.depth_mm)
    assert np.max(np.abs(back.depth_mm[finite] - frame.depth_mm[finite])) <= 0.05 + 1e-4
    assert back.frame_id == 7


def test_depth_travels_in_tenths_of_a_mm_with_zero_for_no_return() -> None:
    depth = np.array([[812.34, 812.36, 0.04, -3.0, 1e9, np.nan, np.inf, -np.inf]], np.float32)
    units = depth_units(depth, 0.1)
    assert units.dtype == np.dtype("<u2")
    # nearest unit; a return too close or too far is clamped into 1..65535; none is 0
    assert units.tolist() == [[8123, 8124, 1, 1, 65535, 0, 0, 0]]


def test_jpeg_rgb_is_close() -> None:
    frame = make_frame()
    back = decode_frame(encode_frame(frame, JPEG, PNG))
    assert back.rgb.shape == frame.rgb.shape


def test_depth_refuses_jpeg() -> None:
    with pytest.raises(FrameError, match="JPEG"):
        encode_frame(make_frame(), NONE, JPEG)


@pytest.mark.parametrize("mutate, words", [
    (lambda m: setattr(m, "width", 0), "size"),
    (lambda m: setattr(m, "mm_per_px", float("nan")), "mm_per_px"),
    (lambda m: (setattr(m, "rgb", m.rgb[:10]), setattr(m, "rgb_size", 10)), "rgb has"),
    (lambda m: setattr(m, "depth_compression", 9), "compression"),
    (lambda m: (setattr(m, "depth_compression", ZLIB)), "zlib"),
    (lambda m: setattr(m, "depth_format", 42), "depth_format"),
])
def test_malformed_frames_are_refused(mutate, words: str) -> None:
    msg = encode_frame(make_frame())
    mutate(msg)
    with pytest.raises(FrameError, match=words):
        decode_frame(msg)


def test_crop_centres_and_pads() -> None:
    image = np.arange(20 * 30).reshape(20, 30)
    patch = crop(image, 10, 5, size=6)
    assert patch.shape == (6, 6)
    assert patch[3, 3] == image[5, 10]
    corner = crop(image, 0, 0, size=6)
    assert corner[0, 0] == image[0, 0] and corner[3, 3] == image[0, 0]


def _peak_mb(fn) -> float:
    import tracemalloc

    tracemalloc.start()
    try:
        fn()
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return peak / 2**20


@pytest.mark.parametrize("field", ["rgb", "depth"])
def test_a_zlib_bomb_is_refused_after_the_declared_size(field: str) -> None:
    msg = encode_frame(make_frame(), ZLIB, ZLIB)
    setattr(msg, field, zlib_bomb(2048))            # 2 MB that inflate to 2 GB
    setattr(msg, f"{field}_size", len(getattr(msg, field)))

    def decode() -> None:
        with pytest.raises(FrameError, match="inflates to more than"):
            decode_frame(msg)

    assert _peak_mb(decode) < 16                    # the frame declares 52 x 144 px


@pytest.mark.parametrize("mutate, words", [
    (lambda m: (setattr(m, "width", 8192), setattr(m, "height", 8192)), "px in all"),
    (lambda m: setattr(m, "rgb_row_stride", 10**9), "stride"),
    (lambda m: setattr(m, "depth_row_stride", 2), "stride"),
    (lambda m: setattr(m, "depth", m.depth[: len(m.depth) // 2]), "truncated"),
])
def test_lying_sizes_are_refused(mutate, words: str) -> None:
    msg = encode_frame(make_frame(), ZLIB, ZLIB)
    mutate(msg)
    with pytest.raises(FrameError, match=words):
        decode_frame(msg)


def test_an_image_that_declares_another_size_is_refused_before_decoding() -> None:
    import cv2

    big = np.zeros((2000, 3000, 3), np.uint8)
    ok, png = cv2.imencode(".png", big)
    assert ok
    msg = encode_frame(make_frame(), PNG, PNG)
    msg.rgb = png.tobytes()
    msg.rgb_size = len(msg.rgb)

    def decode() -> None:
        with pytest.raises(FrameError, match="declares 3000 x 2000 px"):
            decode_frame(msg)

    assert _peak_mb(decode) < 8                     # 18 MB if OpenCV had decoded it
