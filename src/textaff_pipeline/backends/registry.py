"""Backend registry and the narrow interfaces each kind of model adapter implements.

A backend is a class registered under (kind, name). Its constructor takes keyword arguments
named like the fields of its stage's config section (e.g. `track.checkpoint` ->
`checkpoint=`), so `create_from_config("tracker", cfg.track)` builds the backend that
`cfg.track.backend` names with the fields its constructor accepts; nothing dispatches on names
with if/elif. Each class may expose `check(**options) -> str | None`: None when it can run on
this machine with these options, else the reason (a missing package, checkpoint, extension).
`check` must be cheap and side-effect free: it looks for packages and files, it does not
import heavy libraries or load weights.

Kinds used in this package: "detector", "segmenter", "tracker" and "detections_format".
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import inspect
import os
from typing import Any, Callable, Generic, Protocol, Sequence, TypeVar, runtime_checkable

import numpy as np

from ..types import Box, FrameDetections

T = TypeVar("T")


class BackendUnavailable(RuntimeError):
    """A backend cannot run here; the message names what is missing and how to provide it."""


class UnknownBackend(KeyError):
    def __str__(self) -> str:  # KeyError quotes its argument; keep the sentence readable
        return str(self.args[0])


# ---------------------------------------------------------------------------------------------
# Interfaces


@runtime_checkable
class Detector(Protocol):
    def detect(self, frames: Sequence[np.ndarray], frame_indices: Sequence[int]) -> list[FrameDetections]:
        """frames: each (H, W, 3) uint8 RGB; frame_indices: the video frame number of each.
        -> one FrameDetections per frame, in pixels of the given frames."""
        ...


@runtime_checkable
class Segmenter(Protocol):
    def segment(self, rgb: np.ndarray, text: str, hint_box: Box | None,
                hand_box: Box | None = None, object_box: Box | None = None) -> np.ndarray:
        """rgb: (H, W, 3) uint8; text: what to segment ("hand" or a tool's name); hint_box: where
        the target is expected (the hand's box; for a tool, its detected box or the hand's),
        pixels; hand_box: the interacting hand's box (tool prompts); object_box: the target's
        box. -> (H, W) bool"""
        ...


@runtime_checkable
class Tracker(Protocol):
    def track(self, frames: Sequence[np.ndarray], queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """frames: T x (H, W, 3) uint8 RGB; queries: (N, 2) pixels (x, y) in frames[0]; forward
        only. -> (tracks (T, N, 2) float64 pixels, visible (T, N) bool); tracks[0] == queries."""
        ...


# ---------------------------------------------------------------------------------------------
# Registry


class Registry(Generic[T]):
    """name -> factory (usually a class) for one kind of backend."""

    def __init__(self, kind: str):
        self.kind = kind
        self._factories: dict[str, Callable[..., T]] = {}

    def register(self, name: str) -> Callable[[Callable[..., T]], Callable[..., T]]:
        def deco(factory: Callable[..., T]) -> Callable[..., T]:
            if name in self._factories and self._factories[name] is not factory:
                raise ValueError(f"{self.kind} backend {name!r} is registered twice")
            self._factories[name] = factory
            return factory

        return deco

    def names(self) -> list[str]:
        return sorted(self._factories)

    def get(self, name: str) -> Callable[..., T]:
        try:
            return self._factories[name]
        except KeyError:
            raise UnknownBackend(
                f"unknown {self.kind} backend {name!r}; registered: {', '.join(self.names()) or 'none'}"
            ) from None

    def check(self, name: str, **options: Any) -> str | None:
        """None when `name` can run with these options, else why not."""
        factory = self.get(name)
        fn = getattr(factory, "check", None)
        if fn is None:
            return None
        try:
            return fn(**options)
        except Exception as e:  # a check that crashes is a reason, not a crash of the caller
            return f"check failed: {type(e).__name__}: {e}"

    def create(self, name: str, **kwargs: Any) -> T:
        """Build backend `name`; raises BackendUnavailable with the check's reason when it
        cannot run, so a missing dependency is reported before any heavy import."""
        factory = self.get(name)
        why = self.check(name, **kwargs)
        if why is not None:
            raise BackendUnavailable(f"{self.kind} backend {name!r} is not available: {why}")
        return factory(**kwargs)

    def available(self, **options: Any) -> list[tuple[str, bool, str]]:
        out = []
        for name in self.names():
            why = self.check(name, **options)
            out.append((name, why is None, why or ""))
        return out


_REGISTRIES: dict[str, Registry[Any]] = {}

# the modules (in this package) whose import registers the built-in backends of each kind;
# importing them is cheap: heavy libraries are imported only when a backend is built
PROVIDERS: dict[str, tuple[str, ...]] = {
    "detector": ("doh", "offline_detector", "hand_detector"),
    "segmenter": ("segment",),
    "tracker": ("tracker",),
    "detections_format": ("detections_formats",),
}


def registry(kind: str) -> Registry[Any]:
    """The registry of one kind (created, and its built-in backends registered, on first use)."""
    if kind not in _REGISTRIES:
        _REGISTRIES[kind] = Registry(kind)
        for mod in PROVIDERS.get(kind, ()):
            importlib.import_module(f"{__package__}.{mod}")
    return _REGISTRIES[kind]


def kinds() -> list[str]:
    return sorted(_REGISTRIES)


def register(kind: str, name: str) -> Callable[[Callable[..., T]], Callable[..., T]]:
    """Class decorator: @register("tracker", "lk")."""
    return registry(kind).register(name)


def create(kind: str, name: str, **kwargs: Any) -> Any:
    return registry(kind).create(name, **kwargs)


def available(kind: str, **options: Any) -> list[tuple[str, bool, str]]:
    """[(name, usable, why not)] for every backend of `kind`, checked with `options`."""
    return registry(kind).available(**options)


def accepted_kwargs(factory: Callable[..., Any], values: dict[str, Any]) -> dict[str, Any]:
    """The entries of `values` that `factory`'s signature names (all of them if it takes **kw)."""
    params = inspect.signature(factory).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return dict(values)
    return {k: v for k, v in values.items() if k in params and k != "self"}


def options_from_config(kind: str, name: str, section: Any, **extra: Any) -> dict[str, Any]:
    """Constructor kwargs of backend (kind, name) from a config dataclass: the section's fields
    the constructor names, then `extra` (which wins)."""
    is_instance = dataclasses.is_dataclass(section) and not isinstance(section, type)
    values = dataclasses.asdict(section) if is_instance else dict(section or {})
    values.pop("backend", None)
    values.update(extra)
    return accepted_kwargs(registry(kind).get(name), values)


def create_from_config(kind: str, section: Any, name: str | None = None, **extra: Any) -> Any:
    """Build the backend a config section names (`section.backend`, or `name`)."""
    name = name if name is not None else getattr(section, "backend")
    return create(kind, name, **options_from_config(kind, name, section, **extra))


# ---------------------------------------------------------------------------------------------
# Helpers the backends' checks share


def missing_package(module: str, how: str) -> str | None:
    """Why `module` cannot be imported (without importing it), or None."""
    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        found = False
    return None if found else f"package `{module}` not importable — {how}"


def missing_file(path: str | os.PathLike[str] | None, field: str, what: str) -> str | None:
    """Why a configured local file is not usable, or None. Nothing is ever downloaded."""
    if path is None or str(path) == "":
        return f"{what} path not set: {field} (nothing is downloaded)"
    if not os.path.exists(os.fspath(path)):
        return f"{what} not found at {os.fspath(path)} ({field})"
    return None
