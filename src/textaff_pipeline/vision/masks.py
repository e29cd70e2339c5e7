"""Feature masks: which pixels of a frame feature detection may use.

Convention (OpenCV's): a mask is (H, W) uint8, 255 = use the pixel, 0 = ignore it. Hands and the
objects they move do not follow the camera, so their detection boxes are cut out (with padding)
before the frame-to-frame homographies are estimated. Pure numpy.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from ..types import Box

USE = 255
IGNORE = 0


def boxes_mask(shape: tuple[int, int], boxes: Iterable[Box], pad_px: float = 0.0) -> np.ndarray:
    """A (H, W) uint8 mask that is 255 everywhere except inside the boxes grown by `pad_px`.

    shape: (H, W). Boxes are in pixels (x1, y1) top-left, (x2, y2) bottom-right, may reach past the
    image and are clipped. A pixel (col, row) is cut when its centre lies in the padded box.
    """
    h, w = int(shape[0]), int(shape[1])
    mask = np.full((h, w), USE, dtype=np.uint8)  # (H, W)
    for box in boxes:
        x1 = int(np.floor(box.x1 - pad_px))
        y1 = int(np.floor(box.y1 - pad_px))
        x2 = int(np.ceil(box.x2 + pad_px))
        y2 = int(np.ceil(box.y2 + pad_px))
        x1, x2 = max(x1, 0), min(x2, w)
        y1, y2 = max(y1, 0), min(y2, h)
        if x2 > x1 and y2 > y1:
            mask[y1:y2, x1:x2] = IGNORE
    return mask


def box_region(shape: tuple[int, int], box: Box, pad_px: float = 0.0) -> np.ndarray:
    """(H, W) bool, True inside `box` grown by `pad_px` (clipped to the image): the inverse
    use of a box, for selecting a region rather than cutting it out."""
    return boxes_mask(shape, [box], pad_px) == IGNORE


def combine(*masks: np.ndarray | None) -> np.ndarray | None:
    """Intersection of feature masks (255 only where every given mask is 255). None entries
    stand for "use everything"; all None gives None."""
    out: np.ndarray | None = None
    for m in masks:
        if m is None:
            continue
        m8 = np.where(np.asarray(m) > 0, USE, IGNORE).astype(np.uint8)
        out = m8 if out is None else np.minimum(out, m8)
    return out

