"""Ego4D forecasting-hands-objects (FHO) narrated actions.

Root layout (the Ego4D CLI's, or flat):

    <root>/v2/annotations/fho_main.json   narrated actions (also annotations/ or root; v1: fho.json)
    <root>/v2/annotations/narration.json  narrations, for the context (optional: no context without it)
    <root>/v2/full_scale/<video_uid>.mp4  videos (also full_scale/<uid>.mp4, videos/<uid>.mp4)
    <root>/detections/<video_uid>.jsonl   optional JSONL detections (video frame indices, 0-based)

fho_main.json v2 has a top-level `videos` list; the v1 `fho.json` had `video_data`, a dict keyed
by video uid; both are read. Each video's `annotated_intervals[].narrated_actions[]` are the
actions. Skipped, and counted in `skipped`: `is_rejected`, `is_invalid_annotation`,
`is_valid_action == False`, and (times="critical") actions whose critical frames are null.

Times: "start-end": t_obs = start_sec, t_inter = end_sec. "critical": t_obs = pre_frame / fps,
t_inter = pnr_frame / fps (contact_frame where pnr_frame is absent), frame numbers of the full
video, fps from video_metadata. A critical frame entry may be a number or {"frame": N, ...}.

Context: narration.json narrations are point-in-time and may be out of order. For an action
we find the pass (narration_pass_1 / narration_pass_2, either may be absent) its narration comes
from (by narration_annotation_uid, else by text and timestamp), sort that pass by timestamp and
take the two narrations just before the action's narration.

Narration text is kept as annotated ("#C C opens a door"); `clean_ego4d_text` strips the
"#C", "#O" and "#unsure" tokens for display.
"""

from __future__ import annotations

import bisect
import json
import logging
import math
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..types import ClipRef
from .base import (
    CONTEXT_LEN,
    SourceError,
    check_clip_id,
    check_times,
    check_unique,
    clip_sort_key,
    first_existing,
    register_source,
)

log = logging.getLogger(__name__)

TIMES = ("start-end", "critical")
PASSES = ("narration_pass_1", "narration_pass_2")
TS_TOL = 1e-3  # seconds: a narration "is" the action's narration within this

_TOKENS = re.compile(r"(?<!\S)#(?:c|o|unsure)(?!\S)", re.IGNORECASE)


def clean_ego4d_text(text: str) -> str:
    """'#C C opens a door #unsure' -> 'C opens a door'."""
    return " ".join(_TOKENS.sub(" ", text).split())


@dataclass(frozen=True)
class _Narration:
    ts: float
    text: str
    annotation_uid: str | None


def _load_json(path: Path) -> Any:
    try:
        with path.open(encoding="utf-8") as f:
            return json.load(f)
    except OSError as e:
        raise SourceError(f"{path}: cannot read ({e.strerror or e})") from None
    except json.JSONDecodeError as e:
        raise SourceError(f"{path}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None


def _critical_frame(value: Any) -> float | None:
    if isinstance(value, dict):
        value = value.get("frame", value.get("frame_number"))
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def _noun(action: dict[str, Any]) -> str | None:
    for fr in action.get("frames") or ():
        for box in (fr or {}).get("boxes") or ():
            if (box or {}).get("object_type") == "object_of_change":
                noun = box.get("structured_noun") or box.get("freeform_noun")
                if noun:
                    return str(noun)
    return None


@register_source("ego4d")
class Ego4DSource:
    """Options: annotations / narrations: explicit paths of fho_main.json / narration.json
    (relative to root or absolute); times: "start-end" | "critical"."""

    name = "ego4d"

    def __init__(
        self,
        root: Path,
        annotations: str | Path | None = None,
        narrations: str | Path | None = None,
        times: str = "start-end",
    ) -> None:
        self.root = Path(root)
        self.annotations = annotations
        self.narrations = narrations
        self.times = times
        self.skipped: Counter[str] = Counter()  # reason -> actions skipped
        self.context_unmatched = 0  # actions whose narration was not found in narration.json
        self._refs: list[ClipRef] | None = None

    def _resolve(self, given: str | Path | None, names: tuple[str, ...], option: str) -> Path | None:
        if given is not None:
            p = Path(given)
            p = p if p.is_absolute() else self.root / p
            if not p.is_file():
                raise SourceError(f"{p}: not found (option {option})")
            return p
        dirs = (self.root / "v2" / "annotations", self.root / "v1" / "annotations", self.root / "annotations", self.root)
        return first_existing(d / n for n in names for d in dirs if (d / n).is_file())

    # ------------------------------------------------------------------ narration.json

    def _read_narrations(self, path: Path | None) -> dict[str, dict[str, list[_Narration]]]:
        """video_uid -> pass name -> narrations sorted by timestamp."""
        if path is None:
            log.warning("ego4d: no narration.json under %s; clips get no context", self.root)
            return {}
        data = _load_json(path)
        if not isinstance(data, dict):
            raise SourceError(f"{path}: top level must be an object keyed by video_uid")
        out: dict[str, dict[str, list[_Narration]]] = {}
        for uid, video in data.items():
            if not isinstance(video, dict):
                raise SourceError(f"{path}: video {uid}: must be an object with narration passes")
            passes: dict[str, list[_Narration]] = {}
            for pname in PASSES:
                if pname not in video or video[pname] is None:
                    continue
                items = video[pname].get("narrations") if isinstance(video[pname], dict) else None
                if not isinstance(items, list):
                    raise SourceError(f"{path}: video {uid} {pname}: key 'narrations' must be a list")
                rows = []
                for k, n in enumerate(items):
                    ts, text = (n or {}).get("timestamp_sec"), (n or {}).get("narration_text")
                    if not isinstance(ts, (int, float)) or not isinstance(text, str):
                        raise SourceError(
                            f"{path}: video {uid} {pname} narrations[{k}]: keys 'timestamp_sec' (number) "
                            f"and 'narration_text' (string) are required"
                        )
                    rows.append(_Narration(float(ts), text, n.get("annotation_uid")))
                rows.sort(key=lambda r: r.ts)
                passes[pname] = rows
            out[str(uid)] = passes
        return out

    def _context(self, passes: dict[str, list[_Narration]], action: dict[str, Any]) -> tuple[str, ...] | None:
        """The up-to-two narrations before the action's own, or None if it was not found."""
        ts = action.get("narration_timestamp_sec")
        text = action.get("narration_text")
        ann = action.get("narration_annotation_uid")
        if not isinstance(ts, (int, float)) or not passes:
            return None

        def same(n: _Narration) -> bool:
            return abs(n.ts - ts) <= TS_TOL and n.text == text

        chosen: list[_Narration] | None = None
        if ann is not None:  # the pass whose annotation (or narration) uid is the action's
            chosen = next((rows for rows in passes.values() if any(n.annotation_uid == ann for n in rows)), None)
        if chosen is None:
            chosen = next((rows for rows in passes.values() if any(same(n) for n in rows)), None)
        if chosen is None:
            return None
        pos = next((i for i, n in enumerate(chosen) if same(n) and (ann is None or n.annotation_uid in (ann, None))), None)
        if pos is None:
            pos = next((i for i, n in enumerate(chosen) if same(n)), None)
        if pos is None:  # the narration itself is not listed: the ones strictly before its time
            pos = bisect.bisect_left([n.ts for n in chosen], ts - TS_TOL)
        return tuple(n.text for n in chosen[max(0, pos - CONTEXT_LEN) : pos])

    # ------------------------------------------------------------------ fho_main.json

    @staticmethod
    def _videos(data: Any, path: Path) -> list[dict[str, Any]]:
        if isinstance(data, dict) and isinstance(data.get("videos"), list):
            return data["videos"]
        if isinstance(data, dict) and isinstance(data.get("video_data"), dict):  # v1: keyed by uid
            return [{"video_uid": uid, **(v or {})} for uid, v in data["video_data"].items()]
        raise SourceError(f"{path}: top level needs key 'videos' (v2 list) or 'video_data' (v1 dict)")

    def _video_path(self, uid: str) -> str:
        cands = [self.root / "v2" / "full_scale" / f"{uid}.mp4", self.root / "full_scale" / f"{uid}.mp4",
                 self.root / "videos" / f"{uid}.mp4"]
        found = first_existing(p for p in cands if p.is_file())
        return str(found or cands[0])

    def validate(self) -> None:
        if self._refs is not None:
            return
        if self.times not in TIMES:
            raise SourceError(f"ego4d: option times={self.times!r}; expected one of {list(TIMES)}")
        fho = self._resolve(self.annotations, ("fho_main.json", "fho.json"), "annotations")
        if fho is None:
            raise SourceError(f"{self.root / 'v2' / 'annotations' / 'fho_main.json'}: not found (nor under annotations/ or root)")
        narr = self._read_narrations(self._resolve(self.narrations, ("narration.json",), "narrations"))
        data = _load_json(fho)
        refs: list[ClipRef] = []
        self.skipped.clear()
        self.context_unmatched = 0
        n_missing_video = 0
        for vi, video in enumerate(self._videos(data, fho)):
            if not isinstance(video, dict) or not isinstance(video.get("video_uid"), str):
                raise SourceError(f"{fho.name}: videos[{vi}]: key 'video_uid' (string) is required")
            uid = video["video_uid"]
            check_clip_id(uid, f"{fho.name}: videos[{vi}] key 'video_uid'")
            meta = video.get("video_metadata") or {}
            fps = meta.get("fps")
            fps = float(fps) if isinstance(fps, (int, float)) and fps > 0 else None
            video_path = self._video_path(uid)
            n_missing_video += not Path(video_path).exists()
            det_file = self.root / "detections" / f"{uid}.jsonl"
            det = str(det_file) if det_file.is_file() else None
            intervals = video.get("annotated_intervals")
            if not isinstance(intervals, list):
                raise SourceError(f"{fho.name}: video {uid}: key 'annotated_intervals' must be a list")
            for ii, interval in enumerate(intervals):
                actions = (interval or {}).get("narrated_actions")
                if not isinstance(actions, list):
                    raise SourceError(f"{fho.name}: video {uid} interval {ii}: key 'narrated_actions' must be a list")
                for ai, action in enumerate(actions):
                    ref = self._action_ref(fho.name, uid, ii, ai, action, fps, video_path, narr.get(uid, {}), det)
                    if ref is not None:
                        refs.append(ref)
        check_unique(((r.clip_id, f"{fho.name}: video {r.video_id}") for r in refs), "action uid")
        if self.skipped:
            log.info("ego4d: skipped actions: %s", dict(self.skipped))
        if self.context_unmatched:
            log.warning("ego4d: %d actions' narrations not found in narration.json (no context)", self.context_unmatched)
        if n_missing_video:
            log.warning("ego4d: %d videos not found on disk (their clips will fail at frame access)", n_missing_video)
        self._refs = sorted(refs, key=clip_sort_key)

    def _action_ref(
        self, fname: str, uid: str, ii: int, ai: int, action: Any, fps: float | None, video_path: str,
        passes: dict[str, list[_Narration]], det: str | None,
    ) -> ClipRef | None:
        if not isinstance(action, dict):
            raise SourceError(f"{fname}: video {uid} interval {ii} action {ai}: must be an object")
        if action.get("is_rejected") is True:
            self.skipped["rejected"] += 1
            return None
        if action.get("is_invalid_annotation") is True:
            self.skipped["invalid_annotation"] += 1
            return None
        if action.get("is_valid_action") is False:
            self.skipped["not_valid_action"] += 1
            return None
        clip_id = str(action.get("uid") or f"{uid}_{ii}_{ai}")
        where = f"{fname}: video {uid} action {clip_id}"
        check_clip_id(clip_id, where + " key 'uid'")
        text = action.get("narration_text")
        if not isinstance(text, str) or not text.strip():
            raise SourceError(f"{where}: key 'narration_text' (non-empty string) is required")
        if self.times == "start-end":
            t0, t1 = action.get("start_sec"), action.get("end_sec")
            if not isinstance(t0, (int, float)) or not isinstance(t1, (int, float)):
                raise SourceError(f"{where}: keys 'start_sec' and 'end_sec' (numbers) are required")
            t_obs, t_inter = float(t0), float(t1)
            check_times(t_obs, t_inter, f"{where} (start_sec, end_sec)")
        else:
            crit = action.get("critical_frames")
            if not isinstance(crit, dict):
                self.skipped["no_critical_frames"] += 1
                return None
            pre = _critical_frame(crit.get("pre_frame"))
            inter = _critical_frame(crit.get("pnr_frame"))
            if inter is None:
                inter = _critical_frame(crit.get("contact_frame"))
            if pre is None or inter is None:
                self.skipped["no_critical_frames"] += 1
                return None
            if fps is None:
                raise SourceError(f"{fname}: video {uid}: key 'video_metadata.fps' is required with times='critical'")
            t_obs, t_inter = pre / fps, inter / fps
            check_times(t_obs, t_inter, f"{where} (critical_frames pre_frame, pnr_frame/contact_frame)")
        context = self._context(passes, action)
        if context is None:
            self.context_unmatched += 1
            context = ()
        verb = action.get("structured_verb") or action.get("freeform_verb")
        return ClipRef(
            clip_id=clip_id,
            source=self.name,
            video_id=uid,
            video_path=video_path,
            narration=text.strip(),
            context=context,
            t_obs=t_obs,
            t_inter=t_inter,
            fps=fps,
            verb=str(verb) if verb else None,
            noun=_noun(action),
            detections_path=det,
            detections_format="jsonl" if det else None,
            frame_base=0,
        )

    def clips(self) -> list[ClipRef]:
        self.validate()
        assert self._refs is not None
        return list(self._refs)
