"""Test-only backends that "need a GPU" on a machine without one (tests/test_passes.py).

`fake-gpu` is a tracker whose constructor takes `device`, so that with `track.device=cuda` the
track stage declares a GPU (passes.stage_resources), and which tracks with the offline LK
tracker. Its `check` refuses to build it unless FAKE_GPU_ENV is "1": a process without that
variable stands for a node without a GPU, where the tracker must never be set up.

Importing this module registers the backend; subprocesses import it through a sitecustomize
module the test writes (so spawned pool workers register it too).
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import numpy as np

from textaff_pipeline.backends.registry import register
from textaff_pipeline.backends.tracker import LKTracker

FAKE_GPU_ENV = "TEXTAFF_TEST_FAKE_GPU"
NAME = "fake-gpu"


@register("tracker", NAME)
class FakeGpuTracker:
    def __init__(self, device: str = "cpu", **options: Any):
        self.device = device
        self.inner = LKTracker(**options)

    @classmethod
    def check(cls, device: str = "cpu", **_: Any) -> str | None:
        if os.environ.get(FAKE_GPU_ENV) == "1":
            return None
        return f"no GPU here for device {device!r} (test stand-in: {FAKE_GPU_ENV} is not 1)"

    def track(self, frames: Sequence[np.ndarray], queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """frames: T x (H, W, 3) uint8; queries (N, 2) -> (tracks (T, N, 2), visible (T, N))."""
        return self.inner.track(frames, queries)
