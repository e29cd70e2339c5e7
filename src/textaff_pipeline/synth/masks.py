"""Mask helpers for the ground truth: tight boxes and a compact run-length encoding."""

from __future__ import annotations

from typing import Any

import numpy as np


def mask_box(mask: np.ndarray) -> list[int] | None:
    """Tight box [x1, y1, x2, y2] of a (H, W) bool mask, x2 / y2 exclusive (one past the last
    pixel), so that mask[y1:y2, x1:x2] holds every True pixel. None for an empty mask."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return [int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1]


def rle_encode(mask: np.ndarray) -> dict[str, Any]:
    """Row-major run lengths of a (H, W) bool mask: {"size": [H, W], "order": "C",
    "counts": [n_false, n_true, n_false, ...]} (the first run counts False pixels, maybe 0)."""
    flat = np.asarray(mask, dtype=bool).reshape(-1)
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1  # (R-1,) run starts
    bounds = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        counts = [0] + counts
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "order": "C", "counts": counts}


def rle_decode(rle: dict[str, Any]) -> np.ndarray:
    """Inverse of rle_encode: (H, W) bool."""
    h, w = rle["size"]
    counts = np.asarray(rle["counts"], dtype=np.int64)
    if int(counts.sum()) != h * w:
        raise ValueError(f"RLE counts sum to {int(counts.sum())}, expected {h * w}")
    values = np.zeros(counts.size, dtype=bool)
    values[1::2] = True
    return np.repeat(values, counts).reshape(h, w)
