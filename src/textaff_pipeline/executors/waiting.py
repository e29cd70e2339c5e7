"""What a launch sees while it waits on tasks that run elsewhere (Slurm array tasks): how many
are pending / running / finished and how many clips are done, from the run folder alone (the
workers' heartbeats in progress/ and the done markers), and which tasks are gone — left the
scheduler's queue without a result while none of their units has a fresh heartbeat.

The gone rule does not need the scheduler's accounting (sacct): a queue listing (squeue) and the
run folder are enough. A task is gone once it has been out of the queue (or listed there in an
ended state) for `gone_after_s` and no progress file of its units was updated in that time.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

from .base import Tick, read_progress, report_clips


@dataclass(frozen=True)
class WaitStatus:
    """One look at a launch's tasks and clips."""

    tasks_pending: int  # submitted, no unit of theirs started (or heartbeats stale)
    tasks_running: int  # a unit of theirs has a fresh heartbeat
    tasks_finished: int  # returned, or found gone
    clips_done: int  # clips of the launch's units finished in this launch (failed ones included)
    clips_failed: int

    def line(self) -> str:
        return (f"tasks {self.tasks_pending} pending / {self.tasks_running} running / {self.tasks_finished} finished; "
                f"clips {self.clips_done} done ({self.clips_failed} failed)")


StatusTick = Callable[[WaitStatus], None]


def heartbeats(run_dir: str | Path) -> dict[str, float]:
    """unit -> `updated_at` of its progress file (units someone works on, or did until it died)."""
    return {p.unit: p.updated_at for p in read_progress(run_dir)}


@dataclass
class GoneWatch:
    """Remembers since when each task has been out of the queue; `gone` says which have been out
    for `grace_s` with no fresh heartbeat of their units."""

    grace_s: float
    since: dict[str, float] = field(default_factory=dict)

    def gone(self, now: float, in_queue: Mapping[str, bool], units: Mapping[str, Sequence[str]],
             beats: Mapping[str, float]) -> list[str]:
        out = []
        for task, queued in in_queue.items():
            if queued:
                self.since.pop(task, None)
                continue
            first = self.since.setdefault(task, now)
            newest = max((beats.get(u, float("-inf")) for u in units.get(task, ())), default=float("-inf"))
            if now - first >= self.grace_s and now - newest >= self.grace_s:
                out.append(task)
        return out


class ClipTicker:
    """Ticks a launch's on_clip as heartbeats report clips (so a bar moves while tasks run), then
    the rest of a unit's clips when it finishes: each clip once."""

    def __init__(self, run_dir: str | Path, on_clip: Tick | None):
        self.run_dir = Path(run_dir)
        self.on_clip = on_clip
        self.ticked: dict[str, int] = {}
        self.failed: dict[str, int] = {}

    def from_heartbeats(self, units: Sequence[str]) -> None:
        wanted = set(units)
        for p in read_progress(self.run_dir):
            if p.unit not in wanted:
                continue
            for _ in range(max(0, p.clips_done - self.ticked.get(p.unit, 0))):
                self._tick(p.unit, "", True)
            self.failed[p.unit] = max(self.failed.get(p.unit, 0), p.clips_failed)

    def finished(self, unit: str) -> None:
        clips: list[tuple[str, bool]] = []
        report_clips(self.run_dir, unit, lambda cid, ok: clips.append((cid, ok)))
        for cid, ok in clips[self.ticked.get(unit, 0):]:
            self._tick(unit, cid, ok)
        self.failed[unit] = sum(1 for _, ok in clips if not ok)

    def _tick(self, unit: str, cid: str, ok: bool) -> None:
        self.ticked[unit] = self.ticked.get(unit, 0) + 1
        if self.on_clip is not None:
            self.on_clip(cid, ok)

    @property
    def clips_done(self) -> int:
        return sum(self.ticked.values())

    @property
    def clips_failed(self) -> int:
        return sum(self.failed.values())


def task_counts(tasks: Mapping[str, Sequence[str]], finished: set[str], beats: Mapping[str, float],
                now: float, fresh_s: float) -> tuple[int, int, int]:
    """(pending, running, finished) of a launch's tasks: running = a unit with a heartbeat newer
    than fresh_s."""
    running = sum(1 for t, us in tasks.items() if t not in finished
                  and any(now - beats.get(u, float("-inf")) < fresh_s for u in us))
    return len(tasks) - len(finished) - running, running, len(finished)

