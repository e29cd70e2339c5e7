"""The stage chain, in order. Each stage is a small class (see base.py)."""

from __future__ import annotations

from ..config import RunConfig
from .base import Stage


def build_stages(cfg: RunConfig) -> list[Stage]:
    """classify -> frames -> detect -> homography -> contact -> track -> fit (-> write, in the runner)."""
    from .classify import ClassifyStage
    from .contact import ContactStage
    from .detect import DetectStage
    from .fit import FitStage
    from .frames import FramesStage
    from .homography import HomographyStage
    from .track import TrackStage

    return [ClassifyStage(), FramesStage(), DetectStage(), HomographyStage(), ContactStage(),
            TrackStage(), FitStage()]
