"""`luseg sweep`: expand sweep files into runs and train them.

`luseg sweep SWEEP.yaml [SWEEP.yaml …] [--profile P] [--shard k/n] [--dry-run] [--runs-root runs]
[--data ROOT] [--npo-root ROOT] [--dataset NAME] [--set KEY=VALUE …] [--device D] [--data-commands]
[--no-bench] [--status] [--launcher local|slurm [--partition P] [--time T] [--cpus-per-job N]
[--gpus-per-job N] [--mem M] [--max-parallel N] [--slurm-set KEY=VALUE …] [--wait]]`

The sweep file's schema is `luseg.sweep.spec`, the plan (run ids, Stage I teachers, shards,
manifests) `luseg.sweep.plan`, running it (skip, resume, run locks, bench) `luseg.sweep.execute`,
or on a Slurm cluster `luseg.sweep.slurm` (`--status` lists where each item stands there).
This module is the command: its options, the dry-run listing and the `--data-commands` lines (the
`luseg simulate` command of each missing simulated dataset, one per line; the sweep never generates data).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, TextIO

from luseg.config import EXPERIMENTS, parse_overrides
from luseg.errors import LusegError
from luseg.sweep import slurm
from luseg.sweep.datasets import simulate_hint
from luseg.sweep.execute import BenchRunner, run_plan, status
from luseg.sweep.plan import Plan, build_plan, parse_shard, select_shard


def format_plan(plan: Plan, runs_root: Path, shard: tuple[int, int] = (0, 1)) -> str:
    """The dry-run listing: one line per item (index, status, folder/run id, label, seed, notes)."""
    selection = select_shard(plan, *shard)
    states = {item.run_id: status(item, runs_root) for item, _ in selection}
    counts = {s: sum(1 for v in states.values() if v == s) for s in ("done", "partial", "new")}
    k, n = shard
    head = f"plan: profile {plan.profile}, {len(plan.items)} items"
    if n > 1:
        head += f", shard {k}/{n}: {len(selection)} items ({sum(o for _, o in selection)} owned)"
    head += f" — {counts['done']} done, {counts['partial']} partial, {counts['new']} new"
    lines = [head]
    width = max((len(i.name) for i, _ in selection), default=0)
    for item, owned in selection:
        notes = []
        if item.deps:
            notes.append("after " + ", ".join(item.deps))
        if item.users:
            notes.append(f"teacher of {len(item.users)} run{'s' if len(item.users) > 1 else ''}")
        if item.links:
            notes.append("also in " + ", ".join(item.links))
        if not owned:
            notes.append("dependency")
        seed = "" if item.seed is None else f"seed {item.seed}"
        lines.append(
            f"  {item.index:3d}  {states[item.run_id]:7s}  {item.name:{width}s}  {item.label}"
            f"{'  ' + seed if seed else ''}{'  (' + '; '.join(notes) + ')' if notes else ''}"
        )
    for folder, manifest in plan.manifests.items():
        if manifest.runs_from:
            done = sum(1 for r in manifest.entries if (runs_root / r.path / "DONE").is_file())
            lines.append(
                f"  {folder}: reuses {len(manifest.entries)} runs of {manifest.runs_from} ({done} done)"
            )
    lines += [f"  {note}" for note in plan.notes]
    return "\n".join(lines)


def data_commands(plan: Plan) -> list[str]:
    """The `luseg simulate` line of every missing simulated dataset the plan needs (each folder once)."""
    return [simulate_hint(ds, plan.profile, root) for ds, root in plan.missing_simulated()]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "sweeps", nargs="+", type=Path, metavar="SWEEP",
        help="sweep files in order: a path, or the name of a shipped sweep (main, per_scene, ablation, "
        "runtime, npo, variants: experiments/sweeps/NAME.yaml, also after a non-editable install)",
    )  # fmt: skip
    p.add_argument("--profile", default="cpu", help="smoke | cpu | paper (default: cpu)")
    p.add_argument("--shard", default=None, metavar="k/n", help="run the items with index %% n == k")
    p.add_argument(
        "--dry-run", action="store_true", help="print the plan (run ids, done/partial/new), train nothing"
    )
    p.add_argument(
        "--data-commands", action="store_true",
        help="print the `luseg simulate` command of each missing simulated dataset, one per line, and exit",
    )  # fmt: skip
    p.add_argument("--runs-root", type=Path, default=Path("runs"), help="runs folder (default: runs)")
    p.add_argument(
        "--data", default=None, help="root of the LunarSeg-layout dataset (default: the dataset YAML's)"
    )
    p.add_argument(
        "--npo-root", default=None, help="root of the NPO dataset (the npo sweep runs only with it)"
    )
    p.add_argument(
        "--dataset", default=None, help="dataset description for LunarSeg-layout sweeps, e.g. lunarseg"
    )
    p.add_argument("--set", dest="overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="overrides for every run (they change the run ids)")  # fmt: skip
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: a GPU if there is one)")
    p.add_argument(
        "--experiments", type=Path, default=EXPERIMENTS, help="config folder (default: experiments/)"
    )
    p.add_argument("--no-bench", action="store_true", help="train only: leave the benchmark items for later")
    p.add_argument(
        "--status", action="store_true",
        help="list every item: done / running (job id, node) / queued / failed (the last line of its log)",
    )  # fmt: skip
    slurm.add_arguments(p)


def sweep_file(given: Path, experiments: Path) -> Path:
    """`given` itself, or for a bare name that is no file (`main`) the shipped `experiments/sweeps/main.yaml`."""
    shipped = experiments / "sweeps" / f"{given}.yaml"
    return shipped if not given.exists() and given.suffix == "" and shipped.is_file() else given


def run_sweep(args: argparse.Namespace, out: TextIO | None = None, bench: BenchRunner | None = None) -> int:
    """`luseg sweep` with parsed options (`bench`: a stand-in for `luseg bench`, for tests)."""
    out = out or sys.stdout
    plan = build_plan(
        [sweep_file(s, args.experiments) for s in args.sweeps], args.profile, data=args.data, npo_root=args.npo_root, dataset=args.dataset,
        overrides=parse_overrides(args.overrides), experiments=args.experiments,
    )  # fmt: skip
    shard = parse_shard(args.shard)
    if getattr(args, "data_commands", False):
        for line in data_commands(plan):
            print(line, file=out)
        return 0
    if args.dry_run:
        print(format_plan(plan, args.runs_root, shard), file=out)
        return 0
    if getattr(args, "status", False):
        return slurm.show_status(plan, args.runs_root, out)
    if getattr(args, "launcher", "local") == "slurm":
        if args.shard is not None:
            raise LusegError("--shard: not with --launcher slurm (every item is its own job there)")
        status = f"luseg sweep {' '.join(map(str, args.sweeps))} --profile {args.profile} --runs-root {args.runs_root} --status"
        return slurm.launch(
            plan, args.runs_root, slurm.options_from(args), out=out, status=status, device=args.device,
            experiments=args.experiments, skip_bench=getattr(args, "no_bench", False),
        )  # fmt: skip
    return run_plan(
        plan, runs_root=args.runs_root, shard=shard, device=args.device, experiments=args.experiments,
        skip_bench=getattr(args, "no_bench", False), bench=bench, out=out,
    )  # fmt: skip


def _cmd(args: argparse.Namespace) -> int:
    return run_sweep(args)


def register(commands: Any) -> None:
    add_arguments(
        commands.add("sweep", _cmd, "train the runs of sweep files (skips finished, resumes started)")
    )
