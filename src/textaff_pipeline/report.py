"""The static HTML report of a run: `<run>/report/index.html`, one self-contained file (inline
CSS, vanilla JS, SVG charts, no external URL) plus JPEG thumbnails in `<run>/report/thumbs/`.
Opening the file in a browser is enough; nothing is served.

Sections:
- dataset statistics as in the paper's Table I (instances, distinct objects and actions,
  hand-object vs tool-object share) with the paper's own row for scale, and the most frequent
  verbs as a bar chart (hand and tool interactions stacked), like its verb-frequency figure;
- clips by stage (reached / failed there) and by error type, and time per stage (stats/*.json);
- distributions of the quality figures of the tuples;
- a grid of every tuple (heatmap and fitted curve over F_obs) that sorts by any quality
  figure and can show only the doubtful labels (the rows' `doubt:` flags, quality.py);
- the failed clips with their stage, error type and message, linked to their debug folder;
- where the source has annotators' boxes (Ego4D FHO critical frames), the detector against them:
  per clip and overall, the IoU of its hand and active-object boxes with the annotators' on
  those frames, and the share of clips whose detector's active object is the annotators' object
  of change (the tuples' annot_* columns, vision/annotated_boxes.py).

Everything is read from the run folder (state.read_tuples, state.latest_outcomes, clips.parquet,
stats/, config.yaml, debug/), so a report can be made while a build is still running.
"""

from __future__ import annotations

import hashlib
import html
import json
import logging
import math
import re
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np
import pyarrow.parquet as pq
import yaml

from . import __version__, draw
from .io.atomic import write_bytes, write_text
from .io.debug import fitted_curve, NUMBERS_FILE
from .io.layout import RunLayout
from .io.parquet import decode_heatmap, decode_image
from .quality import DOUBT_RULES, DoubtRules, with_doubt_flags
from .state import done_units, latest_outcomes, read_tuples, run_status

log = logging.getLogger(__name__)

REPORT_DIR = "report"
THUMBS_DIR = "thumbs"
THUMB_SCALE = 0.5  # thumbnails are F_obs at half the sampled size (228 x 128 by default)
TOP_VERBS = 20

# The paper's Table I row for its own dataset (TextAFF80K), shown beside the run's figures.
PAPER_ROW = {"name": "TextAFF80K (paper)", "hoi": True, "toi": True, "objects": 5288, "actions": 426,
             "instances": 84770}

MAX_CARDS = 1000  # tuples shown in the grid: every doubtful one first, then a seeded sample

_CURVE_COLUMNS = ["traj_x0", "traj_y0", "traj_theta", "traj_a", "traj_psi", "traj_b", "traj_phi"]
# what the statistics need (read for every tuple; no image bytes, no contact points)
_LABEL_COLUMNS = ["clip_id", "narration", "verb", "noun", "interaction", "tool", "trajectory", "traj_rmse",
                  "hom_inliers", "hom_reproj_px", "hom_skipped", "gmm_components", "gmm_loglik", "contact_pixels",
                  "track_points", "track_valid", "flags", "annot_frames", "annot_hand_iou", "annot_object_iou",
                  "annot_active_match"]
# what a thumbnail needs (read only for the tuples shown)
_THUMB_COLUMNS = ["clip_id", "image", "heatmap", "contact_points", "trajectory"] + _CURVE_COLUMNS


@dataclass(frozen=True)
class QualityFigure:
    key: str  # short key used in the page (data-* attribute, sort option)
    column: str  # tuple column, or a derived figure (see _figures)
    label: str
    unit: str = ""
    higher_is_better: bool = True


FIGURES: tuple[QualityFigure, ...] = (
    QualityFigure("rmse", "traj_rmse", "curve fit RMSE", "px", False),
    QualityFigure("reproj", "hom_reproj_px", "homography inlier RMSE", "px", False),
    QualityFigure("inliers", "hom_min_inliers", "fewest inliers of a chain link"),
    QualityFigure("skipped", "hom_skipped", "frames bridged in the chain", "", False),
    QualityFigure("valid", "track_valid", "share of window frames tracked"),
    QualityFigure("points", "track_points", "points tracked"),
    QualityFigure("pixels", "contact_pixels", "contact region", "px"),
    QualityFigure("gmm", "gmm_components", "GMM components", "", False),
    QualityFigure("loglik", "gmm_loglik", "GMM mean log-likelihood"),
    QualityFigure("length", "traj_length", "trajectory length", "px"),
)


@dataclass
class TupleEntry:
    clip_id: str
    narration: str
    verb: str
    noun: str | None
    interaction: str | None
    tool: str | None
    figures: dict[str, float]  # column -> value (NaN when missing)
    doubts: list[str]
    thumb: str | None  # path relative to the report folder
    debug: str | None  # path of the clip's debug folder relative to the report folder
    # the detector against the annotators' boxes (annot_* columns); frames 0: none on its sampled frames
    annot: dict[str, Any] = field(default_factory=dict)


@dataclass
class FailedEntry:
    clip_id: str
    narration: str
    stage: str
    error_type: str
    message: str
    attempt: int
    debug: str | None


@dataclass
class ReportData:
    """Everything the page shows, read from the run folder."""

    run_dir: Path
    config_hash: str
    build: dict[str, Any]
    config: dict[str, Any]
    clips_total: int
    clips_ok: int
    clips_failed: int
    clips_pending: int
    units_done: int
    units_pending: int
    stage_order: list[str]
    failed_by_stage: dict[str, int]
    failed_by_type: dict[tuple[str, str], int]  # (stage, error_type) -> clips
    example_message: dict[tuple[str, str], str]
    stage_seconds: dict[str, float]
    unit_clips: int  # clips run over all done units (attempts included)
    tuples: list[TupleEntry] = field(default_factory=list)  # every tuple of the run
    shown: list[TupleEntry] = field(default_factory=list)  # those in the grid (at most max_cards)
    failed: list[FailedEntry] = field(default_factory=list)


# ----------------------------------------------------------------------------- reading the run

def _safe_name(clip_id: str) -> str:
    """A file name for a clip id: the id itself when it is plain, else a cleaned id + a digest."""
    s = re.sub(r"[^A-Za-z0-9._-]", "_", clip_id)
    return s if s == clip_id else f"{s}-{hashlib.sha1(clip_id.encode()).hexdigest()[:8]}"


def _num(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return f


def _figures(row: dict[str, Any]) -> dict[str, float]:
    f = {q.column: _num(row.get(q.column)) for q in FIGURES if q.column in row}
    inl = row.get("hom_inliers") or []
    f["hom_min_inliers"] = float(min(inl)) if inl else float("nan")
    traj = np.asarray(row.get("trajectory") or [], dtype=np.float64).reshape(-1, 2)
    f["traj_length"] = float(np.sum(np.linalg.norm(np.diff(traj, axis=0), axis=1))) if len(traj) > 1 else float("nan")
    return f


def _stage_order(cfg: dict[str, Any]) -> list[str]:
    from .config import config_from_dict
    from .stages import build_stages

    try:
        return [s.name for s in build_stages(config_from_dict(cfg))] + ["write"]
    except Exception as e:  # a config from another version: fall back to the order the errors give
        log.warning("report: could not build the stage list (%s)", e)
        return []


def _narrations(layout: RunLayout) -> dict[str, str]:
    if not layout.clips.is_file():
        return {}
    t = pq.read_table(layout.clips, columns=["clip_id", "narration"]).to_pydict()
    return dict(zip(t["clip_id"], t["narration"]))


def _stats(layout: RunLayout) -> tuple[dict[str, float], int]:
    secs: dict[str, float] = {}
    clips = 0
    for p in sorted(layout.stats_dir.glob("*.json")) if layout.stats_dir.is_dir() else []:
        if not layout.done(p.stem).is_file():
            continue
        try:
            d = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        clips += int(d.get("clips", 0))
        for k, v in (d.get("seconds_by_stage") or {}).items():
            secs[k] = secs.get(k, 0.0) + float(v)
    return secs, clips


def _debug_link(layout: RunLayout, clip_id: str) -> str | None:
    if (layout.debug(clip_id) / NUMBERS_FILE).is_file():
        return f"../debug/{clip_id}/"
    return None


def doubts_of(row: dict[str, Any], rules: DoubtRules = DOUBT_RULES) -> list[str]:
    """A row's doubtful marks in words: its `flags` (written with quality.doubt_flags); rows written
    before the flags carried them get them from the same rules."""
    return [rules.text(x) for x in with_doubt_flags(row.get("flags") or [], row, rules)]


def collect(run_dir: str | Path, rules: DoubtRules = DOUBT_RULES, max_cards: int = MAX_CARDS,
            seed: int = 0) -> ReportData:
    """Read the run folder into the page's data (no image bytes: see _write_thumbs)."""
    layout = RunLayout(Path(run_dir))
    if not layout.config.is_file():
        raise FileNotFoundError(f"{run_dir} is not a run folder (no config.yaml)")
    doc = yaml.safe_load(layout.config.read_text())
    chash = doc["config_hash"]
    st = run_status(layout, chash)
    _, errs = latest_outcomes(layout, chash)
    narr = _narrations(layout)
    by_type: Counter[tuple[str, str]] = Counter()
    example: dict[tuple[str, str], str] = {}
    failed = []
    for cid in sorted(errs):
        e = errs[cid]
        key = (e["stage"], e["error_type"])
        by_type[key] += 1
        example.setdefault(key, e["message"])
        failed.append(FailedEntry(cid, narr.get(cid, ""), e["stage"], e["error_type"], e["message"],
                                  int(e.get("attempt") or 0), _debug_link(layout, cid)))
    secs, unit_clips = _stats(layout)
    data = ReportData(
        run_dir=layout.root, config_hash=chash, build=doc.get("build", {}), config=doc.get("config", {}),
        clips_total=st.clips_total, clips_ok=st.clips_ok, clips_failed=st.clips_failed,
        clips_pending=st.clips_pending, units_done=len(st.units_done), units_pending=len(st.units_pending),
        stage_order=_stage_order(doc.get("config", {})), failed_by_stage=dict(st.failed_by_stage),
        failed_by_type=dict(by_type), example_message=example, stage_seconds=secs, unit_clips=unit_clips,
        failed=failed)
    for row in read_tuples(layout.root, columns=_LABEL_COLUMNS).to_pylist():
        f = _figures(row)
        verb = row.get("verb") or (row.get("narration") or "").split(" ")[0] or "(none)"
        data.tuples.append(TupleEntry(row["clip_id"], row.get("narration") or "", verb, row.get("noun"),
                                      row.get("interaction"), row.get("tool"), f,
                                      doubts_of(row, rules), None,
                                      _debug_link(layout, row["clip_id"]),
                                      {k: row.get(k) for k in _LABEL_COLUMNS if k.startswith("annot_")}))
    data.shown = select_cards(data.tuples, max_cards, seed)
    return data


def select_cards(entries: Sequence[TupleEntry], max_cards: int, seed: int = 0) -> list[TupleEntry]:
    """All entries when they fit; else the doubtful ones first (most reasons first), then a
    seeded random sample of the others, up to max_cards, in clip-id order."""
    if len(entries) <= max_cards:
        return list(entries)
    doubt = sorted((e for e in entries if e.doubts), key=lambda e: (-len(e.doubts), e.clip_id))[:max_cards]
    rest = [e for e in entries if not e.doubts]
    k = max(0, max_cards - len(doubt))
    pick = np.random.default_rng(seed).choice(len(rest), size=min(k, len(rest)), replace=False) if k else []
    return sorted(doubt + [rest[int(i)] for i in pick], key=lambda e: e.clip_id)


def _thumb_rows(layout: RunLayout, clip_ids: set[str]) -> list[dict[str, Any]]:
    """The thumbnail columns of the given clips, read from the done units' shards only."""
    import pyarrow.compute as pc
    import pyarrow.dataset as ds

    if not clip_ids:
        return []
    shards = [layout.shard(unit) for unit in done_units(layout)]
    dset = ds.dataset([str(p) for p in shards if p.is_file()], format="parquet")
    flt = pc.field("clip_id").isin(sorted(clip_ids))
    return dset.to_table(columns=_THUMB_COLUMNS, filter=flt).to_pylist()


def render_thumb(row: dict[str, Any], scale: float = THUMB_SCALE) -> np.ndarray:
    """F_obs of a tuple row with its heatmap, contact centroid, projected track and fitted curve.
    -> (h, w, 3) uint8 RGB"""
    img = decode_image(row["image"])
    heat = decode_heatmap(row["heatmap"]) if row.get("heatmap") else None
    pts = np.asarray(row.get("contact_points") or [], dtype=np.float64).reshape(-1, 2)
    params = {k: row.get(f"traj_{k}") for k in ("x0", "y0", "theta", "a", "psi", "b", "phi")}
    curve = fitted_curve(params) if all(v is not None for v in params.values()) else None
    traj = np.asarray(row.get("trajectory") or [], dtype=np.float64).reshape(-1, 2)
    return draw.draw_obs(img, heatmap=heat, contact_centroid=pts.mean(axis=0) if len(pts) else None,
                         trajectory=traj, curve=curve, scale=scale)


def _write_thumbs(out_dir: Path, data: ReportData) -> None:
    """One JPEG per shown tuple in out_dir/thumbs (atomically); thumbnails of clips no longer
    shown are removed."""
    layout = RunLayout(data.run_dir)
    by_id = {t.clip_id: t for t in data.shown}
    written = set()
    for row in _thumb_rows(layout, set(by_id)):
        entry = by_id[row["clip_id"]]
        name = f"{_safe_name(row['clip_id'])}.jpg"
        try:
            rgb = render_thumb(row)
        except Exception as e:  # one broken row must not stop the report
            log.warning("report: no thumbnail for %s: %s: %s", row["clip_id"], type(e).__name__, e)
            continue
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 88])
        if ok:
            write_bytes(out_dir / THUMBS_DIR / name, buf.tobytes())
            entry.thumb = f"{THUMBS_DIR}/{name}"
            written.add(name)
    thumbs = out_dir / THUMBS_DIR
    for p in thumbs.glob("*.jpg") if thumbs.is_dir() else []:
        if p.name not in written:
            p.unlink(missing_ok=True)


# ----------------------------------------------------------------------------- SVG charts

_HAND_COLOR = "#3b82f6"
_TOOL_COLOR = "#f59e0b"
_BAR_COLOR = "#64748b"


def _e(s: Any) -> str:
    return html.escape("" if s is None else str(s), quote=True)


def svg_stacked_bars(items: Sequence[tuple[str, Sequence[float]]], series: Sequence[tuple[str, str]],
                     width: int = 620, bar_h: int = 16, label_w: int = 120) -> str:
    """Horizontal stacked bars, one row per (label, values per series); series = (name, colour)."""
    if not items:
        return '<p class="muted">no data</p>'
    gap = 5
    top = 22
    height = top + len(items) * (bar_h + gap) + 4
    vmax = max(sum(v) for _, v in items) or 1.0
    span = width - label_w - 50
    out = [f'<svg class="chart" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
           f'role="img" xmlns="http://www.w3.org/2000/svg">']
    x = label_w
    for name, color in series:
        out.append(f'<rect x="{x}" y="4" width="10" height="10" fill="{color}"/>'
                   f'<text x="{x + 14}" y="13" class="lg">{_e(name)}</text>')
        x += 14 + 8 * len(name) + 16
    for i, (label, vals) in enumerate(items):
        y = top + i * (bar_h + gap)
        out.append(f'<text x="{label_w - 6}" y="{y + bar_h - 4}" text-anchor="end" class="lb">{_e(label)}</text>')
        x = float(label_w)
        for (name, color), v in zip(series, vals):
            w = span * float(v) / vmax
            if w > 0:
                out.append(f'<rect x="{x:.1f}" y="{y}" width="{w:.1f}" height="{bar_h}" fill="{color}">'
                           f'<title>{_e(label)}: {_e(name)} {v:g}</title></rect>')
            x += w
        out.append(f'<text x="{x + 4:.1f}" y="{y + bar_h - 4}" class="lb">{sum(vals):g}</text>')
    out.append("</svg>")
    return "".join(out)


def svg_histogram(values: Sequence[float], title: str, unit: str = "", bins: int = 12,
                  width: int = 300, height: int = 150) -> str:
    """A histogram of the finite values with min / median / max under it."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    head = f'<figure class="hist"><figcaption>{_e(title)}{f" ({_e(unit)})" if unit else ""}</figcaption>'
    if v.size == 0:
        return head + '<p class="muted">no values</p></figure>'
    lo, hi = float(v.min()), float(v.max())
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    counts, edges = np.histogram(v, bins=bins, range=(lo, hi))
    left, bottom, top = 6, height - 30, 8
    bw = (width - 2 * left) / bins
    cmax = max(int(counts.max()), 1)
    out = [head, f'<svg class="chart" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
                 f'role="img" xmlns="http://www.w3.org/2000/svg">']
    for i, c in enumerate(counts):
        h = (bottom - top) * c / cmax
        out.append(f'<rect x="{left + i * bw + 1:.1f}" y="{bottom - h:.1f}" width="{bw - 2:.1f}" height="{h:.1f}" '
                   f'fill="{_BAR_COLOR}"><title>{edges[i]:.3g} .. {edges[i + 1]:.3g}: {int(c)}</title></rect>')
    out.append(f'<line x1="{left}" y1="{bottom}" x2="{width - left}" y2="{bottom}" stroke="#94a3b8"/>')
    out.append(f'<text x="{left}" y="{height - 14}" class="lb">{lo:.3g}</text>'
               f'<text x="{width - left}" y="{height - 14}" text-anchor="end" class="lb">{hi:.3g}</text>'
               f'<text x="{width / 2}" y="{height - 2}" text-anchor="middle" class="lb">median {np.median(v):.3g}'
               f' · n {v.size}</text>')
    out.append("</svg></figure>")
    return "".join(out)


# ----------------------------------------------------------------------------- the page

_CSS = """
body{font:14px/1.45 system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0;color:#0f172a;background:#f8fafc}
header{background:#0f172a;color:#e2e8f0;padding:14px 24px}header h1{margin:0;font-size:20px}
header .muted{color:#94a3b8}main{padding:8px 24px 40px}section{margin:22px 0}
h2{font-size:17px;border-bottom:1px solid #cbd5e1;padding-bottom:4px}
table{border-collapse:collapse;background:#fff}th,td{border:1px solid #e2e8f0;padding:4px 8px;text-align:left;
vertical-align:top}th{background:#f1f5f9}td.n,th.n{text-align:right}table.sortable th{cursor:pointer}
.muted{color:#64748b}.kpis{display:flex;gap:14px;flex-wrap:wrap}.kpi{background:#fff;border:1px solid #e2e8f0;
border-radius:6px;padding:8px 14px;min-width:110px}.kpi b{display:block;font-size:22px}
.chart text.lb{font-size:11px;fill:#334155}.chart text.lg{font-size:11px;fill:#334155}
.hists{display:flex;flex-wrap:wrap;gap:12px}.hist{margin:0;background:#fff;border:1px solid #e2e8f0;
border-radius:6px;padding:6px}.hist figcaption{font-size:12px;color:#334155}
.controls{margin:8px 0;display:flex;gap:16px;align-items:center}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(240px,1fr));gap:12px}
.card{background:#fff;border:1px solid #e2e8f0;border-radius:6px;padding:6px;font-size:12px}
.card.doubt{border-color:#f97316;box-shadow:0 0 0 1px #f97316}.card img{width:100%;height:auto;display:block;
border-radius:3px}.card .nar{font-weight:600;font-size:13px;margin:4px 0 2px}.card .id{color:#64748b}
.card table{width:100%;margin-top:4px}.card td{border:none;padding:0 4px}.why{color:#c2410c}
code{font-size:12px}
"""

_JS = """
(function () {
  'use strict';
  var grid = document.getElementById('grid');
  var sel = document.getElementById('sort');
  var only = document.getElementById('doubtful-only');
  var shown = document.getElementById('n-shown');
  function val(el, key) {
    var s = el.getAttribute('data-' + key);
    if (s === null || s === '') { return null; }
    var f = Number(s);
    return isNaN(f) ? s : f;
  }
  function cmp(a, b, dir) {
    if (a === null && b === null) { return 0; }
    if (a === null) { return 1; }
    if (b === null) { return -1; }
    if (a < b) { return -dir; }
    if (a > b) { return dir; }
    return 0;
  }
  function applyGrid() {
    if (!grid) { return; }
    var parts = sel.value.split(':');
    var key = parts[0], dir = parts[1] === 'desc' ? -1 : 1;
    var cards = Array.prototype.slice.call(grid.querySelectorAll('.card'));
    cards.sort(function (a, b) {
      return cmp(val(a, key), val(b, key), dir) || cmp(val(a, 'clip'), val(b, 'clip'), 1);
    });
    var n = 0;
    cards.forEach(function (c) {
      grid.appendChild(c);
      c.hidden = only.checked && c.getAttribute('data-doubt') === '0';
      if (!c.hidden) { n += 1; }
    });
    shown.textContent = String(n);
  }
  if (grid) {
    sel.addEventListener('change', applyGrid);
    only.addEventListener('change', applyGrid);
    applyGrid();
  }
  Array.prototype.forEach.call(document.querySelectorAll('table.sortable'), function (table) {
    Array.prototype.forEach.call(table.querySelectorAll('thead th'), function (th, col) {
      th.addEventListener('click', function () {
        var body = table.tBodies[0];
        var dir = th.getAttribute('data-dir') === 'asc' ? -1 : 1;
        th.setAttribute('data-dir', dir === 1 ? 'asc' : 'desc');
        var rows = Array.prototype.slice.call(body.rows);
        rows.sort(function (a, b) {
          var x = a.cells[col].getAttribute('data-v') || a.cells[col].textContent;
          var y = b.cells[col].getAttribute('data-v') || b.cells[col].textContent;
          var fx = Number(x), fy = Number(y);
          if (!isNaN(fx) && !isNaN(fy)) { return dir * (fx - fy); }
          return dir * x.localeCompare(y);
        });
        rows.forEach(function (r) { body.appendChild(r); });
      });
    });
  });
})();
"""


def _fmt(v: float, digits: int = 3) -> str:
    if v is None or not math.isfinite(v):
        return "–"
    if float(v).is_integer() and abs(v) < 1e9:
        return str(int(v))
    return f"{v:.{digits}g}"


def _attr(v: float) -> str:
    return "" if v is None or not math.isfinite(v) else repr(float(v))


def _share(n: int, total: int) -> str:
    return f"{n} ({100.0 * n / total:.0f} %)" if total else str(n)


def table1_stats(data: ReportData) -> dict[str, Any]:
    """The run's Table I figures, over its good tuples."""
    t = data.tuples
    hoi = sum(1 for x in t if x.interaction == "hand")
    toi = sum(1 for x in t if x.interaction == "tool")
    return {"instances": len(t), "objects": len({x.noun for x in t if x.noun}),
            "actions": len({x.verb for x in t if x.verb}), "hoi": hoi, "toi": toi,
            "tools": len({x.tool for x in t if x.tool})}


def _section_summary(data: ReportData) -> str:
    doubt = sum(1 for t in data.tuples if t.doubts)
    k = [("clips", data.clips_total, "n-clips"), ("labelled", data.clips_ok, "n-ok"),
         ("failed", data.clips_failed, "n-failed"), ("pending", data.clips_pending, "n-pending"),
         ("doubtful labels", doubt, "n-doubt")]
    kp = "".join(f'<div class="kpi"><b id="{i}">{v}</b>{_e(n)}</div>' for n, v, i in k)
    b = data.build
    return (f'<section id="summary"><div class="kpis">{kp}</div><p class="muted">source '
            f'<code>{_e(b.get("source"))}</code> at <code>{_e(b.get("root"))}</code>; units done '
            f'{data.units_done}, pending {data.units_pending}</p></section>')


def _section_table1(data: ReportData) -> str:
    s = table1_stats(data)
    n = s["instances"]
    mark = "✓"
    rows = [("this run", mark if s["hoi"] else "", mark if s["toi"] else "", s["objects"], s["actions"], n),
            (PAPER_ROW["name"], mark, mark, PAPER_ROW["objects"], PAPER_ROW["actions"], PAPER_ROW["instances"])]
    body = "".join(f"<tr><td>{_e(r[0])}</td><td>{r[1]}</td><td>{r[2]}</td><td class='n'>{r[3]:,}</td>"
                   f"<td class='n'>{r[4]:,}</td><td class='n'>{r[5]:,}</td></tr>" for r in rows)
    verbs: dict[str, list[float]] = {}
    for t in data.tuples:
        v = verbs.setdefault(t.verb, [0.0, 0.0])
        v[0 if t.interaction != "tool" else 1] += 1
    top = sorted(verbs.items(), key=lambda kv: (-sum(kv[1]), kv[0]))[:TOP_VERBS]
    chart = svg_stacked_bars(top, [("hand-object", _HAND_COLOR), ("tool-object", _TOOL_COLOR)])
    return (
        '<section id="table1"><h2>Dataset statistics (as in the paper\'s Table I)</h2>'
        '<table id="stats-table"><thead><tr><th></th><th>HOI</th><th>TOI</th><th class="n">#Objects</th>'
        f'<th class="n">#Actions</th><th class="n">#Instances</th></tr></thead><tbody>{body}</tbody></table>'
        f'<p>hand-object: <b id="n-hoi">{_share(s["hoi"], n)}</b> · tool-object: <b id="n-toi">'
        f'{_share(s["toi"], n)}</b> · distinct tools: {s["tools"]}. Objects are distinct nouns, actions '
        'distinct verbs (a narration\'s first word where the source gives no verb).</p>'
        f'<h3>Most frequent verbs</h3><div id="verbs">{chart}</div></section>')


def _section_stages(data: ReportData) -> str:
    order = list(data.stage_order)
    for st in sorted(set(data.failed_by_stage) | set(data.stage_seconds)):
        if st not in order:
            order.append(st)
    reached = data.clips_ok + data.clips_failed
    rows = []
    tot_s = sum(data.stage_seconds.values()) or 1.0
    for st in order:
        nf = data.failed_by_stage.get(st, 0)
        sec = data.stage_seconds.get(st)
        per = "–" if sec is None or not data.unit_clips else f"{1000.0 * sec / data.unit_clips:.0f}"
        rows.append(f"<tr><td>{_e(st)}</td><td class='n'>{reached}</td><td class='n'>{nf}</td>"
                    f"<td class='n'>{'–' if sec is None else f'{sec:.1f}'}</td><td class='n'>{per}</td>"
                    f"<td class='n'>{'–' if sec is None else f'{100 * sec / tot_s:.0f} %'}</td></tr>")
        reached -= nf
    types = "".join(
        f"<tr><td>{_e(s)}</td><td>{_e(t)}</td><td class='n'>{n}</td><td>{_e(data.example_message.get((s, t), ''))}"
        f"</td></tr>" for (s, t), n in sorted(data.failed_by_type.items(), key=lambda kv: (-kv[1], kv[0])))
    types = types or "<tr><td colspan='4' class='muted'>no failed clips</td></tr>"
    return (
        '<section id="stages"><h2>Clips by stage and error type</h2>'
        '<table id="stage-table" class="sortable"><thead><tr><th>stage</th><th class="n">clips reaching it</th>'
        '<th class="n">failed there</th><th class="n">time (s)</th><th class="n">ms per clip run</th>'
        f'<th class="n">share of time</th></tr></thead><tbody>{"".join(rows)}</tbody></table>'
        f'<p class="muted">Times from stats/*.json over {data.unit_clips} clip runs (retries included); '
        'pending clips reach no stage.</p>'
        '<table id="error-types" class="sortable"><thead><tr><th>stage</th><th>error type</th><th class="n">clips'
        f'</th><th>example message</th></tr></thead><tbody>{types}</tbody></table></section>')


def _section_quality(data: ReportData) -> str:
    hs = "".join(svg_histogram([t.figures.get(q.column, float("nan")) for t in data.tuples], q.label, q.unit)
                 for q in FIGURES)
    return f'<section id="quality"><h2>Quality figures of the labels</h2><div class="hists">{hs}</div></section>'


def _card(t: TupleEntry) -> str:
    attrs = " ".join(f'data-{q.key}="{_attr(t.figures.get(q.column, float("nan")))}"' for q in FIGURES)
    img = (f'<img src="{_e(t.thumb)}" alt="{_e(t.clip_id)}" width="228" height="128">'
           if t.thumb else '<p class="muted">no thumbnail</p>')
    if t.debug:
        img = f'<a href="{_e(t.debug)}obs.png" title="debug outputs">{img}</a>'
    figs = "".join(f"<tr><td>{_e(q.label)}</td><td class='n'>{_fmt(t.figures.get(q.column, float('nan')))}"
                   f"{' ' + q.unit if q.unit else ''}</td></tr>" for q in FIGURES[:6])
    why = "".join(f"<div class='why'>⚠ {_e(w)}</div>" for w in t.doubts)
    kind = _e(t.interaction or "?") + (f" · {_e(t.tool)}" if t.tool else "")
    dbg = f' · <a href="{_e(t.debug)}">debug</a>' if t.debug else ""
    return (f'<div class="card{" doubt" if t.doubts else ""}" data-clip="{_e(t.clip_id)}" '
            f'data-doubt="{len(t.doubts)}" {attrs}>{img}<div class="nar">{_e(t.narration)}</div>'
            f'<div class="id">{_e(t.clip_id)} · {kind}{dbg}</div>{why}<table>{figs}</table></div>')


def _section_tuples(data: ReportData) -> str:
    opts = ['<option value="doubt:desc">doubtful first</option>', '<option value="clip:asc">clip id</option>']
    for q in FIGURES:
        worst = "asc" if q.higher_is_better else "desc"
        opts.append(f'<option value="{q.key}:{worst}">{_e(q.label)} (worst first)</option>')
    cards = "".join(_card(t) for t in data.shown)
    sample = ("" if len(data.shown) == len(data.tuples) else
              f'<p class="muted">The grid holds {len(data.shown)} of the run\'s {len(data.tuples)} tuples: every '
              'doubtful one, then a random sample of the others.</p>')
    return (
        f'<section id="tuples"><h2>Tuples (<span id="n-shown">{len(data.shown)}</span> shown of '
        f'<span id="n-tuples">{len(data.tuples)}</span>)</h2>{sample}'
        '<p class="muted">F_obs with the contact heatmap, the projected track (yellow) and the fitted curve '
        '(white, dashed; red: its start); magenta: the contact centroid.</p>'
        f'<div class="controls"><label>sort by <select id="sort">{"".join(opts)}</select></label>'
        '<label><input type="checkbox" id="doubtful-only"> doubtful only</label></div>'
        f'<div id="grid" class="grid">{cards}</div></section>')


def _section_failed(data: ReportData) -> str:
    rows = []
    for f in data.failed:
        link = f'<a href="{_e(f.debug)}">debug</a>' if f.debug else ""
        rows.append(f"<tr><td>{_e(f.clip_id)}</td><td>{_e(f.narration)}</td><td>{_e(f.stage)}</td>"
                    f"<td>{_e(f.error_type)}</td><td>{_e(f.message)}</td><td class='n'>{f.attempt}</td>"
                    f"<td>{link}</td></tr>")
    empty = "" if data.failed else "<p class='muted'>no failed clips</p>"
    return ('<section id="failed"><h2>Failed clips</h2><table id="failed-table" class="sortable"><thead><tr>'
            '<th>clip</th><th>narration</th><th>stage</th><th>error type</th><th>message</th><th class="n">attempt'
            f'</th><th>debug</th></tr></thead><tbody>{"".join(rows)}</tbody></table>{empty}</section>')


def annotated_stats(data: ReportData) -> dict[str, Any]:
    """Overall figures of the detector against the annotators' boxes, over the clips that have
    annotated frames: mean of the clips' mean IoUs (hands, active object) and the share of
    clips whose detector's active object is the object of change."""
    clips = [t for t in data.tuples if (t.annot.get("annot_frames") or 0) > 0]
    hands = [t.annot["annot_hand_iou"] for t in clips if t.annot.get("annot_hand_iou") is not None]
    objs = [t.annot["annot_object_iou"] for t in clips if t.annot.get("annot_object_iou") is not None]
    match = [bool(t.annot["annot_active_match"]) for t in clips if t.annot.get("annot_active_match") is not None]
    return {"clips": len(clips), "frames": sum(int(t.annot["annot_frames"]) for t in clips),
            "hand_iou": float(np.mean(hands)) if hands else float("nan"),
            "object_iou": float(np.mean(objs)) if objs else float("nan"),
            "matched": sum(match), "judged": len(match),
            "match_share": sum(match) / len(match) if match else float("nan")}


def _section_annotated(data: ReportData) -> str:
    s = annotated_stats(data)
    if not s["clips"]:
        return ""
    rows = []
    for t in data.tuples:
        a = t.annot
        if not (a.get("annot_frames") or 0):
            continue
        m = a.get("annot_active_match")
        mark = "–" if m is None else ("yes" if m else "no")
        hi, oi = _num(a.get("annot_hand_iou")), _num(a.get("annot_object_iou"))
        rows.append(f"<tr data-clip='{_e(t.clip_id)}'><td>{_e(t.clip_id)}</td><td>{_e(t.narration)}</td>"
                    f"<td class='n'>{int(a['annot_frames'])}</td><td class='n' data-v='{_attr(hi)}'>{_fmt(hi, 2)}</td>"
                    f"<td class='n' data-v='{_attr(oi)}'>{_fmt(oi, 2)}</td><td>{mark}</td></tr>")
    share = "–" if not s["judged"] else f'{s["matched"]}/{s["judged"]} ({100.0 * s["match_share"]:.0f} %)'
    return (
        '<section id="annotated"><h2>Detector against the annotators&#39; boxes</h2>'
        f'<div class="kpis"><div class="kpi"><b id="annot-clips">{s["clips"]}</b>clips with annotated frames</div>'
        f'<div class="kpi"><b id="annot-hand-iou">{_fmt(s["hand_iou"], 2)}</b>mean hand IoU</div>'
        f'<div class="kpi"><b id="annot-object-iou">{_fmt(s["object_iou"], 2)}</b>mean active-object IoU</div>'
        f'<div class="kpi"><b id="annot-match">{share}</b>active object = object of change</div></div>'
        f'<p class="muted">On the {s["frames"]} sampled frames that carry the annotators\' boxes (Ego4D critical '
        'frames) those boxes replace the detector\'s; the detector\'s own boxes on the same frames are compared '
        'with them here: the IoU of its best hand of each annotated side, of its active object (the object its '
        'hand-object matching pairs with a hand in contact) with the object of change, and whether that object '
        'is the object of change (IoU &ge; 0.5 on at least half of the frames).</p>'
        '<table id="annot-table" class="sortable"><thead><tr><th>clip</th><th>narration</th><th class="n">frames'
        '</th><th class="n">hand IoU</th><th class="n">active-object IoU</th><th>active object = object of change'
        f'</th></tr></thead><tbody>{"".join(rows)}</tbody></table></section>')


def _section_config(data: ReportData) -> str:
    c = data.config

    def g(path: str) -> Any:
        node: Any = c
        for p in path.split("."):
            node = node.get(p) if isinstance(node, dict) else None
        return node

    keys = ["classify.backend", "detect.backend", "segment.backend", "homography.feature", "homography.method",
            "homography.policy", "track.backend", "frames.width", "frames.height", "frames.fps", "frames.track_fps",
            "seed", "shard_size"]
    rows = "".join(f"<tr><td><code>{_e(k)}</code></td><td>{_e(g(k))}</td></tr>" for k in keys)
    return (f'<section id="config"><h2>Configuration</h2><p class="muted">config hash <code>{_e(data.config_hash)}'
            f'</code>; full config in <code>config.yaml</code></p><table>{rows}</table></section>')


def render_html(data: ReportData) -> str:
    """The whole page as one string (no external resources)."""
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime())
    body = "".join([_section_summary(data), _section_table1(data), _section_stages(data), _section_quality(data),
                    _section_annotated(data), _section_tuples(data), _section_failed(data), _section_config(data)])
    return (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f'<title>textaff report · {_e(data.run_dir.name)}</title><link rel="icon" href="data:,">'
        f'<style>{_CSS}</style></head><body><header><h1>textaff run report</h1>'
        f'<div class="muted">{_e(data.run_dir)} · generated {when} · textaff {__version__}</div></header>'
        f'<main>{body}</main><script>{_JS}</script></body></html>\n')


def build_report(run_dir: str | Path, rules: DoubtRules = DOUBT_RULES, max_cards: int = MAX_CARDS) -> Path:
    """Write `<run_dir>/report/index.html` and its thumbnails. -> the HTML file's path"""
    data = collect(run_dir, rules, max_cards)
    out_dir = data.run_dir / REPORT_DIR
    _write_thumbs(out_dir, data)
    path = out_dir / "index.html"
    write_text(path, render_html(data))
    log.info("report: %d tuples (%d shown), %d failed clips -> %s", len(data.tuples), len(data.shown),
             len(data.failed), path)
    return path
