"""Options that make synthetic clips behave like real egocentric footage (spec.Realism), the
named presets, and the pieces that realise them: the head-shake waves added to a camera path,
the per-clip image effects (spec.Effects: shutter, exposure drift, JPEG) and the functions that
apply those effects to a rendered frame. Which real failure each option reproduces is written
on spec.Realism.

Every random number here comes from the generator the caller passes, which sample.random_spec
derives apart from the clip's own one: with all options off nothing is drawn and a seed gives
today's clips exactly.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from .spec import CameraPath, Channel, Effects, Realism, Wave

PRESETS: dict[str, Realism] = {
    "easy": Realism(),
    # strengths measured on real EPIC-KITCHENS clips at 10 fps, 456x256
    "realistic": Realism(motion_px=25.0, motion_blur=True, shutter=0.5, occlude=0.35, exposure=0.3, jpeg=40,
                         shake=3.0),
}
PRESET_FPS: dict[str, float] = {"realistic": 10.0}  # the rate the real failures were seen at
SHAKE_HZ = (2.5, 7.0)  # head jitter frequencies
EXPOSURE_HZ = (0.15, 0.6)  # auto-exposure reacts slowly
MAX_BLUR_SAMPLES = 32


def preset(name: str) -> Realism:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return PRESETS[name]


def _waves(rng: np.random.Generator, n: int, amp: float, f_lo: float, f_hi: float) -> tuple[Wave, ...]:
    return tuple(Wave(float(amp * rng.uniform(0.3, 0.6)), float(rng.uniform(f_lo, f_hi)),
                      float(rng.uniform(0.0, 2.0 * np.pi))) for _ in range(n))


def shake_waves(rng: np.random.Generator, shake_px: float, width: int, height: int
                ) -> tuple[tuple[Wave, ...], tuple[Wave, ...], tuple[Wave, ...]]:
    """(tx, ty, roll) jitter of about `shake_px` pixels at the image centre (the roll moves the
    corners by about as much)."""
    if shake_px <= 0:
        return (), (), ()
    half_diag = 0.5 * float(np.hypot(width, height))
    return (_waves(rng, 3, shake_px, *SHAKE_HZ), _waves(rng, 3, shake_px, *SHAKE_HZ),
            _waves(rng, 2, 0.5 * shake_px / half_diag, *SHAKE_HZ))


def with_shake(cam: CameraPath, waves: tuple[tuple[Wave, ...], tuple[Wave, ...], tuple[Wave, ...]]
               ) -> CameraPath:
    """The camera path plus the jitter waves: the ground-truth homographies are the path's, so
    they include the shake."""
    tx, ty, rot = waves
    if not (tx or ty or rot):
        return cam
    return replace(cam, tx=replace(cam.tx, waves=cam.tx.waves + tx), ty=replace(cam.ty, waves=cam.ty.waves + ty),
                   rot=replace(cam.rot, waves=cam.rot.waves + rot))


def draw_effects(rng: np.random.Generator, realism: Realism, duration_s: float) -> Effects:
    """The image effects of one clip: exposure drift (two slow waves and a drift of about
    `exposure` in log gain over the clip, a third as much in log gamma), shutter and JPEG."""
    gain, gamma = Channel(), Channel()
    e = realism.exposure
    if e > 0:
        span = max(duration_s, 1e-6)
        gain = Channel(_waves(rng, 2, 1.6 * e, *EXPOSURE_HZ), float(rng.uniform(-e, e) / span))
        gamma = Channel(_waves(rng, 1, 0.5 * e, *EXPOSURE_HZ), float(rng.uniform(-e, e) / (3.0 * span)))
    return Effects(shutter=realism.shutter if realism.motion_blur else 0.0, log_gain=gain, log_gamma=gamma,
                   jpeg_quality=int(realism.jpeg))


def blur_samples(displacement_px: float, shutter: float) -> int:
    """Sub-frame renders averaged for one frame: about one per pixel of smear."""
    return int(np.clip(np.ceil(displacement_px * shutter) + 1, 1, MAX_BLUR_SAMPLES))


def expose(img: np.ndarray, effects: Effects, t: float) -> np.ndarray:
    """(H, W, 3) float32 0..255 -> the same with the clip's gain and gamma at time t (a gain
    saturates at 255 like a sensor)."""
    if not (effects.log_gain.waves or effects.log_gain.drift or effects.log_gamma.waves
            or effects.log_gamma.drift):
        return img
    g = float(np.exp(effects.log_gain(t)))
    gamma = float(np.exp(effects.log_gamma(t)))
    x = np.clip(img * (g / 255.0), 0.0, 1.0)
    return (np.power(x, gamma) * 255.0).astype(np.float32)


def jpeg_roundtrip(img: np.ndarray, quality: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB through a JPEG encode / decode at `quality` (0: unchanged)."""
    if quality <= 0:
        return img
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if out is None:
        raise RuntimeError("JPEG decoding failed")
    return out[..., ::-1].copy()
