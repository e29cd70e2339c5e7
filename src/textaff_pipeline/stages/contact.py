"""Contact: the hand (or tool) mask in F_inter intersected with the object box, projected into
F_obs, a GMM fitted to it, points sampled and blurred into a heatmap (vision/contact.py).

The hand or tool mask comes from the segmenter named by `segment.backend` (backends/segment.py):
"offline" (default) — skin-colour pixels inside the hand box for hands; for tools the hand box
grown by `contact.tool_grow` on each side minus skin pixels (the held tool next to the hand,
since a tool has no fixed colour) — or "langsam" (the paper's Lang-SAM, prompted with "hand" or
the tool's name, local checkpoints).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..types import ClipError, ClipRef, ClipState
from ..backends.registry import create_from_config
from ..vision.contact import contact_heatmap, contact_region
from .base import StageContext


class ContactStage:
    name = "contact"
    version = "1"

    def setup(self, ctx: StageContext) -> None:
        self.cfg = ctx.config.contact
        self.segmenter = create_from_config("segmenter", ctx.config.segment, tool_grow=self.cfg.tool_grow)

    def prepare(self, refs: Sequence[ClipRef]) -> None:
        pass

    def process(self, state: ClipState) -> ClipState:
        cfg = self.cfg
        assert state.hand_box is not None and state.object_box is not None
        rgb = state.frames[state.i_inter]  # (H, W, 3)
        prompt = (state.tool or "tool") if state.interaction == "tool" else "hand"
        region_src = self.segmenter.segment(rgb, prompt, state.hand_box)  # (H, W) bool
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
