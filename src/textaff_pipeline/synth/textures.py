"""Photo textures for the synthetic scenes: images that scikit-image ships inside its wheel
(no download), tinted when they are grey, and a textureless wall for failure-path tests."""

from __future__ import annotations

import functools

import cv2
import numpy as np

# Images bundled in the scikit-image wheel (skimage/data/*.png|jpg): they load with no network.
# Others in skimage.data (e.g. brain, kidney, lily) are fetched through pooch: never used here.
_BUNDLED = ("astronaut", "coffee", "chelsea", "rocket", "camera", "brick", "grass", "gravel",
            "coins", "immunohistochemistry", "retina", "hubble_deep_field", "moon")
# RGB multipliers for the grey images, so that they read as surfaces (brick wall, lawn, ...).
_TINT = {"brick": (0.95, 0.62, 0.50), "grass": (0.62, 0.85, 0.50), "gravel": (0.92, 0.86, 0.74),
         "camera": (1.0, 0.97, 0.92), "coins": (0.95, 0.90, 0.80), "moon": (0.85, 0.88, 0.95)}

SCENE_TEXTURES = ("astronaut", "coffee", "chelsea", "rocket", "camera", "brick", "grass", "gravel",
                  "coins")
OBJECT_TEXTURES = ("immunohistochemistry", "retina", "astronaut", "coffee", "chelsea", "rocket",
                   "brick", "gravel", "grass", "camera")
TEXTURELESS = "textureless"


@functools.cache
def load_texture(name: str) -> np.ndarray:
    """A bundled scikit-image photo as (H, W, 3) uint8 RGB (read-only, cached)."""
    if name not in _BUNDLED:
        raise ValueError(f"unknown texture {name!r}; bundled ones: {', '.join(_BUNDLED)}")
    import skimage.data

    img = np.asarray(getattr(skimage.data, name)())
    if img.ndim == 2:
        tint = np.asarray(_TINT.get(name, (1.0, 1.0, 1.0)), dtype=np.float32)
        img = np.clip(img[..., None].astype(np.float32) * tint, 0, 255).astype(np.uint8)
    img = np.ascontiguousarray(img[..., :3])
    img.setflags(write=False)
    return img


def _cover(img: np.ndarray, w: int, h: int, zoom: float, crop: tuple[float, float]) -> np.ndarray:
    """Resize `img` (keeping its aspect) to cover (w, h) times `zoom`, then cut a (w, h) window
    at fractional position `crop`. (h, w, 3) uint8."""
    ih, iw = img.shape[:2]
    f = max(w / iw, h / ih) * max(1.0, zoom)
    nw, nh = max(w, int(np.ceil(iw * f))), max(h, int(np.ceil(ih * f)))
    interp = cv2.INTER_AREA if f < 1.0 else cv2.INTER_CUBIC
    big = cv2.resize(img, (nw, nh), interpolation=interp)
    x0 = int(round(np.clip(crop[0], 0.0, 1.0) * (nw - w)))
    y0 = int(round(np.clip(crop[1], 0.0, 1.0) * (nh - h)))
    return np.ascontiguousarray(big[y0:y0 + h, x0:x0 + w])


def textureless_wall(w: int, h: int, seed: int) -> np.ndarray:
    """A flat painted wall: one colour under smooth, noise-free shading. (h, w, 3) uint8."""
    rng = np.random.default_rng(seed)
    base = np.array([rng.uniform(170, 215), rng.uniform(160, 205), rng.uniform(145, 190)])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = xx / max(w - 1, 1) - 0.5, yy / max(h - 1, 1) - 0.5
    gx, gy = rng.uniform(-0.12, 0.12, size=2)
    shade = 1.0 + gx * u + gy * v - 0.18 * (u * u + v * v)  # (h, w) light falls off to the sides
    return np.clip(base[None, None, :] * shade[..., None], 0, 255).astype(np.uint8)


def scene_canvas(name: str, w: int, h: int, zoom: float, crop: tuple[float, float], flip: bool,
                 seed: int) -> np.ndarray:
    """The world plane's picture, (h, w, 3) uint8 RGB."""
    if name == TEXTURELESS:
        return textureless_wall(w, h, seed)
    out = _cover(load_texture(name), w, h, zoom, crop)
    return np.ascontiguousarray(out[:, ::-1]) if flip else out


def object_patch(name: str, w: int, h: int, zoom: float, crop: tuple[float, float]) -> np.ndarray:
    """A (h, w, 3) uint8 RGB patch cut from a photo resampled by `zoom` (relative to the size
    that just covers (w, h) * 2.5, so the patch holds detail rather than one flat region)."""
    img = load_texture(name)
    ih, iw = img.shape[:2]
    f = max(2.5 * w / iw, 2.5 * h / ih) * zoom
    f = max(f, w / iw, h / ih)
    nw, nh = max(w, int(np.ceil(iw * f))), max(h, int(np.ceil(ih * f)))
    big = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA if f < 1.0 else cv2.INTER_CUBIC)
    x0 = int(round(np.clip(crop[0], 0.0, 1.0) * (nw - w)))
    y0 = int(round(np.clip(crop[1], 0.0, 1.0) * (nh - h)))
    return np.ascontiguousarray(big[y0:y0 + h, x0:x0 + w])
