"""Contact points: the hand (or tool) mask inside the manipulated object's box in F_inter,
projected into F_obs, summarised by a Gaussian mixture and rendered as a heatmap (paper 3.1:
fit a GMM to the projected region, sample points from it, blur them).

Pure numpy / OpenCV / scikit-learn; randomness only through the caller's seed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from sklearn.mixture import GaussianMixture

from ..config import ContactConfig
from ..types import Box, ClipError
from .homography import project_points
from .masks import box_region

log = logging.getLogger(__name__)

# Skin rule (offline hand segmentation). YCrCb bounds after Chai & Ngan's skin cluster, widened a
# little for the warm light of kitchens; the HSV hue gate drops the saturated reds and oranges
# (tomatoes, carrots) that the chroma box alone lets through.
_CR_RANGE = (133, 180)
_CB_RANGE = (77, 135)
_Y_MIN = 40
_HUE_MAX = 25  # OpenCV hue is 0..179 (degrees / 2): 0..50 degrees
_HUE_WRAP = 170  # ... and 340..360 degrees
_SAT_RANGE = (30, 200)


def skin_mask(rgb: np.ndarray, open_px: int = 3, close_px: int = 7) -> np.ndarray:
    """Skin-coloured pixels of an (H, W, 3) uint8 RGB image -> (H, W) bool.

    A pixel is skin when its YCrCb chroma is in the skin cluster and its HSV hue / saturation
    agree; an opening (open_px) removes speckle and a closing (close_px) fills small holes.
    """
    img = np.ascontiguousarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"skin_mask wants an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}")
    ycc = cv2.cvtColor(img, cv2.COLOR_RGB2YCrCb)  # (H, W, 3)
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)  # (H, W, 3), H in 0..179
    y, cr, cb = ycc[..., 0], ycc[..., 1], ycc[..., 2]
    hue, sat = hsv[..., 0], hsv[..., 1]
    chroma = (cr >= _CR_RANGE[0]) & (cr <= _CR_RANGE[1]) & (cb >= _CB_RANGE[0]) & (cb <= _CB_RANGE[1])
    tone = ((hue <= _HUE_MAX) | (hue >= _HUE_WRAP)) & (sat >= _SAT_RANGE[0]) & (sat <= _SAT_RANGE[1])
    m: np.ndarray = (chroma & tone & (y >= _Y_MIN)).astype(np.uint8)  # (H, W) 0/1
    if open_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (open_px, open_px)))
    if close_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px)))
    return m.astype(bool)


def contact_region(hand_mask: np.ndarray, object_box: Box, pad_px: float = 0.0) -> np.ndarray:
    """Where the hand (or tool) touches the object: hand_mask (H, W) bool intersected with the
    object box grown by pad_px (clipped to the image). -> (H, W) bool"""
    hm = np.asarray(hand_mask).astype(bool)
    return hm & box_region(hm.shape, object_box, pad_px)


def region_points(region: np.ndarray) -> np.ndarray:
    """Pixel coordinates of the True pixels of an (H, W) mask. -> (N, 2) float64 (x, y)"""
    rows, cols = np.nonzero(np.asarray(region))
    return np.stack([cols, rows], axis=1).astype(np.float64)


@dataclass
class ContactResult:
    points_obs: np.ndarray  # (N, 2) region pixels projected into F_obs (those inside the image)
    samples: np.ndarray  # (M, 2) points sampled from the GMM (inside the image)
    heatmap: np.ndarray  # (H, W) float32 in [0, 1], max 1, pixels of F_obs
    n_components: int  # chosen by BIC
    bic: float  # BIC of the chosen mixture (on the fitted points)
    centroid: np.ndarray  # (2,) mean of points_obs
    mean_log_likelihood: float  # per point, of the fitted points under the chosen mixture
    means: np.ndarray  # (K, 2) component means
    weights: np.ndarray  # (K,) component weights
    n_outside: int  # projected points that fell outside F_obs (or to infinity) and were dropped


def fit_gmm_bic(
    points: np.ndarray, max_components: int, seed: int, reg_covar: float
) -> tuple[GaussianMixture, list[float]]:
    """Full-covariance Gaussian mixtures with 1..max_components components on (N, 2) points;
    -> (the one with the lowest BIC, the BIC of each k tried). k is capped so every component
    has at least ~10 points to estimate its 5 parameters from."""
    n = points.shape[0]
    k_max = max(1, min(int(max_components), n // 10))
    fits = []
    for k in range(1, k_max + 1):
        gm = GaussianMixture(
            n_components=k, covariance_type="full", reg_covar=reg_covar, random_state=seed, max_iter=200,
            init_params="k-means++",  # seeded k-means++ centres: ~10x faster than a full k-means
        )
        fits.append(gm.fit(points))
    bics = [float(gm.bic(points)) for gm in fits]
    return fits[int(np.argmin(bics))], bics


def splat(points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear splat of (M, 2) sub-pixel points into a (H, W) float32 count image (size = (w, h));
    the part of a point's weight that falls outside the image is dropped."""
    w, h = size
    acc = np.zeros((h + 1) * (w + 1), np.float64)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    x0 = np.floor(p[:, 0]).astype(np.int64)
    y0 = np.floor(p[:, 1]).astype(np.int64)
    fx, fy = p[:, 0] - x0, p[:, 1] - y0
    for dx, dy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, yi = x0 + dx, y0 + dy
        inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        np.add.at(acc, yi[inside] * (w + 1) + xi[inside], wt[inside])
    return acc.reshape(h + 1, w + 1)[:h, :w].astype(np.float32)


def render_heatmap(samples: np.ndarray, size: tuple[int, int], sigma_px: float) -> np.ndarray:
    """Gaussian-blurred splat of (M, 2) points, scaled to max 1. -> (H, W) float32 (all zero if
    no point lands in the image)."""
    img = splat(samples, size)
    if sigma_px > 0:
        s = float(sigma_px)
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=s, sigmaY=s, borderType=cv2.BORDER_CONSTANT)
    peak = float(img.max()) if img.size else 0.0
    return (img / peak).astype(np.float32) if peak > 0 else img.astype(np.float32)


def _in_frame(p: np.ndarray, w: int, h: int) -> np.ndarray:
    """(N, 2) -> (N,) bool: finite and on a pixel of a (w, h) image (pixel centres are integers,
    so the image spans [-0.5, w - 0.5) x [-0.5, h - 0.5))."""
    x, y = p[:, 0], p[:, 1]
    return np.isfinite(x) & np.isfinite(y) & (x >= -0.5) & (x < w - 0.5) & (y >= -0.5) & (y < h - 0.5)


def contact_heatmap(
    points_inter: np.ndarray,
    H_inter_to_obs: np.ndarray,
    size: tuple[int, int],
    cfg: ContactConfig,
    seed: int,
) -> ContactResult:
    """Project the contact region's pixels (N, 2) of F_inter into F_obs (size = (w, h)), fit a
    GMM (components by BIC), sample cfg.n_samples points and blur them into a heatmap.

    Raises ClipError("contact_too_small") when the region has fewer than cfg.min_pixels points
    (before or after dropping the ones projected outside F_obs) and
    ClipError("contact_outside") when nothing of it lands inside F_obs.
    """
    w, h = int(size[0]), int(size[1])
    pts = np.asarray(points_inter, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.shape[0] < cfg.min_pixels:
        raise ClipError("contact_too_small", f"contact region has {pts.shape[0]} pixels < {cfg.min_pixels}")
    proj = project_points(H_inter_to_obs, pts)  # (N, 2), NaN where sent to infinity
    inside = _in_frame(proj, w, h)
    n_out = int((~inside).sum())
    proj = proj[inside]
    if proj.shape[0] == 0:
        raise ClipError("contact_outside", f"all {pts.shape[0]} contact pixels project outside F_obs ({w}x{h})")
    if proj.shape[0] < cfg.min_pixels:
        raise ClipError(
            "contact_too_small",
            f"{proj.shape[0]} contact pixels land inside F_obs < {cfg.min_pixels} ({n_out} fell outside)",
        )
    rng = np.random.default_rng(seed)
    fit_pts = proj
    if proj.shape[0] > cfg.max_fit_points:
        fit_pts = proj[np.sort(rng.choice(proj.shape[0], cfg.max_fit_points, replace=False))]
    gmm_seed = int(rng.integers(0, 2**31 - 1))
    gm, bics = fit_gmm_bic(fit_pts, cfg.max_components, gmm_seed, cfg.reg_covar)
    samples = _sample(gm, cfg.n_samples, rng)  # (M, 2)
    samples = samples[_in_frame(samples, w, h)]
    heat = render_heatmap(samples, (w, h), cfg.sigma_px)
    if not np.any(heat > 0):
        raise ClipError("contact_outside", "no point sampled from the contact GMM lands inside F_obs")
    k = int(gm.n_components)
    return ContactResult(
        points_obs=proj,
        samples=samples,
        heatmap=heat,
        n_components=k,
        bic=bics[k - 1],
        centroid=proj.mean(axis=0),
        mean_log_likelihood=float(gm.score(fit_pts)),
        means=gm.means_.copy(),
        weights=gm.weights_.copy(),
        n_outside=n_out,
    )


def _sample(gm: GaussianMixture, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points from a fitted 2-D mixture, drawn with the given generator (not the mixture's own
    random_state, so the draw follows the caller's seed). -> (n, 2)"""
    comp = rng.choice(gm.n_components, size=n, p=gm.weights_ / gm.weights_.sum())  # (n,)
    chol = np.linalg.cholesky(gm.covariances_)  # (K, 2, 2)
    z = rng.standard_normal((n, 2))
    return gm.means_[comp] + np.einsum("nij,nj->ni", chol[comp], z)


def refine_by_colour(rgb: np.ndarray, candidates: np.ndarray, hand_ref: np.ndarray,
                     other_ref: np.ndarray | None = None, max_d2: float | None = 16.3,
                     min_ref: int = 30) -> np.ndarray:
    """Refine candidate pixels of the hand (or tool) with the clip's own colours.

    A Gaussian in CIE Lab is fitted to `hand_ref` pixels (e.g. the skin pixels of the hand box
    outside the object box: the hand alone); a candidate is kept when its squared Mahalanobis
    distance to it is below `max_d2` (16.3 = the 99.9% point of chi-square with 3 degrees of
    freedom; None = no such test) and, when `other_ref` (the object's own pixels) gives a second
    Gaussian, when it is nearer the first. This removes object texture that passes the generic
    skin rule, or the object pixels of a tool's box.
    rgb (H, W, 3) uint8; candidates, hand_ref, other_ref (H, W) bool -> (H, W) bool. With fewer
    than `min_ref` reference pixels the candidates are returned unchanged."""
    cand = np.asarray(candidates, dtype=bool)
    if int(hand_ref.sum()) < min_ref or not cand.any():
        return cand
    lab = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2LAB).astype(np.float64)  # (H, W, 3)

    def model(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = lab[mask]  # (M, 3)
        mu = x.mean(axis=0)
        cov = np.cov(x, rowvar=False) + 4.0 * np.eye(3)  # 2 Lab units of floor per channel
        return mu, np.linalg.inv(cov)

    def d2(mu: np.ndarray, icov: np.ndarray) -> np.ndarray:
        z = lab[cand] - mu  # (K, 3)
        return np.einsum("ki,ij,kj->k", z, icov, z)

    dh = d2(*model(hand_ref))
    keep = dh < max_d2 if max_d2 is not None else np.ones(dh.shape, dtype=bool)
    if other_ref is not None and int(other_ref.sum()) >= min_ref:
        keep &= dh < d2(*model(other_ref))
    out = np.zeros_like(cand)
    out[cand] = keep
    return out
