"""The main job: `luseg reproduce` (what `nox -s reproduce_tables` runs) — data, sweeps, tables.

1. Generate every simulated dataset the sweeps need and that is missing (`luseg simulate …`, the command
   the dataset YAML gives for the profile).
2. Train and evaluate every run of the sweeps (`luseg sweep`: skips finished runs, resumes started ones,
   goes on past a failed run and fails at the end).
3. Rebuild Tables I–V and the figures from the run artefacts (`luseg report`).

Rerunning after an interruption continues where it stopped. The default profile is `cpu`; the tables go
to `reports/` for `cpu` (the committed ones) and to `reports/<profile>/` for the others, so a smoke run
never overwrites the committed tables.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from luseg import sweep
from luseg.config import EXPERIMENTS
from luseg.errors import LusegError
from luseg.report import write_report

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
    print(f"[reproduce] luseg sweep ({profile}) into {runs_root}", flush=True)
    code = sweep.run_sweep(args)
    print(f"[reproduce] luseg report --runs {runs_root} --out {reports} --profile {profile}", flush=True)
    for path in write_report(runs_root, reports, profile):
        print(f"wrote {path}")
    minutes = (time.perf_counter() - start) / 60
    print(f"[reproduce] profile {profile} finished in {minutes:.1f} min (exit code {code})", flush=True)
    return code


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


def _cmd(args: argparse.Namespace) -> int:
    return reproduce(args.profile, args.runs_root, args.reports, args.npo_root, args.device)


def register(commands) -> None:
    add_arguments(commands.add("reproduce", _cmd, "generate data, run the sweeps, rebuild Tables I-V"))


if __name__ == "__main__":
    from luseg.cli import module_main

    sys.exit(module_main("reproduce"))
