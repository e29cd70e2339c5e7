"""The paper's trajectory model (section 3.1):

    f(t) = x0 + a (R(theta t) - E) [cos psi, sin psi]^T + b t [cos phi, sin phi]^T,  t in [0, 1]

x0 is the start point (pixels), a the rotation radius (pixels; the rotation centre sits at
x0 - a [cos psi, sin psi]), theta the total rotation angle over the window (radians), b the
translation length (pixels) and phi its direction (radians). Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PARAM_NAMES = ("x0", "y0", "theta", "a", "psi", "b", "phi")


@dataclass(frozen=True)
class CurveParams:
    x0: float
    y0: float
    theta: float
    a: float
    psi: float
    b: float
    phi: float

    def as_array(self) -> np.ndarray:  # (7,)
        return np.array([getattr(self, n) for n in PARAM_NAMES], dtype=np.float64)

    @classmethod
    def from_array(cls, p: np.ndarray) -> "CurveParams":
        return cls(*[float(v) for v in np.asarray(p, dtype=np.float64).reshape(7)])


def curve_points(params: CurveParams, t: np.ndarray) -> np.ndarray:
    """Evaluate f(t). t: (T,) -> (T, 2) pixels."""
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    ang = params.theta * t  # (T,)
    c, s = np.cos(ang), np.sin(ang)
    ux, uy = np.cos(params.psi), np.sin(params.psi)
    rx = (c - 1.0) * ux - s * uy  # (R(theta t) - E) u, x component
    ry = s * ux + (c - 1.0) * uy
    x = params.x0 + params.a * rx + params.b * t * np.cos(params.phi)
    y = params.y0 + params.a * ry + params.b * t * np.sin(params.phi)
    return np.stack([x, y], axis=1)
