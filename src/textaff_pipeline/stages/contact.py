"""Contact: the hand (or tool) mask in F_inter intersected with the object box, projected into
F_obs, a GMM fitted to it, points sampled and blurred into a heatmap (vision/contact.py).

Offline segmentation (the default; Lang-SAM is the paper's model):
- hand: skin-colour pixels inside the hand box;
- tool: the hand box grown by `contact.tool_grow` on each side, minus skin pixels — the held
  tool's pixels next to the hand — since a tool has no fixed colour.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..types import Box, ClipError, ClipRef, ClipState
from ..vision.contact import contact_heatmap, contact_region, skin_mask
from .base import StageContext


def _box_mask(shape: tuple[int, int], box: Box) -> np.ndarray:
    h, w = shape
    m = np.zeros((h, w), dtype=bool)
    x1, y1 = max(0, int(np.floor(box.x1))), max(0, int(np.floor(box.y1)))
    x2, y2 = min(w, int(np.ceil(box.x2))), min(h, int(np.ceil(box.y2)))
    m[y1:y2, x1:x2] = True
    return m


def _grow(box: Box, frac: float) -> Box:
    dx, dy = frac * (box.x2 - box.x1), frac * (box.y2 - box.y1)
    return Box(box.x1 - dx, box.y1 - dy, box.x2 + dx, box.y2 + dy)


class ContactStage:
    name = "contact"
    version = "1"

    def setup(self, ctx: StageContext) -> None:
        self.cfg = ctx.config.contact

    def prepare(self, refs: Sequence[ClipRef]) -> None:
        pass

    def process(self, state: ClipState) -> ClipState:
        cfg = self.cfg
        assert state.hand_box is not None and state.object_box is not None
        rgb = state.frames[state.i_inter]  # (H, W, 3)
        skin = skin_mask(rgb)  # (H, W) bool
        if state.interaction == "tool":
            region_src = _box_mask(skin.shape, _grow(state.hand_box, cfg.tool_grow)) & ~skin
        else:
            region_src = _box_mask(skin.shape, state.hand_box) & skin
        region = contact_region(region_src, state.object_box, cfg.box_pad_px)  # (H, W) bool
        n = int(region.sum())
        state.quality["contact_pixels"] = n
        if n < cfg.min_pixels:
            raise ClipError("no_contact_region", f"hand/tool mask ∩ object box has {n} pixels "
                            f"(< contact.min_pixels = {cfg.min_pixels})")
        ys, xs = np.nonzero(region)
        pts = np.stack([xs, ys], axis=1).astype(np.float64)  # (N, 2) pixels of F_inter
        res = contact_heatmap(pts, state.H_to_obs[state.i_inter], state.image_size, cfg, state.seed)
        state.contact_mask = region
        state.contact_points_inter = pts
        state.contact_points = res.samples
        state.heatmap = res.heatmap
        state.quality["contact_centroid_obs"] = [float(v) for v in res.centroid]
        state.quality["contact_centroid_inter"] = [float(xs.mean()), float(ys.mean())]
        state.quality["gmm_components"] = int(res.n_components)
        state.quality["gmm_loglik"] = float(res.mean_log_likelihood)
        return state
