"""The local executor: pending units over a process pool (or in-process for one worker), each
through `base.run_shard`. It never decides what is pending — the caller passes the units the run
folder lists. A worker that dies (killed, out of memory) breaks the pool: its unit and the ones
not started yet come back as problems and stay pending for the next launch."""

from __future__ import annotations

import logging
import multiprocessing as mp
import queue
import threading
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Sequence

from ..runner import UnitResult
from ..state import Unit
from .base import ALL, DIED, ExecutorConfig, Problems, ShardOutcome, Tick, collect, register_executor, run_shard

log = logging.getLogger(__name__)


def limit_threads() -> None:
    """One thread per worker for OpenCV and the BLAS/OpenMP pools: per-core figures, and no
    oversubscription (unbounded OpenBLAS threads made the contact stage's GMM ~20x slower here).
    The environment variables only reach libraries loaded after this call (pool workers)."""
    import os

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OPENCV_FOR_THREADS_NUM"):
        os.environ[var] = "1"
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)
    threadpool_limits(1)


def _worker(run_dir: str, unit: str, q, pass_name: str = ALL) -> ShardOutcome:
    def tick(clip_id: str, ok: bool) -> None:
        q.put((clip_id, ok))

    return run_shard(run_dir, unit, on_clip=tick, executor="local", pass_name=pass_name)


def run_local(run_dir: str | Path, units: Sequence[Unit], workers: int = 1,
              on_clip: Tick | None = None, pass_name: str = ALL) -> tuple[list[UnitResult], Problems]:
    """Run `pass_name` of `units`; returns (finished results, {unit: reason} for those that did
    not finish)."""
    run_dir = str(run_dir)
    if workers <= 1:
        limit_threads()
        return collect([run_shard(run_dir, u.name, on_clip=on_clip, executor="local", pass_name=pass_name)
                        for u in units])

    outcomes: list[ShardOutcome] = []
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
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=limit_threads) as pool:
                futs: dict[Future, str] = {pool.submit(_worker, run_dir, u.name, q, pass_name): u.name
                                           for u in units}
                for f in as_completed(futs):
                    try:
                        outcomes.append(f.result())
                    except BrokenProcessPool as e:
                        outcomes.append(ShardOutcome(futs[f], DIED, message=f"died: a pool worker ended abruptly ({e})"))
        finally:
            stop.set()
            t.join()
    return collect(outcomes)


class LocalExecutor:
    name = "local"

    def __init__(self, workers: int = 1):
        self.workers = workers

    def run(self, run_dir: str | Path, units: Sequence[Unit], on_clip: Tick | None = None,
            pass_name: str = ALL) -> tuple[list[UnitResult], Problems]:
        return run_local(run_dir, units, workers=self.workers, on_clip=on_clip, pass_name=pass_name)


@register_executor("local")
def _make(cfg: ExecutorConfig) -> LocalExecutor:
    return LocalExecutor(workers=cfg.local.workers)
