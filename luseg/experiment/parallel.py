"""One sweep plan trained by N one-thread worker processes side by side (`luseg reproduce --jobs N`).

On a small CPU, two one-thread processes do ~1.5x the work of one two-thread process, and they do not
slow each other down the way spin-waiting OpenMP threads do when anything else runs. Every worker walks
the whole plan (`luseg.experiment.execute.run_plan`); a run another worker holds (its run-folder lock,
`luseg.runs.run_lock`) is put off and taken up again at the end, so the workers leapfrog through the
plan and share it out as they go, however long each run takes, and a Stage II run waits until its
teacher is finished. Bench items are left to the caller, to run alone on a quiet machine.

Each worker's stderr (progress bars, tracebacks) goes to `<runs_root>/logs/shard-k.log`; its stdout
(the item lines) is printed here with a `[shard k]` prefix.
"""

from __future__ import annotations

import io
import multiprocessing
import os
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import TextIO

from luseg.config import EXPERIMENTS
from luseg.errors import LusegError
from luseg.experiment.execute import run_plan
from luseg.experiment.plan import Plan

# torch sizes its OpenMP pool from these when it is imported, so a worker must have them from the start.
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class _Prefixed(io.TextIOBase):
    """A text stream that writes each complete line to `stream` with `prefix` in front."""

    def __init__(self, stream: TextIO, prefix: str) -> None:
        self._stream, self._prefix, self._part = stream, prefix, ""

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        *lines, self._part = (self._part + text).split("\n")
        for line in lines:
            self._stream.write(f"{self._prefix}{line}\n")
        return len(text)

    def flush(self) -> None:
        self._stream.flush()

    def end(self) -> None:
        """Write the last line even without its newline."""
        if self._part:
            self._stream.write(f"{self._prefix}{self._part}\n")
            self._part = ""
        self.flush()


@contextmanager
def _environ(values: Mapping[str, str]) -> Iterator[None]:
    """Set environment variables for the block (the processes started in it inherit them)."""
    before = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in before.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _worker(
    *, plan: Plan, runs_root: Path, device: str | None, experiments: Path, prefix: str, log: Path
) -> None:
    """One worker process: one thread, stderr to `log`, stdout prefixed; exits with the sweep's code."""
    import torch

    torch.set_num_threads(1)
    with log.open("w") as err:
        os.dup2(err.fileno(), 2)  # also what C libraries write
    sys.stdout = out = _Prefixed(sys.__stdout__, prefix)
    try:
        code = run_plan(plan, runs_root=runs_root, device=device, experiments=experiments, skip_bench=True)
    except LusegError as err:
        print(f"error: {err}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        code = 130
    finally:
        out.end()
    sys.exit(code)


def run_workers(
    plan: Plan,
    jobs: int,
    *,
    runs_root: Path,
    device: str | None = None,
    experiments: Path = EXPERIMENTS,
) -> int:
    """Train the plan's runs in `jobs` one-thread processes (bench items excluded); the largest exit code."""
    logs = runs_root / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    spawn = multiprocessing.get_context("spawn")  # a fresh interpreter: no inherited threads or state
    procs = []
    with _environ(ONE_THREAD):
        for k in range(jobs):
            kwargs = dict(plan=plan, runs_root=runs_root, device=device, experiments=experiments,
                          prefix=f"[shard {k}] ", log=logs / f"shard-{k}.log")  # fmt: skip
            proc = spawn.Process(target=_worker, kwargs=kwargs, name=f"shard-{k}")
            proc.start()
            procs.append(proc)
    try:
        for proc in procs:
            proc.join()
    except KeyboardInterrupt:  # Ctrl-C reaches the workers too (same process group); let them save
        for proc in procs:
            proc.join()
        raise
    return max(proc.exitcode for proc in procs)
