"""Running simulation jobs: in this process, or on a pool of spawned worker processes with a progress bar.

Workers import only this module and the pipeline it runs (no torch, no luseg CLI), start clean ("spawn": no
inherited threads or state) and ignore Ctrl-C, which the parent alone handles. Jobs are independent and seeded
only by their own indices (data_tools.sim.pipeline), so the files are the same whichever worker writes them.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import sys
from collections.abc import Callable

from data_tools.sim.pipeline import TerrainJob, run_job

_TICKS = None  # worker-side progress queue (set by the pool initializer)


def _init_worker(ticks) -> None:
    global _TICKS
    _TICKS = ticks
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _tick(n: int) -> None:
    _TICKS.put(n)


def _run_in_worker(item: tuple[TerrainJob, str]) -> dict:
    job, out = item
    return run_job(job, out, tick=_tick)


def run_jobs(
    jobs: list[TerrainJob], out: str, workers: int, progress: bool, on_tick: Callable[[int], None] | None
) -> list[dict]:
    """Every job's `run_job` result, in job-index order; `on_tick(n)` after every n frames written."""
    from tqdm import tqdm

    total = sum(len(j.names) for j in jobs)
    bar = tqdm(
        total=total, unit="frame", desc="simulate", file=sys.stderr, disable=not progress, smoothing=0.1
    )

    def tick(n: int) -> None:
        bar.update(n)
        if on_tick is not None:
            on_tick(n)

    try:
        if workers == 1 or len(jobs) == 1:
            return [run_job(j, out, tick=tick) for j in jobs]
        ctx = mp.get_context("spawn")
        ticks = ctx.Queue()
        # Longest jobs first keeps both workers busy to the end.
        order = sorted(jobs, key=lambda j: -len(j.names))
        with ctx.Pool(min(workers, len(jobs)), initializer=_init_worker, initargs=(ticks,)) as pool:
            pending = pool.map_async(_run_in_worker, [(j, out) for j in order], chunksize=1)
            while not pending.ready():
                try:
                    tick(ticks.get(timeout=0.2))
                except queue.Empty:
                    pass
            results = pending.get()
            while True:
                try:
                    tick(ticks.get_nowait())
                except queue.Empty:
                    break
        return sorted(results, key=lambda r: r["index"])
    finally:
        bar.close()
