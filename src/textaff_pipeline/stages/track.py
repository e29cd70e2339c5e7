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
        state.track_inter = tracks
        # Work in F_obs, where the background stands still and the object moves rigidly in the
        # plane (a similarity explains it exactly). Tracks that stay put there are background the
        # object box also covers; they are left out when enough tracks move.
        T = len(grays)
        tr_obs = np.full(tracks.shape, np.nan)  # (T, N, 2) pixels of F_obs
        for j in range(T):
            if ti + j in state.H_to_obs:
                tr_obs[j] = project_points(state.H_to_obs[ti + j], tracks[j])
        vis_obs = visible & np.isfinite(tr_obs).all(axis=2)  # (T, N)
        disp = np.where(vis_obs, np.linalg.norm(tr_obs - tr_obs[:1], axis=2), 0.0)  # (T, N)
        moving = np.nan_to_num(disp).max(axis=0) > cfg.static_px  # (N,)
        keep = moving if int(moving.sum()) >= cfg.min_points else np.ones_like(moving)
        anchor = np.asarray(state.quality["contact_centroid_inter"], dtype=np.float64)  # (2,) in F_inter
        anchor_obs = project_points(state.H_to_obs[ti], anchor[None])[0]  # (2,) in F_obs
        cp, valid = contact_point_motion(tr_obs[:, keep], vis_obs[:, keep], anchor_obs)  # (T, 2), (T,)
        out = cp[valid]
        ts = [(state.frame_times[ti + j] - state.ref.t_inter) / self.window for j in range(T) if valid[j]]
        state.quality["track_moving"] = int(moving.sum())
        state.quality["track_points"] = int(len(pts0))
        state.quality["track_valid"] = float(len(out) / max(1, len(grays)))
        if len(out) < max(3, cfg.min_points // 2):
            raise ClipError("track_failed", f"contact point recovered in {len(out)}/{len(grays)} frames")
        state.trajectory = np.asarray(out, dtype=np.float64)  # (T', 2) pixels of F_obs
        state.trajectory_t = np.clip(np.asarray(ts, dtype=np.float64), 0.0, 1.0)  # (T',)
        return state
