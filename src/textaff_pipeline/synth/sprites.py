"""The moving layers of a synthetic clip as sprites: premultiplied RGBA pictures in their own
"units" (world pixels at scale 1), drawn at SUPERSAMPLE pixels per unit with analytic,
antialiased edges. The renderer places a sprite with a units -> world homography."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import scale, translate
from .spec import HandSpec, ObjectSpec, ToolSpec
from .textures import object_patch

SUPERSAMPLE = 2  # sprite pixels per unit


@dataclass(frozen=True)
class Sprite:
    rgba: np.ndarray  # (h, w, 4) float32: RGB premultiplied by alpha (0..255), alpha in [0, 1]
    to_units: np.ndarray  # (3, 3): sprite pixel -> units
    outline: np.ndarray  # (K, 2) units: a polygon that encloses the opaque part


def _grid(x0: float, x1: float, y0: float, y1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit coordinates of every sprite pixel centre over [x0, x1] x [y0, y1], and to_units."""
    nx = int(np.ceil((x1 - x0) * SUPERSAMPLE)) + 1
    ny = int(np.ceil((y1 - y0) * SUPERSAMPLE)) + 1
    xs = x0 + np.arange(nx) / SUPERSAMPLE
    ys = y0 + np.arange(ny) / SUPERSAMPLE
    xx, yy = np.meshgrid(xs, ys)  # (ny, nx) each
    return xx, yy, translate(x0, y0) @ scale(1.0 / SUPERSAMPLE)


def _coverage(signed_dist: np.ndarray) -> np.ndarray:
    """Antialiased coverage from a signed distance in units (negative inside)."""
    return np.clip(0.5 - signed_dist * SUPERSAMPLE, 0.0, 1.0)


def _capsule_sd(xx: np.ndarray, yy: np.ndarray, p: tuple[float, float], q: tuple[float, float],
                r: float) -> np.ndarray:
    px, py = p
    dx, dy = q[0] - px, q[1] - py
    u = np.clip(((xx - px) * dx + (yy - py) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
    return np.hypot(xx - px - u * dx, yy - py - u * dy) - r


def _ellipse_sd(xx: np.ndarray, yy: np.ndarray, c: tuple[float, float], ax: float, ay: float
                ) -> np.ndarray:
    rho = np.hypot((xx - c[0]) / ax, (yy - c[1]) / ay)
    return (rho - 1.0) * min(ax, ay)


def _box_sd(xx: np.ndarray, yy: np.ndarray, c: tuple[float, float], hw: float, hh: float,
            r: float = 0.0) -> np.ndarray:
    qx = np.abs(xx - c[0]) - (hw - r)
    qy = np.abs(yy - c[1]) - (hh - r)
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    return outside + np.minimum(np.maximum(qx, qy), 0.0) - r


def _smooth_noise(shape: tuple[int, int], sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean, unit-std low-pass noise. (h, w) float32."""
    n = rng.standard_normal(shape).astype(np.float32)
    blurred = cv2.GaussianBlur(n, (0, 0), sigma)
    return blurred / max(float(blurred.std()), 1e-6)


def _premultiply(rgb: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    rgba = np.empty(rgb.shape[:2] + (4,), dtype=np.float32)
    rgba[..., :3] = np.clip(rgb, 0, 255) * alpha[..., None]
    rgba[..., 3] = alpha
    return rgba


# ----------------------------------------------------------------------------- object

def object_sprite(spec: ObjectSpec) -> Sprite:
    """A textured patch, centred on its unit origin, with a darker rim like a physical edge."""
    w, h = spec.size
    xx, yy, to_units = _grid(-w / 2 - 1, w / 2 + 1, -h / 2 - 1, h / 2 + 1)
    if spec.shape == "ellipse":
        sd = _ellipse_sd(xx, yy, (0.0, 0.0), w / 2, h / 2)
        ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        # a polygon around the ellipse: vertices pushed out by 1/cos(pi/24) so edges enclose it
        k = 1.0 / np.cos(np.pi / 24) + 0.02
        outline = np.stack([k * w / 2 * np.cos(ang), k * h / 2 * np.sin(ang)], axis=1)
    elif spec.shape in ("rect", "rounded"):
        r = 0.22 * min(w, h) if spec.shape == "rounded" else 0.0
        sd = _box_sd(xx, yy, (0.0, 0.0), w / 2, h / 2, r)
        outline = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
    else:
        raise ValueError(f"unknown object shape {spec.shape!r} (rect | rounded | ellipse)")
    alpha = _coverage(sd)  # (ny, nx)
    ny, nx = alpha.shape
    patch = object_patch(spec.texture, nx, ny, spec.tex_zoom, spec.crop).astype(np.float32)
    rim = 0.62 + 0.38 * np.sqrt(np.clip(-sd / 3.5, 0.0, 1.0))  # (ny, nx)
    light = 1.0 + 0.06 * (-(xx / w) - (yy / h))
    return Sprite(_premultiply(patch * (rim * light)[..., None], alpha), to_units, outline)


# ----------------------------------------------------------------------------- hand
# Hand units: world pixels at HandSpec.scale == 1, fingers pointing up (-y), a right hand seen
# from above (thumb on the left).
_TIPS = ((-10.0, 3.0), (-2.0, 0.0), (6.0, 2.0), (13.5, 8.0))
_BASES = ((-10.5, 26.0), (-2.5, 25.0), (5.5, 25.0), (12.5, 27.0))
_FINGER_R = (4.3, 4.6, 4.3, 3.7)
_THUMB = ((-14.0, 42.0), (-26.0, 25.0), 5.2)
_PALM = ((0.5, 37.0), 18.5, 17.0)
_WRIST = ((1.0, 58.0), 13.0, 10.0)  # centre, half width, half height (flat bottom at y = 68)
HAND_EXTENT = (-34.0, 24.0, -8.0, 68.0)  # x0, x1, y0, y1 in units
FINGERTIP_ANCHOR = tuple(np.mean(np.array(_TIPS), axis=0))  # the point placed on the contact
PALM_CENTER = _PALM[0]
WRIST_POINTS = ((_WRIST[0][0] - _WRIST[1], 67.0), (_WRIST[0][0] + _WRIST[1], 67.0))


def hand_sprite(spec: HandSpec, seed: int) -> Sprite:
    """Palm ellipse, four finger capsules with nails, a thumb and a wrist stub, shaded so that
    each part looks rounded, lit from the top left, with faint skin-tone noise."""
    x0, x1, y0, y1 = HAND_EXTENT
    xx, yy, to_units = _grid(x0, x1, y0, y1)
    parts: list[tuple[np.ndarray, float]] = []  # (signed distance, radius for shading)
    for tip, base, r in zip(_TIPS, _BASES, _FINGER_R, strict=True):
        parts.append((_capsule_sd(xx, yy, tip, base, r), r))
    parts.append((_capsule_sd(xx, yy, _THUMB[0], _THUMB[1], _THUMB[2]), _THUMB[2]))
    parts.append((_ellipse_sd(xx, yy, _PALM[0], _PALM[1], _PALM[2]), 12.0))
    parts.append((_box_sd(xx, yy, _WRIST[0], _WRIST[1], _WRIST[2], 0.0), 9.0))
    sd = np.min(np.stack([p[0] for p in parts]), axis=0)  # (ny, nx) union
    height = np.max(np.stack([np.clip(-d / r, 0.0, 1.0) for d, r in parts]), axis=0)
    alpha = _coverage(sd)
    rng = np.random.default_rng(seed)
    noise = _smooth_noise(alpha.shape, 1.2, rng)
    shade = (0.74 + 0.26 * np.sqrt(height)) * (1.0 + 0.05 * (-(xx - x0) / (x1 - x0) - (yy - y0) / (y1 - y0)
                                                           + 1.0)) + 0.015 * noise
    rgb = np.asarray(spec.skin, dtype=np.float32)[None, None, :] * shade[..., None]
    nail_rgb = np.minimum(np.asarray(spec.skin, dtype=np.float32) * np.array([1.10, 1.02, 1.04]) + 14, 255)
    for tip, base in zip(_TIPS, _BASES, strict=True):
        d = np.array(base) - np.array(tip)
        c = np.array(tip) + 3.0 * d / np.linalg.norm(d)
        nail = _coverage(_ellipse_sd(xx, yy, (float(c[0]), float(c[1])), 2.6, 3.1))[..., None]
        rgb = rgb * (1 - 0.8 * nail) + 0.8 * nail * nail_rgb * shade[..., None]
    outline = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return Sprite(_premultiply(rgb, alpha), to_units, outline)


# ----------------------------------------------------------------------------- tool
# Tool units: the tip at the origin, the handle along +y, length ToolSpec.length.
_WOOD = np.array([128.0, 84.0, 50.0])
_METAL = np.array([186.0, 188.0, 192.0])
_PLASTIC = np.array([58.0, 58.0, 62.0])


def tool_sprite(spec: ToolSpec, seed: int) -> Sprite:
    """A knife (steel blade, wooden handle), a wooden spoon or a spatula (dark head, steel
    neck, wooden handle), shaded like a cylinder across its width, with wood grain."""
    length = spec.length
    xx, yy, to_units = _grid(-11.0, 11.0, -2.0, length + 2.0)
    rng = np.random.default_rng(seed)
    grain = _smooth_noise(xx.shape, 0.8, rng)
    grain = np.sin(xx * 1.9 + 1.5 * cv2.GaussianBlur(grain, (0, 0), 4.0) * 3.0) * 0.10
    pieces: list[tuple[np.ndarray, np.ndarray, float]] = []  # (signed dist, colour, half width)
    if spec.name == "knife":
        split = 0.55 * length
        hw = np.clip(4.5 * (yy + 0.5) / 10.0, 0.3, 4.5)
        blade = np.maximum(np.abs(xx) - hw, np.maximum(-yy, yy - split))
        pieces += [(blade, _METAL, 4.5),
                   (_box_sd(xx, yy, (0.0, (split + length) / 2), 4.0, (length - split) / 2, 1.5), _WOOD, 4.0)]
    elif spec.name == "spoon":
        pieces += [(_ellipse_sd(xx, yy, (0.0, 8.5), 7.0, 9.5), _WOOD, 7.0),
                   (_capsule_sd(xx, yy, (0.0, 14.0), (0.0, length - 3.0), 3.0), _WOOD, 3.0)]
    elif spec.name == "spatula":
        split = 0.45 * length
        pieces += [(_box_sd(xx, yy, (0.0, 9.0), 9.0, 9.0, 2.5), _PLASTIC, 9.0),
                   (_box_sd(xx, yy, (0.0, (18.0 + split) / 2), 2.0, (split - 18.0) / 2, 0.0), _METAL, 2.0),
                   (_box_sd(xx, yy, (0.0, (split + length) / 2), 3.6, (length - split) / 2, 1.5), _WOOD, 3.6)]
    else:
        raise ValueError(f"unknown tool {spec.name!r} (knife | spoon | spatula)")
    sds = np.stack([p[0] for p in pieces])  # (P, ny, nx)
    which = np.argmin(sds, axis=0)
    sd = np.min(sds, axis=0)
    rgb = np.zeros(xx.shape + (3,), dtype=np.float32)
    for i, (_, colour, half) in enumerate(pieces):
        sel = which == i
        across = np.clip(np.abs(xx) / half, 0.0, 1.0)
        shade = 0.78 + 0.22 * np.cos(0.5 * np.pi * across) + 0.1 * np.sign(-xx) * across
        tex = grain if colour is _WOOD else 0.25 * grain
        rgb[sel] = colour[None, :] * (shade + tex)[sel][:, None]
    outline = np.array([[-11.0, -2.0], [11.0, -2.0], [11.0, length + 2.0], [-11.0, length + 2.0]])
    return Sprite(_premultiply(rgb, _coverage(sd)), to_units, outline)
