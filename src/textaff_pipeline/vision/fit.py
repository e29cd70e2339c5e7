"""Fitting the paper's trajectory model (vision/curve.py) to a tracked path.

    f(t) = x0 + a (R(theta t) - E) [cos psi, sin psi]^T + b t [cos phi, sin phi]^T

Choices (documented here because they shape the labels):
- x0 is free, not pinned to the first point: the first tracked point carries the same noise as
  the others, and a free x0 lets the robust loss discount it when it is an outlier.
- The translation is optimised as the vector B = b [cos phi, sin phi] (linear in f, no
  singularity at b = 0, so pure rotations are fitted exactly); the rotation in polar form
  (a, psi) with 0 <= a <= a_max_frac x image diagonal, so a nearly straight path cannot send the
  radius to infinity; theta is kept in (-pi, pi] (at most half a turn each way in the window).
  B's components are boxed to +-b_max_frac x diagonal (inactive for paths inside the image).
- Starts: for fixed theta the model is linear in (x0, a u, B), so the best theta values of a
  profile over a seeded, jittered grid (closed-form least squares per grid value) give the
  `n_starts` starts; each is refined by scipy's robust least squares (cfg.loss, cfg.f_scale_px).
- Degenerate paths: the translation-only model (theta = a = 0) is also fitted and is chosen
  when the rotation does not pay for its three extra parameters by BIC (robust cost in units of
  a robust noise scale, the MAD of the full model's residuals floored at cfg.noise_floor_px so
  exact fits compare sensibly). That settles theta = 0, where a and psi are unidentifiable, and
  keeps noise on a straight path from being fitted as a wide, slight arc.
- The rotation must also be visible: the full curve must leave the translation-only curve by at
  least cfg.min_rotation_frac x image diagonal (1 px at 456x256) somewhere in the window, else the
  translation is kept. On clean tracks the BIC alone keeps sub-pixel "rotations" (theta near
  +-pi with a of a tenth of a pixel on a straight push), whose theta, a and psi are noise: the
  same path then has wildly different parameters from clip to clip, which a model trained on the
  parameters cannot learn.
- Output is canonical (curve.canonical): a >= 0, b >= 0, psi and phi in (-pi, pi], a = theta =
  psi = 0 without rotation and b = phi = 0 without translation. (a, psi) and (-a, psi + pi)
  are the same curve; the canonical form picks a >= 0.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ..config import FitConfig
from .curve import CurveParams, canonical, curve_points

log = logging.getLogger(__name__)

THETA_LO = -np.pi + 1e-9  # theta in (-pi, pi]: -pi and pi are opposite half turns
THETA_HI = np.pi


@dataclass(frozen=True)
class FitResult:
    params: CurveParams  # canonical
    rmse: float  # px, RMS distance between f(t_i) and the points
    success: bool
    n_points: int  # finite points used
    model: str = "full"  # "full" (rotation + translation) | "translation" | "none"
    robust_rms: float = float("nan")  # px, sqrt(2 cost / n) of the robust loss (= rmse without outliers)
    message: str = ""


# ----------------------------------------------------------------------------- model pieces

def _full_residual(q: np.ndarray, t: np.ndarray, P: np.ndarray) -> np.ndarray:
    """q = (x0, y0, theta, a, psi, Bx, By); t (T,), P (T, 2) -> (2T,) residuals (x then y)."""
    x0, y0, th, a, psi, bx, by = q
    c, s = np.cos(th * t), np.sin(th * t)
    ux, uy = np.cos(psi), np.sin(psi)
    fx = x0 + a * ((c - 1.0) * ux - s * uy) + bx * t
    fy = y0 + a * (s * ux + (c - 1.0) * uy) + by * t
    return np.concatenate([fx - P[:, 0], fy - P[:, 1]])


def _full_jac(q: np.ndarray, t: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(2T, 7) Jacobian of _full_residual."""
    _, _, th, a, psi, _, _ = q
    c, s = np.cos(th * t), np.sin(th * t)
    ux, uy = np.cos(psi), np.sin(psi)
    T = t.shape[0]
    J = np.zeros((2 * T, 7))
    J[:T, 0] = 1.0
    J[T:, 1] = 1.0
    J[:T, 2] = a * t * (-s * ux - c * uy)
    J[T:, 2] = a * t * (c * ux - s * uy)
    J[:T, 3] = (c - 1.0) * ux - s * uy
    J[T:, 3] = s * ux + (c - 1.0) * uy
    J[:T, 4] = a * (-(c - 1.0) * uy - s * ux)
    J[T:, 4] = a * ((c - 1.0) * ux - s * uy)
    J[:T, 5] = t
    J[T:, 6] = t
    return J


def _trans_residual(q: np.ndarray, t: np.ndarray, P: np.ndarray) -> np.ndarray:
    """q = (x0, y0, Bx, By) -> (2T,)"""
    return np.concatenate([q[0] + q[2] * t - P[:, 0], q[1] + q[3] * t - P[:, 1]])


def _trans_jac(q: np.ndarray, t: np.ndarray, P: np.ndarray) -> np.ndarray:
    T = t.shape[0]
    J = np.zeros((2 * T, 4))
    J[:T, 0] = 1.0
    J[T:, 1] = 1.0
    J[:T, 2] = t
    J[T:, 3] = t
    return J


def _design(thetas: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear design of f for fixed theta: unknowns z = (x0, y0, rx, ry, Bx, By) with r = a u.
    thetas (G,), t (T,) -> (G, 2T, 6)"""
    G, T = thetas.shape[0], t.shape[0]
    ang = thetas[:, None] * t[None, :]  # (G, T)
    c1, s = np.cos(ang) - 1.0, np.sin(ang)
    A = np.zeros((G, 2 * T, 6))
    A[:, :T, 0] = 1.0
    A[:, T:, 1] = 1.0
    A[:, :T, 2] = c1
    A[:, :T, 3] = -s
    A[:, T:, 2] = s
    A[:, T:, 3] = c1
    A[:, :T, 4] = t
    A[:, T:, 5] = t
    return A


# rho(z) of scipy's robust losses (z = r^2 / f_scale^2) and their derivatives (the IRLS weights)
_RHO = {
    "linear": (lambda z: z, lambda z: np.ones_like(z)),
    "soft_l1": (lambda z: 2.0 * (np.sqrt(1.0 + z) - 1.0), lambda z: 1.0 / np.sqrt(1.0 + z)),
    "huber": (lambda z: np.where(z <= 1.0, z, 2.0 * np.sqrt(z) - 1.0),
              lambda z: np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0)))),
    "cauchy": (lambda z: np.log1p(z), lambda z: 1.0 / (1.0 + z)),
    "arctan": (lambda z: np.arctan(z), lambda z: 1.0 / (1.0 + z * z)),
}  # fmt: skip
_IRLS_ITERS = 12


def _profile(
    thetas: np.ndarray, t: np.ndarray, P: np.ndarray, loss: str, f_scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Robust profile over theta: for each fixed theta the model is linear in z = (x0, y0, a u, B),
    so iteratively reweighted least squares gives its robust optimum (the global one for the
    convex losses linear / soft_l1 / huber; the first iterations use soft_l1 weights so the
    redescending losses start near it). thetas (G,) -> (z (G, 6), robust cost (G,))."""
    A = _design(thetas, t)  # (G, 2T, 6)
    y = np.concatenate([P[:, 0], P[:, 1]])  # (2T,)
    rho, drho = _RHO[loss]
    w = np.ones((thetas.shape[0], y.shape[0]))  # (G, 2T)
    ridge = 1e-9 * np.eye(6)  # theta ~ 0 leaves (a u) unidentifiable: pick the smallest
    z = np.zeros((thetas.shape[0], 6))
    for it in range(_IRLS_ITERS + 1):
        Aw = A * w[:, :, None]
        rhs = np.einsum("gki,k->gi", Aw, y)[:, :, None]  # (G, 6, 1)
        z = np.linalg.solve(np.einsum("gki,gkj->gij", Aw, A) + ridge, rhs)[:, :, 0]  # (G, 6)
        r = np.einsum("gij,gj->gi", A, z) - y  # (G, 2T)
        zz = (r / f_scale) ** 2
        w = (_RHO["soft_l1"][1] if it < _IRLS_ITERS // 3 else drho)(zz)
    cost = 0.5 * f_scale**2 * np.sum(rho(zz), axis=1)
    return z, cost


def _starts(t: np.ndarray, P: np.ndarray, cfg: FitConfig, rng: np.random.Generator) -> list[np.ndarray]:
    """Starts (x0, y0, theta, a, psi, Bx, By) at the best local minima of the robust profile
    over a seeded, jittered theta grid."""
    n_starts = max(1, cfg.n_starts)
    G = max(8 * n_starts, 64)
    step = (THETA_HI - THETA_LO) / G
    grid = THETA_LO + step * (np.arange(G) + 0.5 + rng.uniform(-0.45, 0.45, size=G))  # (G,)
    z, cost = _profile(grid, t, P, cfg.loss, cfg.f_scale_px)
    is_min = np.ones(G, dtype=bool)
    is_min[1:] &= cost[1:] <= cost[:-1]
    is_min[:-1] &= cost[:-1] <= cost[1:]
    order = np.argsort(cost, kind="stable")
    picked = [int(g) for g in order if is_min[g]][:n_starts]
    picked += [int(g) for g in order if g not in picked][: max(0, n_starts - len(picked))]
    out = []
    for g in picked:
        x0, y0, rx, ry, bx, by = z[g]
        out.append(np.array([x0, y0, grid[g], np.hypot(rx, ry), np.arctan2(ry, rx), bx, by]))
    return out


def _params(q: np.ndarray) -> CurveParams:
    """CurveParams of an optimiser vector: full (x0, y0, theta, a, psi, Bx, By) or translation
    only (x0, y0, Bx, By)."""
    x0, y0, th, a, psi, bx, by = q if len(q) == 7 else (q[0], q[1], 0.0, 0.0, 0.0, q[2], q[3])
    return CurveParams(float(x0), float(y0), float(th), float(a), float(psi), float(np.hypot(bx, by)),
                       float(np.arctan2(by, bx)))


def _robust_rms(cost: float, n_res: int) -> float:
    return float(np.sqrt(2.0 * max(cost, 0.0) / max(n_res, 1)))


def _rotation_pays(cost_full: float, cost_trans: float, resid_full: np.ndarray, floor_px: float) -> bool:
    """BIC with the noise scale estimated robustly: sigma = 1.4826 MAD of the full model's
    residuals (floored at floor_px); the rotation's 3 extra parameters must lower the robust
    cost (which is 0.5 sum r^2 for inliers) by more than 0.5 sigma^2 * 3 log(n_res)."""
    n_res = resid_full.shape[0]
    sigma = max(1.4826 * float(np.median(np.abs(resid_full))), floor_px)
    return 2.0 * (cost_trans - cost_full) / sigma**2 > 3.0 * np.log(n_res)


# ----------------------------------------------------------------------------- the fit

def fit_curve(
    t: np.ndarray,
    pts: np.ndarray,
    cfg: FitConfig,
    seed: int,
    *,
    size: tuple[int, int] | None = None,
) -> FitResult:
    """Robust least-squares fit of f(t) to a path. t: (T,) in [0, 1]; pts: (T, 2) pixels.

    size: (w, h) of the image the points are in; its diagonal scales the bounds on a and b
    (pass it: the encoding uses the same diagonal). Without it the diagonal of the smallest
    origin-anchored image holding the points stands in (a tighter bound). Non-finite points are
    dropped. Fewer than 4 points (or fewer than 3 distinct times) get the translation-only
    model; fewer than 2 cannot be fitted (success False)."""
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    P = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    if t.shape[0] != P.shape[0]:
        raise ValueError(f"t has {t.shape[0]} entries but pts has {P.shape[0]} rows")
    keep = np.isfinite(t) & np.all(np.isfinite(P), axis=1)
    t, P = t[keep], P[keep]
    n = int(t.shape[0])
    if n < 2 or np.unique(t).shape[0] < 2:
        p0 = P[0] if n else np.zeros(2)
        params = CurveParams(float(p0[0]), float(p0[1]), 0.0, 0.0, 0.0, 0.0, 0.0)
        return FitResult(params, float("nan"), False, n, "none", message=f"{n} usable points: nothing to fit")

    if size is not None:
        diag = float(np.hypot(size[0], size[1]))
    else:
        diag = float(np.hypot(max(P[:, 0].max(), 0.0) + 1.0, max(P[:, 1].max(), 0.0) + 1.0))
    a_max, b_max = cfg.a_max_frac * diag, cfg.b_max_frac * diag
    opts = dict(loss=cfg.loss, f_scale=cfg.f_scale_px, method="trf", x_scale="jac",
                ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=cfg.max_nfev)  # fmt: skip
    n_res = 2 * n

    # translation only: x0 + t B
    A = _design(np.zeros(1), t)[0][:, [0, 1, 4, 5]]  # (2T, 4)
    q_t0 = np.linalg.lstsq(A, np.concatenate([P[:, 0], P[:, 1]]), rcond=None)[0]
    q_t0[2:] = np.clip(q_t0[2:], -b_max * (1 - 1e-9), b_max * (1 - 1e-9))
    hi_t = np.array([np.inf, np.inf, b_max, b_max])
    tr = least_squares(_trans_residual, q_t0, jac=_trans_jac, bounds=(-hi_t, hi_t), args=(t, P), **opts)
    best_model, best_q, best_cost, best_status = "translation", tr.x, float(tr.cost), int(tr.status)

    if n >= 4 and np.unique(t).shape[0] >= 3:
        rng = np.random.default_rng(seed)
        lo = np.array([-np.inf, -np.inf, THETA_LO, 0.0, -np.inf, -b_max, -b_max])
        hi = np.array([np.inf, np.inf, THETA_HI, a_max, np.inf, b_max, b_max])
        full = None
        margin = 1e-9 * np.minimum(hi - lo, 1.0)
        for q0 in _starts(t, P, cfg, rng):
            r = least_squares(_full_residual, np.clip(q0, lo + margin, hi - margin), jac=_full_jac,
                              bounds=(lo, hi), args=(t, P), **opts)  # fmt: skip
            if full is None or r.cost < full.cost:
                full = r
        assert full is not None
        tt = np.linspace(0.0, 1.0, 33)
        apart = float(np.max(np.linalg.norm(curve_points(_params(full.x), tt) - curve_points(_params(tr.x), tt),
                                            axis=1)))
        if apart >= cfg.min_rotation_frac * diag and _rotation_pays(float(full.cost), float(tr.cost), full.fun,
                                                                    cfg.noise_floor_px):
            best_model, best_q, best_cost, best_status = "full", full.x, float(full.cost), int(full.status)

    params = canonical(_params(best_q))
    d = curve_points(params, t) - P  # (T, 2)
    rmse = float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
    # status 0 = the evaluation budget ran out, which happens on flat valleys (a near its bound,
    # small theta) after the cost has settled; only an improper or non-finite result fails
    ok = best_status >= 0 and bool(np.all(np.isfinite(params.as_array()))) and np.isfinite(rmse)
    msg = "" if best_status > 0 else f"stopped after max_nfev={cfg.max_nfev} evaluations"
    if not ok:
        msg = "the optimiser returned no finite solution"
    return FitResult(params, rmse, ok, n, best_model, _robust_rms(best_cost, n_res), msg)
