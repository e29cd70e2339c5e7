"""The local executor: pending units over a process pool (or in-process for one worker).
It never decides what is pending — the caller passes the units the run folder lists."""

from __future__ import annotations

import logging
import multiprocessing as mp
import queue
import threading
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Callable, Sequence

from ..runner import UnitBusy, UnitFailed, UnitResult, run_unit
from ..state import Unit

log = logging.getLogger(__name__)

Tick = Callable[[str, bool], None]


def _worker(run_dir: str, unit: str, q) -> tuple[str, UnitResult | None, str | None]:
    def tick(clip_id: str, ok: bool) -> None:
        q.put((clip_id, ok))

    try:
        return unit, run_unit(run_dir, unit, on_clip=tick), None
    except UnitBusy:
        return unit, None, "busy"
    except UnitFailed as e:
        return unit, None, str(e)


def run_local(run_dir: str | Path, units: Sequence[Unit], workers: int = 1,
              on_clip: Tick | None = None) -> tuple[list[UnitResult], dict[str, str]]:
    """Run `units`; returns (finished results, {unit: reason} for those that did not finish)."""
    results: list[UnitResult] = []
    problems: dict[str, str] = {}
    run_dir = str(run_dir)
    if workers <= 1:
        for u in units:
            try:
                results.append(run_unit(run_dir, u.name, on_clip=on_clip))
            except UnitBusy:
                problems[u.name] = "busy"
            except UnitFailed as e:
                problems[u.name] = str(e)
        return results, problems

    ctx = mp.get_context("spawn")  # no fork of a process holding OpenCV / torch thread pools
    with ctx.Manager() as manager:
        q = manager.Queue()
        stop = threading.Event()

        def drain() -> None:
            while not stop.is_set() or not q.empty():
                try:
                    cid, ok = q.get(timeout=0.1)
                except queue.Empty:
                    continue
                if on_clip is not None:
                    on_clip(cid, ok)

        t = threading.Thread(target=drain, daemon=True)
        t.start()
        try:
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futs = [pool.submit(_worker, run_dir, u.name, q) for u in units]
                for f in as_completed(futs):
                    unit, res, why = f.result()
                    if res is not None:
                        results.append(res)
                    else:
                        problems[unit] = why or "unknown"
        finally:
            stop.set()
            t.join()
    return results, problems
