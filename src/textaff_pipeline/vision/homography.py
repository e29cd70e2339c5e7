"""Frame-to-frame homographies and the chain that maps every frame of a clip into F_obs.

Conventions
- A homography H "from b into a" maps pixels of image b to pixels of image a:
  [x_a, y_a, 1]^T ~ H [x_b, y_b, 1]^T. Matrices are (3, 3) float64 normalised to H[2, 2] = 1.
- Masks are (H, W) uint8, 255 = the pixel may hold features, 0 = ignore (see vision/masks.py).
- Nothing here ever stands in an identity for a homography it could not estimate: a link that
  cannot be estimated has H = None and ok = False, and a chain that cannot reach F_inter has
  ok = False with the reason.

Two ways to estimate one link (`HomographyConfig.links`, and `.refine` for the refinement):
- "flow": Shi-Tomasi corners of image a (masked) followed into image b by pyramidal
  Lucas-Kanade, kept when they land outside b's mask (and, with `flow_fb_px` > 0, come back
  to within that of where they started). A link seeded by a predicted homography starts each
  corner there and searches only `flow_seeded_levels` pyramid levels (the prediction leaves
  only its residual); an unseeded one searches `flow_levels`. On the static background of
  nearby frames this is sub-pixel and costs a millisecond or two; corners weaker than
  `flow_min_eig` (a blank or smooth wall) are not followed at all. With `flow_fallback`, a
  broken flow link is retried with features before it counts as broken.
- "features": keypoints + descriptors (SIFT, ORB, SURF) matched with Lowe's ratio test.
Either way the correspondences go to the robust estimator (`method`, `reproj_px`), a short
least-squares polish, and the same health checks (link_health, inlier count, RMSE, spread).

The chain (build_chain): frames[i_obs..i_inter] are sampled between t_obs and t_inter and
frames[i_inter..i_end] are the tracking window. Observation-span links join backbone frames
`stride` positions apart, walking from F_obs to F_inter, on images `chain_level` pyramid levels
down (every figure of a link is reported in full-resolution pixels); a flow link is seeded with
the previous link's motion. A broken link is handled by `HomographyConfig.policy`:
- "skip": the bad frame is bridged over (the next backbone frame is linked to the last good
  one), at most `max_skips` frames in a row. F_inter itself cannot be skipped: if it cannot be
  linked the chain fails. In the tracking window, frames after a gap longer than `max_skips`
  are left unreached (listed in ChainResult.unreached) and have no H.
- "fail": the first broken link fails the chain.
With `refine_direct`, the chained H_inter->obs is refined once, at full resolution, by matching
F_inter, warped into F_obs by the chain (a flow refinement is seeded by it), against F_obs
itself and composing the residual; an
unhealthy refinement leaves the chain's estimate in place (ChainResult.refined = False). The
chain only has to bring F_inter within reach of that one match, which is why it may run on
smaller images and fewer frames.

The tracking window, at full resolution:
- links "flow" with `track_direct`: each frame is linked to F_inter itself (no drift along
  the window), seeded by the previous frame's homography; a frame whose direct link breaks is
  linked to the last frame reached instead ("track" link). Frames that neither reaches are
  skipped; more than `max_skips` of them in a row are listed as unreached.
- otherwise: links walk forward from F_inter like the observation span (positions off the
  stride grid are linked to the backbone frame before them), and with `track_direct` every
  frame is also matched to F_inter directly; a healthy direct link replaces the chained one.
Per-frame work (the downscaled image and mask, corners, keypoints and descriptors) is computed
once per frame position and level and reused by every link.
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
_LK_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)
_CORNER_QUALITY = 0.001  # Shi-Tomasi: corners at least this fraction of the strongest one (flow_min_eig is the floor)
_SPACING = 0.25  # corner spacing, as a fraction of the side of the image area per corner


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
LINK_KINDS = ("flow", "features")  # HomographyConfig.links / .refine


def check_config(cfg: HomographyConfig) -> None:
    """Raise ConfigError for an unknown feature / method / policy / link kind, a feature this
    OpenCV build lacks, or an out-of-range number (call it at stage setup so a bad config fails
    the shard, not every clip)."""
    if cfg.feature not in FEATURES:
        raise ConfigError(f"homography.feature={cfg.feature!r}; known: {sorted(FEATURES)}")
    if cfg.method not in METHODS:
        raise ConfigError(f"homography.method={cfg.method!r}; known: {sorted(METHODS)}")
    if cfg.policy not in POLICIES:
        raise ConfigError(f"homography.policy={cfg.policy!r}; known: {list(POLICIES)}")
    for name in ("links", "refine"):
        if getattr(cfg, name) not in LINK_KINDS:
            raise ConfigError(f"homography.{name}={getattr(cfg, name)!r}; known: {list(LINK_KINDS)}")
    if cfg.stride < 1:
        raise ConfigError(f"homography.stride must be >= 1, got {cfg.stride}")
    if not 0 <= cfg.chain_level <= 4:
        raise ConfigError(f"homography.chain_level must be in 0..4, got {cfg.chain_level}")
    if cfg.flow_win < 5 or cfg.flow_win % 2 == 0:
        raise ConfigError(f"homography.flow_win must be an odd number >= 5, got {cfg.flow_win}")
    if cfg.flow_levels < 0 or cfg.flow_seeded_levels < 0 or cfg.flow_corners < 4:
        raise ConfigError(f"homography.flow_levels and flow_seeded_levels must be >= 0 and flow_corners >= 4, "
                          f"got {cfg.flow_levels}, {cfg.flow_seeded_levels} and {cfg.flow_corners}")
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


def level_scale(level: int) -> np.ndarray:
    """The (3, 3) map from full-resolution pixels to pixels `level` pyramid levels down
    (cv2.pyrDown keeps every second pixel, so pixel i of the smaller image is pixel 2i)."""
    f = 0.5 ** int(level)
    return np.diag([f, f, 1.0])


def rescale_homography(H: np.ndarray, level: int) -> np.ndarray:
    """A homography between images `level` pyramid levels down, in full-resolution pixels."""
    if level == 0:
        return normalize(H)
    S = level_scale(level)
    return normalize(np.linalg.inv(S) @ np.asarray(H, dtype=np.float64) @ S)


# ----------------------------------------------------------------------------- features

@dataclass(frozen=True)
class FrameFeatures:
    pts: np.ndarray  # (N, 2) float32 keypoint positions, pixels
    desc: np.ndarray | None  # (N, D) descriptors (float32 for SIFT/SURF, uint8 for ORB); None if N == 0
    shape: tuple[int, int]  # (H, W) of the image they came from

    @property
    def n(self) -> int:
        return int(self.pts.shape[0])


def _check_image(gray: np.ndarray, mask: np.ndarray | None, who: str) -> tuple[np.ndarray, np.ndarray | None]:
    g = np.ascontiguousarray(gray)
    if g.ndim != 2 or g.dtype != np.uint8:
        raise ValueError(f"{who} wants an (H, W) uint8 image, got {g.shape} {g.dtype}")
    if mask is None:
        return g, None
    if mask.shape != g.shape:
        raise ValueError(f"mask shape {mask.shape} != image shape {g.shape}")
    return g, np.ascontiguousarray(mask, dtype=np.uint8)


def detect_features(gray: np.ndarray, mask: np.ndarray | None, cfg: HomographyConfig) -> FrameFeatures:
    """Keypoints + descriptors of one (H, W) uint8 image, only where mask == 255."""
    g, m = _check_image(gray, mask, "detect_features")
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


# ----------------------------------------------------------------------------- sparse flow

class FlowFrame:
    """One image prepared for flow links: the gray image, its mask, and its corners (found on
    first use, once; at most `n_corners`, default cfg.flow_corners)."""

    def __init__(self, gray: np.ndarray, mask: np.ndarray | None, n_corners: int | None = None):
        self.gray, self.mask = _check_image(gray, mask, "FlowFrame")  # (H, W) uint8, mask or None
        self.n_corners = n_corners
        self._corners: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.gray.shape  # type: ignore[return-value]

    def corners(self, cfg: HomographyConfig) -> np.ndarray:
        """Up to n_corners (default cfg.flow_corners) Shi-Tomasi corners where mask == 255.
        -> (N, 2) float32"""
        if self._corners is None:
            self._corners = detect_corners(self.gray, self.mask, cfg, self.n_corners)
        return self._corners


def _min_distance(shape: tuple[int, int], n: int) -> int:
    """Corner spacing that lets n corners spread over the whole image."""
    return max(3, int(round(_SPACING * np.sqrt(shape[0] * shape[1] / max(1, n)))))


def detect_corners(gray: np.ndarray, mask: np.ndarray | None, cfg: HomographyConfig,
                   n: int | None = None) -> np.ndarray:
    """Shi-Tomasi corners of an (H, W) uint8 image where mask == 255 (at most n, default
    cfg.flow_corners, spread out). -> (N, 2) float32"""
    g, m = _check_image(gray, mask, "detect_corners")
    n = int(cfg.flow_corners if n is None else n)
    pts = cv2.goodFeaturesToTrack(g, maxCorners=n, qualityLevel=_CORNER_QUALITY,
                                  minDistance=_min_distance(g.shape, n), mask=m, blockSize=3)
    if pts is None:
        return np.zeros((0, 2), np.float32)
    return pts.reshape(-1, 2).astype(np.float32)


def _lk(a: np.ndarray, b: np.ndarray, pts: np.ndarray, init: np.ndarray, cfg: HomographyConfig, levels: int
        ) -> tuple[np.ndarray, np.ndarray]:
    """Pyramidal LK from image a to image b, starting at `init`. (N, 2) -> ((N, 2), ok (N,))"""
    win = int(cfg.flow_win)
    nxt, st, _ = cv2.calcOpticalFlowPyrLK(
        a, b, pts.reshape(-1, 1, 2), init.reshape(-1, 1, 2).copy(), winSize=(win, win),
        maxLevel=int(levels), criteria=_LK_CRITERIA, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        minEigThreshold=float(cfg.flow_min_eig))
    nxt = nxt.reshape(-1, 2)
    ok = (st.reshape(-1) == 1) & np.isfinite(nxt).all(axis=1)
    return nxt, ok


def flow_correspondences(fa: FlowFrame, fb: FlowFrame, pts_a: np.ndarray, cfg: HomographyConfig,
                         H_init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Follow points of image a into image b. H_init (b into a), when given, predicts where they
    land. Kept: LK converged, the backward flow returns within cfg.flow_fb_px (when > 0), and
    the point lands inside b where b's mask is 255. pts_a (N, 2) -> (pts_a (M, 2), pts_b (M, 2))
    float32."""
    pa = np.ascontiguousarray(pts_a, dtype=np.float32).reshape(-1, 2)
    empty = np.zeros((0, 2), np.float32)
    if pa.shape[0] == 0:
        return empty, empty
    init, levels = pa, cfg.flow_levels
    if H_init is not None:
        guess = project_points(np.linalg.inv(np.asarray(H_init, dtype=np.float64)), pa)  # (N, 2)
        if np.isfinite(guess).all():  # seeded: only the residual motion is left to search
            init, levels = guess.astype(np.float32), min(cfg.flow_levels, cfg.flow_seeded_levels)
    pb, ok = _lk(fa.gray, fb.gray, pa, init, cfg, levels)
    if cfg.flow_fb_px > 0 and ok.any():
        back, ok_b = _lk(fb.gray, fa.gray, pb[ok], pa[ok], cfg, levels)
        fb_ok = ok_b & (np.linalg.norm(back - pa[ok], axis=1) <= cfg.flow_fb_px)
        ok[np.flatnonzero(ok)] = fb_ok
    h, w = fb.shape
    r = np.rint(pb).astype(np.int64)  # (N, 2) pixel each point lands in
    inside = ok & (r[:, 0] >= 0) & (r[:, 0] < w) & (r[:, 1] >= 0) & (r[:, 1] < h)
    if fb.mask is not None:
        idx = np.flatnonzero(inside)
        inside[idx] = fb.mask[r[idx, 1], r[idx, 0]] == 255
    return pa[inside], pb[inside].astype(np.float32)


def estimate_flow(fa: FlowFrame, fb: FlowFrame, cfg: HomographyConfig, H_init: np.ndarray | None = None
                  ) -> LinkResult:
    """The homography mapping image b into image a from corners of a followed into b by sparse
    optical flow (H_init: a predicted b -> a homography to start from), health-checked."""
    corners = fa.corners(cfg)
    n_a = int(corners.shape[0])
    if n_a < 4:
        return LinkResult(None, n_a, 0, 0, 0, float("nan"), False,
                          f"too few trackable corners ({n_a}); textureless or fully masked", method="flow")
    pts_a, pts_b = flow_correspondences(fa, fb, corners, cfg, H_init)
    m = int(pts_a.shape[0])
    lk = fit_link(pts_a, pts_b, fb.shape, cfg, n_a, m,
                  f"too few flow correspondences ({m} of {n_a} corners); textureless, masked or lost")
    lk.method = "flow"
    return lk


def estimate_homography_flow(gray_a: np.ndarray, gray_b: np.ndarray, mask_a: np.ndarray | None,
                             mask_b: np.ndarray | None, cfg: HomographyConfig,
                             H_init: np.ndarray | None = None) -> LinkResult:
    """H mapping pixels of gray_b into gray_a by sparse flow. Images (H, W) uint8; masks (H, W)
    uint8, 255 = use."""
    return estimate_flow(FlowFrame(gray_a, mask_a), FlowFrame(gray_b, mask_b), cfg, H_init)


# ----------------------------------------------------------------------------- one link

@dataclass
class LinkResult:
    """One estimated homography between two images, with its health."""

    H: np.ndarray | None  # (3, 3) maps pixels of image b into image a; None when not estimated
    n_kp_a: int  # keypoints (features) or corners (flow) of image a
    n_kp_b: int  # keypoints of image b (features) or correspondences found (flow)
    n_matches: int  # after the ratio test (features) or the flow checks
    n_inliers: int
    inlier_rmse: float  # px, reprojection RMSE of the inliers (nan when not estimated)
    ok: bool
    reason: str | None  # why the link is broken (None when ok)
    corner_shift_px: float = float("nan")  # largest displacement of an image corner of b
    inlier_spread: float = float("nan")  # convex hull of the inliers / image area of b
    pos_a: int = -1  # frame positions when the link belongs to a chain
    pos_b: int = -1
    kind: str = "pair"  # "pair" | "chain" | "track" | "refine" | "direct"
    method: str = "features"  # "features" | "flow"
    level: int = 0  # pyramid level it was estimated at (H and pixel figures are full resolution)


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


def fit_link(pts_a: np.ndarray, pts_b: np.ndarray, shape_b: tuple[int, int], cfg: HomographyConfig,
             n_kp_a: int, n_kp_b: int, too_few: str | None = None) -> LinkResult:
    """Robust homography b -> a from correspondences pts_a (M, 2) <-> pts_b (M, 2) of an image
    b of shape (H, W): estimator, polish, health checks."""
    m = int(pts_a.shape[0])
    need = max(4, cfg.min_inliers)
    if m < need:
        reason = too_few or f"too few matches after the ratio test ({m} < {need})"
        return LinkResult(None, n_kp_a, n_kp_b, m, 0, float("nan"), False, reason)
    method = METHODS[cfg.method]
    if method == cv2.LMEDS:
        H, inl = cv2.findHomography(pts_b, pts_a, method)
    else:
        H, inl = cv2.findHomography(
            pts_b, pts_a, method, cfg.reproj_px, maxIters=cfg.max_iters, confidence=cfg.confidence
        )
    if H is None or inl is None or not np.all(np.isfinite(H)):
        return LinkResult(None, n_kp_a, n_kp_b, m, 0, float("nan"), False, f"{cfg.method} found no homography")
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
    spread = _hull_fraction(pts_b[inl], shape_b)
    reason, shift = link_health(H, shape_b, cfg)
    if reason is None and n_in < cfg.min_inliers:
        reason = f"too few inliers ({n_in} < {cfg.min_inliers})"
    if reason is None and not (rmse <= cfg.max_inlier_rmse_px):
        reason = f"inlier RMSE {rmse:.2f} px > {cfg.max_inlier_rmse_px:g}"
    if reason is None and spread < cfg.min_inlier_spread:
        reason = f"inliers cover {spread:.3f} of the image < {cfg.min_inlier_spread:g}"
    return LinkResult(H, n_kp_a, n_kp_b, m, n_in, rmse, reason is None, reason, shift, spread)


def estimate_from_features(fa: FrameFeatures, fb: FrameFeatures, cfg: HomographyConfig) -> LinkResult:
    """The homography mapping image b into image a from precomputed features, health-checked."""
    if fa.n < 4 or fb.n < 4:
        return _fail(fa, fb, 0, f"too few keypoints (a: {fa.n}, b: {fb.n}); textureless or fully masked")
    pts_a, pts_b = match_features(fa, fb, cfg.ratio, FEATURES[cfg.feature].norm)  # (M, 2) each
    return fit_link(pts_a, pts_b, fb.shape, cfg, fa.n, fb.n)


def estimate_homography(
    gray_a: np.ndarray,
    gray_b: np.ndarray,
    mask_a: np.ndarray | None,
    mask_b: np.ndarray | None,
    cfg: HomographyConfig,
) -> LinkResult:
    """H mapping pixels of gray_b into gray_a with features (detect + match). Images (H, W)
    uint8; masks (H, W) uint8, 255 = use. estimate_homography_flow is the flow counterpart."""
    return estimate_from_features(detect_features(gray_a, mask_a, cfg), detect_features(gray_b, mask_b, cfg), cfg)


def _to_full(lk: LinkResult, level: int) -> LinkResult:
    """A link estimated `level` pyramid levels down, restated in full-resolution pixels."""
    if level == 0:
        return lk
    f = float(2 ** level)
    if lk.H is not None:
        lk.H = rescale_homography(lk.H, level)
    lk.inlier_rmse *= f
    lk.corner_shift_px *= f
    lk.level = level
    return lk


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


def _shrink_mask(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A mask one pyramid level down (pixel i <- pixel 2i), a pixel usable only when its
    full-resolution neighbourhood is."""
    m = cv2.erode(mask, np.ones((3, 3), np.uint8))[::2, ::2]
    return np.ascontiguousarray(m[: shape[0], : shape[1]])


class _Frames:
    """Per-position, per-level work of one chain, computed on first use: the downscaled image
    and mask, the flow frame (with its corners) and the features."""

    def __init__(self, grays: Sequence[np.ndarray], masks: Sequence[np.ndarray | None], cfg: HomographyConfig):
        self.grays, self.masks, self.cfg = grays, masks, cfg
        self._img: dict[tuple[int, int], tuple[np.ndarray, np.ndarray | None]] = {}
        self._flow: dict[tuple[int, int], FlowFrame] = {}
        self._feats: dict[tuple[int, int], FrameFeatures] = {}

    def image(self, k: int, level: int = 0) -> tuple[np.ndarray, np.ndarray | None]:
        """(gray (h, w) uint8, mask (h, w) uint8 or None) of position k, `level` levels down."""
        if level == 0:
            return self.grays[k], self.masks[k]
        got = self._img.get((k, level))
        if got is None:
            g, m = self.image(k, level - 1)
            small = cv2.pyrDown(g)
            got = (small, None if m is None else _shrink_mask(m, small.shape))
            self._img[(k, level)] = got
        return got

    def flow(self, k: int, level: int = 0) -> FlowFrame:
        f = self._flow.get((k, level))
        if f is None:  # half the corners per level down: the coarse chain only seeds the refinement
            n = max(2 * self.cfg.min_inliers, self.cfg.flow_corners >> level)
            f = FlowFrame(*self.image(k, level), n_corners=n)
            self._flow[(k, level)] = f
        return f

    def features(self, k: int, level: int = 0) -> FrameFeatures:
        f = self._feats.get((k, level))
        if f is None:
            f = detect_features(*self.image(k, level), self.cfg)
            self._feats[(k, level)] = f
        return f


class _Linker:
    """Estimates the chain's links with the configured method (flow, with the features retry,
    or features), records every attempt, and restates them in full-resolution pixels."""

    def __init__(self, frames: _Frames, cfg: HomographyConfig, links: list[LinkResult]):
        self.frames, self.cfg, self.links = frames, cfg, links

    def link(self, a: int, b: int, kind: str, level: int = 0, H_init: np.ndarray | None = None) -> LinkResult:
        """H mapping position b into position a (H_init: a full-resolution prediction)."""
        cfg, fr = self.cfg, self.frames
        if cfg.links == "flow":
            init = None
            if H_init is not None:
                S = level_scale(level)
                init = S @ np.asarray(H_init, dtype=np.float64) @ np.linalg.inv(S)
            lk = self._record(estimate_flow(fr.flow(a, level), fr.flow(b, level), cfg, init), a, b, kind, level)
            if lk.ok or not cfg.flow_fallback:
                return lk
            log.debug("flow link %d->%d broken (%s); retrying with features", a, b, lk.reason)
        lk = estimate_from_features(fr.features(a, level), fr.features(b, level), cfg)
        return self._record(lk, a, b, kind, level)

    def _record(self, lk: LinkResult, a: int, b: int, kind: str, level: int) -> LinkResult:
        lk.pos_a, lk.pos_b, lk.kind = a, b, kind
        lk = _to_full(lk, level)
        self.links.append(lk)
        return lk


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
    linker: _Linker,
    cfg: HomographyConfig,
    skipped: list[int],
    kind: str,
    must_reach_stop: bool,
    level: int = 0,
) -> _Walk:
    H: dict[int, np.ndarray] = {start: np.eye(3)}
    nodes = _backbone(start, stop, cfg.stride)
    cur = start
    run = 0  # consecutive broken nodes
    motion: tuple[int, np.ndarray] | None = None  # (step, H) of the last healthy link: the prediction
    for j, nxt in enumerate(nodes):
        pred = motion[1] if motion is not None and motion[0] == nxt - cur else None
        lk = linker.link(cur, nxt, kind, level, pred)
        if lk.ok:
            assert lk.H is not None
            H[nxt] = compose([H[cur], lk.H])
            motion = (nxt - cur, lk.H)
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


def _refine(linker: _Linker, i_obs: int, i_inter: int, H_chain: np.ndarray, cfg: HomographyConfig) -> LinkResult:
    """Match F_inter warped into F_obs by the chain against F_obs, at full resolution, with
    `cfg.refine` (a broken flow refinement is retried with features when cfg.flow_fallback);
    the link's H is the refined H_inter->obs (residual composed with the chain) when ok."""
    fr = linker.frames
    gray_inter, mask_inter = fr.image(i_inter)
    h, w = gray_inter.shape
    warped = cv2.warpPerspective(gray_inter, H_chain, (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
    src_mask = mask_inter if mask_inter is not None else np.full((h, w), 255, np.uint8)
    valid = cv2.warpPerspective(src_mask, H_chain, (w, h), flags=cv2.INTER_NEAREST, borderValue=0)
    if cfg.refine_border_px > 0:  # drop features on the edge of the warped image / of the masks
        k = 2 * cfg.refine_border_px + 1
        valid = cv2.erode(valid, np.ones((k, k), np.uint8))
    lk = None
    if cfg.refine == "flow":
        # seeded by the chain: only its residual is left to find
        lk = estimate_flow(fr.flow(i_obs), FlowFrame(warped, valid), cfg, np.eye(3))
        lk.pos_a, lk.pos_b, lk.kind = i_obs, i_inter, "refine"
        if not lk.ok and cfg.flow_fallback:  # the broken attempt stays on the record
            log.debug("flow refinement broken (%s); retrying with features", lk.reason)
            linker.links.append(lk)
            lk = None
    if lk is None:
        lk = estimate_from_features(fr.features(i_obs), detect_features(warped, valid, cfg), cfg)
        lk.pos_a, lk.pos_b, lk.kind = i_obs, i_inter, "refine"
    if lk.ok and lk.H is not None:
        lk.H = compose([lk.H, H_chain])
    return lk


def _track_direct_flow(linker: _Linker, i_inter: int, i_end: int, cfg: HomographyConfig
                       ) -> tuple[dict[int, np.ndarray], list[int], list[int], str | None]:
    """Flow links from F_inter to each tracking frame, seeded by the previous frame's H; a
    broken one is replaced by a link from the last frame reached.
    -> (position -> H into F_inter, skipped, unreached, reason when policy 'fail' stops it)."""
    H_rel: dict[int, np.ndarray] = {i_inter: np.eye(3)}
    last = i_inter
    failed_runs: list[list[int]] = []
    for k in range(i_inter + 1, i_end + 1):
        lk = linker.link(i_inter, k, "direct", 0, H_rel[last])
        Hk = lk.H if lk.ok else None
        if Hk is None and last != i_inter:
            via = linker.link(last, k, "track")
            if via.ok and via.H is not None:
                Hk = compose([H_rel[last], via.H])
        if Hk is not None:
            H_rel[k], last = Hk, k
            continue
        if cfg.policy == "fail":
            return H_rel, [], [], f"broken link {i_inter}->{k}: {lk.reason} (policy 'fail')"
        if failed_runs and failed_runs[-1][-1] == k - 1:
            failed_runs[-1].append(k)
        else:
            failed_runs.append([k])
    skipped = [k for r in failed_runs if len(r) <= cfg.max_skips for k in r]
    unreached = [k for r in failed_runs if len(r) > cfg.max_skips for k in r]
    return H_rel, skipped, unreached, None


def _track_walk(linker: _Linker, i_inter: int, i_end: int, cfg: HomographyConfig, skipped: list[int]
                ) -> tuple[dict[int, np.ndarray], list[int], str | None]:
    """Tracking window by links walking forward from F_inter (+ direct links to F_inter with
    track_direct). -> (position -> H into F_inter, unreached, reason when the chain fails)."""
    trk = _walk(i_inter, i_end, linker, cfg, skipped, "track", must_reach_stop=False)
    if trk.reason is not None:
        return trk.H, trk.unreached, trk.reason
    unreached = list(trk.unreached)
    H_rel = dict(trk.H)  # position -> H into F_inter
    nodes = [i_inter] + _backbone(i_inter, i_end, cfg.stride)
    if cfg.stride > 1:  # positions between backbone frames: one link to the frame before them
        for lo, hi in zip(nodes[:-1], nodes[1:]):
            for k in range(lo + 1, hi):
                if lo not in H_rel:
                    unreached.append(k)
                    continue
                lk = linker.link(lo, k, "track")
                if lk.ok and lk.H is not None:
                    H_rel[k] = compose([H_rel[lo], lk.H])
                elif cfg.policy == "fail":
                    return H_rel, unreached, f"broken link {lo}->{k}: {lk.reason} (policy 'fail')"
                else:
                    skipped.append(k)
    if cfg.track_direct:  # each tracking frame matched to F_inter itself: no drift along the window
        chained_from_inter = {lk.pos_b for lk in linker.links if lk.kind == "track" and lk.pos_a == i_inter and lk.ok}
        for k in range(i_inter + 1, i_end + 1):
            if k in chained_from_inter:
                continue  # that link already is the direct one
            lk = linker.link(i_inter, k, "direct", 0, H_rel.get(k))
            if lk.ok and lk.H is not None:
                H_rel[k] = lk.H
    return H_rel, unreached, None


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
    H_inter->obs @ H_k->inter (module docstring: how H_k->inter is found).
    """
    n = len(grays)
    if len(masks) != n:
        raise ValueError(f"{n} frames but {len(masks)} masks")
    if not (0 <= i_obs <= i_inter <= i_end < n):
        raise ValueError(f"need 0 <= i_obs <= i_inter <= i_end < {n}, got {i_obs}, {i_inter}, {i_end}")
    check_config(cfg)
    links: list[LinkResult] = []
    linker = _Linker(_Frames(grays, masks, cfg), cfg, links)
    skipped: list[int] = []

    obs = _walk(i_obs, i_inter, linker, cfg, skipped, "chain", must_reach_stop=True, level=cfg.chain_level)
    if obs.reason is not None or i_inter not in obs.H:
        return ChainResult(obs.H, links, skipped, False, False, obs.reason or "F_inter not reached")
    H_to_obs = dict(obs.H)
    H_inter = H_to_obs[i_inter]

    refined = False
    if cfg.refine_direct and i_inter != i_obs:
        lk = _refine(linker, i_obs, i_inter, H_inter, cfg)
        links.append(lk)
        if lk.ok and lk.H is not None:
            H_inter, refined = lk.H, True
            H_to_obs[i_inter] = H_inter
        else:
            log.debug("direct refinement rejected (%s); keeping the chain", lk.reason)

    if cfg.links == "flow" and cfg.track_direct:
        H_rel, trk_skipped, unreached, reason = _track_direct_flow(linker, i_inter, i_end, cfg)
        skipped += trk_skipped
    else:
        H_rel, unreached, reason = _track_walk(linker, i_inter, i_end, cfg, skipped)
    if reason is not None:
        return ChainResult(H_to_obs, links, skipped, refined, False, reason, sorted(set(unreached)))
    for k, Hk in H_rel.items():
        if k != i_inter:
            H_to_obs[k] = compose([H_inter, Hk])
    skipped = sorted(k for k in set(skipped) if k not in H_to_obs)
    unreached = sorted(k for k in set(unreached) if k not in H_to_obs)
    return ChainResult(H_to_obs, links, skipped, refined, True, None, unreached)
