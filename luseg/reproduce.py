"""The main job: `luseg reproduce` (what `nox -s reproduce_tables` runs) — data, sweeps, tables.

1. Generate every simulated dataset the sweeps need that is missing or was cut short (the simulator's
   arguments that the dataset YAML gives for the profile; `luseg.sweep.datasets.ensure_dataset`),
   each under its folder's lock.
2. Train and evaluate every run of the sweeps (as `luseg sweep`: skips finished runs, resumes started
   ones, goes on past a failed run and fails at the end). With `--jobs N` (default on a CPU: one job per
   core), N one-thread worker processes train side by side (`luseg.sweep.parallel`); the run-folder
   locks keep each run to one worker. The benchmark (`runtime` sweep) then runs alone, so its timings
   see a quiet machine.
3. Rebuild Tables I–V and the figures from the run artefacts (`luseg report`).

Rerunning after an interruption continues where it stopped. Two `luseg reproduce` in one folder share
the work: the second waits for a dataset the first is simulating (one line naming its PID), the two
leapfrog through the runs (run-folder locks) and the bench (the bench file's lock), and each item is
done once. Ctrl-C or SIGTERM stops the workers at a safe point (`luseg.sweep.parallel`) and exits
130; a worker that dies is told in one line, and its run is taken up by the last pass: the exit code is
non-zero only when that run is still unfinished at the end.

With `--launcher slurm` (`luseg.sweep.slurm`) steps 2 and 3 become Slurm jobs instead: one job per
run in job arrays (a Stage II run after its teacher), the benchmark after the trainings and a report
job after everything, so the tables are rebuilt on the cluster; the data of step 1 is still made here,
before anything is submitted. The command returns once they are submitted (`--wait`: once they have
ended), and a rerun submits only what is not done or still queued.

The default profile is `cpu`; the tables go
to `reports/` for `cpu` (the committed ones) and to `reports/<profile>/` for the others, so a smoke run
never overwrites the committed tables.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from luseg.config import EXPERIMENTS
from luseg.errors import LusegError
from luseg.report.cli import write_report
from luseg.runs import Run, check_name
from luseg.sweep import slurm, wall_clock
from luseg.sweep.datasets import check_made_as_asked, ensure_dataset
from luseg.sweep.execute import run_plan
from luseg.sweep.parallel import Death, run_workers
from luseg.sweep.plan import Plan, build_plan

SWEEPS = ("main", "per_scene", "ablation", "runtime")


def sweep_files(npo_root: str | None, experiments: Path = EXPERIMENTS) -> list[Path]:
    names = (*SWEEPS, "npo") if npo_root else SWEEPS
    return [experiments / "sweeps" / f"{name}.yaml" for name in names]


def default_reports(profile: str) -> Path:
    return Path("reports") if profile == "cpu" else Path("reports") / profile


def say(text: str) -> None:
    print(f"[reproduce] {text}", flush=True)


def reproduce(
    profile: str = "cpu",
    *,
    runs_root: Path = Path("runs"),
    reports: Path | None = None,
    npo_root: str | None = None,
    device: str | None = None,
    experiments: Path = EXPERIMENTS,
    jobs: int | None = None,
    cluster: slurm.SlurmOptions | None = None,
) -> int:
    """Run the whole pipeline for `profile`; returns the exit code (non-zero if any run failed).
    `cluster`: submit the runs, the bench and the report to Slurm with these settings instead."""
    start = time.perf_counter()
    clock = (time.time(), wall_clock.finished_runs(runs_root))  # for <runs-root>/reproduce-<profile>.jsonl
    reports = reports or default_reports(check_name(profile, "--profile"))
    sweeps = sweep_files(npo_root, experiments)
    plan = build_plan(sweeps, profile, npo_root=npo_root, experiments=experiments)
    if cluster is not None:
        slurm.check_cluster(cluster)  # before any simulation: a machine that cannot submit says so first
    if make_data(plan, profile):  # planned again: the manifests record what the simulator wrote
        plan = build_plan(sweeps, profile, npo_root=npo_root, experiments=experiments)
    if cluster is not None:
        say(f"submitting to Slurm: runs into {runs_root}, then luseg report --out {reports}")
        report = slurm.Extra(f"report-{profile}", ReportJob(str(runs_root), str(reports), profile))
        status = f"luseg sweep {' '.join(SWEEPS)} --profile {profile} --runs-root {runs_root} --status"
        return slurm.launch(
            plan, runs_root, cluster, status=status, device=device, experiments=experiments, extras=[report]
        )
    jobs = default_jobs(device) if jobs is None else jobs
    code, dead = 0, []
    try:
        if jobs > 1:
            say(f"luseg sweep ({profile}) into {runs_root}: {jobs} shards in parallel")
            code, dead = run_workers(plan, jobs, runs_root=runs_root, device=device, experiments=experiments)
        say(f"luseg sweep ({profile}) into {runs_root}")
        code = run_plan(plan, runs_root=runs_root, device=device, experiments=experiments) or code
        code = max(code, lost_work(dead))
    except KeyboardInterrupt:
        code = 130
        raise
    except BaseException:
        code = 1
        raise
    finally:  # a stopped invocation is timed too, so the total over resumes stays whole
        wall_clock.record(
            runs_root, profile, started=clock[0], exit_code=code, jobs=jobs, finished_at_start=clock[1]
        )
    say(f"luseg report --runs {runs_root} --out {reports} --profile {profile}")
    for path in write_report(runs_root, reports, profile):
        print(f"wrote {path}")
    minutes = (time.perf_counter() - start) / 60
    say(f"profile {profile} finished in {minutes:.1f} min (exit code {code})")
    return code


@dataclass(frozen=True)
class ReportJob:
    """The report as a Slurm job (pickled by submitit): `luseg report` once every run and bench job ended."""

    runs_root: str
    reports: str
    profile: str

    def __call__(self) -> None:
        for path in write_report(Path(self.runs_root), Path(self.reports), self.profile):
            print(f"wrote {path}", flush=True)


def make_data(plan: Plan, profile: str) -> bool:
    """Generate each simulated dataset the plan needs that is not ready; whether there was any. Under
    the folder's lock: a second `luseg reproduce` waits for the first (one line), then finds it ready."""
    todo = plan.missing_simulated()
    for ds, root in todo:
        summary = ensure_dataset(ds, profile, root, say)
        if summary is not None:
            say(f"wrote {summary.get('frames')} frames to {root}")
    for ds, root in plan.default_simulated():  # a folder from an older YAML is refused, not trained on
        check_made_as_asked(ds, profile, root)
    return bool(todo)


def lost_work(dead: list[Death]) -> int:
    """1 when a run a dead worker held is still unfinished after the last pass (told in one line), else 0."""
    code = 0
    for death in dead:
        if death.held is not None and not Run(death.held).is_done():
            say(f"{death.held}: not finished after {death.line()}; rerun the same command")
            code = 1
    return code


def default_jobs(device: str | None) -> int:
    """One worker per core on a CPU (at most 4: beyond that one process per run wastes memory), else 1."""
    import torch

    on_gpu = (device or "").startswith("cuda") or (device is None and torch.cuda.is_available())
    return 1 if on_gpu else max(1, min(4, len(os.sched_getaffinity(0))))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default="cpu", help="smoke | cpu | paper (default: cpu)")
    p.add_argument("--runs-root", type=Path, default=Path("runs"), help="runs folder (default: runs)")
    p.add_argument("--reports", type=Path, default=None, help="tables folder (default: reports[/<profile>])")
    p.add_argument("--npo-root", default=None, help="NPO dataset root: adds Table III")
    p.add_argument("--device", default=None, help="cpu, cuda (default: a GPU if there is one)")
    p.add_argument(
        "--jobs", type=int, default=None,
        help="training shards run side by side, one thread each (default: one per core on a CPU, 1 on a GPU)",
    )  # fmt: skip
    slurm.add_arguments(p)


def _cmd(args: argparse.Namespace) -> int:
    if args.jobs is not None and args.jobs < 1:
        raise LusegError(f"--jobs: expected an integer >= 1, got {args.jobs}")
    cluster = slurm.options_from(args) if args.launcher == "slurm" else None
    if cluster is not None and args.jobs is not None:
        raise LusegError("--jobs: not with --launcher slurm (every run is its own job there)")
    return reproduce(
        args.profile, runs_root=args.runs_root, reports=args.reports, npo_root=args.npo_root,
        device=args.device, jobs=args.jobs, cluster=cluster,
    )  # fmt: skip


def register(commands: Any) -> None:
    add_arguments(commands.add("reproduce", _cmd, "generate data, run the sweeps, rebuild Tables I-V"))
