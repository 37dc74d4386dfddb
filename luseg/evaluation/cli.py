"""`luseg evaluate` and `luseg predict`: the command lines of luseg.evaluation.evaluate and .predict.

Under torchrun `luseg evaluate` shards the split over the processes and sums the counts:
`torchrun --standalone --nproc-per-node 2 -m luseg.cli evaluate RUN --split test`.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from luseg import CLASS_COLORS, distributed
from luseg.atomic import check_writable
from luseg.config_schema import check_device
from luseg.errors import LusegError
from luseg.evaluation.evaluate import PRECISIONS, evaluate_run
from luseg.evaluation.predict import class_ids, logits_at, overlay, run_frame, write_npy, write_png
from luseg.runs import Run

# --- luseg evaluate --------------------------------------------------------------------------------


def _percent(value: float | None) -> str:
    return "  n/a" if value is None or not np.isfinite(value) else f"{100 * value:5.2f}"


def format_record(record: Mapping[str, Any]) -> str:
    """A few readable lines: split totals, then one line per scene."""
    m = record["metrics"]
    lines = [
        f"{record['split']}: {record['n_images']} images, checkpoint {record['checkpoint']} "
        f"(epoch {record['checkpoint_epoch']}, selected on {record['selected_on']})",
        f"  mIoU {_percent(m['mIoU'])}  mAcc {_percent(m['mAcc'])}  mF1 {_percent(m['mF1'])}  "
        f"IoU negative {_percent(m['iou_negative'])}  positive {_percent(m['iou_positive'])}",
    ]
    for scene, entry in record["scenes"].items():
        if scene:
            s = entry["metrics"]
            lines.append(f"  {scene}: {entry['n_images']} images, mIoU {_percent(s['mIoU'])}")
    return "\n".join(lines)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    dist = distributed.setup(args.device)
    try:
        record = evaluate_run(
            args.run,
            args.split,
            args.checkpoint,
            args.precision,
            data_root=args.data,
            dist=dist,
            batch_size=args.batch_size,
        )
    finally:
        distributed.teardown(dist)
    if dist.main:
        print(format_record(record))
        print(f"wrote {Run(args.run).eval_json(record['split'])}")
    return 0


def _add_evaluate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", type=Path, help="run folder (holds config.yaml and checkpoints/)")
    p.add_argument("--split", default="test", help="split file stem (default: test)")
    p.add_argument("--checkpoint", choices=("best", "last"), default="best")
    p.add_argument("--precision", choices=PRECISIONS, default="fp32")
    p.add_argument("--data", default=None, help="dataset root, if it moved since training")
    p.add_argument("--batch-size", type=int, default=None, help="default: the run's eval.batch_size")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: a GPU if there is one)")


# --- luseg predict ---------------------------------------------------------------------------------


def _cmd_predict(args: argparse.Namespace) -> int:
    if args.out is None and args.labels is None and args.logits is None:
        raise LusegError("predict: nothing to write (give --out, --labels and/or --logits)")
    if args.logits is not None and args.logits.suffix.lower() != ".npy":
        raise LusegError(f"{args.logits}: logits must be written to a .npy file")  # before the forward
    check_device(args.device)
    for path in (
        args.out,
        args.labels,
        args.logits,
    ):  # a folder or read-only target: refused before the forward
        if path is not None:
            check_writable(path)
    logits, view = run_frame(args.run, args.rgb, args.depth, args.checkpoint, args.precision, args.device)
    pred = class_ids(logits, view.shape[:2])
    if args.out is not None:
        write_png(args.out, overlay(view, pred))
    if args.labels is not None:
        write_png(args.labels, pred)
    if args.logits is not None:
        write_npy(args.logits, logits_at(logits, view.shape[:2]))
    counts = np.bincount(pred.ravel(), minlength=len(CLASS_COLORS))
    share = ", ".join(f"{n / pred.size:.1%}" for n in counts)
    first = next(p for p in (args.out, args.labels, args.logits) if p is not None)
    print(f"wrote {first} ({pred.shape[1]}x{pred.shape[0]}; background, negative, positive: {share})")
    if args.logits is not None and first != args.logits:
        print(f"wrote {args.logits} (float32 logits {logits.shape[1]}x{pred.shape[0]}x{pred.shape[1]})")
    return 0


def _add_predict_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", required=True, type=Path, help="run folder")
    p.add_argument("--rgb", required=True, type=Path, help="RGB PNG")
    p.add_argument("--depth", required=True, type=Path, help="depth PNG (single channel, 8 or 16 bit)")
    p.add_argument("--out", type=Path, default=None, help="overlay PNG to write")
    p.add_argument("--labels", type=Path, default=None, help="also write the class ids as a grayscale PNG")
    p.add_argument(
        "--logits", type=Path, default=None,
        help="also write float32 logits [C,H,W] before softmax at the input size (.npy; bilinear if resized)",
    )  # fmt: skip
    p.add_argument("--checkpoint", choices=("best", "last"), default="best")
    p.add_argument("--precision", choices=PRECISIONS, default="fp32")
    p.add_argument("--device", default="cpu")


def register(commands) -> None:
    _add_evaluate_arguments(
        commands.add(
            "evaluate", _cmd_evaluate, "evaluate a run's checkpoint on a split (writes eval/<split>.json)"
        )
    )
    _add_predict_arguments(
        commands.add(
            "predict", _cmd_predict, "segment one RGB-D frame with a trained run (colour overlay PNG)"
        )
    )
