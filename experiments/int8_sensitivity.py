"""Which part of a network costs its int8 parity? An exclusion study on a trained run.

For each `--group NAME=REGEX` (a regular expression over the ONNX node names after ONNX Runtime's
pre-processing, e.g. `se=/se/` or `depth=encoder_depth/`) the script quantizes the run's inference
network with that group left in fp32, on top of the `--keep` parts (`luseg.inference.onnx_int8`), and
prints how many nodes stayed in fp32, the fraction of test pixels with the eager fp32 class and the
mIoU change. The first row is the `--keep` parts alone. By default the int8 model runs in reference
arithmetic (8-bit weights, QDQ unfused: what a VNNI CPU computes, on any CPU); `--fused` runs this
CPU's int8 kernels instead (7-bit weights where there is no VNNI); `--bits 7` with and without
`--fused` compares the two arithmetics on one file. This is how the default parts
(`gates`, `stems`) were found; `luseg bench --parity RUN --precision fp32,int8_reference` checks them.

    python experiments/int8_sensitivity.py RUN [--group NAME=REGEX ...] [--keep none|gates,stems]
        [--fused] [--bits 7|8] [--limit N] [--calibration-frames 16] [--threads 1] [--data-root DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch
from torch import Tensor

from luseg.benchmark.parity import parity
from luseg.data import build_dataset, make_loader
from luseg.data.loader import evenly_spaced_batches
from luseg.errors import LusegError
from luseg.evaluation.evaluate import load_run_model
from luseg.inference.onnx import export_onnx
from luseg.inference.onnx_int8 import parse_fp32_parts, quantize_int8
from luseg.inference.ort_form import OrtModel
from luseg.runs import Run


def group(text: str) -> tuple[str, str]:
    name, sep, pattern = text.partition("=")
    if not sep or not name or not pattern:
        raise argparse.ArgumentTypeError(f"--group {text!r}: expected NAME=REGEX")
    return name, pattern


def parts(text: str) -> tuple[str, ...]:
    try:
        return parse_fp32_parts(text, flag="--keep")
    except LusegError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", type=Path, help="a finished run folder")
    p.add_argument("--group", type=group, action="append", default=[], help="NAME=REGEX (repeatable)")
    p.add_argument("--keep", type=parts, default=(), help="parts kept in fp32 in every row (default none)")
    p.add_argument(
        "--fused", action="store_true", help="run this CPU's int8 kernels, not the reference arithmetic"
    )
    p.add_argument("--bits", type=int, choices=(7, 8), default=None,
                   help="weight bits (default: 8 in reference arithmetic, this CPU's choice with --fused)")  # fmt: skip
    p.add_argument("--limit", type=int, default=None, help="first N test images only")
    p.add_argument(
        "--calibration-frames", type=int, default=16, help="training frames to calibrate on (default 16)"
    )
    p.add_argument("--threads", type=int, default=1, help="torch and ONNX Runtime threads (default 1)")
    p.add_argument("--data-root", default=None, help="dataset folder, if it moved")
    args = p.parse_args(argv)

    torch.set_num_threads(args.threads)
    model, cfg, _ = load_run_model(Run(args.run), "best", torch.device("cpu"))
    model.eval()
    data = {**cfg["data"], **({"root": args.data_root} if args.data_root else {})}
    test = make_loader(
        build_dataset({**data, "limit": args.limit}, "test", train=False), 8, train=False, seed=0
    )
    calibration = evenly_spaced_batches(build_dataset({**data, "limit": None}, "train", train=False),
                                        args.calibration_frames)  # fmt: skip

    def reference(batch: dict) -> dict:
        return model({k: v for k, v in batch.items() if isinstance(v, Tensor)})

    reduce_range = {7: True, 8: False, None: None if args.fused else False}[args.bits]
    rows = []
    with tempfile.TemporaryDirectory(prefix="luseg-int8-study-") as tmp:
        fp32_path, int8_path = Path(tmp) / "model.onnx", Path(tmp) / "int8.onnx"
        export_onnx(model, tuple(cfg["data"]["size"]), fp32_path)
        for name, pattern in [("keep only", None), *args.group]:
            facts = quantize_int8(fp32_path, int8_path, calibration, reduce_range=reduce_range,
                                  keep_fp32=args.keep, fp32_matching=pattern)  # fmt: skip
            result = parity(reference, OrtModel(int8_path, facts, args.threads, fused=args.fused), test)
            rows.append({"group": name, "pattern": pattern, "fp32_nodes": facts["fp32_nodes"], **result})
            print(f"{name:<14} {facts['fp32_nodes']:>5} nodes in fp32   same class {100 * result['same_class']:7.3f} %"
                  f"   mIoU {result['miou_delta']:+.2f} points", flush=True)  # fmt: skip
    return rows


if __name__ == "__main__":
    try:
        main()
    except LusegError as err:  # bad input: one line, as the luseg commands do
        raise SystemExit(f"error: {err}") from None
