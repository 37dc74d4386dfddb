"""The DDP smoke check behind `nox -s ddp_smoke` (tooling spec §6.1; issue 4 item 8).

    python -m luseg.training.ddp_check make-data DIR            # a toy LunarSeg-layout dataset (seconds)
    torchrun --standalone --nproc-per-node 2 -m luseg.cli train --model luseg_rgb --profile smoke \
        --data DIR --out RUNS/luseg_rgb --set train.epochs=4
    torchrun --standalone --nproc-per-node 2 -m luseg.cli evaluate RUNS/luseg_rgb --split test
    python -m luseg.training.ddp_check verify RUNS/luseg_rgb   # artefacts + exact single-process re-evaluation

`verify` checks what a 2-process run must leave behind: DONE, a safe-loading config, one
metrics.jsonl line per epoch with a lower loss at the end than at the start, weights_only
checkpoints, world_size 2 in env.json, and test counts covering every test image once. Then it
re-evaluates best.pt in this single process and requires the confusion matrices (total, per scene,
per image) to equal the 2-process ones exactly.

The toy dataset: grey noisy ground with dark round craters (class 1) and bright rocks (class 2),
16-bit millimetre depth that dips in craters and rises on rocks, scenes.csv tags. Small enough to
train on in seconds, structured enough that the loss falls.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from luseg.errors import LusegError
from luseg.metrics import SplitCounts
from luseg.runs import Run, read_json

SCENES = ("HF", "HR", "LF", "LR")


def write_toy_dataset(
    root: str | Path,
    n_train: int = 8,
    n_val: int = 4,
    n_test: int = 5,
    size: tuple[int, int] = (64, 64),
    seed: int = 0,
) -> Path:
    """Write a toy LunarSeg layout (image/, depth/, label/, split files, scenes.csv) under `root`."""
    root = Path(root)
    for sub in ("image", "depth", "label"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    h, w = size
    yy, xx = np.mgrid[0:h, 0:w]
    rows, splits = [], {"train": n_train, "validation": n_val, "test": n_test}
    index = 0
    for split, n in splits.items():
        names = []
        for _ in range(n):
            name = f"{index:05d}"
            rgb = np.clip(rng.normal(120, 12, (h, w, 3)), 0, 255)
            depth = np.tile(np.linspace(20000, 3000, h)[:, None], (1, w))  # far at the top, near below
            label = np.zeros((h, w), np.uint8)
            for cls in (1, 2, 1, 2):
                r = rng.uniform(0.08, 0.18) * min(h, w)
                cy, cx = rng.uniform(r, h - r), rng.uniform(r, w - r)
                disc = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
                label[disc] = cls
                rgb[disc] = (45, 45, 50) if cls == 1 else (215, 205, 190)
                depth[disc] += 400 if cls == 1 else -400
            label[0, :3] = 255  # a few ignore pixels, as real labels may have
            cv2.imwrite(str(root / "image" / f"{name}.png"), rgb.astype(np.uint8)[:, :, ::-1])
            cv2.imwrite(str(root / "depth" / f"{name}.png"), depth.astype(np.uint16))
            cv2.imwrite(str(root / "label" / f"{name}.png"), label)
            rows.append(f"{name},{SCENES[index % len(SCENES)]}")
            names.append(name)
            index += 1
        (root / f"{split}.txt").write_text("".join(f"{n}\n" for n in names))
    (root / "scenes.csv").write_text("name,scene\n" + "".join(f"{r}\n" for r in rows))
    return root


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
    parser = argparse.ArgumentParser(
        prog="python -m luseg.training.ddp_check", description=__doc__.splitlines()[0]
    )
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
