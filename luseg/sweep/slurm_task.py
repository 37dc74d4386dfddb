"""What runs inside a Slurm job: one sweep item (or an extra call), its log, its signals, its ranks.

submitit pickles a `SlurmTask` at submission and calls it in the job. The task:

- **logs into the run folder**: it points its stdout and stderr (the file descriptors, so C libraries
  too) at `<item slurm dir>/<job id>.log`, appended across requeues, and keeps `state.json` up to date
  (`luseg.sweep.slurm_status`);
- **runs the item as the local launcher does** (`luseg.sweep.execute.execute` on that one item: a
  finished copy is skipped, the run-folder lock is taken first, and a folder another process holds is
  waited for, in one line naming its PID, then found DONE or resumed);
- **stops at a safe point and is requeued** on SIGTERM or SIGUSR2 (what Slurm sends before a time
  limit or a preemption kills the job): SIGUSR2 is re-sent as SIGTERM, which the trainer turns into
  a clean interrupt (`luseg.training.interrupts`: the partial epoch is dropped, `last.pt` stays whole,
  and a signal during a save waits for it). Only then is submitit's own handler called: it asks this
  task's `checkpoint()` for the resubmission (the same task: the trainer resumes from `last.pt`, so
  the resumed run is bit-identical to an uninterrupted one, as after a local Ctrl-C), writes it and
  runs `scontrol requeue`;
- **joins a multi-task job** (`--gpus-per-job N > 1`: one task per GPU) through the existing DDP path
  (`luseg.distributed.setup`), with RANK / WORLD_SIZE / LOCAL_RANK / MASTER_ADDR / MASTER_PORT taken
  from Slurm's variables (`ddp_env`). Rank 0 does the sweep's bookkeeping; the other ranks train.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from luseg.errors import LusegError
from luseg.sweep.plan import Plan
from luseg.sweep.slurm_status import job_log, write_state
from luseg.training.interrupts import sigterm_as_interrupt

PORT_BASE, PORT_SPAN = 20000, 20000  # MASTER_PORT = base + job id % span: one port per job, no clash


def job_id_of(env: Mapping[str, str]) -> str:
    """The id squeue shows for this job: `<array>_<task>` for an array task, else the job id."""
    if env.get("SLURM_ARRAY_JOB_ID") and env.get("SLURM_ARRAY_TASK_ID"):
        return f"{env['SLURM_ARRAY_JOB_ID']}_{env['SLURM_ARRAY_TASK_ID']}"
    return env.get("SLURM_JOB_ID", "local")


def first_host(nodelist: str) -> str:
    """The first host of a Slurm node list: `vm` -> `vm`, `gpu[03-05,09],cpu1` -> `gpu03`."""
    head, bracket, rest = nodelist.strip().partition("[")
    if "," in head or not bracket:  # a plain name comes first
        return head.split(",")[0]
    return head + rest.split(",")[0].split("-")[0].rstrip("]")


def ddp_env(env: Mapping[str, str]) -> dict[str, str]:
    """torch.distributed's env:// variables from a Slurm task's own ({} for a one-task job)."""
    world = int(env.get("SLURM_NTASKS") or 1)
    if world <= 1:
        return {}
    nodes = int(env.get("SLURM_JOB_NUM_NODES") or env.get("SLURM_NNODES") or 1)
    host = first_host(env.get("SLURM_JOB_NODELIST") or env.get("SLURM_NODELIST") or "localhost")
    return {
        "RANK": str(int(env.get("SLURM_PROCID") or 0)),
        "WORLD_SIZE": str(world),
        "LOCAL_RANK": str(int(env.get("SLURM_LOCALID") or 0)),
        "LOCAL_WORLD_SIZE": str(max(1, world // nodes)),
        "MASTER_ADDR": env.get("MASTER_ADDR") or host,
        "MASTER_PORT": env.get("MASTER_PORT")
        or str(PORT_BASE + int(env.get("SLURM_JOB_ID") or 0) % PORT_SPAN),
    }


@contextmanager
def _logging_to(path: Path) -> Iterator[None]:
    """stdout and stderr appended to `path` for the block: the descriptors (what C libraries and
    subprocesses write) and Python's streams (whatever they were: a test's capture, a redirect)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    streams = sys.stdout, sys.stderr
    for stream in streams:
        stream.flush()
    saved = os.dup(1), os.dup(2)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    sys.stdout = sys.stderr = log = open(os.dup(1), "a", buffering=1, encoding="utf-8", errors="replace")
    try:
        yield
    finally:
        log.close()
        sys.stdout, sys.stderr = streams
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for f in saved:
            os.close(f)


@contextmanager
def _signals_as_interrupt() -> Iterator[Callable[..., Any] | None]:
    """SIGTERM raises KeyboardInterrupt, SIGUSR2 is re-sent as SIGTERM (so a save in progress defers
    it like any SIGTERM); yields submitit's SIGUSR2 handler (its checkpoint-and-requeue), if any."""
    previous = signal.getsignal(signal.SIGUSR2)
    signal.signal(signal.SIGUSR2, lambda signum, frame: os.kill(os.getpid(), signal.SIGTERM))
    try:
        with sigterm_as_interrupt():
            yield previous if callable(previous) else None
    finally:
        signal.signal(signal.SIGUSR2, previous)


@dataclass
class SlurmTask:
    """One job: `item` (a run id of `plan`) under execute, or `call` (an extra job: the report)."""

    folder: str  # the item's slurm/ folder
    runs_root: str
    plan: Plan | None = None
    item: str | None = None
    call: Callable[[], Any] | None = None
    device: str | None = None
    experiments: str | None = None

    def __call__(self) -> str:
        env = dict(os.environ)
        job, rank = job_id_of(env), int(env.get("SLURM_PROCID") or 0)
        folder = Path(self.folder)
        os.environ.update(ddp_env(env))
        with _logging_to(job_log(folder, job, rank)), _signals_as_interrupt() as requeue:
            print(f"[slurm] job {job} (rank {rank}) on {os.uname().nodename}, restart "
                  f"{env.get('SLURM_RESTART_COUNT', '0')}", flush=True)  # fmt: skip
            if rank == 0:
                write_state(folder, job, "running")
            try:
                line = self._work(rank)
            except KeyboardInterrupt as err:
                self._interrupted(folder, job, rank, str(err), requeue)
                raise
            except Exception as err:
                message = str(err) if isinstance(err, LusegError) else f"{type(err).__name__}: {err}"
                if rank == 0:
                    write_state(folder, job, "failed", message.splitlines()[0] if message else "")
                print(f"[slurm] FAILED: {message}", flush=True)
                raise
            if rank == 0:
                write_state(folder, job, "done", line)
            print(f"[slurm] {line}", flush=True)
            return line

    def checkpoint(self) -> Any:
        """submitit's checkpoint: the same task again (the trainer resumes from last.pt)."""
        from submitit.helpers import DelayedSubmission

        return DelayedSubmission(self)

    def _interrupted(self, folder: Path, job: str, rank: int, why: str, requeue: Callable | None) -> None:
        """After a clean stop: rank 0 has submitit checkpoint and requeue the job (it then exits)."""
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # requeueing ends this job with one more SIGTERM
        signal.signal(signal.SIGUSR2, signal.SIG_IGN)
        print(f"[slurm] {why.splitlines()[0] if why else 'interrupted'}", flush=True)
        if rank != 0 or requeue is None:
            return
        write_state(
            folder, job, "requeued", "stopped by a signal at a safe point; requeued, resumes from last.pt"
        )
        print("[slurm] requeueing this job (submitit checkpoint)", flush=True)
        try:
            requeue(signal.SIGUSR2, None)  # exits this process once the job is requeued
        except Exception as err:  # not requeued (timed out too many times, scontrol refused): a failure
            write_state(folder, job, "failed", f"stopped by a signal, not requeued: {err}")
            raise

    def _work(self, rank: int) -> str:
        if self.call is not None:
            self.call()
            return "finished"
        from luseg.sweep.execute import execute, find_done

        plan, rid = self.plan, self.item
        item = plan.item(rid)
        runs_root = Path(self.runs_root)
        experiments = Path(self.experiments) if self.experiments else None
        if (
            rank != 0
        ):  # rank 0 takes the locks and links the teacher; the trainer's process group waits for it
            if find_done(item, runs_root) is None:
                _train_rank(plan, item, runs_root, self.device, experiments)
            return "finished"
        options = {"experiments": experiments} if experiments else {}
        result = execute(plan, runs_root, only={rid}, device=self.device, **options)
        if result.failed:
            raise LusegError(result.failed[0][1].splitlines()[0] if result.failed[0][1] else "failed")
        if result.incomplete:
            raise LusegError(f"{item.name}: stopped before DONE")
        return f"{item.name}: done"


def _train_rank(plan: Plan, item: Any, runs_root: Path, device: str | None, experiments: Path | None) -> None:
    """A non-zero rank of a multi-task job: the trainer's DDP path (rank 0 owns the folder)."""
    from luseg.training.trainer import train

    kw = {"experiments": experiments} if experiments else {}
    train(item.config, runs_root / item.folder / item.run_id, device=device,
          teacher_overrides=item.teacher_overrides, **kw)  # fmt: skip
