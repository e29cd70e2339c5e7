"""Track: the contact point followed through the window after t_inter and projected into
F_obs with the homography chain.

Points are tracked on the manipulated object (its box in F_inter: the object moves rigidly
with the hand), and the contact point's own motion is recovered by a per-frame similarity fit
applied to the contact centroid (DESIGN.md: the median of tracked features drifts under
rotation). Backends (`track.backend`, backends/tracker.py): "lk" (offline pyramidal
Lucas-Kanade with a forward-backward check) or "cotracker" (a local CoTracker checkpoint).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..types import ClipError, ClipRef, ClipState
from ..vision.homography import project_points
from ..backends.registry import create_from_config
from ..vision.masks import box_region
from ..vision.track import contact_point_motion, select_track_points
from .base import StageContext


class TrackStage:
    name = "track"
    version = "1"

    def setup(self, ctx: StageContext) -> None:
        self.cfg = ctx.config.track
        self.window = ctx.config.frames.track_seconds
        self.tracker = create_from_config("tracker", self.cfg)

    def prepare(self, refs: Sequence[ClipRef]) -> None:
        pass

    def process(self, state: ClipState) -> ClipState:
        cfg = self.cfg
        ti, te = state.i_inter, state.i_end
        grays = state.grays[ti:te + 1]  # T x (H, W)
        assert state.object_box is not None
        support = box_region(grays[0].shape, state.object_box)
        pts0 = select_track_points(grays[0], support, cfg.max_points)  # (N, 2)
        if len(pts0) < cfg.min_points:
            raise ClipError("track_failed", f"only {len(pts0)} trackable points on the object")
        tracks, visible = self.tracker.track(state.frames[ti:te + 1], pts0)  # (T, N, 2), (T, N)
        anchor = np.asarray(state.quality["contact_centroid_inter"], dtype=np.float64)  # (2,)
        cp, valid = contact_point_motion(tracks, visible, anchor)  # (T, 2), (T,)
        out, ts = [], []
        for j in range(len(grays)):
            k = ti + j
            if not valid[j] or k not in state.H_to_obs:
                continue
            out.append(project_points(state.H_to_obs[k], cp[j:j + 1])[0])
            ts.append((state.frame_times[k] - state.ref.t_inter) / self.window)
        state.quality["track_points"] = int(len(pts0))
        state.quality["track_valid"] = float(len(out) / max(1, len(grays)))
        if len(out) < max(3, cfg.min_points // 2):
            raise ClipError("track_failed", f"contact point recovered in {len(out)}/{len(grays)} frames")
        state.track_inter = cp
        state.trajectory = np.asarray(out, dtype=np.float64)  # (T', 2) pixels of F_obs
        state.trajectory_t = np.clip(np.asarray(ts, dtype=np.float64), 0.0, 1.0)  # (T',)
        return state
