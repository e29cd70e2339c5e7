"""Homography geometry shared by the pipeline: compose, apply, rescale and compare (3, 3)
homographies. Pure numpy; the estimation lives beside it:

- vision/links.py: one link, the homography between two images (sparse-flow or feature
  correspondences, the robust fit and polish, the health checks of one link: LinkResult).
- vision/chain.py: the chain that maps every frame of a clip into F_obs (build_chain: links
  F_obs -> F_inter, bridging broken ones, the direct refinement of F_inter -> F_obs, the
  tracking-window links; ChainResult), and check_config for HomographyConfig.

Conventions (all three modules)
- A homography H "from b into a" maps pixels of image b to pixels of image a:
  [x_a, y_a, 1]^T ~ H [x_b, y_b, 1]^T. Matrices are (3, 3) float64 normalised to H[2, 2] = 1.
- Masks are (H, W) uint8, 255 = the pixel may hold features, 0 = ignore (see vision/masks.py).
- Nothing ever stands in an identity for a homography it could not estimate: a link that
  cannot be estimated has H = None and ok = False, and a chain that cannot reach F_inter has
  ok = False with the reason.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

EPS_W = 1e-8  # homogeneous coordinates at or below this are "at infinity"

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
    good = w > EPS_W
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
