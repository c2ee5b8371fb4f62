"""RGB-D frames: the numpy view every part works with, and its rgbd_frame_t wire form.

Decoding is bounded by the frame's declared size: the declared width and height are
checked against MAX_SIDE_PX and MAX_PIXELS before anything is allocated, zlib data is
inflated at most to the declared byte count (a zlib bomb is refused after that many
bytes, not after gigabytes), and a PNG or JPEG image must declare in its own header the
size the frame declares before OpenCV decodes it.
"""

from __future__ import annotations

import io
import zlib
from dataclasses import dataclass

import cv2
import numpy as np

from cellctl.msgs import rgbd_frame_t

NONE = rgbd_frame_t.COMPRESSION_NONE
PNG = rgbd_frame_t.COMPRESSION_PNG
JPEG = rgbd_frame_t.COMPRESSION_JPEG
ZLIB = rgbd_frame_t.COMPRESSION_ZLIB

MAX_SIDE_PX = 8192
MAX_PIXELS = 8 * 1024 * 1024     # 8.4 Mpx (e.g. 4096 x 2048): the largest frame decoded


class FrameError(ValueError):
    """A frame message that cannot be turned into images; the message says why."""


@dataclass
class Frame:
    rgb: np.ndarray            # H x W x 3 uint8, RGB order
    depth_mm: np.ndarray       # H x W float32, NaN where the camera saw nothing
    mm_per_px: float
    origin_x_mm: float
    origin_y_mm: float
    camera_z_mm: float
    frame_id: int = 0
    utime: int = 0
    camera_id: str = ""

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.depth_mm.shape[0]), int(self.depth_mm.shape[1])

    def height_mm(self) -> np.ndarray:
        """Surface height above the tray floors; NaN where depth is NaN."""
        return (self.camera_z_mm - self.depth_mm).astype(np.float32)

    def px_to_mm(self, u: float | np.ndarray, v: float | np.ndarray):
        return (self.origin_x_mm + np.asarray(u) * self.mm_per_px,
                self.origin_y_mm + np.asarray(v) * self.mm_per_px)

    def mm_to_px(self, x: float | np.ndarray, y: float | np.ndarray):
        return ((np.asarray(x) - self.origin_x_mm) / self.mm_per_px,
                (np.asarray(y) - self.origin_y_mm) / self.mm_per_px)

    def with_depth(self, depth_mm: np.ndarray) -> Frame:
        return Frame(self.rgb, depth_mm.astype(np.float32), self.mm_per_px, self.origin_x_mm,
                     self.origin_y_mm, self.camera_z_mm, self.frame_id, self.utime,
                     self.camera_id)


def _compress(raw: np.ndarray, compression: int) -> bytes:
    if compression == NONE:
        return np.ascontiguousarray(raw).tobytes()
    if compression == ZLIB:
        return zlib.compress(np.ascontiguousarray(raw).tobytes(), 1)
    if compression in (PNG, JPEG):
        img = raw[:, :, ::-1] if raw.ndim == 3 else raw  # OpenCV wants BGR
        ok, buf = cv2.imencode(".png" if compression == PNG else ".jpg", img)
        if not ok:
            raise FrameError(f"OpenCV could not encode the image (compression {compression})")
        return buf.tobytes()
    raise FrameError(f"unknown compression code {compression}")


def depth_units(depth_mm: np.ndarray, scale_mm: float) -> np.ndarray:
    """Depth as uint16 in units of `scale_mm`: rounded to the nearest unit, 1..65535 where
    there is a return, 0 where there is none (NaN, or not finite). In float32 and in place:
    it runs on every frame of every cycle."""
    units = np.divide(depth_mm, scale_mm, dtype=np.float32)
    np.rint(units, out=units)
    np.clip(units, 1, 65535, out=units)
    units[~np.isfinite(depth_mm)] = 0
    return units.astype("<u2")


def encode_frame(frame: Frame, rgb_compression: int = NONE, depth_compression: int = NONE,
                 utime: int | None = None) -> rgbd_frame_t:
    """Depth travels as uint16 in units of 0.1 mm (0 = no return), lossless with PNG or zlib."""
    if depth_compression == JPEG:
        raise FrameError("depth cannot be JPEG-compressed: it would corrupt the heights")
    h, w = frame.shape
    msg = rgbd_frame_t()
    msg.utime = frame.utime if utime is None else utime
    msg.frame_id = frame.frame_id
    msg.camera_id = frame.camera_id
    msg.width, msg.height = w, h
    msg.mm_per_px = frame.mm_per_px
    msg.origin_x_mm = frame.origin_x_mm
    msg.origin_y_mm = frame.origin_y_mm
    msg.camera_z_mm = frame.camera_z_mm

    rgb = np.ascontiguousarray(frame.rgb, dtype=np.uint8)
    msg.rgb_format = rgbd_frame_t.PIXEL_RGB8
    msg.rgb_compression = rgb_compression
    msg.rgb_row_stride = w * 3
    msg.rgb = _compress(rgb, rgb_compression)
    msg.rgb_size = len(msg.rgb)

    scale = 0.1
    msg.depth_format = rgbd_frame_t.DEPTH_UINT16
    msg.depth_compression = depth_compression
    msg.depth_row_stride = w * 2
    msg.depth_scale = scale
    msg.depth = _compress(depth_units(frame.depth_mm, scale), depth_compression)
    msg.depth_size = len(msg.depth)
    return msg


def inflate_bounded(data: bytes, limit: int, what: str) -> bytes:
    """zlib data inflated to at most `limit` bytes; more than that is refused (a bomb)."""
    inflater = zlib.decompressobj()
    try:
        out = inflater.decompress(data, limit)
        if not inflater.eof and (inflater.unconsumed_tail
                                 or inflater.decompress(inflater.unconsumed_tail, 1)):
            raise FrameError(f"{what}: zlib data inflates to more than the {limit} bytes the "
                             "frame declares (inflating stopped there)")
    except zlib.error as exc:
        raise FrameError(f"{what}: zlib data is corrupt ({exc})") from exc
    if not inflater.eof:
        raise FrameError(f"{what}: zlib data is truncated")
    return out


def _image_size(data: bytes, what: str) -> tuple[int, int]:
    """(width, height) an encoded PNG or JPEG declares, read from its header only."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as img:   # lazy: reads the header, not the pixels
            return int(img.size[0]), int(img.size[1])
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise FrameError(f"{what}: image data does not decode ({exc})") from exc
    except Image.DecompressionBombError as exc:
        raise FrameError(f"{what}: image declares too many pixels ({exc})") from exc


def _decompress(data: bytes, compression: int, expected: int, what: str,
                shape: tuple[int, int]) -> bytes | np.ndarray:
    if compression == NONE:
        return data
    if compression == ZLIB:
        return inflate_bounded(data, expected, what)
    if compression in (PNG, JPEG):
        h, w = shape
        declared = _image_size(data, what)
        if declared != (w, h):
            raise FrameError(f"{what}: the image declares {declared[0]} x {declared[1]} px, "
                             f"the frame {w} x {h} px")
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise FrameError(f"{what}: image data does not decode")
        return img
    raise FrameError(f"{what}: unknown compression code {compression}")


def decode_frame(msg: rgbd_frame_t) -> Frame:
    h, w = int(msg.height), int(msg.width)
    if not (0 < h <= MAX_SIDE_PX and 0 < w <= MAX_SIDE_PX) or h * w > MAX_PIXELS:
        raise FrameError(f"frame size {w} x {h} px is not plausible (at most "
                         f"{MAX_SIDE_PX} px a side, {MAX_PIXELS} px in all)")
    if not (np.isfinite(msg.mm_per_px) and msg.mm_per_px > 0):
        raise FrameError(f"mm_per_px {msg.mm_per_px} must be a positive number")

    if msg.rgb_format not in (rgbd_frame_t.PIXEL_RGB8, rgbd_frame_t.PIXEL_BGR8):
        raise FrameError(f"unknown rgb_format {msg.rgb_format}")
    rgb_stride = int(msg.rgb_row_stride) or w * 3
    if not w * 3 <= rgb_stride <= w * 3 + 64:
        raise FrameError(f"rgb row stride {rgb_stride} does not fit {w} px of 3 bytes")
    rgb_raw = _decompress(bytes(msg.rgb), msg.rgb_compression, rgb_stride * h, "rgb", (h, w))
    if isinstance(rgb_raw, np.ndarray):
        if rgb_raw.shape != (h, w, 3):
            raise FrameError(f"rgb image is {rgb_raw.shape}, header says {(h, w, 3)}")
        rgb = rgb_raw[:, :, ::-1]  # decoded by OpenCV as BGR
        if msg.rgb_format == rgbd_frame_t.PIXEL_BGR8:
            rgb = rgb[:, :, ::-1]
    else:
        stride = rgb_stride
        if len(rgb_raw) < stride * h:
            raise FrameError(f"rgb has {len(rgb_raw)} bytes, needs {h} rows of stride {stride}")
        rows = np.frombuffer(rgb_raw, np.uint8, count=stride * h).reshape(h, stride)
        rgb = rows[:, : w * 3].reshape(h, w, 3)
        if msg.rgb_format == rgbd_frame_t.PIXEL_BGR8:
            rgb = rgb[:, :, ::-1]

    if msg.depth_format == rgbd_frame_t.DEPTH_UINT16:
        dtype, itemsize = np.dtype("<u2"), 2
    elif msg.depth_format == rgbd_frame_t.DEPTH_FLOAT32:
        dtype, itemsize = np.dtype("<f4"), 4
    else:
        raise FrameError(f"unknown depth_format {msg.depth_format}")
    depth_stride = int(msg.depth_row_stride) or w * itemsize
    if not w * itemsize <= depth_stride <= w * itemsize + 64:
        raise FrameError(f"depth row stride {depth_stride} does not fit {w} px of "
                         f"{itemsize} bytes")
    depth_raw = _decompress(bytes(msg.depth), msg.depth_compression, depth_stride * h,
                            "depth", (h, w))
    if isinstance(depth_raw, np.ndarray):
        if depth_raw.shape != (h, w):
            raise FrameError(f"depth image is {depth_raw.shape}, header says {(h, w)}")
        values = depth_raw.astype(np.float32)
    else:
        stride = depth_stride
        if len(depth_raw) < stride * h:
            raise FrameError(f"depth has {len(depth_raw)} bytes, needs {h} rows of stride {stride}")
        rows = np.frombuffer(depth_raw, np.uint8, count=stride * h).reshape(h, stride)
        values = rows[:, : w * itemsize].copy().view(dtype).reshape(h, w).astype(np.float32)
    if not (np.isfinite(msg.depth_scale) and msg.depth_scale > 0):
        raise FrameError(f"depth_scale {msg.depth_scale} must be a positive number")
    depth = values * np.float32(msg.depth_scale)
    if msg.depth_format == rgbd_frame_t.DEPTH_UINT16:
        depth[values == 0] = np.nan

    return Frame(np.ascontiguousarray(rgb), depth, float(msg.mm_per_px), float(msg.origin_x_mm),
                 float(msg.origin_y_mm), float(msg.camera_z_mm), int(msg.frame_id),
                 int(msg.utime), str(msg.camera_id))
