"""Hand-object detections on every sampled frame, and the interacting pair in F_inter.

Backends (config `detect.backend`):
- "file": the source's detections file for the video (local JSONL, EPIC pickles), scaled from
  the video's native pixels to the sampled frame size;
- "auto": "file" when the source has a detections file for the video, else the clip fails
  with `no_detections` naming what is missing.
"""

from __future__ import annotations

from typing import Mapping, Sequence

from ..backends.detections_formats import load_detections
from ..backends.detections_io import detections_for_frames, detections_for_times, scale_detections
from ..types import ClipError, ClipRef, ClipState, FrameDetections
from ..vision.handobj import held_tool, interacting_pair
from .base import StageContext


class DetectStage:
    name = "detect"
    version = "1"

    def setup(self, ctx: StageContext) -> None:
        self.cfg = ctx.config.detect
        self._video: str | None = None
        self._dets: Mapping[int, FrameDetections] = {}

    def prepare(self, refs: Sequence[ClipRef]) -> None:
        pass

    def _video_dets(self, ref: ClipRef, native: tuple[int, int] | None) -> Mapping[int, FrameDetections]:
        if ref.detections_path is None:
            raise ClipError("no_detections",
                            f"no detections file for video {ref.video_id} (expected detections/"
                            f"{ref.video_id}.jsonl under the source root)")
        if self._video != ref.detections_path:
            self._dets = load_detections(ref.detections_path, ref.detections_format or "jsonl", native)
            self._video = ref.detections_path
        return self._dets

    def process(self, state: ClipState) -> ClipState:
        if self.cfg.backend not in ("auto", "file"):
            raise ClipError("bad_backend", f"detect.backend {self.cfg.backend!r} is not available")
        dets = self._video_dets(state.ref, state.native_size)
        w, h = state.image_size
        nw, nh = state.native_size or (w, h)
        sx, sy = w / nw, h / nh
        ref = state.ref
        if ref.detections_fps is None:
            frame_dets = detections_for_frames(dets, state.frame_indices)
        else:
            frame_dets = detections_for_times(dets, state.frame_times, ref.detections_fps,
                                              ref.detections_frame_base)
        state.detections = [scale_detections(d, sx, sy) for d in frame_dets]
        pair = interacting_pair(state.detections[state.i_inter], self.cfg.hand_threshold,
                                self.cfg.object_threshold, require_touch=state.interaction != "tool")
        if pair is None or pair.obj is None:
            raise ClipError("no_contact", f"no hand in contact with a detected object in F_inter "
                            f"(frame {state.frame_indices[state.i_inter]})")
        state.hand_box, state.object_box = pair.hand.box, pair.obj.box
        if state.interaction == "tool":
            tool = held_tool(state.detections[state.i_inter], pair, self.cfg.object_threshold)
            state.tool_box = None if tool is None else tool.box
        state.quality["detect_source"] = "file"
        state.quality["hand_side"] = pair.hand.side
        return state
