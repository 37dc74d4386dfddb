"""Where a sweep item stands on Slurm: the files its jobs leave, the queue, and `luseg sweep --status`.

Every item has a `slurm/` folder: `<run>/slurm/` for a run, `<sweep>/slurm/<stem>/` for a bench file,
`<runs-root>/slurm/<name>/` for an extra job (the report). In it:

- `job.json`, written by the submitter: the job id of the item's latest job (`123_4`: task 4 of array
  123), the array's name and when it was submitted;
- `<job id>.log`: everything the item's job printed (its progress lines, the trainer's epochs,
  tracebacks), appended across requeues; a multi-task job's other ranks write `<job id>.rank<r>.log`;
- `state.json`, written by the job: running / requeued / failed / done, the node, one line saying why.

submitit's own files (the sbatch scripts, pickles, and its wrapper logs, which hold what happened
before the job could open its log) are in `<runs-root>/slurm/submitit/`.

An item is done when a finished copy exists (DONE, or the bench file), whatever the queue says; else
running or queued when its latest job is (squeue), failed when that job has ended, and not submitted
without a job. The files are the source of truth: squeue forgets a job minutes after it ends.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from luseg.errors import LusegError
from luseg.runs import finished_copy, read_json, write_json
from luseg.sweep.manifest import Manifest

RECORD, STATE = "job.json", "state.json"
SUBMITIT = Path("slurm") / "submitit"  # under the runs root
RUNNING = {
    "RUNNING",
    "COMPLETING",
    "CONFIGURING",
    "SIGNALING",
    "STAGE_OUT",
    "SUSPENDED",
    "RESIZING",
    "STOPPED",
}
QUEUED = {"PENDING", "REQUEUED", "REQUEUE_HOLD", "REQUEUE_FED", "SPECIAL_EXIT"}
ORDER = ("done", "running", "queued", "failed", "not submitted")


def slurm_dir(runs_root: str | Path, folder: str, run_id: str, kind: str = "train") -> Path:
    """The item's `slurm/` folder (module docstring); `kind` train | bench | extra."""
    root = Path(runs_root)
    if kind == "bench":
        return root / folder / "slurm" / Path(run_id).stem
    if kind == "extra":
        return root / "slurm" / run_id
    return root / folder / run_id / "slurm"


def job_log(folder: Path, job_id: str, rank: int = 0) -> Path:
    return folder / (f"{job_id}.log" if rank == 0 else f"{job_id}.rank{rank}.log")


def write_record(folder: Path, job_id: str, array: str) -> None:
    write_json(
        folder / RECORD, {"job_id": job_id, "array": array, "submitted": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    )


def read_record(folder: Path) -> dict | None:
    """job.json, or None when the item was never submitted (a torn file counts as never)."""
    try:
        record = read_json(folder / RECORD) if (folder / RECORD).is_file() else None
    except LusegError:
        return None
    return record if isinstance(record, dict) and record.get("job_id") else None


def write_state(folder: Path, job_id: str, state: str, line: str = "") -> None:
    """state.json of the item's running job (the job itself writes it)."""
    write_json(folder / STATE, {"job_id": job_id, "state": state, "node": os.uname().nodename, "line": line})


# --- the queue ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Queued:
    """One squeue row: the job's state, its node (running) and squeue's reason (pending)."""

    state: str
    node: str
    reason: str


def parse_squeue(text: str) -> dict[str, Queued]:
    """`squeue -h -r -o %i|%T|%N|%r` output -> job id -> row (array tasks one per line: `-r`)."""
    out = {}
    for line in text.splitlines():
        parts = line.strip().split("|")
        if len(parts) == 4 and parts[0]:
            out[parts[0]] = Queued(parts[1], parts[2], parts[3])
    return out


def squeue() -> dict[str, Queued]:
    """This user's jobs that squeue still knows (array tasks one by one)."""
    if shutil.which("squeue") is None:
        raise LusegError("--launcher slurm: squeue is not on PATH (run on a Slurm login node)")
    cmd = ["squeue", "--me", "-h", "-r", "-o", "%i|%T|%N|%r"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise LusegError(f"squeue failed: {(done.stderr or done.stdout).strip().splitlines()[-1:]}")
    return parse_squeue(done.stdout)


def live_job(folder: Path, queue: Mapping[str, Queued]) -> str | None:
    """The job id of the item's latest job when squeue has it queued or running, else None."""
    record = read_record(folder)
    row = queue.get(record["job_id"]) if record else None
    return record["job_id"] if row is not None and row.state in RUNNING | QUEUED else None


# --- one item ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Status:
    state: str  # one of ORDER
    job_id: str | None = None
    detail: str = ""  # running: the node; queued: squeue's reason; failed: the last line of its log
    log: Path | None = None


def last_line(path: Path) -> str:
    """The last non-empty line of a log (a progress bar's last `\\r` segment), '' without one."""
    try:
        with path.open("rb") as f:
            f.seek(max(0, os.path.getsize(path) - 8192))
            tail = f.read().decode(errors="replace")
    except OSError:
        return ""
    lines = [seg.strip() for line in tail.splitlines() for seg in line.split("\r")[-1:]]
    return next((line for line in reversed(lines) if line), "")


def item_status(folder: Path, done: bool, queue: Mapping[str, Queued], runs_root: Path) -> Status:
    """Where one item stands (module docstring)."""
    if done:
        return Status("done")
    record = read_record(folder)
    if record is None:
        return Status("not submitted")
    job = record["job_id"]
    log = job_log(folder, job)
    row = queue.get(job)
    if row is not None and row.state in RUNNING:
        return Status("running", job, row.node, log)
    if row is not None and row.state in QUEUED:
        return Status("queued", job, row.reason if row.reason not in ("", "None") else row.state.lower(), log)
    state = _read_state(folder, job)
    line = state.get("line") or last_line(log)
    if not log.is_file():  # it never ran: submitit's wrapper log says why, or the queue does
        wrapper = runs_root / SUBMITIT / f"{job}_0_log.err"
        line = last_line(wrapper) or (f"{row.state.lower()} before it started" if row else "")
        line = line or "ended before it started (a job it waited for failed, or it was cancelled)"
        log = wrapper if wrapper.is_file() else None
    return Status("failed", job, line, log)


def _read_state(folder: Path, job: str) -> dict:
    try:
        state = json.loads((folder / STATE).read_text())
    except (OSError, ValueError):
        return {}
    return state if isinstance(state, dict) and state.get("job_id") == job else {}


# --- the listing -------------------------------------------------------------------------------------


@dataclass
class Entry:
    """One item as `--status` lists it: its name, label and seed, its slurm folder and whether it is done."""

    name: str
    label: str
    seed: int | None
    folder: Path
    done: bool


def manifest_entries(runs_root: Path, manifests: Iterable[Manifest]) -> list[Entry]:
    """The items the manifests name (rows, their Stage I teachers, bench files), each run once."""
    found: dict[str, Entry] = {}
    labels: dict[str, list[str]] = {}
    for m in manifests:
        if m.bench_file:
            path = runs_root / m.sweep / m.bench_file
            folder = slurm_dir(runs_root, m.sweep, m.bench_file, "bench")
            found[path.as_posix()] = Entry(
                f"{m.sweep}/{m.bench_file}", "luseg bench", None, folder, path.is_file()
            )
        for row in m.entries:
            home = row.path.rsplit("/", 1)[0]
            for rid, label in ((row.teacher, None), (row.run_id, f"{m.sweep}: {row.label}")):
                if rid is None:
                    continue
                if rid not in found:
                    found[rid], labels[rid] = _run_entry(runs_root, home, rid, row.seed), []
                if label and label not in labels[rid]:
                    labels[rid].append(label)
    for rid, names in labels.items():
        found[rid].label = "; ".join(names) or "Stage I teacher"
    return list(found.values())


def _run_entry(runs_root: Path, folder: str, rid: str, seed: int | None) -> Entry:
    """A run's entry: its slurm folder is in its home folder, wherever a sweep links it from."""
    # The run's own folder, not a sweep's link to it (a run listed by two sweeps lives in the first).
    records = sorted(p for p in runs_root.glob(f"*/{rid}/slurm/{RECORD}") if not p.parent.parent.is_symlink())
    home = records[0].parent if records else slurm_dir(runs_root, folder, rid)
    done = finished_copy(runs_root, rid, [folder]) is not None
    return Entry(f"{home.parent.parent.name}/{rid}", "", seed, home, done)


def status_lines(
    entries: list[Entry], queue: Mapping[str, Queued], runs_root: Path, head: str
) -> tuple[list[str], int]:
    """The `--status` listing and the number of failed items."""
    rows = [(e, item_status(e.folder, e.done, queue, runs_root)) for e in entries]
    counts = {s: sum(1 for _, st in rows if st.state == s) for s in ORDER}
    lines = [f"{head}: {len(rows)} items — " + ", ".join(f"{counts[s]} {s}" for s in ORDER)]
    width = max((len(e.name) for e in entries), default=0)
    for e, st in sorted(rows, key=lambda r: ORDER.index(r[1].state)):
        seed = "" if e.seed is None else f", seed {e.seed}"
        lines.append(f"  {st.state:13s}  {e.name:{width}s}  ({e.label}{seed}){_detail(st)}")
    return lines, counts["failed"]


def _detail(st: Status) -> str:
    if st.state == "running":
        return f"  job {st.job_id} on {st.detail or '?'}"
    if st.state == "queued":
        return f"  job {st.job_id} ({st.detail})"
    if st.state == "failed":
        return f"  job {st.job_id}: {st.detail}" + (f"  (log {st.log})" if st.log else "")
    return ""
