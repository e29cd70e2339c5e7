"""What build / launch show while they wait: a tqdm bar of clips in a terminal (with the tasks
pending / running / finished of executors whose tasks run elsewhere), and, when stderr is not a
terminal (a log file, a batch job), one line a minute; and the one line that says which units a
launch left pending and what to run next."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from typing import Any, Iterator, Mapping

import typer

LOG_EVERY_S = 60.0


class ProgressView:
    def __init__(self, total: int, verbose: bool = False, log_every_s: float = LOG_EVERY_S):
        from tqdm import tqdm

        self.total = max(int(total), 0)
        self.tty = sys.stderr.isatty()
        self.bar = tqdm(total=self.total, unit="clip", disable=not self.tty and not verbose)
        self.log_every_s = log_every_s
        self._last_line = float("-inf")

    def clip(self, clip_id: str, ok: bool) -> None:
        self.bar.update(1)

    def status(self, st: Any) -> None:
        """A waiting.WaitStatus."""
        tasks = f"tasks {st.tasks_pending} pending / {st.tasks_running} running / {st.tasks_finished} finished"
        if not self.bar.disable:
            self.bar.set_postfix_str(tasks, refresh=True)
            return
        now = time.monotonic()
        if now - self._last_line >= self.log_every_s:
            self._last_line = now
            typer.echo(f"{time.strftime('%H:%M:%S')} {tasks}; clips {st.clips_done} done "
                       f"({st.clips_failed} failed) of {self.total}", err=True)

    def close(self) -> None:
        self.bar.close()


@contextmanager
def progress_view(total: int, verbose: bool = False) -> Iterator[ProgressView]:
    view = ProgressView(total, verbose)
    try:
        yield view
    finally:
        view.close()


def echo_problems(problems: Mapping[str, str], next_step: str) -> None:
    """Units whose worker or task died are one line (they stay pending; `next_step` runs them);
    any other problem (a failed unit) is a line per unit."""
    died = sorted(u for u, why in problems.items() if why.startswith("died"))
    if died:
        shown = ", ".join(died[:8]) + (f", ... ({len(died)} in all)" if len(died) > 8 else "")
        typer.echo(f"{len(died)} unit(s) stay pending ({shown}): {problems[died[0]]}"
                   + (" (and the like for the others)" if len(died) > 1 else "")
                   + f"; run `{next_step}` to finish them", err=True)
    for unit, why in sorted(problems.items()):
        if unit not in died:
            typer.echo(f"unit {unit} did not finish: {why}", err=True)


def rerun_hint(run: Any, executor_config: Any, kind: str, retry_failed: bool = False) -> str:
    """The command that runs what a launch left pending, with the same executor settings."""
    how = f"--executor-config {executor_config}" if executor_config is not None else f"-e {kind}"
    return f"textaff launch {run} {how}" + (" --retry-failed" if retry_failed else "")
