"""Offline point tracking through the window after F_inter, and the contact point's motion.

- track_lk: pyramidal Lucas-Kanade from frame to frame with a forward-backward check. A point
  that fails the check (or leaves the image) is lost for good; its position stays frozen where
  it was last seen (finite, like the CoTracker backend's), so always read it with `visible`.
  LK models a window's motion as a pure shift, so a turning object drags the points along the
  arc (measured here: ~1-2.6 px after 9 frames of 1-3 degrees each with a 21 px window). With
  `TrackConfig.compensate_motion`, a frame whose points turn or zoom (a similarity fit to the
  first pass) by at least `compensate_min_deg` is warped back by that similarity (bicubic) and
  tracked again, so LK only sees the small remainder (~0.1 px). Near-pure shifts are left to
  plain LK, which is unbiased for them.
- contact_point_motion: the tracked features sit on the object around the contact point but
  their median drifts from the contact point's path when the object turns (docs/architecture.md,
  "Facts we measured"). The
  contact point's own motion is recovered instead by a robust similarity fit per frame (frame-0
  positions -> frame-t positions of the features still visible) applied to the anchor.
"""

from __future__ import annotations

import logging
from typing import Any, Sequence

import cv2
import numpy as np

from ..config import TrackConfig

log = logging.getLogger(__name__)


def _inside(p: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(M, 2) -> (M,) bool: finite and within the pixel-centre extent of an (H, W) image."""
    h, w = shape
    return np.all(np.isfinite(p), axis=1) & (p[:, 0] >= 0) & (p[:, 0] <= w - 1) & (p[:, 1] >= 0) & (p[:, 1] <= h - 1)


def track_lk(
    grays: Sequence[np.ndarray], points: np.ndarray, cfg: TrackConfig, guess: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Track points (N, 2) given in grays[0] through T (H, W) uint8 frames.
    -> (tracks (T, N, 2) float64 pixels, visible (T, N) bool). Without `guess`, visibility only
    ever goes from True to False; a point outside grays[0] is invisible from the start.

    guess (T, N, 2) (NaN where unknown): a prediction of every point in every frame (e.g. the
    hand's motion carrying a held object). LK then starts each step from the predicted motion
    (prev + guess[t] - guess[t-1]) instead of from no motion, so it converges under motion far
    larger than its pyramid reaches (20-30 px a frame, blur); and a lost point is looked for
    again in each later frame, from frame 0's appearance at its predicted place (forward-backward
    checked against frame 0), so the hand covering the object for a frame does not lose it."""
    T = len(grays)
    p0 = np.asarray(points, dtype=np.float64).reshape(-1, 2)  # (N, 2)
    n = p0.shape[0]
    tracks = np.zeros((T, n, 2))
    visible = np.zeros((T, n), dtype=bool)
    if T == 0:
        return tracks, visible
    shape = grays[0].shape
    tracks[0] = p0
    visible[0] = _inside(p0, shape)
    if n == 0 or T == 1:
        return tracks, visible
    win = (int(cfg.win_size), int(cfg.win_size))
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)
    imgs = []
    for k, gray in enumerate(grays):
        im = np.ascontiguousarray(gray)
        if im.ndim != 2 or im.dtype != np.uint8 or im.shape != shape:
            raise ValueError(f"frame {k}: want {shape} uint8 gray, got {im.shape} {im.dtype}")
        imgs.append(im)

    lk: dict[str, Any] = dict(winSize=win, maxLevel=int(cfg.levels), criteria=crit)
    lk_guided: dict[str, Any] = dict(winSize=win, maxLevel=min(1, int(cfg.levels)), criteria=crit)

    def fb_step(a: np.ndarray, b: np.ndarray, p: np.ndarray,
                init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """LK a -> b from p (M, 2) and back; -> (positions in b (M, 2), passed the check (M,)).
        init (M, 2): where to start looking in b (else at p)."""
        p32 = p.astype(np.float32).reshape(-1, 1, 2)
        if init is None:
            q, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p32, None, **lk)
            r, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, q, p32.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        else:
            # From a prediction the remaining motion is small: the coarse pyramid levels, where a
            # small object is a few pixels inside a window of background, would only pull the
            # points back towards the background's motion.
            q = init.astype(np.float32).reshape(-1, 1, 2).copy()
            q, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p32, q, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk_guided)
            r, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, q, p32.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                                 **lk_guided)
        q = q.reshape(-1, 2).astype(np.float64)
        fb = np.linalg.norm(r.reshape(-1, 2).astype(np.float64) - p, axis=1)
        return q, (st.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (fb < cfg.fb_threshold_px)

    g: np.ndarray | None = None
    if guess is not None:
        g = np.asarray(guess, dtype=np.float64)
        if g.shape != (T, n, 2):
            raise ValueError(f"guess must be ({T}, {n}, 2), got {g.shape}")

    for t in range(1, T):
        tracks[t] = tracks[t - 1]
        act = np.flatnonzero(visible[t - 1])  # (M,)
        if g is not None:
            _reacquire(imgs, tracks, visible, g, t, act, fb_step, shape)
        if act.size == 0:
            continue
        prev = tracks[t - 1, act]  # (M, 2)
        if g is None:
            nxt, ok = fb_step(imgs[t - 1], imgs[t], prev)
        else:
            step = g[t, act] - g[t - 1, act]  # (M, 2) predicted motion, NaN where unknown
            known = np.isfinite(step).all(axis=1)
            nxt, ok = np.zeros_like(prev), np.zeros(len(act), dtype=bool)
            if known.any():
                nxt[known], ok[known] = fb_step(imgs[t - 1], imgs[t], prev[known], prev[known] + step[known])
            if (~known).any():
                nxt[~known], ok[~known] = fb_step(imgs[t - 1], imgs[t], prev[~known])
        if cfg.compensate_motion and ok.sum() >= 3:
            # LK's window model is a pure shift: under rotation it drifts. Undo the frame's
            # similarity motion (fitted to the first pass), track the small remainder, map back.
            S, inl = cv2.estimateAffinePartial2D(prev[ok].astype(np.float32), nxt[ok].astype(np.float32),
                                                 method=cv2.RANSAC, ransacReprojThreshold=1.0)  # fmt: skip
            turn = 0.0 if S is None else float(np.degrees(np.arctan2(S[1, 0], S[0, 0])))
            zoom = 1.0 if S is None else float(np.hypot(S[0, 0], S[1, 0]))
            big = abs(turn) >= cfg.compensate_min_deg or abs(zoom - 1.0) >= cfg.compensate_min_deg * np.pi / 180
            # (a near-pure shift is left alone: resampling the frame at one common sub-pixel
            # phase biases the second pass, while LK is unbiased for shifts)
            if S is not None and inl is not None and int(inl.sum()) >= 3 and big:
                h, w = shape
                # bicubic: bilinear resampling biases LK by up to ~0.3 px a frame, and that accumulates
                back_warped = cv2.warpAffine(imgs[t], S, (w, h), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP)
                q, ok2 = fb_step(imgs[t - 1], back_warped, prev)  # q in frame t-1 coordinates
                nxt, ok = q @ S[:, :2].T + S[:, 2], ok2
        ok &= _inside(nxt, shape)
        tracks[t, act[ok]] = nxt[ok]
        visible[t, act] = ok
    return tracks, visible


def _reacquire(imgs: Sequence[np.ndarray], tracks: np.ndarray, visible: np.ndarray, g: np.ndarray, t: int,
               act: np.ndarray, fb_step, shape: tuple[int, int]) -> None:
    """Points lost before frame t with a prediction there: LK from frame 0 (their appearance when
    tracking started) to frame t, starting at the prediction, checked back to frame 0. Found ones
    are visible in frame t (written into tracks / visible in place)."""
    lost = np.setdiff1d(np.flatnonzero(visible[0] & np.isfinite(g[t]).all(axis=1)), act)
    if lost.size == 0:
        return
    q, ok = fb_step(imgs[0], imgs[t], tracks[0, lost], g[t, lost])
    ok &= _inside(q, shape)
    tracks[t, lost[ok]] = q[ok]
    visible[t, lost[ok]] = True


def select_track_points(
    gray: np.ndarray,
    region_mask: np.ndarray,
    max_points: int,
    *,
    min_points: int = 6,
    dilate_px: int = 5,
    quality: float = 0.01,
    min_distance: float = 3.0,
) -> np.ndarray:
    """Points to track in the contact region of an (H, W) uint8 frame: good features to track
    (Shi-Tomasi) inside region_mask (H, W) bool dilated by dilate_px, or, where the region has
    fewer than min_points corners, a regular grid over it (the corners found come first).
    -> (N, 2) float64, N <= max_points; (0, 2) for an empty region."""
    m: np.ndarray = np.asarray(region_mask).astype(np.uint8)
    if dilate_px > 0:
        k = 2 * int(dilate_px) + 1
        m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    area = int(np.count_nonzero(m))
    if area == 0 or max_points <= 0:
        return np.zeros((0, 2))
    corners = cv2.goodFeaturesToTrack(
        np.ascontiguousarray(gray), maxCorners=int(max_points), qualityLevel=quality,
        minDistance=min_distance, mask=m * 255, blockSize=5,
    )  # fmt: skip
    pts = np.zeros((0, 2)) if corners is None else corners.reshape(-1, 2).astype(np.float64)
    if pts.shape[0] >= min_points:
        return pts
    room = int(max_points) - pts.shape[0]
    step = max(1, int(np.floor(np.sqrt(area / max(room, 1)))))
    rows, cols = np.nonzero(m[::step, ::step])
    grid = np.stack([cols * step, rows * step], axis=1).astype(np.float64)  # (G, 2)
    if grid.shape[0] > room:
        grid = grid[np.linspace(0, grid.shape[0] - 1, room).round().astype(int)]
    log.debug("contact region has %d corners; adding %d grid points", pts.shape[0], grid.shape[0])
    return np.concatenate([pts, grid], axis=0)


def contact_point_motion(
    tracks: np.ndarray,
    visible: np.ndarray,
    anchor: np.ndarray,
    *,
    min_points: int = 3,
    ransac_px: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Where the anchor (2,) (the contact centroid in frame 0) is in every frame: a similarity
    transform (rotation, uniform scale, translation) fitted with RANSAC from the frame-0 to the
    frame-t positions of the tracks visible in both, applied to the anchor.
    tracks (T, N, 2), visible (T, N) -> (positions (T, 2) pixels, valid (T,) bool). Frames with
    fewer than min_points usable tracks (or inliers) are invalid and hold NaN."""
    tr = np.asarray(tracks, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    T = tr.shape[0]
    a = np.asarray(anchor, dtype=np.float64).reshape(2)
    out = np.full((T, 2), np.nan)
    valid = np.zeros(T, dtype=bool)
    if T == 0:
        return out, valid
    out[0], valid[0] = a, True
    for t in range(1, T):
        sel = vis[0] & vis[t]
        if int(sel.sum()) < min_points:
            continue
        src = tr[0, sel].astype(np.float32)
        dst = tr[t, sel].astype(np.float32)
        M, inl = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=ransac_px,
                                             maxIters=2000, confidence=0.995, refineIters=10)  # fmt: skip
        if M is None or inl is None or int(inl.sum()) < min_points:
            continue
        out[t] = M[:, :2] @ a + M[:, 2]
        valid[t] = True
    return out, valid
