"""Every path of a run folder, in one place (the run-folder contract: docs/architecture.md)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class RunLayout:
    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.yaml"

    @property
    def manifest(self) -> Path:
        return self.root / "manifest.parquet"

    @property
    def clips(self) -> Path:
        """Frozen ClipRefs of the manifest (one row per clip), so workers never re-read the source."""
        return self.root / "clips.parquet"

    @property
    def shards_dir(self) -> Path:
        return self.root / "shards"

    @property
    def errors_dir(self) -> Path:
        return self.root / "errors"

    @property
    def stats_dir(self) -> Path:
        return self.root / "stats"

    @property
    def logs_dir(self) -> Path:
        return self.root / "logs"

    @property
    def done_dir(self) -> Path:
        return self.root / "done"

    @property
    def debug_dir(self) -> Path:
        return self.root / "debug"

    @property
    def cache_dir(self) -> Path:
        return self.root / "cache"

    @property
    def locks_dir(self) -> Path:
        return self.root / "locks"

    @property
    def quarantine_dir(self) -> Path:
        """quarantine/<time>/...: the files of units `textaff verify --repair` moved aside."""
        return self.root / "quarantine"

    @property
    def progress_dir(self) -> Path:
        """progress/<unit>.json: who is working on a unit right now (executors/base.py)."""
        return self.root / "progress"

    def progress(self, unit: str) -> Path:
        return self.progress_dir / f"{unit}.json"

    def unit(self, shard_id: int, attempt: int = 0) -> str:
        """File stem of one unit of work: the shard, or a retry pass of it (`00042.r1`)."""
        return f"{shard_id:05d}" if attempt == 0 else f"{shard_id:05d}.r{attempt}"

    def shard(self, unit: str) -> Path:
        return self.shards_dir / f"{unit}.parquet"

    def errors(self, unit: str) -> Path:
        return self.errors_dir / f"{unit}.parquet"

    def stats(self, unit: str) -> Path:
        return self.stats_dir / f"{unit}.json"

    def log(self, unit: str) -> Path:
        return self.logs_dir / f"{unit}.log"

    def done(self, unit: str) -> Path:
        return self.done_dir / f"{unit}.json"

    def lock(self, unit: str) -> Path:
        return self.locks_dir / f"{unit}.lock"

    def debug(self, clip_id: str) -> Path:
        return self.debug_dir / clip_id

    def make_dirs(self) -> None:
        for d in (self.shards_dir, self.errors_dir, self.stats_dir, self.logs_dir, self.done_dir,
                  self.cache_dir, self.locks_dir):
            d.mkdir(parents=True, exist_ok=True)
