"""Running simulation jobs: in this process, or on spawned worker processes with a progress bar.

Workers import only this module and the pipeline it runs (no torch, no luseg CLI), start clean ("spawn": no
inherited threads or state) and ignore Ctrl-C and SIGTERM, which the parent alone handles (a signal sent to the
whole process group then still ends the run in one line, from the parent); the parent stops them with SIGKILL,
which is safe: every file is renamed into place whole, and the parent removes the temporaries. Jobs are independent and seeded
only by their own indices (data_tools.sim.pipeline), so the files are the same whichever worker writes them.

Each worker has its own pipe: the parent hands it one job at a time and hears its frame ticks and its result,
so the parent always knows which job each worker is on. It waits on the pipes and on the workers' process
sentinels together, so a worker that dies (kill -9, the OOM killer, a crash) is noticed at once: the run
fails with one line naming the worker and its terrain, and the other workers are stopped (`WorkerDied`).
Workers are stopped too when the parent is interrupted, and a worker whose parent is gone stops at its
next frame (its pipe is closed).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
from collections.abc import Callable
from multiprocessing.connection import Connection, wait

from data_tools.sim.pipeline import TerrainJob, run_job
from luseg.errors import LusegError


class WorkerDied(LusegError):
    """A simulation worker process ended while it had a job: the run cannot complete."""


def _serve(conn: Connection, out: str) -> None:
    """A worker: run each job the parent sends (None: stop); report ticks, then the result or the error."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        while (job := conn.recv()) is not None:
            try:
                result = run_job(job, out, tick=lambda n: conn.send(("tick", n)))
            except (EOFError, ConnectionError):
                raise
            except Exception as err:  # the parent raises it; the worker is done
                conn.send(("error", err))
                return
            conn.send(("done", result))
    except (EOFError, ConnectionError):  # the parent is gone: nobody waits for these frames
        return


def _died(proc, job: TerrainJob) -> WorkerDied:
    proc.join(5)  # its sentinel closes a moment before it can be reaped
    code = proc.exitcode
    how = f"killed by {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
    return WorkerDied(
        f"simulation worker PID {proc.pid} died ({how}) while rendering terrain {job.index} "
        f"({job.family}, {len(job.names)} frames); rerun the same command to finish the dataset"
    )


class _Workers:
    """`n` spawned workers, each with a pipe, fed jobs in order until all are done."""

    def __init__(self, n: int, out: str) -> None:
        ctx = mp.get_context("spawn")
        self.procs, self.conns = [], []
        for _ in range(n):
            here, there = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(there, out), daemon=True)
            proc.start()
            there.close()  # only the worker's copy stays open: its end closes when the worker dies
            self.procs.append(proc)
            self.conns.append(here)

    def run(self, jobs: list[TerrainJob], tick: Callable[[int], None]) -> list[dict]:
        queue, results = list(jobs), []
        current: dict[int, TerrainJob] = {}  # worker -> the job it is on
        for k in range(len(self.procs)):
            self._give(k, queue, current)
        while current:
            ready = wait([self.conns[k] for k in current] + [self.procs[k].sentinel for k in current])
            for k in list(current):
                while k in current and self.conns[k] in ready and self.conns[k].poll():
                    results += self._hear(k, queue, current, tick)
                if k in current and self.procs[k].sentinel in ready and not self.conns[k].poll():
                    raise _died(self.procs[k], current[k])
        return results

    def _give(self, k: int, queue: list[TerrainJob], current: dict[int, TerrainJob]) -> None:
        if queue:
            current[k] = queue.pop(0)
            try:
                self.conns[k].send(current[k])
            except OSError:  # the worker is gone (a broken pipe)
                raise _died(self.procs[k], current[k]) from None

    def _hear(self, k: int, queue, current, tick) -> list[dict]:
        try:
            kind, value = self.conns[k].recv()
        except (EOFError, OSError):  # the worker is gone (OSError: it died in the middle of a message)
            raise _died(self.procs[k], current[k]) from None
        if kind == "tick":
            tick(value)
            return []
        if kind == "error":
            raise value
        del current[k]
        self._give(k, queue, current)
        return [value]

    def close(self, clean: bool) -> None:
        """Stop every worker: ask them (after a clean run), else kill them; then reap them."""
        for proc, conn in zip(self.procs, self.conns):
            if clean and proc.is_alive():
                try:
                    conn.send(None)
                except OSError:
                    pass
            elif proc.is_alive():
                proc.kill()  # they ignore SIGTERM (module docstring)
        for proc, conn in zip(self.procs, self.conns):
            proc.join(10)
            if proc.is_alive():
                proc.kill()
                proc.join()
            conn.close()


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
        if workers == 1 or len(jobs) <= 1:
            return [run_job(j, out, tick=tick) for j in jobs]
        pool = _Workers(min(workers, len(jobs)), out)
        clean = False
        try:
            # Longest jobs first keeps both workers busy to the end.
            results = pool.run(sorted(jobs, key=lambda j: -len(j.names)), tick)
            clean = True
        finally:
            pool.close(clean)
        return sorted(results, key=lambda r: r["index"])
    finally:
        bar.close()
