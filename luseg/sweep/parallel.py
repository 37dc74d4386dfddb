"""One sweep plan trained by N one-thread worker processes side by side (`luseg reproduce --jobs N`).

On a small CPU, two one-thread processes do ~1.5x the work of one two-thread process, and they do not
slow each other down the way spin-waiting OpenMP threads do when anything else runs. Every worker walks
the whole plan (`luseg.sweep.execute.run_plan`); a run another worker holds (its run-folder lock,
`luseg.runs.run_lock`) is put off and taken up again at the end, so the workers leapfrog through the
plan and share it out as they go, however long each run takes, and a Stage II run waits until its
teacher is finished. Bench items are left to the caller, to run alone on a quiet machine.

Each worker's stderr (progress bars, tracebacks) goes to `<runs_root>/logs/shard-k.log`; its stdout
(the item lines) is printed here with a `[shard k]` prefix.

Stopping: Ctrl-C or SIGTERM reaches the parent (a scheduler signals only the PID it started), and the
parent forwards one SIGTERM to each worker (the workers ignore the terminal's Ctrl-C, so each gets one
signal, not two). A worker's trainer turns it into a clean interrupt (`luseg.training.interrupts`: the
last checkpoint stays whole), the parent waits for them (`GRACE_S`, then kills), and the command
exits 130. A worker also gets SIGTERM when the parent dies in any way (Linux `PR_SET_PDEATHSIG`), so
none trains on as an orphan. Each worker keeps the folder of the run it works on in a shared slot, which
outlives it: a worker that dies (killed, crashed) is told in one line naming that run (`Death`), and the
caller's last pass takes the run up.
"""

from __future__ import annotations

import ctypes
import io
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from luseg.config import EXPERIMENTS
from luseg.errors import LusegError
from luseg.sweep.execute import run_plan
from luseg.sweep.plan import Plan
from luseg.training.interrupts import sigterm_as_interrupt

# torch sizes its OpenMP pool from these when it is imported, so a worker must have them from the start.
ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
GRACE_S = 60.0  # how long interrupted workers get to stop (a training epoch stops at once) before a kill
PR_SET_PDEATHSIG = 1  # linux/prctl.h
OWN_ENDINGS = (0, 1, 2)  # the exit codes of a worker's run_plan: done, some runs failed, an error line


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


def _die_with_parent(parent: int) -> None:
    """Ask Linux for SIGTERM when the parent dies (even by kill -9); elsewhere nothing happens."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # it died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


def _worker(
    *, plan: Plan, runs_root: Path, device: str | None, experiments: Path, prefix: str, log: Path, parent: int,
    slot: ctypes.Array, workers: int,
) -> None:  # fmt: skip
    """One worker process: one thread, stderr to `log`, stdout prefixed; exits with the sweep's code.
    `slot` (shared memory) holds the folder of the item it works on, for the parent to name if it dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the terminal's Ctrl-C: the parent forwards it once
    _die_with_parent(parent)
    import torch
    from tqdm import tqdm

    torch.set_num_threads(1)
    # tqdm's default lock is a multiprocessing semaphore, which a worker killed by a signal would leak
    # (and the resource tracker would warn about); the progress bars here need only a thread lock.
    tqdm.set_lock(threading.RLock())
    with log.open("w") as err:
        os.dup2(err.fileno(), 2)  # also what C libraries write
    sys.stdout = out = _Prefixed(sys.__stdout__, prefix)
    try:
        with sigterm_as_interrupt():  # also between runs and while waiting for one
            code = run_plan(plan, runs_root=runs_root, device=device, experiments=experiments, skip_bench=True,
                            on_item=lambda folder: _set(slot, folder), workers=workers)  # fmt: skip
    except LusegError as err:
        print(f"error: {err}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt as err:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second signal must not cut the exit short
        print(str(err) or "interrupted", file=sys.stderr)
        code = 130
    finally:
        out.end()
    sys.exit(code)


@dataclass(frozen=True)
class Death:
    """A worker that ended without an exit code of its own (killed by a signal, crashed, interrupted alone)."""

    shard: int
    pid: int
    exitcode: int
    held: Path | None  # the unfinished run folder it held last (None: it held none)

    def line(self) -> str:
        how = {130: "interrupted"}.get(self.exitcode, f"exit code {self.exitcode}")
        if self.exitcode < 0:
            how = f"killed by {signal.Signals(-self.exitcode).name}"
        where = f"while training {self.held}" if self.held else "between runs"
        return f"shard {self.shard} (PID {self.pid}) died ({how}) {where}"


def _set(slot: ctypes.Array, folder: Path | None) -> None:
    slot.value = str(folder or "").encode()[: len(slot) - 1]


def _held(slot: ctypes.Array) -> Path | None:
    return Path(slot.value.decode(errors="replace")) if slot.value else None


def _stop(procs: list) -> None:
    """Forward the interrupt: one SIGTERM to each live worker, then wait for them to stop at a safe
    point; a second interrupt, or `GRACE_S` running out, kills the ones still there."""
    for proc in procs:
        if proc.is_alive():
            proc.terminate()  # SIGTERM
    deadline = time.monotonic() + GRACE_S
    try:
        for proc in procs:
            proc.join(max(0.0, deadline - time.monotonic()))
    except KeyboardInterrupt:
        pass
    for proc in procs:
        if proc.is_alive():
            proc.kill()
            proc.join()


def run_workers(
    plan: Plan,
    jobs: int,
    *,
    runs_root: Path,
    device: str | None = None,
    experiments: Path = EXPERIMENTS,
) -> tuple[int, list[Death]]:
    """Train the plan's runs in `jobs` one-thread processes (bench items excluded); the largest exit code
    of the workers that ended on their own, and the workers that died (each told in one line here)."""
    logs = runs_root / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    spawn = multiprocessing.get_context("spawn")  # a fresh interpreter: no inherited threads or state
    procs = []
    slots = [
        spawn.Array("c", 4096, lock=False) for _ in range(jobs)
    ]  # no lock: one writer, read after it ends
    with _environ(ONE_THREAD):
        for k in range(jobs):
            kwargs = dict(plan=plan, runs_root=runs_root, device=device, experiments=experiments,
                          prefix=f"[shard {k}] ", log=logs / f"shard-{k}.log", parent=os.getpid(),
                          slot=slots[k], workers=jobs)  # fmt: skip
            proc = spawn.Process(target=_worker, kwargs=kwargs, name=f"shard-{k}")
            proc.start()
            procs.append(proc)
    try:
        for proc in procs:
            proc.join()
    except KeyboardInterrupt:
        _stop(procs)
        raise
    # 0, 1 (runs failed) and 2 (an error line) are a worker's own endings. Anything else is a death: a
    # signal, a crash, or 130 (a SIGTERM that reached only that worker, while this process went on).
    dead = [Death(k, p.pid, p.exitcode, _held(slots[k]))
            for k, p in enumerate(procs) if p.exitcode not in OWN_ENDINGS]  # fmt: skip
    for death in dead:
        print(f"[reproduce] {death.line()}; see {logs / f'shard-{death.shard}.log'}", flush=True)
    return max([0, *(p.exitcode for p in procs if p.exitcode in OWN_ENDINGS)]), dead
