"""`luseg train`: the command line of the trainer (luseg.training.trainer).

Under torchrun the same command trains data-parallel:
`torchrun --standalone --nproc-per-node 2 -m luseg.cli train --model M --data ROOT --out RUN`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from luseg.config import EXPERIMENTS, merge, parse_overrides, resolve
from luseg.runs import Run
from luseg.training.trainer import train


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="model config name (experiments/models/<model>.yaml)")
    p.add_argument("--data", default=None, help="dataset root (default: the profile's data.root)")
    p.add_argument("--out", required=True, type=Path, help="run folder (created; resumed if it exists)")
    p.add_argument("--profile", default="cpu", help="smoke | cpu | paper (default: cpu)")
    p.add_argument(
        "--recipe",
        default=None,
        help="recipe name in the model YAML (default: the profile's, else reference)",
    )
    p.add_argument("--teacher", default=None, type=Path, help="finished Stage I run folder (Stage II models)")
    p.add_argument("--set", dest="overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE")
    p.add_argument(
        "--teacher-set", dest="teacher_overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
        help="extra overrides for the automatically trained Stage I run",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="train again even if the run is DONE")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: a GPU if there is one)")
    p.add_argument(
        "--experiments", type=Path, default=EXPERIMENTS, help="config folder (default: experiments/)"
    )


def config_from_args(args: argparse.Namespace) -> dict[str, Any]:
    overrides = parse_overrides(args.overrides)
    if args.data is not None:
        overrides = merge(overrides, {"data": {"root": str(args.data)}})
    return resolve(args.model, args.profile, args.recipe, overrides, experiments=args.experiments)


def _cmd_train(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    try:
        path = train(
            cfg, args.out, force=args.force, teacher=args.teacher,
            teacher_overrides=parse_overrides(args.teacher_overrides), device=args.device,
            experiments=args.experiments,
        )  # fmt: skip
    except KeyboardInterrupt as err:
        print(str(err) or "interrupted", file=sys.stderr)
        return 130
    if Run(path).is_done() and int(os.environ.get("RANK", 0)) == 0:
        print(f"run: {path}")
    return 0


def register(commands) -> None:
    add_arguments(commands.add("train", _cmd_train, "train a model (resumes an interrupted run)"))
