"""Everything that defines one synthetic clip, as frozen dataclasses: a `ClipSpec` renders to
the same pixels and the same ground truth every time (`render.render_clip`).

World coordinates are the pixels of the clip's F_obs frame: the camera maps the world plane to
frame k by `CameraPath.world_to_frame(t_k, t_obs)`, which is the identity at t_obs. Lengths in
the world are F_obs pixels; angles are radians, positive = clockwise on screen (y down).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import normalize_h, rotate, scale, translate


@dataclass(frozen=True)
class Wave:
    """amp * sin(2 pi freq_hz t + phase)."""

    amp: float
    freq_hz: float
    phase: float


@dataclass(frozen=True)
class Channel:
    """One camera parameter over time: drift * t + the sum of its waves (t in seconds)."""

    waves: tuple[Wave, ...] = ()
    drift: float = 0.0

    def __call__(self, t: float) -> float:
        v = self.drift * t
        for w in self.waves:
            v += w.amp * np.sin(2.0 * np.pi * w.freq_hz * t + w.phase)
        return float(v)


@dataclass(frozen=True)
class CameraPath:
    """A smooth homography path: Q(t) = T(c + d(t)) R(rot(t)) S(exp(zoom(t))) P(g(t)) T(-c),
    with c the image centre, d the translation (px), P the mild perspective
    [[1,0,0],[0,1,0],[gx,gy,1]] (gx, gy in 1/px)."""

    center: tuple[float, float]
    tx: Channel = field(default_factory=Channel)
    ty: Channel = field(default_factory=Channel)
    rot: Channel = field(default_factory=Channel)
    log_zoom: Channel = field(default_factory=Channel)
    gx: Channel = field(default_factory=Channel)
    gy: Channel = field(default_factory=Channel)

    def q(self, t: float) -> np.ndarray:  # (3, 3)
        cx, cy = self.center
        persp = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [self.gx(t), self.gy(t), 1.0]])
        return (translate(cx + self.tx(t), cy + self.ty(t)) @ rotate(self.rot(t))
                @ scale(float(np.exp(self.log_zoom(t)))) @ persp @ translate(-cx, -cy))

    def world_to_frame(self, t: float, t_obs: float) -> np.ndarray:
        """(3, 3) homography from world (= F_obs pixels) to the pixels of the frame at time t."""
        return normalize_h(self.q(t) @ np.linalg.inv(self.q(t_obs)))


@dataclass(frozen=True)
class ObjectSpec:
    """The manipulated object: a textured patch lying on the world plane until t_inter."""

    texture: str  # a name from textures.OBJECT_TEXTURES
    crop: tuple[float, float]  # where the patch is cut from the texture, fractions in [0, 1]
    tex_zoom: float  # texture resampling factor before cutting (< 1 shrinks the photo)
    shape: str  # "rect" | "rounded" | "ellipse"
    size: tuple[float, float]  # (w, h) world px
    center: tuple[float, float]  # world px at rest
    angle: float  # radians


@dataclass(frozen=True)
class HandSpec:
    """A right hand (palm ellipse + fingers + thumb + wrist) and its sleeve-coloured forearm."""

    skin: tuple[int, int, int]  # RGB
    sleeve: tuple[int, int, int]  # RGB of the forearm
    scale: float  # hand size factor (1 = a palm about 37 px wide)
    angle: float  # direction of the fingers relative to "up" at contact, radians
    contact_u: float  # lateral contact position on the object's bottom edge, in [-0.4, 0.4]
    depth: float  # how far the fingertips (or the tool tip) reach into the object, world px
    approach_frames: int  # frames the hand takes to come in before t_inter
    approach_shift: tuple[float, float]  # start offset of the hand from its contact pose, world px
    approach_turn: float  # extra rotation at the start of the approach, radians
    shoulder: tuple[float, float]  # where the forearm goes, as fractions of (W, H) in frame pixels
    arm: bool = True  # draw the forearm (not part of the hand box, like real detectors)


@dataclass(frozen=True)
class ToolSpec:
    name: str  # "knife" | "spoon" | "spatula"
    length: float  # tool length in hand units (world px at hand scale 1)
    grip: float = 0.8  # the palm centre sits at this fraction of the length from the tip


@dataclass(frozen=True)
class MotionSpec:
    """The paper's manipulation model for the object after t_inter (section 3.1):
    p(t) = c + R(theta t)(p - c) + b t [cos phi, sin phi], t = (time - t_inter) / duration_s in
    [0, 1], c = x0 - a [cos psi, sin psi] with x0 the contact centroid in F_obs at t_inter."""

    kind: str  # "rotation" | "translation" | "mixed"
    theta: float
    a: float
    psi: float
    b: float
    phi: float
    duration_s: float = 1.0


@dataclass(frozen=True)
class ActionSpec:
    """What the clip is narrated as, in each dataset's vocabulary."""

    narration: str  # EPIC-style, e.g. "turn knob"
    verb: str
    verb_class: int  # EPIC-KITCHENS-100 verb class id
    noun: str
    noun_class: int  # EPIC-KITCHENS-100 noun class id
    all_nouns: tuple[str, ...]
    all_noun_classes: tuple[int, ...]
    ego4d_text: str  # e.g. "#C C turns the knob"
    structured_verb: str
    interaction: str  # "hand" | "tool"
    tool: str | None
    motion_hint: str  # the motion kind that fits the verb
    # The motion the verb implies, used when a clip is drawn with directions="verb" (sample.py):
    # heading = direction of the translation on screen (radians, 0 = right, pi/2 = down = towards
    # the camera wearer, -pi/2 = up = away), turn = sense of the rotation (+1 clockwise on screen).
    heading: float = 0.0
    turn: int = 1


@dataclass(frozen=True)
class Realism:
    """What makes a clip behave like real egocentric footage (`textaff synth --preset realistic`
    or one flag each). The defaults are all off: a spec drawn with them is today's clean clip,
    byte for byte. Each option reproduces one failure seen on real EPIC-KITCHENS clips:

    - motion_px: the object (and the hand holding it) moves at least this many pixels per
      frame, at the clip's fps, over the whole 1-s motion window -> the Lucas-Kanade tracker
      losing the bottle on the real salt clip (20-30 px per frame at 10 fps, 456x256);
    - motion_blur: each frame integrates the scene over `shutter` of the frame interval, so
      the object, the hand and (with shake) the whole view smear along their own motion ->
      corner features and LK on a blurred object;
    - occlude: after the grasp the hand (fingers, then palm) covers this fraction of the
      object's area (hand clips; a tool keeps its usual depth) -> fingers over the object,
      tracked and contact points landing on fingers;
    - exposure: a global gain / gamma drift over the clip of about this size (log gain), as
      auto-exposure does -> the hand's colour model and appearance matching;
    - jpeg: every frame goes through a JPEG round trip at this quality (and a frame folder is
      written at it) -> blocky 8x8 artefacts that break corner features;
    - shake: high-frequency head jitter of about this many pixels (2.5-7 Hz, translation and
      roll) on top of the smooth camera path -> the homography chain on fast head motion.
    The ground truth (contact, trajectory, homographies, masks) stays exact under all of them."""

    motion_px: float = 0.0
    motion_blur: bool = False
    shutter: float = 0.5  # exposure time as a fraction of the frame interval (with motion_blur)
    occlude: float = 0.0
    exposure: float = 0.0
    jpeg: int = 0  # 0 = no JPEG round trip; else quality 1..100
    shake: float = 0.0

    @property
    def active(self) -> bool:
        return self != Realism(shutter=self.shutter)

    def check(self) -> None:
        """ValueError with a one-line reason for an option out of range."""
        if not self.motion_px >= 0:
            raise ValueError(f"motion_px must be >= 0, not {self.motion_px}")
        if not 0 < self.shutter <= 1:
            raise ValueError(f"shutter must be in (0, 1], not {self.shutter}")
        if not 0 <= self.occlude <= 0.8:
            raise ValueError(f"occlude must be a fraction in [0, 0.8], not {self.occlude}")
        if not 0 <= self.exposure <= 1.5:
            raise ValueError(f"exposure must be in [0, 1.5] (log gain), not {self.exposure}")
        if not (self.jpeg == 0 or 1 <= self.jpeg <= 100):
            raise ValueError(f"jpeg must be 0 (off) or a quality in 1..100, not {self.jpeg}")
        if not 0 <= self.shake <= 20:
            raise ValueError(f"shake must be in [0, 20] px, not {self.shake}")


@dataclass(frozen=True)
class Effects:
    """The image effects of one clip, as drawn (render.py applies them): the defaults do nothing."""

    shutter: float = 0.0  # exposure time in frame intervals; 0 = instantaneous (no motion blur)
    log_gain: Channel = field(default_factory=Channel)  # exposure gain over time (s), log scale
    log_gamma: Channel = field(default_factory=Channel)  # gamma over time, log scale
    jpeg_quality: int = 0  # 0 = no JPEG round trip

    @property
    def any(self) -> bool:
        return self != Effects()


@dataclass(frozen=True)
class ClipSpec:
    """One clip (one shot of a video): frame counts and every parameter of the scene."""

    seed: int  # seeds texture noise; everything else is explicit below
    width: int
    height: int
    fps: float
    n_frames: int  # frames in this shot
    frame_obs: int  # shot-local 0-based index of F_obs
    frame_inter: int  # shot-local 0-based index of F_inter
    scene: str  # a name from textures.SCENE_TEXTURES, or "textureless"
    scene_zoom: float  # >= 1: extra magnification of the scene photo
    scene_crop: tuple[float, float]  # which part of the (zoomed) photo is used, fractions
    scene_flip: bool
    camera: CameraPath
    obj: ObjectSpec
    hand: HandSpec
    motion: MotionSpec
    action: ActionSpec
    tool: ToolSpec | None = None
    effects: Effects = field(default_factory=Effects)  # image effects (render.py); default: none
    realism: Realism = field(default_factory=Realism)  # the options the spec was drawn with (a record)

    @property
    def interaction(self) -> str:
        return "tool" if self.tool is not None else "hand"

    @property
    def t_obs(self) -> float:  # shot-local seconds
        return self.frame_obs / self.fps

    @property
    def t_inter(self) -> float:
        return self.frame_inter / self.fps

    @property
    def track_frames(self) -> int:
        """Frames after F_inter that the 1-s motion spans (F_inter + this = its last frame)."""
        return int(round(self.motion.duration_s * self.fps))

    def frame_time(self, k: int) -> float:
        return k / self.fps


def _a(narr: str, verb: str, vc: int, noun: str, nc: int, nouns: tuple[str, ...],
       ncs: tuple[int, ...], ego: str, sverb: str, motion: str, tool: str | None = None, *,
       heading: float = 0.0, turn: int = 1) -> ActionSpec:
    return ActionSpec(narr, verb, vc, noun, nc, nouns, ncs, ego, sverb,
                      "tool" if tool else "hand", tool, motion, heading, turn)


_RIGHT, _DOWN, _LEFT, _UP = 0.0, float(np.pi / 2), float(np.pi), float(-np.pi / 2)


# Class ids are EPIC-KITCHENS-100's (EPIC_100_verb_classes.csv / EPIC_100_noun_classes_v2.csv).
ACTIONS: tuple[ActionSpec, ...] = (
    _a("turn knob", "turn", 23, "knob", 190, ("knob",), (190,), "#C C turns the knob", "turn", "rotation",
       turn=1),
    _a("open jar", "open", 3, "jar", 40, ("jar",), (40,), "#C C opens the jar", "open", "rotation", turn=-1),
    _a("rotate lid", "rotate", 23, "lid", 6, ("lid",), (6,), "#C C rotates the lid", "turn", "rotation",
       turn=1),
    _a("push plate", "push", 21, "plate", 2, ("plate",), (2,), "#C C pushes the plate", "push",
       "translation", heading=_UP),
    _a("slide chopping board", "slide", 61, "board:chopping", 18, ("board:chopping",), (18,),
       "#C C slides the chopping board", "slide", "translation", heading=_RIGHT),
    _a("move bowl", "move", 11, "bowl", 7, ("bowl",), (7,), "#C C moves the bowl", "move", "translation",
       heading=_LEFT),
    _a("pull drawer", "pull", 31, "drawer", 8, ("drawer",), (8,), "#C C pulls the drawer", "pull",
       "translation", heading=_DOWN),
    _a("move pan with pasta", "move-with", 11, "pan", 5, ("pan", "pasta"), (5, 45),
       "#C C moves the pan with pasta", "move", "mixed", heading=_LEFT, turn=-1),
    _a("turn box", "turn", 23, "box", 23, ("box",), (23,), "#C C turns the box", "turn", "mixed",
       heading=_RIGHT, turn=1),
    _a("lift cup", "lift", 33, "cup", 13, ("cup",), (13,), "#C C lifts the cup", "lift", "mixed",
       heading=_UP, turn=-1),
    _a("stir pot with spoon", "stir-with", 10, "pot", 29, ("pot", "spoon"), (29, 1),
       "#C C stirs the pot with a spoon", "stir", "rotation", tool="spoon", turn=1),
    _a("mix sauce with spoon", "mix-with", 10, "sauce", 47, ("sauce", "spoon"), (47, 1),
       "#C C mixes the sauce with a spoon", "mix", "rotation", tool="spoon", turn=-1),
    _a("cut onion using knife", "cut", 7, "onion", 16, ("onion", "knife"), (16, 4),
       "#C C cuts the onion with a knife", "cut", "translation", tool="knife", heading=_DOWN),
    _a("scrape pan using spatula", "scrape", 25, "pan", 5, ("pan", "spatula"), (5, 20),
       "#C C scrapes the pan with a spatula", "scrape", "translation", tool="spatula", heading=float(-3 * np.pi / 4)),
    _a("spread butter with knife", "spread-with", 27, "butter", 78, ("butter", "knife"), (78, 4),
       "#C C spreads the butter with a knife", "spread", "mixed", tool="knife", heading=_RIGHT, turn=1),
)

MOTION_KINDS = ("rotation", "translation", "mixed")
DIRECTIONS = ("uniform", "verb")  # how a clip's motion direction is drawn (sample.random_spec)
TOOLS = ("knife", "spoon", "spatula")
