"""The camera bridge with its sim backend against the simulator's camera server (memq)."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.bus.health import utime_now
from cellctl.bus.signing import sign
from cellctl.msgs import camera_trigger_t, device_health_t, rgbd_frame_t
from cellctl.sim.emulators.camera_server import CameraServer
from cellctl.vision.frames import Frame, decode_frame
from firmware_bridge.camera.backend import CameraError, make_backend
from firmware_bridge.camera.process import CameraBridge
from firmware_bridge.camera.sim_backend import SimCameraBackend


def fake_render(frame_id: int, utime: int) -> Frame:
    h, w = 60, 80
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[..., 0] = np.arange(w, dtype=np.uint8)[None, :]
    depth = np.full((h, w), 800.0, np.float32)
    depth[5:10, 5:10] = np.nan
    return Frame(rgb, depth, 1.0, 10.0, 20.0, 900.0, frame_id, utime)


class Rig:
    def __init__(self, key: str = "") -> None:
        self.bus = Bus("memq://")
        self.key = key
        self.seq = 0
        self.server = CameraServer(self.bus, fake_render)
        self.bridge = CameraBridge(self.bus, SimCameraBackend(self.bus), timeout_s=0.3,
                                   key=key)
        self.frames: list[rgbd_frame_t] = []
        self.bus.subscribe(ch.CAMERA_FRAME, rgbd_frame_t, lambda _c, m: self.frames.append(m))
        # the simulator serves from its own loop; here, whenever the bus is spun
        original = self.bus.handle

        def handle(timeout_s: float) -> bool:
            got = original(timeout_s)
            self.server.serve_pending()
            return got

        self.bus.handle = handle  # type: ignore[method-assign]

    def trigger(self, request_id: int, rgb: int = 0, depth: int = 0, key: str | None = None,
                utime: int | None = None) -> camera_trigger_t:
        self.seq += 1
        t = camera_trigger_t()
        t.utime, t.seq = utime_now() if utime is None else utime, self.seq
        t.request_id, t.rgb_compression, t.depth_compression = request_id, rgb, depth
        t = sign(t, self.key if key is None else key)
        self.bus.publish(ch.CAMERA_TRIGGER, t)
        self.bus.drain()
        return t

    def step(self, n: int = 3) -> None:
        for _ in range(n):
            self.bridge.step()
            self.bus.drain()


@pytest.mark.parametrize("rgb,depth", [(rgbd_frame_t.COMPRESSION_NONE,) * 2,
                                       (rgbd_frame_t.COMPRESSION_PNG,) * 2,
                                       (rgbd_frame_t.COMPRESSION_JPEG,
                                        rgbd_frame_t.COMPRESSION_ZLIB)])
def test_trigger_gives_one_frame_with_the_request_id(rgb, depth):
    rig = Rig()
    rig.trigger(42, rgb, depth)
    rig.step()
    assert [m.frame_id for m in rig.frames] == [42]
    msg = rig.frames[0]
    assert (msg.rgb_compression, msg.depth_compression) == (rgb, depth)
    frame = decode_frame(msg)
    assert frame.shape == (60, 80)
    assert (frame.origin_x_mm, frame.origin_y_mm, frame.camera_z_mm) == (10.0, 20.0, 900.0)
    assert np.isnan(frame.depth_mm[6, 6]) and frame.depth_mm[30, 30] == pytest.approx(800.0)
    if rgb != rgbd_frame_t.COMPRESSION_JPEG:
        assert np.array_equal(frame.rgb, fake_render(0, 0).rgb)


def test_with_a_key_only_signed_fresh_triggers_make_the_camera_capture():
    """A flood of foreign triggers would push the controller's own out of the queue of
    four: with the site key set, they are refused before they are queued."""
    rig = Rig(key="site-secret")
    for i in range(10):
        rig.trigger(100 + i, key="")                      # unsigned
    rig.trigger(200, key="guessed")                       # another key
    rig.trigger(300, utime=utime_now() - 60_000_000)      # signed, a minute old
    ours = rig.trigger(7)
    rig.bus.publish(ch.CAMERA_TRIGGER, ours)              # the same trigger replayed
    rig.bus.drain()
    rig.step()
    assert [m.frame_id for m in rig.frames] == [7]
    assert rig.bridge.refused == 13 and rig.bus.rejected == 13


def test_bad_compression_is_rejected_with_a_reason():
    rig = Rig()
    rig.trigger(1, rgb=9)
    rig.trigger(2, depth=rgbd_frame_t.COMPRESSION_JPEG)
    rig.step()
    assert rig.frames == [] and rig.bus.rejected == 2
    assert "lossy" in rig.bus.last_rejection


def test_nan_storm_goes_out_and_degrades_health():
    rig = Rig()
    health: list[device_health_t] = []
    rig.bus.subscribe(ch.health("camera"), device_health_t, lambda _c, m: health.append(m))
    rig.server.set_fault("nan_storm")
    rig.trigger(7)
    rig.step()
    rig.bridge.health.tick(force=True)
    rig.bus.drain()
    frame = decode_frame(rig.frames[0])
    assert np.mean(np.isnan(frame.depth_mm)) > 0.5
    assert health[-1].status == device_health_t.DEGRADED and "depth missing" in health[-1].message


def test_silent_camera_is_reported_and_the_bridge_keeps_serving():
    rig = Rig()
    rig.server.set_fault("silence")
    for i in range(3):
        rig.trigger(i)
        rig.step(1)
    assert rig.frames == [] and rig.bridge.failures == 3 and not rig.bridge.is_open
    rig.server.set_fault("clear")
    rig.bridge._next_open = 0.0
    rig.trigger(10)
    rig.step()
    assert [m.frame_id for m in rig.frames] == [10]
    assert rig.bridge.health.reconnects == 1


def test_unknown_backend_and_missing_realsense_say_why():
    with pytest.raises(CameraError, match="unknown camera backend"):
        make_backend("kinect")
    backend = make_backend("realsense")
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        with pytest.raises(CameraError, match="pyrealsense2"):
            backend.open()
