"""Trays from ArUco markers alone; depth holes filled by averaging, then inpainting."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.controller.clock import FakeClock
from cellctl.controller.config import load_cell
from cellctl.sim.devices.camera import SimCamera
from cellctl.sim.devices.plant import Plant
from cellctl.vision.aruco import (
    SEARCH_MARGIN_MM,
    TrayNotFound,
    detect_expected,
    detect_markers,
    find_trays,
)
from cellctl.vision.fill import DepthAverager, fill_depth, inpaint_depth
from cellctl.vision.frames import Frame


class _Camera:
    """The in-process camera over the simulator's plant, and the geometry it shows."""

    def __init__(self) -> None:
        from cellctl.bus import Bus

        self.geometry = load_cell()
        self.device = SimCamera(Bus("memq://"), Plant.for_food("coffee", 0, FakeClock()))

    def render(self, hide_markers: bool = False) -> Frame:
        return self.device.render(hide_markers)


@pytest.fixture(scope="module")
def camera():
    return _Camera()


def test_trays_found_where_the_geometry_puts_them(camera):
    geometry = camera.geometry
    regions = find_trays(camera.render(), geometry)
    for name, tray in geometry.trays.items():
        x0, y0, x1, y1 = tray.inner_rect_mm
        expected = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        assert np.abs(regions[name].corners_px - expected).max() < 1.0
        assert regions[name].markers_seen == list(tray.marker_ids)


def test_trays_follow_the_markers_when_the_image_shifts(camera):
    frame = camera.render()
    shifted = np.full_like(frame.rgb, 175)
    shifted[:, 15:] = frame.rgb[:, :-15]
    regions = find_trays(Frame(shifted, frame.depth_mm, 1.0, 0.0, 0.0, 900.0),
                         camera.geometry)
    assert regions["a"].corners_px[0, 0] == pytest.approx(60.0 + 15.0, abs=1.0)
    assert regions["b"].rect_mm[0] == pytest.approx(770.0 + 15.0, abs=1.0)


def test_three_markers_are_enough_and_two_are_not(camera):
    geometry = camera.geometry
    frame = camera.render()
    covered = frame.rgb.copy()
    covered[0:70, 0:60] = 175            # marker 0 (tray a, top-left) hidden
    regions = find_trays(Frame(covered, frame.depth_mm, 1.0, 0.0, 0.0, 900.0), geometry)
    assert regions["a"].markers_seen == [1, 2, 3]
    assert abs(regions["a"].rect_mm[0] - 60.0) < 1.5
    covered[0:70, 660:720] = 175         # marker 1 hidden too
    with pytest.raises(TrayNotFound, match=r"tray a: saw 2 of its 4.*\[0, 1\]"):
        find_trays(Frame(covered, frame.depth_mm, 1.0, 0.0, 0.0, 900.0), geometry)


def test_markers_found_in_their_windows_have_the_whole_frame_corners():
    """The windowed search is a shortcut, not another detector: on frames of several foods
    and dug-up trays, every marker it finds has bit for bit the corners of the search of
    the whole frame."""
    from cellctl.config.food import load_food
    from cellctl.sim.cell import SimCell

    geometry = load_cell()
    rng = np.random.default_rng(7)
    for food in ("rice", "peanuts"):
        sim = SimCell(load_food(food), seed=int(rng.integers(1000)))
        for _ in range(3):
            frame = sim.render()
            windowed = detect_expected(frame, geometry)
            assert windowed is not None
            whole = detect_markers(frame.rgb, geometry.aruco_dictionary)
            assert sorted(windowed) == list(range(8))
            for marker_id, corners in windowed.items():
                np.testing.assert_array_equal(corners, whole[marker_id])
            for _ in range(6):   # the next frame after a few grasps, poured onto the other tray
                tray = int(rng.integers(2))
                x, y = float(rng.uniform(100, 620) + 710 * tray), float(rng.uniform(110, 400))
                z = float(sim.surface_height(tray, x, y)) - 20.0
                sim.grasp(x, y, max(z, 5.0))
                sim.release(x + 710 * (1 - 2 * tray), y)


def test_a_marker_not_in_its_window_sends_the_search_to_the_whole_frame(camera, caplog,
                                                                        monkeypatch):
    from cellctl.vision import aruco

    monkeypatch.setattr(aruco, "_missed_windows", set())
    geometry = camera.geometry
    frame = camera.render()
    covered = frame.rgb.copy()
    covered[0:70, 0:60] = 175            # marker 0 hidden: not in its window
    assert detect_expected(Frame(covered, frame.depth_mm, 1.0, 0.0, 0.0, 900.0),
                           geometry) is None
    # the camera moved further than the margin: every marker outside its window (tray b's
    # right-hand ones out of the picture), and the whole frame still finds them
    shift = int(SEARCH_MARGIN_MM) + 5
    moved = np.full_like(frame.rgb, 175)
    moved[:, shift:] = frame.rgb[:, :-shift]
    moved_frame = Frame(moved, frame.depth_mm, 1.0, 0.0, 0.0, 900.0)
    assert detect_expected(moved_frame, geometry) is None
    with caplog.at_level("WARNING", logger="controller.vision"):
        regions = find_trays(moved_frame, geometry, min_markers=2)
        find_trays(moved_frame, geometry, min_markers=2)
    assert regions["a"].markers_seen == [0, 1, 2, 3]
    assert regions["a"].corners_px[0, 0] == pytest.approx(60.0 + shift, abs=1.0)
    # the line engineer is told once that cell.toml no longer matches the cell
    said = [r.getMessage() for r in caplog.records if "update cell.toml" in r.getMessage()]
    assert len(said) == 1 and "ArUco marker 0 is more than 60 mm" in said[0]


def test_no_markers_at_all(camera):
    frame = camera.render(hide_markers=True)
    with pytest.raises(TrayNotFound, match="saw 0 of its 4"):
        find_trays(frame, camera.geometry)


def _surface(shape=(120, 160)):
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float32)
    return (800.0 + 5.0 * np.sin(u / 20.0) + 3.0 * np.cos(v / 15.0)).astype(np.float32)


def test_averaging_fills_holes_that_move_between_captures():
    truth = _surface()
    v, u = np.mgrid[0:truth.shape[0], 0:truth.shape[1]]
    captures = []
    for i in range(3):          # each capture misses a different quarter of the pixels
        d = truth.copy()
        d[(u + v) % 4 == i] = np.nan
        captures.append(d)
    result = fill_depth(captures, max_captures=5, max_inpaint_fraction=0.0)
    assert result.ok and not result.inpainted and result.captures == 2
    assert np.all(np.isfinite(result.depth_mm))
    assert np.allclose(result.depth_mm, truth, atol=1e-3)


def test_holes_that_stay_are_inpainted_from_their_surroundings():
    truth = _surface()
    d = truth.copy()
    d[50:56, 70:78] = np.nan
    result = fill_depth([d, d.copy(), d.copy()], max_captures=5, max_inpaint_fraction=0.05)
    assert result.ok and result.inpainted
    assert result.captures == 2          # the second capture filled nothing: stop early
    assert np.abs(result.depth_mm - truth).max() < 2.5   # surface spans 16 mm


def test_too_many_holes_are_not_trusted():
    rng = np.random.default_rng(1)
    truth = _surface()
    captures = []
    for _ in range(5):
        d = truth.copy()
        d[rng.random(d.shape) < 0.9] = np.nan
        captures.append(d)
    result = fill_depth(captures, max_captures=5, max_inpaint_fraction=0.05, min_gain=0.0)
    assert not result.ok and result.depth_mm is None
    assert "% holes after 5 capture(s)" in result.reason


def test_captures_stop_when_they_no_longer_fill_enough_holes():
    rng = np.random.default_rng(1)
    truth = _surface()
    shadow = np.zeros(truth.shape, bool)
    shadow[:, :10] = True                      # a shadow no capture fills
    captures = []
    for _ in range(5):
        d = truth.copy()
        d[shadow | (rng.random(d.shape) < 0.02)] = np.nan
        captures.append(d)
    result = fill_depth(captures, max_captures=5, max_inpaint_fraction=0.5, min_gain=0.25)
    assert result.ok and result.inpainted
    assert result.captures == 2                # the second capture filled the dropouts only
    assert np.all(np.isfinite(result.depth_mm))


def test_averager_refuses_captures_of_another_size():
    avg = DepthAverager()
    avg.add(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="earlier ones"):
        avg.add(np.zeros((5, 4), np.float32))


def test_inpaint_of_nothing_valid_is_an_error():
    with pytest.raises(ValueError, match="no valid pixel"):
        inpaint_depth(np.full((4, 4), np.nan, np.float32))
