"""The DDP smoke check behind `nox -s ddp_smoke`: a CI tool, not part of the `luseg` package.

    python tools/ddp_check.py make-data DIR          # a toy LunarSeg-layout dataset (seconds)
    torchrun --standalone --nproc-per-node 2 -m luseg.cli train --model luseg_rgb --profile smoke \
        --data DIR --out RUNS/luseg_rgb --set train.epochs=4
    torchrun --standalone --nproc-per-node 2 -m luseg.cli evaluate RUNS/luseg_rgb --split test
    python tools/ddp_check.py verify RUNS/luseg_rgb  # artefacts + exact single-process re-evaluation

`verify` checks what a 2-process run must leave behind: DONE, a safe-loading config, one
metrics.jsonl line per epoch with a lower loss at the end than at the start, weights_only
checkpoints, world_size 2 in env.json, and test counts covering every test image once. Then it
re-evaluates best.pt in this single process and requires the confusion matrices (total, per scene,
per image) to equal the 2-process ones exactly.

The toy dataset is `luseg.data.toy.write_toy_dataset`: small enough to train on in seconds, structured
enough that the loss falls.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from luseg.data.toy import write_toy_dataset
from luseg.errors import LusegError
from luseg.metrics import SplitCounts
from luseg.runs import Run, read_json


def _fail(message: str) -> None:
    raise LusegError(f"ddp check failed: {message}")


def verify(run_dir: str | Path, world_size: int = 2) -> dict[str, object]:
    """Check a DDP run folder (module docstring); returns a few numbers for the log."""
    from luseg.data import build_dataset
    from luseg.evaluation.evaluate import count_split, load_run_model

    run = Run(run_dir)
    if not run.is_done():
        _fail(f"{run.done} missing")
    cfg = run.read_config()
    records = run.read_metrics()
    epochs = int(cfg["train"]["epochs"])
    if [r["epoch"] for r in records] != list(range(1, epochs + 1)):
        _fail(f"{run.metrics}: epochs {[r['epoch'] for r in records]}, expected 1..{epochs}")
    first, last = records[0]["loss"]["total"], records[-1]["loss"]["total"]
    if not last < first:
        _fail(f"training loss did not decrease ({first:.4f} -> {last:.4f})")
    for path in (run.last, run.best):
        torch.load(path, map_location="cpu", weights_only=True)
    env = read_json(run.env)
    if env.get("world_size") != world_size:
        _fail(f"{run.env}: world_size {env.get('world_size')}, expected {world_size}")
    ddp = SplitCounts.load_npz(run.eval_counts("test"))
    test_set = build_dataset(cfg["data"], "test", train=False, seed=int(cfg.get("seed", 0)))
    if ddp.image_names != list(test_set.names):
        _fail("per-image counts do not list every test image exactly once, in order")
    model, _, _ = load_run_model(run, "best", "cpu")
    single = count_split(model, test_set, batch_size=1)
    if not np.array_equal(single.total.matrix, ddp.total.matrix):
        _fail(f"confusion matrices differ:\n{single.total.matrix}\nvs DDP\n{ddp.total.matrix}")
    if not np.array_equal(single.images, ddp.images) or set(single.scenes) != set(ddp.scenes):
        _fail("per-image or per-scene matrices differ from the single-process evaluation")
    for key, cm in single.scenes.items():
        if not np.array_equal(cm.matrix, ddp.scenes[key].matrix):
            _fail(f"scene {key!r} matrices differ")
    return {"epochs": epochs, "loss_first": first, "loss_last": last, "test_images": len(ddp.image_names)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python tools/ddp_check.py", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    make = sub.add_parser("make-data", help="write the toy dataset")
    make.add_argument("root", type=Path)
    make.add_argument("--size", type=int, nargs=2, default=(64, 64), metavar=("H", "W"))
    check = sub.add_parser("verify", help="check a DDP run folder")
    check.add_argument("run", type=Path)
    check.add_argument("--world-size", type=int, default=2)
    args = parser.parse_args(argv)
    try:
        if args.command == "make-data":
            print(f"wrote {write_toy_dataset(args.root, size=tuple(args.size))}")
        else:
            result = verify(args.run, args.world_size)
            print("ddp check passed: " + ", ".join(f"{k} {v}" for k, v in result.items()))
    except LusegError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
