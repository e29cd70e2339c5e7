"""Creating or re-opening a run folder: the resolved config (refused if it changed), the frozen
manifest of shards, and the frozen clip refs the workers read."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import yaml

from . import __version__
from .config import RunConfig
from .io.atomic import write_text
from .io.layout import RunLayout
from .io.parquet import write_table
from .runner import refs_table
from .sources.base import SourceError, build_source

log = logging.getLogger(__name__)


class RunMismatch(RuntimeError):
    """A rerun into an existing run folder with a different config or source."""


@dataclass(frozen=True)
class BuildSpec:
    """Everything that decides which rows a run holds."""

    source: str
    root: str
    source_options: dict[str, Any] = field(default_factory=dict)
    limit: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "root": self.root,
                "source_options": dict(sorted(self.source_options.items())), "limit": self.limit}


def _identity(cfg: RunConfig, spec: BuildSpec) -> dict[str, Any]:
    return {"config": cfg.to_dict(), "build": spec.to_dict()}


def open_run(out: str | Path, cfg: RunConfig, spec: BuildSpec) -> tuple[RunLayout, str, bool]:
    """Create the run folder, or check that an existing one was made with the same config and
    source. Returns (layout, config hash, created)."""
    layout = RunLayout(Path(out))
    config_hash = cfg.hash()
    if layout.config.is_file():
        doc = yaml.safe_load(layout.config.read_text())
        old = {"config": doc.get("config"), "build": doc.get("build")}
        if doc.get("config_hash") != config_hash or old != _identity(cfg, spec):
            diffs = _diff(old, _identity(cfg, spec))
            raise RunMismatch(
                f"{layout.root} was built with a different config or source ({'; '.join(diffs[:5])}); "
                "use a new --out folder, or rerun with the original settings")
    # the source is read and validated before anything is written
    refs = None if layout.manifest.is_file() else _source_refs(spec)
    if refs is not None and not refs:
        raise SourceError(f"{spec.root}: the {spec.source} source lists no clips"
                          + (" (--limit 0)" if spec.limit == 0 else "") + "; nothing was written")
    created = not layout.config.is_file()
    if created:
        layout.root.mkdir(parents=True, exist_ok=True)
        doc = {"textaff_version": __version__, "config_hash": config_hash, **_identity(cfg, spec)}
        write_text(layout.config, yaml.safe_dump(doc, sort_keys=True))
    layout.make_dirs()
    if refs is not None:
        _freeze_manifest(layout, cfg, refs)
    return layout, config_hash, created


def _source_refs(spec: BuildSpec) -> list:
    source = build_source(spec.source, spec.root, spec.source_options)
    source.validate()
    refs = source.clips()
    return refs if spec.limit is None else refs[: spec.limit]


class ExtendRefused(RuntimeError):
    """The run cannot take the source's new clips (it was built with --limit, or another build
    is extending it right now)."""


def new_source_clips(layout: RunLayout, spec: BuildSpec) -> list:
    """The clips the source lists now that the run's frozen manifest lacks, in source order (their
    context from the source as it is now). A run built with --limit has none: its clips are the
    first N. SourceError when the source cannot be read."""
    if spec.limit is not None:
        return []
    frozen = set(pq.read_table(layout.manifest, columns=["clip_id"]).column("clip_id").to_pylist())
    return [r for r in _source_refs(spec) if r.clip_id not in frozen]


@dataclass(frozen=True)
class Extension:
    clips: int  # clips added
    shards: list[int]  # their new shard ids, after the existing ones


def extend_run(layout: RunLayout, cfg: RunConfig, spec: BuildSpec) -> Extension:
    """Append the source's new clips (new_source_clips) to the run as new shards, numbered after
    the existing ones; the existing shards, their clip refs and every finished file stay as they
    are. The caller has checked the run's identity (open_run)."""
    if spec.limit is not None:
        raise ExtendRefused(f"{layout.root} was built with --limit {spec.limit}: its clips are the source's "
                            "first N, so it cannot be extended; build the whole source into a new --out folder")
    from .executors.packing import pack_shards
    from .runner import UnitBusy, exclusive_flock

    try:
        with exclusive_flock(layout.locks_dir / "extend.lock", "extend"):
            new = new_source_clips(layout, spec)
            if not new:
                return Extension(0, [])
            manifest = pq.read_table(layout.manifest)
            start = max(manifest.column("shard_id").to_pylist()) + 1
            shard_ids = [start + s for s in pack_shards(new, cfg, cfg.shard_max_cost)]
            old = pq.read_table(layout.clips)  # less refs an extension killed before its manifest left there
            old = old.filter(pc.invert(pc.is_in(old.column("clip_id"), pa.array([r.clip_id for r in new]))))
            clips = pa.concat_tables([old, refs_table(new)], promote_options="default")
            added = pa.table({"shard_id": pa.array(shard_ids, pa.int32()),
                              "clip_id": pa.array([r.clip_id for r in new], pa.string())})
            # clips.parquet first: every clip id of the manifest has its ref
            write_table(clips, layout.clips)
            write_table(pa.concat_tables([manifest, added.cast(manifest.schema)]), layout.manifest)
    except UnitBusy:
        raise ExtendRefused(f"{layout.root}: another build is extending this run right now") from None
    log.info("run extended: %d new clips in shards %d..%d", len(new), shard_ids[0], shard_ids[-1])
    return Extension(len(new), sorted(set(shard_ids)))


def _freeze_manifest(layout: RunLayout, cfg: RunConfig, refs: list) -> None:
    from .executors.packing import pack_shards

    shard_ids = pack_shards(refs, cfg, cfg.shard_max_cost)
    # clips.parquet first: the manifest's presence means both are complete.
    write_table(refs_table(refs), layout.clips)
    write_table(pa.table({"shard_id": pa.array(shard_ids, pa.int32()),
                          "clip_id": pa.array([r.clip_id for r in refs], pa.string())}), layout.manifest)
    log.info("manifest frozen: %d clips in %d shards", len(refs), len(set(shard_ids)))


def _diff(a: Any, b: Any, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{path}.{k}" if path else str(k))
        return out
    return [] if a == b else [f"{path}: {a!r} -> {b!r}"]
