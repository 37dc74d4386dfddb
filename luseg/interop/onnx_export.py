"""`luseg export RUN --format onnx`: a run's inference network as an ONNX model, checked in ONNX Runtime.

What is exported: the run's inference network (`luseg.inference.onnx.export_onnx`: rgb and depth in,
logits out, the batch axis dynamic), built from the checkpoint with the test-time config
(`inference_config`), so a LuSeg Stage II exports without its Stage I teacher. H, W are the run's
`data.size`. The exporter and why it was chosen: `luseg/inference/onnx.py`.

Always validated before the file appears: ONNX Runtime (CPU execution provider) against PyTorch eager
fp32 on `frames` frames of the run's `split` (evenly spaced), reporting the largest |Δlogit|, the
argmax agreement and both mIoUs (`luseg.benchmark.parity.parity`). fp32 must agree on ≥ 99.9 % of the
pixels, else the command fails with one line and writes nothing (the model goes to a temporary name
beside `--out` and is written to `--out`, atomically, only after the check). `--precision int8`
quantizes that fp32 model (`luseg.inference.onnx_int8.quantize_int8`, calibrated on training frames; the measured
choice of its settings is in that module) and reports its agreement against eager fp32 too, with
the int8 goal (≥ 99 % of pixels, mIoU within 0.5 points) and whether it is met. Latency (batch 1,
median) of torch eager fp32, ORT fp32 and ORT int8 is measured on this machine at equal threads. Everything goes to `FILE.onnx.json` beside the model, with the CPU and its flags.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import shutil
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from luseg.atomic import check_writable, write_with
from luseg.benchmark.bench import torch_threads
from luseg.benchmark.measure import latency_stats, time_forward
from luseg.benchmark.parity import parity
from luseg.config import merge
from luseg.data import build_dataset
from luseg.data.loader import evenly_spaced_batches
from luseg.errors import LusegError
from luseg.hardware import machine
from luseg.inference.onnx import INPUTS, OPSET, export_onnx, require, run_logits, session
from luseg.inference.onnx_int8 import (
    DEFAULT_FP32,
    add_int8_fp32_flag,
    has_vnni,
    parse_fp32_parts,
    quantize_int8,
)
from luseg.runs import Run, model_label, run_id, write_json

SCHEMA = "luseg.onnx/1"
FORMATS = ("onnx",)
PRECISIONS = ("fp32", "int8")
FP32_MIN_AGREEMENT = 0.999  # below this the export fails
INT8_GOAL = {"agreement": 0.99, "miou_points": 0.5}  # reported, not enforced


# --- frames and the comparison ----------------------------------------------------------------------


def load_frames(
    cfg: Mapping[str, Any], split: str, n: int, data_root: str | None = None, batch_size: int | None = None
) -> list[dict[str, Tensor]]:
    """`n` frames of `split` of the run's dataset (evenly spaced over the split, never augmented), in
    batches of `batch_size` (default: the run's eval batch size): dicts with rgb, depth, label."""
    if n < 1:
        raise LusegError(f"export: --frames / --calib-frames must be >= 1 (got {n})")
    data_cfg = merge(cfg["data"], {"root": data_root}) if data_root else cfg["data"]
    dataset = build_dataset(data_cfg, split, train=False, seed=int(cfg.get("seed", 0)))
    if len(dataset) == 0:
        raise LusegError(f"{data_cfg['root']}: split {split!r} has no frames")
    batch_size = batch_size or int((cfg.get("eval") or {}).get("batch_size") or 1)
    return [{k: b[k] for k in (*INPUTS, "label")} for b in evenly_spaced_batches(dataset, n, batch_size)]


def eager_logits(model: nn.Module, frames: Sequence[Mapping[str, Tensor]]) -> list[Tensor]:
    """PyTorch eager fp32 logits of each batch: the reference every ONNX model is checked against."""
    model.eval()
    with torch.no_grad():
        return [model(b)["logits"].float() for b in frames]


def compare(sess: Any, frames: Sequence[Mapping[str, Tensor]], reference: Sequence[Tensor]) -> dict[str, Any]:
    """ONNX Runtime `sess` against the `reference` logits on `frames`: max |Δlogit|, argmax agreement,
    mIoU of each against the labels and the difference in points."""
    batches, max_diff, max_logit = [], 0.0, 0.0
    for batch, ref in zip(frames, reference, strict=True):
        got = torch.from_numpy(run_logits(sess, batch))
        if got.shape != ref.shape:
            raise LusegError(f"ONNX logits have shape {list(got.shape)}, PyTorch {list(ref.shape)}")
        max_diff = max(max_diff, float((got - ref).abs().max()))
        max_logit = max(max_logit, float(ref.abs().max()))
        batches.append({"reference": ref, "onnx": got, "label": batch["label"]})
    p = parity(lambda b: {"logits": b["reference"]}, lambda b: {"logits": b["onnx"]}, batches)
    return {
        "max_abs_diff": max_diff,
        "max_abs_logit": max_logit,
        "argmax_agreement": p["same_class"],
        "pixels": p["pixels"],
        "miou_eager": p["miou_reference"],
        "miou_onnx": p["miou_fast"],
        "miou_delta_points": p["miou_delta"],
    }


def meets_int8_goal(result: Mapping[str, Any]) -> bool:
    delta = result["miou_delta_points"]
    return result["argmax_agreement"] >= INT8_GOAL["agreement"] and (
        delta is None or not np.isfinite(delta) or abs(delta) <= INT8_GOAL["miou_points"]
    )


# --- latency -----------------------------------------------------------------------------------------


def latencies(
    model: nn.Module,
    size: tuple[int, int],
    onnx_paths: Mapping[str, Path],
    *,
    runs: int,
    warmup: int = 3,
    threads: int | None = None,
) -> dict[str, Any]:
    """Batch-1 latency of torch eager fp32 and of each ONNX model (`{"ort_fp32": path, ...}`), at equal threads."""
    h, w = size
    x = {"rgb": torch.rand(1, 3, h, w), "depth": torch.rand(1, 1, h, w)}
    cpu = torch.device("cpu")
    with torch_threads(threads):
        n = torch.get_num_threads()
        forms = {"torch_eager_fp32": model}
        forms.update({name: partial(run_logits, session(path, n)) for name, path in onnx_paths.items()})
        rows = {name: latency_stats(time_forward(fn, x, runs, warmup, cpu), 1) for name, fn in forms.items()}
    base = rows["torch_eager_fp32"]["median_ms"]
    for row in rows.values():
        row["speedup_vs_torch_eager"] = base / row["median_ms"]
    return {"batch": 1, "threads": n, "runs": runs, "warmup": warmup, "rows": rows}


# --- the command ------------------------------------------------------------------------------------


@contextlib.contextmanager
def temporary_paths(out: Path, n: int) -> Iterator[list[Path]]:
    """`n` temporary file names beside `out` (the `.<name>.<random>.tmp` pattern of luseg.atomic, so
    `remove_stale_temporaries` knows them), removed on the way out whatever happens."""
    out.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    try:
        for _ in range(n):
            fd, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
            os.close(fd)
            paths.append(Path(name))
        yield paths
    finally:
        for p in paths:
            p.unlink(missing_ok=True)


def sidecar(out: str | Path) -> Path:
    """The JSON record beside an exported model: FILE.onnx → FILE.onnx.json."""
    return Path(f"{out}.json")


def _check_choices(fmt: str, precision: str) -> None:
    if fmt not in FORMATS:
        raise LusegError(f"export: format {fmt!r} is not supported (supported: {', '.join(FORMATS)})")
    if precision not in PRECISIONS:
        raise LusegError(
            f"export: precision {precision!r} is not supported (supported: {', '.join(PRECISIONS)})"
        )


def export_run(
    run_dir: str | Path,
    out: str | Path,
    *,
    fmt: str = "onnx",
    precision: str = "fp32",
    frames: int = 8,
    split: str = "test",
    data_root: str | None = None,
    checkpoint: str = "best",
    calib_frames: int = 32,
    runs: int = 20,
    threads: int | None = None,
    int8_fp32: Sequence[str] = DEFAULT_FP32,
) -> dict[str, Any]:
    """Export, validate and time the inference network of `run_dir` as `out` (+ `out`.json); returns the record.
    `runs=0` skips the latency measurement."""
    from luseg.evaluation.evaluate import load_run_model

    _check_choices(fmt, precision)
    require("onnxruntime"), require("onnx")  # before any work: a missing extra is one line
    out = Path(out)
    for path in (out, sidecar(out)):  # a folder or read-only target is refused before the export's work
        check_writable(path)
    model, cfg, ckpt = load_run_model(Run(run_dir), checkpoint)
    model.eval()
    test = load_frames(cfg, split, frames, data_root)
    size = tuple(int(s) for s in test[0]["rgb"].shape[-2:])
    calib = load_frames(cfg, "train", calib_frames, data_root, 1) if precision == "int8" else []
    reference = eager_logits(model, test)

    with torch_threads(threads):
        files = _export_checked(model, size, out, test, reference, precision, calib, runs, int8_fp32)
    checked_on = {
        "split": split,
        "frames": sum(len(b["rgb"]) for b in test),
        "data_root": str(data_root or cfg["data"].get("root")),
    }
    record = _record(
        files, checked_on, run_dir, cfg, ckpt, out, fmt=fmt, precision=precision, checkpoint=checkpoint
    )
    write_json(sidecar(out), record)
    return record


def _export_checked(
    model: nn.Module,
    size: tuple[int, int],
    out: Path,
    test: Sequence[Mapping[str, Tensor]],
    reference: Sequence[Tensor],
    precision: str,
    calib: Sequence[Mapping[str, Tensor]],
    runs: int,
    int8_fp32: Sequence[str],
) -> dict[str, Any]:
    """Export to temporary files, check them against eager, time them, then move the chosen one to `out`.
    Nothing reaches `out` unless ONNX Runtime fp32 agrees with PyTorch."""
    with temporary_paths(out, 2) as (fp32_path, int8_path):
        n = torch.get_num_threads()
        inputs = export_onnx(model, size, fp32_path)
        checks = {"fp32": compare(session(fp32_path, n), test, reference)}
        agreement = checks["fp32"]["argmax_agreement"]
        if agreement < FP32_MIN_AGREEMENT:
            raise LusegError(
                f"export: ONNX Runtime fp32 agrees with PyTorch eager on only {100 * agreement:.3f} % of pixels "
                f"(< {100 * FP32_MIN_AGREEMENT:.1f} %; max |Δlogit| {checks['fp32']['max_abs_diff']:.3g}); "
                f"nothing written"
            )
        quant, timed = None, {"ort_fp32": fp32_path}
        if precision == "int8":
            quant = quantize_int8(fp32_path, int8_path, calib, keep_fp32=int8_fp32)
            checks["int8"] = compare(session(int8_path, n), test, reference)
            checks["int8"]["meets_goal"] = meets_int8_goal(checks["int8"])
            timed["ort_int8"] = int8_path
        latency = latencies(model, size, timed, runs=runs, threads=n) if runs > 0 else None
        final = int8_path if precision == "int8" else fp32_path
        size_bytes = {name: p.stat().st_size for name, p in (("fp32", fp32_path), ("int8", int8_path))}
        with open(final, "rb") as src:  # fsynced, umask permissions, renamed over `out` (luseg.atomic)
            write_with(out, lambda f: shutil.copyfileobj(src, f, 1 << 20))
    return {
        "inputs": inputs,
        "checks": checks,
        "quant": quant,
        "latency": latency,
        "bytes": size_bytes,
        "size": size,
        "classes": int(reference[0].shape[1]),
        "threads": n,
    }


def _record(
    files: Mapping[str, Any],
    checked_on: Mapping[str, Any],
    run_dir: str | Path,
    cfg: Mapping[str, Any],
    ckpt: Mapping[str, Any],
    out: Path,
    *,
    fmt: str,
    precision: str,
    checkpoint: str,
) -> dict[str, Any]:
    """The sidecar JSON: what was exported, from which run, how it was checked and timed, on what."""
    ort, onnx = require("onnxruntime"), require("onnx")
    h, w = files["size"]
    return {
        "schema": SCHEMA,
        "file": out.name,
        "bytes": files["bytes"][precision],
        "bytes_fp32": files["bytes"]["fp32"],
        "format": fmt,
        "precision": precision,
        "opset": OPSET,
        "exporter": f"torch.onnx.export (TorchScript tracer, dynamo=False), torch {torch.__version__}",
        "inputs": {name: ["batch", 3 if name == "rgb" else 1, h, w] for name in files["inputs"]},
        "outputs": {"logits": ["batch", files["classes"], h, w]},
        "size": [h, w],
        "run": str(Path(run_dir).resolve()),
        "run_id": run_id(cfg),
        "model": cfg["model"].get("name"),
        "label": model_label(cfg),
        "profile": cfg.get("profile"),
        "checkpoint": checkpoint,
        "checkpoint_epoch": int(ckpt.get("epoch", -1)),
        "validation": {
            "reference": "PyTorch eager fp32",
            "runtime": "ONNX Runtime, CPUExecutionProvider",
            **checked_on,
            "fp32_min_agreement": FP32_MIN_AGREEMENT,
            "int8_goal": INT8_GOAL,
            **files["checks"],
        },
        "quantization": files["quant"],
        "latency": files["latency"],
        "versions": {
            "torch": torch.__version__,
            "onnx": onnx.__version__,
            "onnxruntime": ort.__version__,
            "python": platform.python_version(),
        },
        "hardware": {**machine("cpu"), "vnni": has_vnni(), "threads": files["threads"]},
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def _pct(x: float | None) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.2f}"


def format_record(r: Mapping[str, Any]) -> str:
    """The lines `luseg export` prints: what was written, the checks, the latencies, the CPU."""
    v = r["validation"]
    f32 = v["fp32"]
    what = "int8 QDQ" if r["precision"] == "int8" else "fp32"
    lines = [
        f"exported {r['label']} ({r['checkpoint']} checkpoint) → {r['file']}: {what}, opset {r['opset']}, "
        f"{r['bytes'] / 1e6:.1f} MB, inputs {', '.join(r['inputs'])} at {r['size'][0]}x{r['size'][1]}",
        f"ONNX Runtime fp32 vs PyTorch eager on {v['frames']} {v['split']} frames: max |Δlogit| "
        f"{f32['max_abs_diff']:.2g} (logits up to {f32['max_abs_logit']:.3g}), argmax agreement "
        f"{100 * f32['argmax_agreement']:.3f} %",
    ]
    if "int8" in v:
        i8 = v["int8"]
        lines.append(
            f"int8 vs PyTorch eager fp32: argmax agreement {_pct(i8['argmax_agreement'])} %, mIoU "
            f"{_pct(i8['miou_eager'])} → {_pct(i8['miou_onnx'])} ({i8['miou_delta_points']:+.2f} points); goal "
            f"≥ {100 * INT8_GOAL['agreement']:.0f} % and ±{INT8_GOAL['miou_points']}: "
            + ("met" if i8["meets_goal"] else "NOT met")
        )
    if r["latency"]:
        lat = r["latency"]
        cells = [
            f"{name} {row['median_ms']:.2f} ms ({row['speedup_vs_torch_eager']:.2f}x)"
            for name, row in lat["rows"].items()
        ]
        lines.append(
            f"latency, batch 1, {lat['threads']} thread(s), median of {lat['runs']}: " + ", ".join(cells)
        )
    hw = r["hardware"]
    vnni = "VNNI" if hw["vnni"] else "no VNNI: int8 runs on AVX2-class kernels"
    arch = f" ({hw['cpu_microarch']})" if hw.get("cpu_microarch") else ""
    lines.append(f"CPU: {hw['cpu']}{arch} [{' '.join(hw['cpu_flags']) or 'no relevant flags'}] ({vnni})")
    return "\n".join(lines)


def _cmd_export(args: argparse.Namespace) -> int:
    record = export_run(
        args.run, args.out, fmt=args.format, precision=args.precision, frames=args.frames, split=args.split,
        data_root=args.data, checkpoint=args.checkpoint, calib_frames=args.calib_frames, runs=args.runs,
        threads=args.threads, int8_fp32=parse_fp32_parts(args.int8_fp32),
    )  # fmt: skip
    print(format_record(record))
    print(f"wrote {args.out} and {sidecar(args.out)}")
    return 0


def register(commands: Any) -> None:
    p = commands.add(
        "export", _cmd_export, "export a run's inference network to ONNX, validated in ONNX Runtime"
    )
    p.add_argument("run", type=Path, help="run folder (holds config.yaml and checkpoints/)")
    # Formats and precisions are checked by export_run: a bad one is one line, like every error.
    p.add_argument("--format", default="onnx", help="export format (supported: onnx)")
    p.add_argument("--precision", default="fp32", help="fp32 | int8 (static, calibrated on training frames)")
    p.add_argument(
        "--out", type=Path, required=True, help="file to write, e.g. luseg.onnx (+ luseg.onnx.json)"
    )
    p.add_argument("--frames", type=int, default=8, help="frames of --split to validate on (default 8)")
    p.add_argument("--split", default="test", help="split the validation frames come from (default: test)")
    p.add_argument(
        "--calib-frames", type=int, default=32, help="int8: training frames to calibrate on (default 32)"
    )
    add_int8_fp32_flag(p)
    p.add_argument("--data", default=None, help="dataset root, if it moved since training")
    p.add_argument("--checkpoint", choices=("best", "last"), default="best")
    p.add_argument("--runs", type=int, default=20, help="timed runs per latency (default 20; 0: no timing)")
    p.add_argument(
        "--threads", type=int, default=None, help="threads for torch and ONNX Runtime (default: torch's)"
    )
