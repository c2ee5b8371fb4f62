"""Square patches centred on a grasp point, as the paper crops them (150 px ≈ 150 mm)."""

from __future__ import annotations

import numpy as np

PATCH_SIZE = 150


def crop(image: np.ndarray, u: float, v: float, size: int = PATCH_SIZE) -> np.ndarray:
    """The size × size window whose centre pixel is (round(u), round(v)).

    For an even size the centre is the pixel at index size // 2. Pixels beyond the
    image border repeat the nearest edge pixel, so a patch is always full size.
    """
    h, w = image.shape[:2]
    cu, cv = int(round(float(u))), int(round(float(v)))
    half = size // 2
    rows = np.clip(np.arange(cv - half, cv - half + size), 0, h - 1)
    cols = np.clip(np.arange(cu - half, cu - half + size), 0, w - 1)
    return image[np.ix_(rows, cols)].copy()
