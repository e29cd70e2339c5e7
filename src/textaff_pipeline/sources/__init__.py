"""Dataset sources: each reads one dataset's annotations and yields ClipRef records.

Importing this package registers the built-in sources ("epic", "ego4d", "local")."""

from . import ego4d, epic, local  # noqa: F401  (registration side effect)
from .base import Source, SourceError, build_source, get_source, register_source, source_names
from .ego4d import Ego4DSource, clean_ego4d_text
from .epic import EpicAction, EpicSource, EpicVideoInfo, epic_frames_fps, parse_timestamp, read_epic_csv
from .local import LocalSource

__all__ = [
    "Source",
    "SourceError",
    "build_source",
    "get_source",
    "register_source",
    "source_names",
    "EpicSource",
    "EpicAction",
    "EpicVideoInfo",
    "epic_frames_fps",
    "parse_timestamp",
    "read_epic_csv",
    "Ego4DSource",
    "clean_ego4d_text",
    "LocalSource",
]
