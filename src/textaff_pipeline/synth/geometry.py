"""Small 3x3 homogeneous transforms used by the synthetic renderer. Pure numpy.

Pixel convention (OpenCV's): pixel (x, y) has its centre at integer coordinates, x right, y down.
"""

from __future__ import annotations

import numpy as np


def translate(dx: float, dy: float) -> np.ndarray:  # (3, 3)
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def rotate(angle: float) -> np.ndarray:  # (3, 3); a positive angle turns clockwise on screen (y points down)
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def scale(sx: float, sy: float | None = None) -> np.ndarray:  # (3, 3)
    return np.diag([sx, sx if sy is None else sy, 1.0])


def normalize_h(h: np.ndarray) -> np.ndarray:
    """Scale a homography so that h[2, 2] == 1."""
    return h / h[2, 2]


def apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map points through a homography. h: (3, 3); pts: (N, 2) -> (N, 2)."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    q = pts @ h[:, :2].T + h[:, 2]  # (N, 3)
    return q[:, :2] / q[:, 2:3]


def rigid_motion(tau: float, c: np.ndarray, theta: float, b: float, phi: float) -> np.ndarray:
    """The paper's object motion at time tau in [0, 1]:
    p -> c + R(theta tau)(p - c) + b tau [cos phi, sin phi]. Returns (3, 3)."""
    shift = np.asarray(c, dtype=np.float64) + b * tau * np.array([np.cos(phi), np.sin(phi)])
    return translate(*shift) @ rotate(theta * tau) @ translate(-c[0], -c[1])
