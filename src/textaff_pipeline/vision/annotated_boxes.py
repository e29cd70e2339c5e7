"""Boxes drawn by a dataset's annotators (Ego4D FHO: `frames[].boxes[]` on the critical frames
pre_45 ... pre_frame, contact_frame, pnr_frame, post_frame) used as detections, and the check of
the detector against them.

A source puts them on `ClipRef.annotated_boxes` as JSON (`encode_frames`): one record per
annotated frame, its number in the decoded video's own 0-based numbering (the file the clip is
read from: full-scale video or canonical clip), the frame type, the pixel size the boxes were
drawn at, and the boxes with their `object_type`.

As detections (`as_detections`): `left_hand` / `right_hand` are hands of that side (score 1),
`object_of_change` is the first object (the active one), any other object type an object after
it. At `contact_frame` and `pnr_frame` a hand whose box touches the object of change or another
annotated object (a held tool) is in portable contact, its offset pointing at the object of
change; elsewhere hands are in no contact.

`apply(state, ...)`: on the sampled frames that carry annotations the detector's detections are
replaced by the annotators' (the detector's own are compared first); other frames keep the
detector's. The comparison goes to `state.quality` (types.Quality) and so to the tuple's quality columns:
  annot_frames        sampled frames with annotators' boxes
  annot_hand_iou      mean IoU of the detector's best hand of each annotated side (0 when it
                      found none) with the annotated hand
  annot_object_iou    mean IoU of the detector's active object (the object its hand-object
                      matching pairs with a hand in contact; else its best-matching object)
                      with the object of change
  annot_active_match  the detector's active object is the object of change (IoU >= ACTIVE_IOU)
                      on at least half of the annotated frames that have both
Each is None when the clip has no annotated frame among its sampled frames.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from ..types import Box, ClipState, DetObject, FrameDetections, Hand
from .handobj import box_iou, boxes_touch, interacting_pair

HAND_SIDES = {"left_hand": "left", "right_hand": "right"}
ACTIVE_OBJECT = "object_of_change"
CONTACT_TYPES = ("contact_frame", "pnr_frame")  # frames where the hands touch the object of change
ACTIVE_IOU = 0.5  # the detector's active object "is" the annotators' object of change above this IoU


@dataclass(frozen=True)
class AnnotatedBox:
    object_type: str  # "left_hand" | "right_hand" | "object_of_change" | another annotated type
    box: Box  # pixels at AnnotatedFrame.size


@dataclass(frozen=True)
class AnnotatedFrame:
    frame: int  # 0-based frame of the decoded video the clip reads
    frame_type: str  # "pre_45" ... "post_frame"
    size: tuple[int, int] | None  # (width, height) the boxes were drawn at; None: the video's own size
    boxes: tuple[AnnotatedBox, ...]


def encode_frames(frames: Sequence[AnnotatedFrame]) -> str | None:
    if not frames:
        return None
    return json.dumps([{"frame": f.frame, "frame_type": f.frame_type, "size": list(f.size) if f.size else None,
                        "boxes": [{"object_type": b.object_type, "box": [b.box.x1, b.box.y1, b.box.x2, b.box.y2]}
                                  for b in f.boxes]} for f in frames], separators=(",", ":"))


def decode_frames(text: str | None) -> list[AnnotatedFrame]:
    if not text:
        return []
    out = []
    for d in json.loads(text):
        size = tuple(int(v) for v in d["size"]) if d.get("size") else None
        out.append(AnnotatedFrame(int(d["frame"]), str(d["frame_type"]), size,  # type: ignore[arg-type]
                                  tuple(AnnotatedBox(str(b["object_type"]), Box(*map(float, b["box"])))
                                        for b in d["boxes"])))
    return out


def as_detections(af: AnnotatedFrame, sx: float, sy: float) -> FrameDetections:
    """The annotated frame as detections in pixels scaled by (sx, sy) (module docstring)."""
    active = [b.box.scaled(sx, sy) for b in af.boxes if b.object_type == ACTIVE_OBJECT]
    others = [b.box.scaled(sx, sy) for b in af.boxes
              if b.object_type != ACTIVE_OBJECT and b.object_type not in HAND_SIDES]
    objects = tuple(DetObject(bx, 1.0) for bx in active + others)
    hands = []
    for b in af.boxes:
        side = HAND_SIDES.get(b.object_type)
        if side is None:
            continue
        hb = b.box.scaled(sx, sy)
        state, offset = "none", (0.0, 0.0)
        if active and af.frame_type in CONTACT_TYPES and any(boxes_touch(hb, o.box) for o in objects):
            (hx, hy), (ox, oy) = hb.center, active[0].center
            state, offset = "portable", (ox - hx, oy - hy)
        hands.append(Hand(hb, 1.0, side, state, offset))
    return FrameDetections(af.frame, tuple(hands), objects)


@dataclass(frozen=True)
class FrameCheck:
    hand_ious: tuple[float, ...]  # one per annotated hand
    object_iou: float | None  # None: no object of change annotated
    active_match: bool | None  # None: no object of change, or the detector has no object


def check_frame(det: FrameDetections, ann: FrameDetections, ann_frame: AnnotatedFrame, hand_threshold: float,
                object_threshold: float) -> FrameCheck:
    """The detector's boxes `det` against the annotators' `ann` on one frame."""
    ious = []
    for h in ann.hands:
        mine = [d for d in det.hands if d.side == h.side and d.score >= hand_threshold]
        ious.append(max((box_iou(d.box, h.box) for d in mine), default=0.0))
    has_active = any(b.object_type == ACTIVE_OBJECT for b in ann_frame.boxes)
    if not has_active or not ann.objects:
        return FrameCheck(tuple(ious), None, None)
    target = ann.objects[0].box
    pair = interacting_pair(det, hand_threshold, object_threshold, require_touch=False)
    if pair is not None and pair.obj is not None:
        iou = box_iou(pair.obj.box, target)
    else:
        objs = [o for o in det.objects if o.score >= object_threshold]
        if not objs:
            return FrameCheck(tuple(ious), 0.0, None)
        iou = max(box_iou(o.box, target) for o in objs)
    return FrameCheck(tuple(ious), float(iou), bool(iou >= ACTIVE_IOU))


def summarize(checks: Iterable[FrameCheck]) -> dict[str, Any]:
    """The clip's quality figures (module docstring) from its frames' checks."""
    checks = list(checks)
    if not checks:
        return {"annot_frames": 0, "annot_hand_iou": None, "annot_object_iou": None, "annot_active_match": None}
    hands = [v for c in checks for v in c.hand_ious]
    objs = [c.object_iou for c in checks if c.object_iou is not None]
    match = [c.active_match for c in checks if c.active_match is not None]
    return {"annot_frames": len(checks),
            "annot_hand_iou": float(np.mean(hands)) if hands else None,
            "annot_object_iou": float(np.mean(objs)) if objs else None,
            "annot_active_match": (sum(match) >= 0.5 * len(match)) if match else None}


def apply(state: ClipState, hand_threshold: float, object_threshold: float) -> int:
    """Replace the detections of the sampled frames that carry annotators' boxes by those boxes
    (scaled from the size they were drawn at to the sampled frames), after checking the
    detector's against them; the figures go to state.quality. -> frames replaced."""
    frames = {f.frame: f for f in decode_frames(state.ref.annotated_boxes)}
    checks = []
    if frames:
        w, h = state.image_size
        for k, idx in enumerate(state.frame_indices):
            af = frames.get(int(idx))
            if af is None:
                continue
            nw, nh = af.size or state.native_size or (w, h)
            ann = as_detections(af, w / nw, h / nh)
            ann = FrameDetections(state.detections[k].frame, ann.hands, ann.objects)
            checks.append(check_frame(state.detections[k], ann, af, hand_threshold, object_threshold))
            state.detections[k] = ann
    for name, value in summarize(checks).items():
        setattr(state.quality, name, value)
    return len(checks)
