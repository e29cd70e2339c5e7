"""Real footage shipped in tests/data/real/ (each folder holds its licence and a SOURCE.md),
loaded for the tests and for benchmarks/real_chain.py, and the ruler both use: the reprojection
error of a homography measured independently of the estimator.

The ruler (`background_residual`): frame k is warped into F_obs by the homography under test,
and dense optical flow (OpenCV's DIS, medium preset) is computed from F_obs to the warped frame;
over the pixels that should follow the homography (inside the warped image, away from its
edge, outside the excluded regions) the flow is the residual motion the homography left
unexplained. Its median is the figure, in pixels of the frames (456x256). The estimator under
test uses sparse Lucas-Kanade on Shi-Tomasi corners and MAGSAC; DIS is a dense, patch-based
inverse-search flow with variational refinement, so it shares none of that code.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from textaff_pipeline.config import HomographyConfig
from textaff_pipeline.types import Box
from textaff_pipeline.vision.chain import ChainResult, build_chain
from textaff_pipeline.vision.masks import boxes_mask

REAL = Path(__file__).resolve().parent / "data" / "real"
APPLE = REAL / "cotracker_apple"
P28 = REAL / "epic_P28_101"
HOA = REAL / "epic_hoa_P01_09_f13404"

SIZE = (456, 256)  # (W, H) of every frame here, the pipeline's default frames.width x height
APPLE_OBS = list(range(0, 21, 2))  # 2 s at 5 fps (frames.fps): F_obs = frame 0, F_inter = frame 20
APPLE_TRACK = list(range(21, 31))  # the second after F_inter, at the clip's 10 fps
EDGE_PX = 4  # pixels of the warped image's edge left out of the ruler (interpolated from outside)
APPLE_MARGIN_PX = 7  # the apple regions are grown by this before they are left out


@dataclass
class Clip:
    """Frames of one real clip laid out as the homography stage gets them."""

    grays: list[np.ndarray]  # (H, W) uint8, positions 0..n-1
    masks: list[np.ndarray | None]  # the stage's feature masks (moving boxes cut out), or None
    exclude: list[np.ndarray]  # (H, W) bool per position: pixels that do not follow the camera
    i_obs: int
    i_inter: int
    i_end: int
    names: list[str]  # which source frame each position is

    def chain(self, cfg: HomographyConfig | None = None) -> ChainResult:
        """The stage's chain (vision.chain.build_chain) with the default config."""
        return build_chain(self.grays, self.masks, self.i_obs, self.i_inter, self.i_end,
                           cfg or HomographyConfig())


def decode(path: Path) -> list[np.ndarray]:
    """Every frame of a video as (H, W, 3) uint8 BGR, in order (PyAV)."""
    import av

    with av.open(str(path)) as c:
        return [f.to_ndarray(format="bgr24") for f in c.decode(video=0)]


def stage_mask(box: Box | None, cfg: HomographyConfig) -> np.ndarray | None:
    """The homography stage's feature mask for one frame whose only moving thing is `box`
    (stages/homography.py: boxes_mask(shape, moving boxes, mask_pad), None when no box)."""
    if box is None:
        return None
    return boxes_mask((SIZE[1], SIZE[0]), [box], cfg.mask_pad)


def apple_boxes() -> list[Box]:
    return [Box(*map(float, b)) for b in json.loads((APPLE / "apple_boxes.json").read_text())["boxes"]]


def apple_mask0() -> np.ndarray:
    """(H, W) bool: the apple in frame 0 (the CoTracker asset's mask, resized)."""
    return cv2.imread(str(APPLE / "apple_mask_456x256.png"), cv2.IMREAD_GRAYSCALE) > 127


def apple_clip(cfg: HomographyConfig | None = None) -> Clip:
    """The apple clip as a pipeline clip: 11 observation frames at 5 fps (F_obs = frame 0,
    F_inter = frame 20), then 10 tracking frames; the apple (its box, the one moving object)
    masked out of the correspondences the way the stage masks a moving box."""
    cfg = cfg or HomographyConfig()
    frames = decode(APPLE / "apple_456x256.mp4")
    boxes = apple_boxes()
    idx = APPLE_OBS + APPLE_TRACK
    grow = np.ones((2 * APPLE_MARGIN_PX + 1,) * 2, np.uint8)
    exclude = [boxes_mask((SIZE[1], SIZE[0]), [boxes[i]], APPLE_MARGIN_PX) == 0 for i in idx]
    exclude[0] = exclude[0] | (cv2.dilate(apple_mask0().astype(np.uint8), grow) > 0)
    return Clip(
        grays=[cv2.cvtColor(frames[i], cv2.COLOR_BGR2GRAY) for i in idx],
        masks=[stage_mask(boxes[i], cfg) for i in idx],
        exclude=exclude,
        i_obs=0, i_inter=len(APPLE_OBS) - 1, i_end=len(idx) - 1,
        names=[f"frame {i}" for i in idx],
    )


def p28_clip(cfg: HomographyConfig | None = None) -> Clip:
    """The 8 P28_101 frames (10 fps) as one clip, F_obs the first, F_inter the last; the
    wearer's hand (last two frames, boxes drawn by hand) masked out as the stage masks a hand."""
    cfg = cfg or HomographyConfig()
    files = sorted((P28 / "frames").glob("frame_*.jpg"))
    hands = {k: Box(*map(float, b)) for k, b in json.loads((P28 / "hands.json").read_text())["hands"].items()}
    boxes = [hands.get(f.name) for f in files]
    return Clip(
        grays=[cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files],
        masks=[stage_mask(b, cfg) for b in boxes],
        exclude=[np.zeros((SIZE[1], SIZE[0]), bool) if b is None else
                 boxes_mask((SIZE[1], SIZE[0]), [b], cfg.mask_pad) == 0 for b in boxes],
        i_obs=0, i_inter=len(files) - 1, i_end=len(files) - 1,
        names=[f.name for f in files],
    )


def background_residual(gray_obs: np.ndarray, gray_k: np.ndarray, H: np.ndarray,
                        exclude_obs: np.ndarray | None = None, exclude_k: np.ndarray | None = None
                        ) -> float:
    """Median residual motion (px) between F_obs and frame k warped into it by H (k -> obs),
    over the pixels inside the warped frame (EDGE_PX from its edge) outside exclude_obs (pixels
    of F_obs) and exclude_k (pixels of frame k, carried by H). Images (H, W) uint8; masks
    (H, W) bool."""
    h, w = gray_obs.shape
    H = np.asarray(H, dtype=np.float64)
    warped = cv2.warpPerspective(gray_k, H, (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
    keep_k = np.full((h, w), 255, np.uint8) if exclude_k is None else np.where(exclude_k, 0, 255).astype(np.uint8)
    valid = cv2.warpPerspective(keep_k, H, (w, h), flags=cv2.INTER_NEAREST, borderValue=0)
    valid = cv2.erode(valid, np.ones((2 * EDGE_PX + 1,) * 2, np.uint8)) > 0
    if exclude_obs is not None:
        valid &= ~exclude_obs
    if not valid.any():
        return float("inf")
    flow = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(gray_obs, warped, None)  # (H, W, 2)
    return float(np.median(np.linalg.norm(flow[valid], axis=1)))


def clip_residual(clip: Clip, k: int, H: np.ndarray) -> float:
    """background_residual of position k of a clip under H (position k -> F_obs)."""
    return background_residual(clip.grays[clip.i_obs], clip.grays[k], H,
                               clip.exclude[clip.i_obs], clip.exclude[k])
