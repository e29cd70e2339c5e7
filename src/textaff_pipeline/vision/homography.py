"""Frame-to-frame homographies and the chain that maps every frame of a clip into F_obs.

Conventions
- A homography H "from b into a" maps pixels of image b to pixels of image a:
  [x_a, y_a, 1]^T ~ H [x_b, y_b, 1]^T. Matrices are (3, 3) float64 normalised to H[2, 2] = 1.
- Masks are (H, W) uint8, 255 = the pixel may hold features, 0 = ignore (see vision/masks.py).
- Nothing here ever stands in an identity for a homography it could not estimate: a link that
  cannot be estimated has H = None and ok = False, and a chain that cannot reach F_inter has
  ok = False with the reason.

The chain (build_chain): frames[i_obs..i_inter] are sampled between t_obs and t_inter and
frames[i_inter..i_end] are the tracking window. Links are estimated between backbone frames
`stride` positions apart, walking from F_obs to F_inter and from F_inter to the end of the
window; a broken link is handled by `HomographyConfig.policy`:
- "skip": the bad frame is bridged over (the next backbone frame is linked to the last good
  one), at most `max_skips` frames in a row. F_inter itself cannot be skipped: if it cannot be
  linked the chain fails. In the tracking window, frames after a gap longer than `max_skips`
  are left unreached (listed in ChainResult.unreached) and have no H.
- "fail": the first broken link fails the chain.
With `refine_direct`, the chained H_inter->obs is refined once by matching F_inter, warped into
F_obs by the chain, against F_obs itself and composing the residual; an unhealthy refinement
link leaves the chain's estimate in place (ChainResult.refined = False). With `track_direct`,
every tracking frame is also matched to F_inter directly (features are cached, so this costs
one matching per frame); a healthy direct link replaces the chained one, which stays as the
fallback, and can reach frames the chain could not bridge to.
Keypoints and descriptors are computed once per frame position and reused by every link.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Sequence

import cv2
import numpy as np

from ..config import ConfigError, HomographyConfig

log = logging.getLogger(__name__)

_EPS_W = 1e-8  # homogeneous coordinates at or below this are "at infinity"


# ----------------------------------------------------------------------------- registries

@dataclass(frozen=True)
class _FeatureKind:
    make: Callable[[int, float], object]  # (n_features, SIFT contrast threshold) -> an OpenCV Feature2D
    norm: int  # descriptor distance for the matcher


def _make_sift(n: int, contrast: float) -> object:
    return cv2.SIFT_create(nfeatures=int(n), contrastThreshold=float(contrast))


def _make_orb(n: int, contrast: float) -> object:
    return cv2.ORB_create(nfeatures=int(n))


def _make_surf(n: int, contrast: float) -> object:
    contrib = getattr(cv2, "xfeatures2d", None)
    if contrib is None or not hasattr(contrib, "SURF_create"):
        raise ConfigError(
            f"homography.feature='surf' needs an OpenCV build with the non-free contrib module "
            f"(cv2.xfeatures2d.SURF_create); this OpenCV {cv2.__version__} has none. "
            f"Use feature='sift' or feature='orb'."
        )
    # SURF is not count-limited; a Hessian threshold of 100 keeps a few thousand on 456x256.
    return contrib.SURF_create(hessianThreshold=100.0)


FEATURES: dict[str, _FeatureKind] = {
    "sift": _FeatureKind(_make_sift, cv2.NORM_L2),
    "orb": _FeatureKind(_make_orb, cv2.NORM_HAMMING),
    "surf": _FeatureKind(_make_surf, cv2.NORM_L2),
}

METHODS: dict[str, int] = {
    "ransac": cv2.RANSAC,
    "magsac": cv2.USAC_MAGSAC,
    "usac_default": cv2.USAC_DEFAULT,
    "usac_accurate": cv2.USAC_ACCURATE,
    "lmeds": cv2.LMEDS,
}

POLICIES = ("skip", "fail")


def check_config(cfg: HomographyConfig) -> None:
    """Raise ConfigError for an unknown feature / method / policy, or a feature this OpenCV
    build lacks (call it at stage setup so a bad config fails the shard, not every clip)."""
    if cfg.feature not in FEATURES:
        raise ConfigError(f"homography.feature={cfg.feature!r}; known: {sorted(FEATURES)}")
    if cfg.method not in METHODS:
        raise ConfigError(f"homography.method={cfg.method!r}; known: {sorted(METHODS)}")
    if cfg.policy not in POLICIES:
        raise ConfigError(f"homography.policy={cfg.policy!r}; known: {list(POLICIES)}")
    if cfg.stride < 1:
        raise ConfigError(f"homography.stride must be >= 1, got {cfg.stride}")
    _detector(cfg.feature, cfg.n_features, cfg.sift_contrast)


@lru_cache(maxsize=8)
def _detector(feature: str, n_features: int, contrast: float) -> object:
    if feature not in FEATURES:
        raise ConfigError(f"homography.feature={feature!r}; known: {sorted(FEATURES)}")
    return FEATURES[feature].make(n_features, contrast)


@lru_cache(maxsize=4)
def _matcher(norm: int) -> cv2.DescriptorMatcher:
    return cv2.BFMatcher(norm, crossCheck=False)


# ----------------------------------------------------------------------------- basic algebra

def normalize(H: np.ndarray) -> np.ndarray:
    """Scale a homography to H[2, 2] = 1 (left as is when H[2, 2] is ~0)."""
    H = np.asarray(H, dtype=np.float64).reshape(3, 3)
    return H / H[2, 2] if abs(H[2, 2]) > 1e-12 else H.copy()


def compose(Hs: Sequence[np.ndarray]) -> np.ndarray:
    """Product Hs[0] @ Hs[1] @ ... (the last is applied first), normalised.
    compose([H_b_to_a, H_c_to_b]) = H_c_to_a. An empty sequence is the identity of nothing
    composed, which is the identity matrix."""
    out = np.eye(3)
    for H in Hs:
        out = out @ np.asarray(H, dtype=np.float64).reshape(3, 3)
    return normalize(out)


def project_points(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply H to points. pts: (N, 2) pixels -> (N, 2) float64. Points that H sends to infinity
    (homogeneous w <= 0, i.e. behind the horizon) come out as NaN."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)  # (N, 2)
    H = np.asarray(H, dtype=np.float64).reshape(3, 3)
    num = p @ H[:2, :2].T + H[:2, 2]  # (N, 2)
    w = p @ H[2, :2] + H[2, 2]  # (N,)
    out = np.full_like(num, np.nan)
    good = w > _EPS_W
    out[good] = num[good] / w[good, None]
    return out


def image_corners(shape: tuple[int, int]) -> np.ndarray:
    """Pixel-centre corners of an (H, W) image, clockwise from top-left. -> (4, 2)"""
    h, w = shape
    return np.array([[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]])


def corner_error(H_est: np.ndarray, H_true: np.ndarray, shape: tuple[int, int]) -> float:
    """Largest distance between the image corners mapped by two homographies (pixels)."""
    c = image_corners(shape)
    return float(np.max(np.linalg.norm(project_points(H_est, c) - project_points(H_true, c), axis=1)))


# ----------------------------------------------------------------------------- features

@dataclass(frozen=True)
class FrameFeatures:
    pts: np.ndarray  # (N, 2) float32 keypoint positions, pixels
    desc: np.ndarray | None  # (N, D) descriptors (float32 for SIFT/SURF, uint8 for ORB); None if N == 0
    shape: tuple[int, int]  # (H, W) of the image they came from

    @property
    def n(self) -> int:
        return int(self.pts.shape[0])


def detect_features(gray: np.ndarray, mask: np.ndarray | None, cfg: HomographyConfig) -> FrameFeatures:
    """Keypoints + descriptors of one (H, W) uint8 image, only where mask == 255."""
    g = np.ascontiguousarray(gray)
    if g.ndim != 2 or g.dtype != np.uint8:
        raise ValueError(f"detect_features wants an (H, W) uint8 image, got {g.shape} {g.dtype}")
    m = None
    if mask is not None:
        if mask.shape != g.shape:
            raise ValueError(f"mask shape {mask.shape} != image shape {g.shape}")
        m = np.ascontiguousarray(mask, dtype=np.uint8)
    kps, desc = _detector(cfg.feature, cfg.n_features, cfg.sift_contrast).detectAndCompute(g, m)
    if desc is None or len(kps) == 0:
        return FrameFeatures(np.zeros((0, 2), np.float32), None, g.shape)
    pts = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2)
    return FrameFeatures(pts, desc, g.shape)


def match_features(fa: FrameFeatures, fb: FrameFeatures, ratio: float, norm: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-neighbour matches b -> a that pass Lowe's ratio test (one per keypoint of b,
    and each keypoint of a used at most once: the closest claim wins).
    -> (pts_a (M, 2), pts_b (M, 2)) float32."""
    empty = np.zeros((0, 2), np.float32)
    if fa.desc is None or fb.desc is None or fa.n < 2 or fb.n < 1:
        return empty, empty
    knn = _matcher(norm).knnMatch(fb.desc, fa.desc, k=2)
    rows = [(m[0].queryIdx, m[0].trainIdx, m[0].distance, m[1].distance) for m in knn if len(m) == 2]
    if not rows:
        return empty, empty
    arr = np.array(rows, dtype=np.float64)  # (K, 4): b index, a index, best, second best
    keep = arr[:, 2] < ratio * arr[:, 3]
    arr = arr[keep]
    if arr.shape[0] == 0:
        return empty, empty
    # one match per keypoint of a: keep the closest
    order = np.lexsort((arr[:, 2], arr[:, 1]))
    arr = arr[order]
    first = np.ones(arr.shape[0], dtype=bool)
    first[1:] = arr[1:, 1] != arr[:-1, 1]
    arr = arr[first]
    ib = arr[:, 0].astype(np.int64)
    ia = arr[:, 1].astype(np.int64)
    return fa.pts[ia], fb.pts[ib]


# ----------------------------------------------------------------------------- one link

@dataclass
class LinkResult:
    """One estimated homography between two images, with its health."""

    H: np.ndarray | None  # (3, 3) maps pixels of image b into image a; None when not estimated
    n_kp_a: int
    n_kp_b: int
    n_matches: int  # after the ratio test
    n_inliers: int
    inlier_rmse: float  # px, reprojection RMSE of the inliers (nan when not estimated)
    ok: bool
    reason: str | None  # why the link is broken (None when ok)
    corner_shift_px: float = float("nan")  # largest displacement of an image corner of b
    inlier_spread: float = float("nan")  # convex hull of the inliers / image area of b
    pos_a: int = -1  # frame positions when the link belongs to a chain
    pos_b: int = -1
    kind: str = "pair"  # "pair" | "chain" | "track" | "refine" | "direct"


def _fail(fa: FrameFeatures, fb: FrameFeatures, n_matches: int, reason: str) -> LinkResult:
    return LinkResult(None, fa.n, fb.n, n_matches, 0, float("nan"), False, reason)


def _hull_fraction(pts: np.ndarray, shape: tuple[int, int]) -> float:
    if pts.shape[0] < 3:
        return 0.0
    hull = cv2.convexHull(np.ascontiguousarray(pts, dtype=np.float32))
    return float(cv2.contourArea(hull)) / float(shape[0] * shape[1])


def _polygon_area(q: np.ndarray) -> float:  # q: (4, 2), signed (positive = clockwise in image coords)
    x, y = q[:, 0], q[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def link_health(H: np.ndarray, shape_b: tuple[int, int], cfg: HomographyConfig) -> tuple[str | None, float]:
    """Geometric sanity of a homography of image b (shape (H, W)): corners stay finite, the
    mapped image is a convex, same-orientation quadrilateral whose area changes by at most
    `max_area_change`, and no corner moves more than `max_corner_shift` of the diagonal.
    -> (reason or None, largest corner shift in px)."""
    c = image_corners(shape_b)  # (4, 2)
    w = c @ H[2, :2] + H[2, 2]  # (4,)
    if np.any(w <= _EPS_W):
        return "near-singular: an image corner maps to infinity", float("inf")
    q = project_points(H, c)  # (4, 2)
    shift = float(np.max(np.linalg.norm(q - c, axis=1)))
    diag = float(np.hypot(*shape_b))
    if shift > cfg.max_corner_shift * diag:
        return f"corner moved {shift:.1f} px > {cfg.max_corner_shift:g} x diagonal", shift
    # convex and not mirrored: every consecutive edge turns the same way as the original
    e = np.roll(q, -1, axis=0) - q  # (4, 2)
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]  # (4,)
    if not np.all(cross > 0):
        return "near-singular: the mapped image folds or mirrors", shift
    ratio = _polygon_area(q) / _polygon_area(c)
    if not (1.0 / cfg.max_area_change <= ratio <= cfg.max_area_change):
        return f"near-singular: image area scaled by {ratio:.3g}", shift
    return None, shift


def _polish(
    H: np.ndarray, inl: np.ndarray, pts_a: np.ndarray, pts_b: np.ndarray, cfg: HomographyConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares refit (DLT + Levenberg-Marquardt) on the robust estimate's inliers, then
    re-select inliers at `reproj_px` and refit again. The robust samplers stop at a model from a
    minimal or local-optimisation sample; this polish roughly halves a link's corner error.
    A refit that loses more than a tenth of the inliers is not taken."""
    thr = max(cfg.reproj_px, 0.5)
    for _ in range(cfg.polish_iters):
        if inl.sum() < 8:
            break
        H2, _ = cv2.findHomography(pts_b[inl], pts_a[inl], 0)
        if H2 is None or not np.all(np.isfinite(H2)):
            break
        H2 = normalize(H2)
        err = np.linalg.norm(project_points(H2, pts_b) - pts_a, axis=1)  # (M,)
        inl2 = np.isfinite(err) & (err < thr)
        if inl2.sum() < 0.9 * inl.sum():
            break
        H, inl = H2, inl2
    return H, inl


def estimate_from_features(fa: FrameFeatures, fb: FrameFeatures, cfg: HomographyConfig) -> LinkResult:
    """The homography mapping image b into image a from precomputed features, health-checked."""
    if fa.n < 4 or fb.n < 4:
        return _fail(fa, fb, 0, f"too few keypoints (a: {fa.n}, b: {fb.n}); textureless or fully masked")
    pts_a, pts_b = match_features(fa, fb, cfg.ratio, FEATURES[cfg.feature].norm)  # (M, 2) each
    m = int(pts_a.shape[0])
    need = max(4, cfg.min_inliers)
    if m < need:
        return _fail(fa, fb, m, f"too few matches after the ratio test ({m} < {need})")
    method = METHODS[cfg.method]
    if method == cv2.LMEDS:
        H, inl = cv2.findHomography(pts_b, pts_a, method)
    else:
        H, inl = cv2.findHomography(
            pts_b, pts_a, method, cfg.reproj_px, maxIters=cfg.max_iters, confidence=cfg.confidence
        )
    if H is None or inl is None or not np.all(np.isfinite(H)):
        return _fail(fa, fb, m, f"{cfg.method} found no homography")
    H = normalize(H)
    inl = inl.reshape(-1).astype(bool)  # (M,)
    if cfg.polish_iters > 0:
        H, inl = _polish(H, inl, pts_a, pts_b, cfg)
    n_in = int(inl.sum())
    if n_in >= 1:
        err = project_points(H, pts_b[inl]) - pts_a[inl]  # (n_in, 2)
        rmse = float(np.sqrt(np.mean(np.sum(err * err, axis=1))))
    else:
        rmse = float("nan")
    spread = _hull_fraction(pts_b[inl], fb.shape)
    reason, shift = link_health(H, fb.shape, cfg)
    if reason is None and n_in < cfg.min_inliers:
        reason = f"too few inliers ({n_in} < {cfg.min_inliers})"
    if reason is None and not (rmse <= cfg.max_inlier_rmse_px):
        reason = f"inlier RMSE {rmse:.2f} px > {cfg.max_inlier_rmse_px:g}"
    if reason is None and spread < cfg.min_inlier_spread:
        reason = f"inliers cover {spread:.3f} of the image < {cfg.min_inlier_spread:g}"
    return LinkResult(H, fa.n, fb.n, m, n_in, rmse, reason is None, reason, shift, spread)


def estimate_homography(
    gray_a: np.ndarray,
    gray_b: np.ndarray,
    mask_a: np.ndarray | None,
    mask_b: np.ndarray | None,
    cfg: HomographyConfig,
) -> LinkResult:
    """H mapping pixels of gray_b into gray_a. Images (H, W) uint8; masks (H, W) uint8, 255 = use."""
    return estimate_from_features(detect_features(gray_a, mask_a, cfg), detect_features(gray_b, mask_b, cfg), cfg)


# ----------------------------------------------------------------------------- the chain

@dataclass
class ChainResult:
    H_to_obs: dict[int, np.ndarray]  # frame position k -> (3, 3) mapping frames[k] into F_obs
    links: list[LinkResult]  # every link tried, in order (broken ones included)
    skipped: list[int]  # positions bridged over after a broken link (and left without H)
    refined: bool  # H_inter->obs came from the direct refinement
    ok: bool  # F_inter was reached (and, for policy "fail", no link broke)
    reason: str | None
    unreached: list[int] = field(default_factory=list)  # tracking positions left without H

    @property
    def min_inliers(self) -> int:
        """Fewest inliers among the links that were used (0 when none)."""
        used = [lk.n_inliers for lk in self.links if lk.ok]
        return min(used) if used else 0


class _FeatureCache:
    def __init__(self, grays: Sequence[np.ndarray], masks: Sequence[np.ndarray | None], cfg: HomographyConfig):
        self._grays, self._masks, self._cfg = grays, masks, cfg
        self._feats: dict[int, FrameFeatures] = {}

    def __getitem__(self, k: int) -> FrameFeatures:
        f = self._feats.get(k)
        if f is None:
            f = detect_features(self._grays[k], self._masks[k], self._cfg)
            self._feats[k] = f
        return f


def _backbone(start: int, stop: int, stride: int) -> list[int]:
    """Positions after `start` up to and including `stop`, `stride` apart (the last step may be
    shorter)."""
    if stop <= start:
        return []
    nodes = list(range(start + stride, stop, stride))
    return nodes + [stop]


@dataclass
class _Walk:
    H: dict[int, np.ndarray]  # position -> H into the walk's start frame
    reason: str | None  # set when the walk had to stop
    unreached: list[int]


def _walk(
    start: int,
    stop: int,
    feats: _FeatureCache,
    cfg: HomographyConfig,
    links: list[LinkResult],
    skipped: list[int],
    kind: str,
    must_reach_stop: bool,
) -> _Walk:
    H: dict[int, np.ndarray] = {start: np.eye(3)}
    nodes = _backbone(start, stop, cfg.stride)
    cur = start
    run = 0  # consecutive broken nodes
    for j, nxt in enumerate(nodes):
        lk = estimate_from_features(feats[cur], feats[nxt], cfg)
        lk.pos_a, lk.pos_b, lk.kind = cur, nxt, kind
        links.append(lk)
        if lk.ok:
            H[nxt] = compose([H[cur], lk.H])
            cur, run = nxt, 0
            continue
        where = f"link {cur}->{nxt}: {lk.reason}"
        if cfg.policy == "fail":
            return _Walk(H, f"broken {where} (policy 'fail')", nodes[j:])
        if must_reach_stop and nxt == stop:
            return _Walk(H, f"frame {stop} (F_inter) could not be linked: {where}", [])
        run += 1
        if run > cfg.max_skips:
            if must_reach_stop:
                return _Walk(H, f"more than {cfg.max_skips} consecutive broken frames up to {nxt}: {where}", [])
            # the gap cannot be bridged: the frames in it and everything after stay unreached
            del skipped[len(skipped) - (run - 1) :]
            return _Walk(H, None, nodes[j - run + 1 :])
        skipped.append(nxt)
        log.debug("bridging over frame %d (%s)", nxt, where)
    return _Walk(H, None, [])


def _refine(
    grays: Sequence[np.ndarray],
    masks: Sequence[np.ndarray | None],
    feats: _FeatureCache,
    i_obs: int,
    i_inter: int,
    H_chain: np.ndarray,
    cfg: HomographyConfig,
) -> LinkResult:
    """Match F_inter warped into F_obs by the chain against F_obs; the link's H is the refined
    H_inter->obs (residual composed with the chain) when ok."""
    h, w = grays[i_inter].shape
    warped = cv2.warpPerspective(grays[i_inter], H_chain, (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
    src_mask = masks[i_inter]
    if src_mask is None:
        src_mask = np.full((h, w), 255, np.uint8)
    valid = cv2.warpPerspective(src_mask, H_chain, (w, h), flags=cv2.INTER_NEAREST, borderValue=0)
    if cfg.refine_border_px > 0:  # drop features on the edge of the warped image / of the masks
        k = 2 * cfg.refine_border_px + 1
        valid = cv2.erode(valid, np.ones((k, k), np.uint8))
    fw = detect_features(warped, valid, cfg)
    lk = estimate_from_features(feats[i_obs], fw, cfg)
    lk.pos_a, lk.pos_b, lk.kind = i_obs, i_inter, "refine"
    if lk.ok and lk.H is not None:
        lk.H = compose([lk.H, H_chain])
    return lk


def build_chain(
    grays: Sequence[np.ndarray],
    masks: Sequence[np.ndarray | None],
    i_obs: int,
    i_inter: int,
    i_end: int,
    cfg: HomographyConfig,
) -> ChainResult:
    """Homographies from every reachable position k in [i_obs, i_end] into F_obs = grays[i_obs].

    grays: (H, W) uint8 frames, masks: one (H, W) uint8 mask or None per frame. Observation-span
    positions off the stride grid are not linked; every tracking position (i_inter, i_end] gets
    H_inter->obs @ H_k->inter, where H_k->inter chains forward from F_inter (positions off the
    stride grid are linked to the backbone frame before them).
    """
    n = len(grays)
    if len(masks) != n:
        raise ValueError(f"{n} frames but {len(masks)} masks")
    if not (0 <= i_obs <= i_inter <= i_end < n):
        raise ValueError(f"need 0 <= i_obs <= i_inter <= i_end < {n}, got {i_obs}, {i_inter}, {i_end}")
    check_config(cfg)
    feats = _FeatureCache(grays, masks, cfg)
    links: list[LinkResult] = []
    skipped: list[int] = []

    obs = _walk(i_obs, i_inter, feats, cfg, links, skipped, "chain", must_reach_stop=True)
    if obs.reason is not None or i_inter not in obs.H:
        return ChainResult(obs.H, links, skipped, False, False, obs.reason or "F_inter not reached")
    H_to_obs = dict(obs.H)
    H_inter = H_to_obs[i_inter]

    refined = False
    if cfg.refine_direct and i_inter != i_obs:
        lk = _refine(grays, masks, feats, i_obs, i_inter, H_inter, cfg)
        links.append(lk)
        if lk.ok and lk.H is not None:
            H_inter, refined = lk.H, True
            H_to_obs[i_inter] = H_inter
        else:
            log.debug("direct refinement rejected (%s); keeping the chain", lk.reason)

    trk = _walk(i_inter, i_end, feats, cfg, links, skipped, "track", must_reach_stop=False)
    if trk.reason is not None:
        return ChainResult(H_to_obs, links, skipped, refined, False, trk.reason, trk.unreached)
    unreached = list(trk.unreached)
    H_rel = dict(trk.H)  # position -> H into F_inter
    nodes = [i_inter] + _backbone(i_inter, i_end, cfg.stride)
    if cfg.stride > 1:  # positions between backbone frames: one link to the frame before them
        for lo, hi in zip(nodes[:-1], nodes[1:]):
            for k in range(lo + 1, hi):
                if lo not in H_rel:
                    unreached.append(k)
                    continue
                lk = estimate_from_features(feats[lo], feats[k], cfg)
                lk.pos_a, lk.pos_b, lk.kind = lo, k, "track"
                links.append(lk)
                if lk.ok:
                    H_rel[k] = compose([H_rel[lo], lk.H])
                elif cfg.policy == "fail":
                    reason = f"broken link {lo}->{k}: {lk.reason} (policy 'fail')"
                    return ChainResult(H_to_obs, links, skipped, refined, False, reason, sorted(unreached))
                else:
                    skipped.append(k)
    if cfg.track_direct:  # each tracking frame matched to F_inter itself: no drift along the window
        chained_from_inter = {lk.pos_b for lk in links if lk.kind == "track" and lk.pos_a == i_inter and lk.ok}
        for k in range(i_inter + 1, i_end + 1):
            if k in chained_from_inter:
                continue  # that link already is the direct one
            lk = estimate_from_features(feats[i_inter], feats[k], cfg)
            lk.pos_a, lk.pos_b, lk.kind = i_inter, k, "direct"
            links.append(lk)
            if lk.ok:
                H_rel[k] = lk.H
    for k, Hk in H_rel.items():
        if k != i_inter:
            H_to_obs[k] = compose([H_inter, Hk])
    skipped = sorted(k for k in set(skipped) if k not in H_to_obs)
    unreached = sorted(k for k in set(unreached) if k not in H_to_obs)
    return ChainResult(H_to_obs, links, skipped, refined, True, None, unreached)
