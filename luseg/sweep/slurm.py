"""The Slurm launcher: `luseg sweep … --launcher slurm` and `luseg reproduce --launcher slurm`.

The plan is the local launcher's (`luseg.sweep.plan`), and so are the manifests, the data check
and each job's work (`luseg.sweep.slurm_task`); this module only decides what to submit and
submits it through submitit: one job per item in job arrays with their dependencies
(`luseg.sweep.slurm_jobs`). The run folders stay the source of truth: an item with a finished
copy is not submitted, one whose latest job is still queued or running is not submitted again (its
dependents wait for that job), so rerunning the same command after a failure or a lost job submits
exactly what is left (`luseg.sweep.slurm_status`).

Errors are one line and exit code 2: no `sbatch` on PATH, an unknown `--partition`, an sbatch refusal
(naming the array's items; the arrays that do not depend on it are still submitted), and with `--wait`
or `--status` each failed item (naming its log), while every other item goes on.
"""

from __future__ import annotations

import argparse
import math
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from luseg.errors import LusegError
from luseg.sweep.execute import check_data, find_done, write_manifests
from luseg.sweep.manifest import Manifest, manifest_path
from luseg.sweep.plan import Plan
from luseg.sweep.slurm_jobs import Array, dependency, job_graph
from luseg.sweep.slurm_status import (
    QUEUED,
    RUNNING,
    SUBMITIT,
    live_job,
    manifest_entries,
    slurm_dir,
    squeue,
    status_lines,
    write_record,
)  # fmt: skip
from luseg.sweep.slurm_task import SlurmTask

MANAGED = {"array", "output", "error", "dependency", "signal", "open-mode", "job-name"}  # the launcher's own
POLL_S = 5.0  # --wait: seconds between two looks at the queue
INSTALL = "pip install -c constraints.txt -e '.[cluster]'"


@dataclass(frozen=True)
class SlurmOptions:
    """The sbatch settings of every job (None: the cluster's default)."""

    partition: str | None = None
    minutes: int = 24 * 60
    cpus_per_job: int | None = None
    gpus_per_job: int = 0
    mem: str | None = None
    max_parallel: int | None = None
    extra: dict[str, str] = field(default_factory=dict)  # --slurm-set KEY=VALUE
    wait: bool = False

    def parameters(self, name: str) -> dict[str, Any]:
        """submitit's SlurmExecutor parameters of one array (without its dependency)."""
        tasks = max(1, self.gpus_per_job)
        cpus = None if self.cpus_per_job is None else max(1, self.cpus_per_job // tasks)
        params: dict[str, Any] = {
            "job_name": "luseg-" + name.split(" (")[0].replace(" ", ""),
            "time": self.minutes,
            "setup": ["export OMP_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1} MKL_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}"],
            "additional_parameters": dict(self.extra),
        }  # fmt: skip
        optional = {"partition": self.partition, "cpus_per_task": cpus, "mem": self.mem,
                    "array_parallelism": self.max_parallel}  # fmt: skip
        params.update({k: v for k, v in optional.items() if v is not None})
        if self.gpus_per_job > 0:
            params.update(gpus_per_node=self.gpus_per_job, ntasks_per_node=tasks)
        return params


def parse_minutes(text: str) -> int:
    """A Slurm time limit (`90`, `1:30:00`, `2-00:00:00`, `1-12`) in whole minutes, rounded up."""
    try:
        days, _, clock = text.rpartition("-") if "-" in text else ("0", "", text)
        parts = [float(p) for p in clock.split(":")]
        if "-" in text:  # days-hours[:minutes[:seconds]]
            h, m, s = [*parts, 0, 0][:3]
        else:  # minutes | minutes:seconds | hours:minutes:seconds
            h, m, s = {1: (0, parts[0], 0), 2: (0, *parts), 3: tuple(parts)}[len(parts)]
        total = int(days) * 1440 + h * 60 + m + s / 60
    except (ValueError, KeyError):
        raise LusegError(f"--time {text!r}: expected minutes, HH:MM:SS or D-HH:MM:SS") from None
    if total <= 0:
        raise LusegError(f"--time {text!r}: must be more than 0")
    return math.ceil(total)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The launcher's options (`luseg sweep` and `luseg reproduce`)."""
    g = p.add_argument_group("cluster (--launcher slurm)")
    g.add_argument("--launcher", choices=("local", "slurm"), default="local",
                   help="local: train here (default); slurm: submit one job per item (job arrays) through submitit")  # fmt: skip
    g.add_argument("--partition", default=None, help="Slurm partition (default: the cluster's)")
    g.add_argument(
        "--time", default="24:00:00", help="time limit per job (default 24:00:00); jobs are requeued at it"
    )
    g.add_argument("--cpus-per-job", type=int, default=None, help="CPUs per item (default: the cluster's)")
    g.add_argument("--gpus-per-job", type=int, default=0, help="GPUs per item; N > 1 runs it as N DDP tasks")
    g.add_argument("--mem", default=None, help="memory per node of a job, as sbatch takes it (e.g. 16G)")
    g.add_argument(
        "--max-parallel", type=int, default=None, help="at most this many jobs of an array at once"
    )
    g.add_argument("--slurm-set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="any other sbatch option, e.g. account=proj qos=high constraint=a100")  # fmt: skip
    g.add_argument(
        "--wait", action="store_true", help="after submitting, wait for the jobs and list what failed"
    )


def options_from(args: argparse.Namespace) -> SlurmOptions:
    extra = {}
    for pair in args.slurm_set:
        key, sep, value = pair.partition("=")
        key = key.strip().lstrip("-").replace("_", "-")
        if not sep or not key or not key.replace("-", "").isalnum():
            raise LusegError(f"--slurm-set {pair!r}: expected KEY=VALUE (an sbatch option without --)")
        if key in MANAGED:
            raise LusegError(
                f"--slurm-set {key}: set by the launcher itself (use --max-parallel for the array throttle)"
            )
        extra[key] = value
    for name in ("cpus_per_job", "max_parallel"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise LusegError(f"--{name.replace('_', '-')}: expected an integer >= 1")
    if args.gpus_per_job < 0:
        raise LusegError("--gpus-per-job: expected an integer >= 0")
    return SlurmOptions(args.partition, parse_minutes(args.time), args.cpus_per_job, args.gpus_per_job,
                        args.mem, args.max_parallel, extra, args.wait)  # fmt: skip


# --- before submitting -------------------------------------------------------------------------------


def check_cluster(options: SlurmOptions) -> None:
    """One line when this machine cannot submit: no sbatch, no submitit, or an unknown partition."""
    if shutil.which("sbatch") is None:
        raise LusegError(
            "--launcher slurm: sbatch is not on PATH (run on a Slurm login node, or --launcher local)"
        )
    try:
        import submitit  # noqa: F401
    except ImportError:
        raise LusegError(f"--launcher slurm needs submitit: {INSTALL}") from None
    if options.partition is not None:
        found = subprocess.run(["sinfo", "-h", "-o", "%R"], capture_output=True, text=True, timeout=120)
        names = sorted(set(found.stdout.split()))
        if found.returncode == 0 and options.partition not in names:
            raise LusegError(
                f"--partition {options.partition}: no such partition (this cluster has: {', '.join(names) or 'none'})"
            )


# --- submitting --------------------------------------------------------------------------------------


@dataclass
class Extra:
    """A job beside the items (the report): its name, what it calls, and that it runs after them."""

    name: str
    call: Callable[[], Any]


@dataclass
class Submitted:
    job_ids: dict[str, str] = field(default_factory=dict)  # run id (or extra name) -> job id
    refused: list[str] = field(default_factory=list)  # one line each


def submit(
    plan: Plan, runs_root: Path, options: SlurmOptions, *, device: str | None = None,
    experiments: Path | None = None, skip_bench: bool = False, extras: Sequence[Extra] = (),
    out: TextIO | None = None,
) -> tuple[Submitted, dict[str, str]]:  # fmt: skip
    """Submit what is not done and not already queued (module docstring); (what was submitted, the
    live jobs of earlier submissions: run id -> job id)."""
    out = out or sys.stdout
    say = lambda line: print(f"[slurm] {line}", file=out, flush=True)  # noqa: E731
    check_cluster(options)
    done = {i.run_id for i in plan.items if find_done(i, runs_root) is not None}
    queue = squeue()
    live = {i.run_id: j for i in plan.items if i.run_id not in done
            and (j := live_job(slurm_dir(runs_root, i.folder, i.run_id, i.kind), queue))}  # fmt: skip
    check_data(plan, [i for i in plan.items if i.run_id not in done | set(live)])
    write_manifests(plan, runs_root)
    arrays = job_graph(plan, done, live, skip_bench=skip_bench, extra=[e.name for e in extras])
    calls = {e.name: e.call for e in extras}
    result = Submitted()
    for rid, job in live.items():
        say(f"{plan.item(rid).name}: job {job} is still queued or running; not submitted again")
    for array in arrays:
        tasks = _tasks(plan, runs_root, array, calls, device, experiments)
        try:
            dep = dependency(array, result.job_ids)
        except KeyError:
            result.refused.append(f"{array.name}: not submitted (a job it waits for was refused)")
            say(result.refused[-1])
            continue
        try:
            ids = _sbatch(runs_root, options, array, tasks, dep)
        except Exception as err:  # sbatch's refusal, or a setting submitit rejects: one line
            text = str(err).strip().splitlines()
            why = next((line for line in reversed(text) if line.strip()), type(err).__name__)
            names = ", ".join(i.name for i in array.items) or array.name
            result.refused.append(f"sbatch refused {array.name} ({names}): {why.strip()}")
            say(result.refused[-1])
            continue
        for key, task, job in zip(_keys(array), tasks, ids):
            result.job_ids[key] = job
            write_record(Path(task.folder), job, array.name)
        head = ids[0].split("_")[0]
        say(f"{array.name}: job {head} ({len(ids)} job{'s' if len(ids) > 1 else ''}"
            f"{', after ' + dep if dep else ''}): {', '.join(i.name for i in array.items) or array.name}")  # fmt: skip
    if not arrays and not live:
        say(f"nothing to submit: all {len(plan.items)} items are done")
    return result, live


def _keys(array: Array) -> list[str]:
    return [array.extra] if array.extra else [i.run_id for i in array.items]


def _tasks(plan: Plan, runs_root: Path, array: Array, calls: dict, device: str | None,
           experiments: Path | None) -> list[SlurmTask]:  # fmt: skip
    if array.extra:
        folder = slurm_dir(runs_root, "", array.extra, "extra")
        return [SlurmTask(str(folder), str(runs_root), call=calls[array.extra])]
    exp = None if experiments is None else str(experiments)
    return [SlurmTask(str(slurm_dir(runs_root, i.folder, i.run_id, i.kind)), str(runs_root), plan=plan,
                      item=i.run_id, device=device, experiments=exp) for i in array.items]  # fmt: skip


def _sbatch(runs_root: Path, options: SlurmOptions, array: Array, tasks: list, dep: str | None) -> list[str]:
    """One sbatch call through submitit: the job ids, in task order."""
    import submitit

    executor = submitit.SlurmExecutor(folder=runs_root / SUBMITIT, python=shlex.quote(sys.executable))
    params = options.parameters(array.name)
    if dep:
        params["dependency"] = dep
        params["additional_parameters"]["kill-on-invalid-dep"] = "yes"  # a failed teacher ends its students
    executor.update_parameters(**params)
    for task in tasks:
        Path(task.folder).mkdir(parents=True, exist_ok=True)
    return [job.job_id for job in executor.submit_array(tasks)]


# --- waiting and the status --------------------------------------------------------------------------


def wait(job_ids: Sequence[str], out: TextIO, poll_s: float = POLL_S) -> None:
    """Block until none of `job_ids` is queued or running; one line whenever the counts change."""
    said = None
    while True:
        queue = squeue()
        states = [queue[j].state for j in job_ids if j in queue]
        running = sum(s in RUNNING for s in states)
        queued = sum(s in QUEUED for s in states)
        if running + queued == 0:
            return
        if (running, queued) != said:
            print(f"[slurm] waiting: {running} running, {queued} queued", file=out, flush=True)
            said = (running, queued)
        time.sleep(poll_s)


def show_status(plan: Plan, runs_root: Path, out: TextIO) -> int:
    """`--status`: every item of the sweeps' manifests; exit code 2 when any failed, else 0."""
    manifests = []
    for folder, planned in plan.manifests.items():
        path = manifest_path(runs_root, folder, plan.profile)
        manifests.append(Manifest.read(path) if path.is_file() else planned)
    try:
        queue = squeue()
    except LusegError as err:
        print(f"(queue not read: {err})", file=out)
        queue = {}
    head = f"status: profile {plan.profile}, runs {runs_root}"
    lines, failed = status_lines(manifest_entries(runs_root, manifests), queue, runs_root, head)
    print("\n".join(lines), file=out, flush=True)
    return 2 if failed else 0


def launch(
    plan: Plan, runs_root: Path, options: SlurmOptions, out: TextIO | None = None, status: str = "--status",
    **kw: Any,
) -> int:  # fmt: skip
    """Submit (and with `--wait` wait, then list): 0 when all went well, 2 on a refusal or a failed item.
    `status`: the command that lists them (said after submitting)."""
    out = out or sys.stdout
    for note in plan.notes:
        print(note, file=out)
    result, live = submit(plan, runs_root, options, out=out, **kw)
    if not options.wait:
        if result.job_ids:
            print(f"[slurm] follow them with: {status}", file=out)
        return 2 if result.refused else 0
    wait([*result.job_ids.values(), *live.values()], out)
    code = show_status(plan, runs_root, out)
    for line in result.refused:
        print(f"error: {line}", file=out)
    return 2 if result.refused else code
