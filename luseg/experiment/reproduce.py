"""The main job: `luseg reproduce` (what `nox -s reproduce_tables` runs) — data, sweeps, tables.

1. Generate every simulated dataset the sweeps need and that is missing (`luseg simulate …`, the command
   the dataset YAML gives for the profile).
2. Train and evaluate every run of the sweeps (`luseg sweep`: skips finished runs, resumes started ones,
   goes on past a failed run and fails at the end). With `--jobs N` (default on a CPU: one job per core),
   N sweep shards train side by side, one intra-op thread each: on a small CPU, two one-thread
   processes do ~1.5x the work of one two-thread process, and they do not slow each other down the way
   spin-waiting OpenMP threads do when anything else runs. The run-folder locks keep each run to one
   shard. The benchmark (`runtime` sweep) then runs alone, so its timings see a quiet machine.
3. Rebuild Tables I–V and the figures from the run artefacts (`luseg report`).

Rerunning after an interruption continues where it stopped. The default profile is `cpu`; the tables go
to `reports/` for `cpu` (the committed ones) and to `reports/<profile>/` for the others, so a smoke run
never overwrites the committed tables.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import threading
import time
from pathlib import Path

from luseg.config import EXPERIMENTS
from luseg.errors import LusegError
from luseg.experiment import sweep
from luseg.report.tables import write_report

SWEEPS = ("main", "per_scene", "ablation", "runtime")


def sweep_files(npo_root: str | None, experiments: Path = EXPERIMENTS) -> list[Path]:
    names = (*SWEEPS, "npo") if npo_root else SWEEPS
    return [experiments / "sweeps" / f"{name}.yaml" for name in names]


def default_reports(profile: str) -> Path:
    return Path("reports") if profile == "cpu" else Path("reports") / profile


def reproduce(
    profile: str = "cpu",
    runs_root: Path = Path("runs"),
    reports: Path | None = None,
    npo_root: str | None = None,
    device: str | None = None,
    experiments: Path = EXPERIMENTS,
    jobs: int | None = None,
) -> int:
    """Run the whole pipeline for `profile`; returns the exit code (non-zero if any run failed)."""
    from luseg.cli import main as luseg_main  # the simulator is a plug-in command of the CLI

    start = time.perf_counter()
    reports = reports or default_reports(profile)
    args = sweep_args(profile, runs_root, npo_root, device, experiments)
    plan = sweep.build_plan(args.sweeps, profile, npo_root=npo_root, experiments=experiments)
    for argv in sweep.data_commands(plan):
        print(f"[reproduce] {shlex.join(argv)}", flush=True)
        if luseg_main(argv[1:]) != 0:
            raise LusegError(f"dataset generation failed: {shlex.join(argv)}")
    jobs = default_jobs(device) if jobs is None else jobs
    code = 0
    if jobs > 1:
        print(f"[reproduce] luseg sweep ({profile}) into {runs_root}: {jobs} shards in parallel", flush=True)
        code = run_shards(args, jobs, runs_root)
    print(f"[reproduce] luseg sweep ({profile}) into {runs_root}", flush=True)
    code = sweep.run_sweep(args) or code
    print(f"[reproduce] luseg report --runs {runs_root} --out {reports} --profile {profile}", flush=True)
    for path in write_report(runs_root, reports, profile):
        print(f"wrote {path}")
    minutes = (time.perf_counter() - start) / 60
    print(f"[reproduce] profile {profile} finished in {minutes:.1f} min (exit code {code})", flush=True)
    return code


def default_jobs(device: str | None) -> int:
    """One shard per core on a CPU (at most 4: beyond that one process per run wastes memory), else 1."""
    import torch

    on_gpu = (device or "").startswith("cuda") or (device is None and torch.cuda.is_available())
    return 1 if on_gpu else max(1, min(4, len(os.sched_getaffinity(0))))


def run_shards(args: argparse.Namespace, jobs: int, runs_root: Path) -> int:
    """Train the sweeps' runs in `jobs` processes with one thread each (bench items excluded).

    Every process walks the whole plan; a run another process holds (its run-folder lock) is put off
    and taken up again at the end, so the processes leapfrog through the plan and share it out as
    they go, however long each run takes, and a Stage II run waits until its teacher is finished.
    Each process's progress bars go to `<runs_root>/logs/shard-k.log`; its item lines are printed here
    with a `[shard k]` prefix. Returns the largest exit code."""
    logs = runs_root / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    base = [sys.executable, "-m", "luseg.cli", "sweep", *map(str, args.sweeps), "--profile", args.profile,
            "--runs-root", str(runs_root), "--experiments", str(args.experiments), "--no-bench"]  # fmt: skip
    if args.npo_root:
        base += ["--npo-root", args.npo_root]
    if args.device:
        base += ["--device", args.device]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    procs, pumps = [], []
    for k in range(jobs):
        log = (logs / f"shard-{k}.log").open("w")
        proc = subprocess.Popen(base, stdout=subprocess.PIPE, stderr=log, env=env, text=True)
        pump = threading.Thread(target=_prefix_lines, args=(proc, f"[shard {k}] "), daemon=True)
        pump.start()
        procs.append((proc, log))
        pumps.append(pump)
    try:
        codes = [proc.wait() for proc, _ in procs]
    except KeyboardInterrupt:  # Ctrl-C reaches the shards too (same process group); let them save
        codes = [proc.wait() for proc, _ in procs]
        raise
    finally:
        for pump in pumps:
            pump.join(timeout=5)
        for _, log in procs:
            log.close()
    return max(codes)


def _prefix_lines(proc: subprocess.Popen, prefix: str) -> None:
    for line in proc.stdout:
        print(prefix + line, end="", flush=True)


def sweep_args(
    profile: str, runs_root: Path, npo_root: str | None, device: str | None, experiments: Path
) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sweep.add_arguments(parser)
    argv = [str(p) for p in sweep_files(npo_root, experiments)]
    argv += ["--profile", profile, "--runs-root", str(runs_root), "--experiments", str(experiments)]
    if npo_root:
        argv += ["--npo-root", npo_root]
    if device:
        argv += ["--device", device]
    return parser.parse_args(argv)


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


def _cmd(args: argparse.Namespace) -> int:
    if args.jobs is not None and args.jobs < 1:
        raise LusegError(f"--jobs: expected an integer >= 1, got {args.jobs}")
    return reproduce(args.profile, args.runs_root, args.reports, args.npo_root, args.device, jobs=args.jobs)


def register(commands) -> None:
    add_arguments(commands.add("reproduce", _cmd, "generate data, run the sweeps, rebuild Tables I-V"))


if __name__ == "__main__":
    from luseg.cli import module_main

    sys.exit(module_main("reproduce"))
