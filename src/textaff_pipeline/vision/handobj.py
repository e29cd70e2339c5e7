"""Hand -> object matching and the choice of the interacting pair. Pure functions.

Matching follows the 100DOH / EPIC convention: a hand in contact (state portable or
stationary) points at its object with an offset vector from its box centre; the matched object
is the one whose box centre is nearest (squared L2) to `hand centre + offset`, among objects
above the object threshold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..types import Box, DetObject, FrameDetections, Hand

CONTACT_STATES = ("portable", "stationary")


@dataclass(frozen=True)
class HandObjectPair:
    hand: Hand
    obj: DetObject | None


def match_hands(det: FrameDetections, hand_threshold: float, object_threshold: float) -> list[HandObjectPair]:
    """Every hand above threshold, with its matched object (None for hands not in contact or
    with no object above threshold)."""
    objs = [o for o in det.objects if o.score >= object_threshold]
    centres = np.array([o.box.center for o in objs], dtype=np.float64).reshape(-1, 2)  # (M, 2)
    pairs = []
    for h in det.hands:
        if h.score < hand_threshold:
            continue
        if h.state not in CONTACT_STATES or len(objs) == 0:
            pairs.append(HandObjectPair(h, None))
            continue
        target = np.asarray(h.box.center) + np.asarray(h.offset)  # (2,)
        d2 = ((centres - target) ** 2).sum(axis=1)
        pairs.append(HandObjectPair(h, objs[int(np.argmin(d2))]))
    return pairs


def box_iou(a: Box, b: Box) -> float:
    ix = max(0.0, min(a.x2, b.x2) - max(a.x1, b.x1))
    iy = max(0.0, min(a.y2, b.y2) - max(a.y1, b.y1))
    inter = ix * iy
    union = a.area + b.area - inter
    return inter / union if union > 0 else 0.0


def boxes_touch(a: Box, b: Box, pad: float = 0.0) -> bool:
    return (min(a.x2, b.x2) + pad > max(a.x1, b.x1)) and (min(a.y2, b.y2) + pad > max(a.y1, b.y1))


def interacting_pair(det: FrameDetections, hand_threshold: float, object_threshold: float,
                     require_touch: bool = True) -> HandObjectPair | None:
    """The pair that carries the interaction in F_inter: among hands in contact with a matched
    object (whose box touches the hand box, unless `require_touch` is off — a held tool bridges
    the gap in tool-object interactions), the one with the highest hand score; a portable
    contact wins over a stationary one (the object is about to move with the hand)."""
    cands = [p for p in match_hands(det, hand_threshold, object_threshold)
             if p.obj is not None and (not require_touch or boxes_touch(p.hand.box, p.obj.box))]
    if not cands:
        return None
    cands.sort(key=lambda p: (p.hand.state == "portable", p.hand.score), reverse=True)
    return cands[0]


def moving_boxes(det: FrameDetections, hand_threshold: float, object_threshold: float) -> list[Box]:
    """Boxes to mask out of feature matching in one frame: every hand, every object held by a
    hand in portable contact, and every object touching such a hand (a held tool); objects in
    stationary contact stay as background."""
    out = []
    for p in match_hands(det, hand_threshold, object_threshold):
        out.append(p.hand.box)
        if p.hand.state != "portable":
            continue
        if p.obj is not None:
            out.append(p.obj.box)
        out += [o.box for o in det.objects if o.score >= object_threshold and o is not p.obj
                and boxes_touch(p.hand.box, o.box)]
    return out


def held_tool(det: FrameDetections, pair: HandObjectPair, object_threshold: float) -> DetObject | None:
    """The tool a hand holds while it acts on `pair.obj`: the detected object, other than the
    target, whose box overlaps the hand box the most (None if no other object touches it)."""
    best, best_area = None, 0.0
    hb = pair.hand.box
    for o in det.objects:
        if o is pair.obj or o.score < object_threshold:
            continue
        ix = max(0.0, min(hb.x2, o.box.x2) - max(hb.x1, o.box.x1))
        iy = max(0.0, min(hb.y2, o.box.y2) - max(hb.y1, o.box.y1))
        if ix * iy > best_area:
            best, best_area = o, ix * iy
    return best
