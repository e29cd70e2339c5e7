"""Frame access as a stage: decode, once, exactly the frames the later stages use — the
observation span t_obs..t_inter at `frames.fps` and the tracking window after t_inter at
`frames.track_fps` — at the configured output size."""

from __future__ import annotations

from typing import Sequence

import cv2

from ..types import ClipError, ClipRef, ClipState
from ..video import VideoCache, sample_times
from .base import StageContext


class FramesStage:
    name = "frames"
    version = "1"

    def setup(self, ctx: StageContext) -> None:
        self.cfg = ctx.config.frames
        self.cache = VideoCache()

    def prepare(self, refs: Sequence[ClipRef]) -> None:
        pass

    def process(self, state: ClipState) -> ClipState:
        ref, cfg = state.ref, self.cfg
        span = ref.t_inter - ref.t_obs
        if span > cfg.max_span_seconds:
            raise ClipError("span_too_long", f"t_inter - t_obs = {span:.2f} s exceeds "
                            f"frames.max_span_seconds = {cfg.max_span_seconds}")
        times, i_obs, i_inter, i_end = sample_times(ref.t_obs, ref.t_inter, cfg.fps, cfg.track_fps,
                                                    cfg.track_seconds)
        reader = self.cache.get(ref)
        got = reader.read(times, size=(cfg.width, cfg.height))
        state.frames = got.frames
        state.grays = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in got.frames]  # each (H, W) uint8
        state.native_size = reader.size
        state.frame_indices = list(got.indices)
        state.frame_times = list(got.times)
        state.i_obs, state.i_inter, state.i_end = i_obs, i_inter, i_end
        return state
