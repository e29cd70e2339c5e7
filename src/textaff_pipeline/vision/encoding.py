"""The learning encoding of a trajectory (paper 3.2): angles as (cos, sin) so they are
continuous, every component scaled to [0, 1] given the image size (w, h).

    x0 / w, y0 / h,
    (cos theta + 1) / 2, (sin theta + 1) / 2,
    a / (a_max_frac * diag),
    (cos psi + 1) / 2, (sin psi + 1) / 2,
    b / (b_max_frac * diag),
    (cos phi + 1) / 2, (sin phi + 1) / 2            with diag = sqrt(w^2 + h^2).

Bounds under which decode(encode(p)) == p (to rounding): p canonical (curve.canonical: a >= 0,
b >= 0, psi and phi in (-pi, pi]) and theta in (-pi, pi] (the fit's range; theta and
theta + 2 pi share (cos, sin)). x0 inside the image, a <= a_max_frac * diag (the fit's bound)
and b <= b_max_frac * diag land in [0, 1]; values past those are encoded linearly past 1 (or
below 0) rather than clipped, so the map stays invertible. decode accepts any vector, e.g. a
network's output: (cos, sin) pairs need not have unit norm (atan2 reads the direction), and a
negative a or b is clamped to 0.
"""

from __future__ import annotations

import numpy as np

from .curve import CurveParams

ENCODING_NAMES = (
    "x0", "y0", "cos_theta", "sin_theta", "a", "cos_psi", "sin_psi", "b", "cos_phi", "sin_phi",
)  # fmt: skip
DIM = len(ENCODING_NAMES)


def _diag(size: tuple[int, int]) -> float:
    w, h = size
    if w <= 0 or h <= 0:
        raise ValueError(f"image size must be positive, got {size}")
    return float(np.hypot(w, h))


def encode(params: CurveParams, size: tuple[int, int], a_max_frac: float = 1.0, b_max_frac: float = 1.0) -> np.ndarray:
    """CurveParams -> (10,) float64 in [0, 1] (within the module's bounds), named by ENCODING_NAMES."""
    w, h = size
    d = _diag(size)
    return np.array(
        [
            params.x0 / w,
            params.y0 / h,
            0.5 * (np.cos(params.theta) + 1.0),
            0.5 * (np.sin(params.theta) + 1.0),
            params.a / (a_max_frac * d),
            0.5 * (np.cos(params.psi) + 1.0),
            0.5 * (np.sin(params.psi) + 1.0),
            params.b / (b_max_frac * d),
            0.5 * (np.cos(params.phi) + 1.0),
            0.5 * (np.sin(params.phi) + 1.0),
        ],
        dtype=np.float64,
    )


def decode(vec: np.ndarray, size: tuple[int, int], a_max_frac: float = 1.0, b_max_frac: float = 1.0) -> CurveParams:
    """(10,) vector -> CurveParams; the inverse of encode on canonical params (module docstring)."""
    v = np.asarray(vec, dtype=np.float64).reshape(DIM)
    w, h = size
    d = _diag(size)
    ang = lambda c, s: float(np.arctan2(2.0 * s - 1.0, 2.0 * c - 1.0))  # noqa: E731
    return CurveParams(
        x0=float(v[0] * w),
        y0=float(v[1] * h),
        theta=ang(v[2], v[3]),
        a=float(max(v[4], 0.0) * a_max_frac * d),
        psi=ang(v[5], v[6]),
        b=float(max(v[7], 0.0) * b_max_frac * d),
        phi=ang(v[8], v[9]),
    )

