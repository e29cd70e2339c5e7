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


def wrap_angle(x: float) -> float:
    """An angle wrapped into (-pi, pi] (the range of atan2)."""
    return float(np.pi - np.mod(np.pi - float(x), 2.0 * np.pi))


def rotation_extent(params: CurveParams) -> float:
    """Largest displacement the rotation term a (R(theta t) - E) u reaches over t in [0, 1]
    (pixels): 2 |a| sin(min(|theta|, pi) / 2)."""
    return float(2.0 * abs(params.a) * np.sin(min(abs(params.theta), np.pi) / 2.0))


def canonical(params: CurveParams, eps_px: float = 1e-9) -> CurveParams:
    """The canonical form of a curve (the same f(t) for t in [0, 1]):

    - a >= 0 and b >= 0: (a, psi) and (-a, psi + pi) give the same rotation term, and
      (b, phi) and (-b, phi + pi) the same translation;
    - psi and phi wrapped into (-pi, pi];
    - no rotation (theta = 0 or a = 0, i.e. a rotation term under eps_px over the window):
      theta = a = psi = 0 (a and psi are then unidentifiable);
    - no translation (b under eps_px): b = phi = 0.
    theta keeps its sign (the turning direction) and is not wrapped: theta and theta + 2 pi are
    different curves. The fit keeps theta in (-pi, pi].
    """
    x0, y0, theta, a, psi, b, phi = params.as_array()
    if a < 0:
        a, psi = -a, psi + np.pi
    if b < 0:
        b, phi = -b, phi + np.pi
    if rotation_extent(CurveParams(x0, y0, theta, a, psi, b, phi)) <= eps_px:
        theta, a, psi = 0.0, 0.0, 0.0
    if b <= eps_px:
        b, phi = 0.0, 0.0
    return CurveParams(float(x0), float(y0), float(theta), float(a), wrap_angle(psi), float(b), wrap_angle(phi))
