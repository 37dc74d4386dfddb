"""`luseg bench`: latency, throughput, parameters, MACs and peak memory per model and precision.

Protocol: the model in eval mode under inference_mode; one random
batch prepared on the device beforehand in the setting's dtype and memory format (loading, copies to
the device, argmax and the confusion matrix are outside the timing, as in the reference demo);
`--warmup` untimed forwards, then `--runs` forwards timed one by one (`luseg.benchmark.measure`).
Weights are random (`luseg.benchmark.synthetic`); every row says `weights: random`.

Cost columns: `params` = parameters of the inference network (`model.parameters()`; the LuSeg Stage II
teacher is outside the module tree and not counted); `gmacs` and peak memory as `measure` explains.
Every row records the hardware (`luseg.hardware.machine`), the date and the 1-minute load average
before and after it (a busy machine makes CPU numbers noisy).

Precisions: the bench forms of `luseg.inference.precision.PRECISIONS` (fp32, fp32_cl, tf32, bf16,
fast_fp32, fast, fast_compile, cuda_graphs, onnxruntime, onnxruntime_int8; `int8_reference` only with
`--parity`). `run_bench` is the programmatic entry (the sweep calls
it); `--parity RUN` instead compares fp32 eager with `fast` on a trained run's split
(`luseg.benchmark.parity`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from luseg.benchmark.measure import (
    GMACS_NOTE,
    PeakMemory,
    count_gmacs,
    latency_stats,
    measured_on,
    time_forward,
    timestamp,
)
from luseg.benchmark.parity import format_parity, run_parity
from luseg.benchmark.synthetic import WEIGHTS_NOTE, calibrate_batchnorm, random_batch
from luseg.config import parse_overrides, resolve
from luseg.data.size import SIZE_HELP, parse_size, size_text
from luseg.distributed import pick_device
from luseg.errors import LusegError
from luseg.inference.fold import probe_batch
from luseg.inference.onnx_int8 import DEFAULT_FP32, add_int8_fp32_flag, parse_fp32_parts
from luseg.inference.precision import PRECISIONS, lookup, names, prepared
from luseg.inference.trace import graph_digest
from luseg.models.registry import build_model
from luseg.runs import write_json

REQUIRED_KEYS = (
    "model",
    "size",
    "batch",
    "precision",
    "channels_last",
    "device",
    "median_ms",
    "p90_ms",
    "params",
    "gmacs",
)
STRIDE = 32  # every model's input sides must be multiples of 32 (decoders upsample ×2 five times)


# --- what to bench ----------------------------------------------------------------------------------------


def split_models(text: str) -> list[str]:
    """'luseg,luseg[model.contrastive_weight=0;k=v]' -> ['luseg', 'luseg[model.contrastive_weight=0;k=v]']."""
    items, depth, current = [], 0, ""
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if depth < 0 or depth > 1:
            raise LusegError(f"--model {text!r}: unbalanced brackets")
        if ch == "," and depth == 0:
            items.append(current)
            current = ""
        else:
            current += ch
    if depth:
        raise LusegError(f"--model {text!r}: unbalanced brackets")
    items.append(current)
    return [i.strip() for i in items]


def parse_model(spec: str) -> tuple[str, str, list[str]]:
    """'luseg[model.contrastive_weight=0;k=v]' -> (the spec as label, 'luseg', the overrides)."""
    spec = spec.strip()
    name, _, rest = spec.partition("[")
    if not name.strip() or rest.count("]") > 1 or (rest and not rest.endswith("]")):
        raise LusegError(f"--model {spec!r}: expected NAME or NAME[key=value;...]")
    overrides = [o.strip() for o in rest.rstrip("]").split(";") if o.strip()] if rest else []
    return spec, name.strip(), overrides


def check_precisions(requested: Sequence[str], device: torch.device) -> tuple[str, ...]:
    """The bench precisions `requested` (blanks dropped), each offered by `luseg bench` on `device`."""
    out = tuple(
        lookup(n.strip(), "bench", device=device, key="--precision").name for n in requested if n.strip()
    )
    if not out:
        raise LusegError("--precision: no precision given")
    for name in out:
        if PRECISIONS[name].reference:  # its speed is that of fp32 ops on dequantized values: meaningless
            raise LusegError(f"--precision {name}: answers only, not a speed; use it with --parity RUN")
    return out


def parse_precisions(text: str, device: torch.device) -> list[str]:
    """'fp32, fast' -> ['fp32', 'fast'] (see `check_precisions`)."""
    return list(check_precisions(text.split(","), device))


@dataclass
class BenchOptions:
    size: tuple[int, int] | None = None  # None: the profile's data.size
    batch: int = 1
    precisions: tuple[str, ...] = ("fp32", "fast")
    runs: int = 10
    warmup: int = 2
    device: str = "cpu"
    profile: str = "paper"
    recipe: str | None = None
    overrides: tuple[str, ...] = ()
    seed: int = 0
    note: str | None = None  # free text stored in every row (e.g. "machine busy: other jobs running")
    threads: int | None = None  # torch CPU threads during the bench (None: leave torch's)
    int8_fp32: tuple[str, ...] = DEFAULT_FP32  # int8 forms: parts kept in fp32 (onnx_int8.FP32_PARTS)


def _checked(opts: BenchOptions) -> tuple[BenchOptions, torch.device]:
    """`opts` with its precisions normalised, and the device; one-line errors for bad values."""
    for flag, value, low in (
        ("--batch", opts.batch, 1),
        ("--runs", opts.runs, 1),
        ("--warmup", opts.warmup, 0),
    ):
        if value is not None and value < low:
            raise LusegError(f"{flag} {value}: must be >= {low}")
    device = pick_device(opts.device)
    return dataclasses.replace(opts, precisions=check_precisions(opts.precisions, device)), device


@contextlib.contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """torch's CPU thread count set to `threads` for the block (unchanged for None)."""
    before = torch.get_num_threads()
    if threads is not None:
        if threads < 1:
            raise LusegError(f"--threads {threads}: must be >= 1")
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


# --- one model --------------------------------------------------------------------------------------------


def _bench_model(
    spec: str,
    opts: BenchOptions,
    device: torch.device,
    progress: Callable[[str], None],
    experiments: Path | None,
) -> list[dict[str, Any]]:
    """The rows of one model (one per precision), measured one after the other in this process."""
    label, name, model_overrides = parse_model(spec)
    overrides = parse_overrides([*opts.overrides, *model_overrides])
    kwargs = {"experiments": experiments} if experiments is not None else {}
    cfg = resolve(name, opts.profile, opts.recipe, overrides, **kwargs)
    size = opts.size or tuple(cfg.get("data", {}).get("size") or ())
    if len(size) != 2:
        raise LusegError(f"{name}: no --size and no data.size in profile {opts.profile!r}")
    size = parse_size(size_text(size), multiple=STRIDE, flag="--size" if opts.size else "data.size")
    progress(
        f"{label}: building {cfg['model']['name']} (profile {opts.profile}) at {size[0]}x{size[1]}, batch {opts.batch}"
    )
    torch.manual_seed(opts.seed)
    model = build_model(cfg["model"]).to(device)
    calib = [random_batch((64, 64), 2, device, seed=opts.seed + 1 + i) for i in range(2)]
    calibrate_batchnorm(model, calib)
    batch = random_batch(size, opts.batch, device, seed=opts.seed)
    common = {
        "model": label,
        "model_config": cfg["model"],
        "profile": opts.profile,
        "recipe": cfg["recipe"],
        "overrides": list(model_overrides),
        "size": list(size),
        "batch": opts.batch,
        "device": device.type,
        "params": sum(p.numel() for p in model.parameters()),
        "gmacs": count_gmacs(cfg["model"], batch),
        "gmacs_note": GMACS_NOTE,
        "graph_sha": graph_digest(model, probe_batch(calib[0])),
        "weights": WEIGHTS_NOTE,
        "runs": opts.runs,
        "warmup": opts.warmup,
        "note": opts.note,
    }
    rows = []
    for precision in opts.precisions:
        record = PRECISIONS[precision]
        load_before = os.getloadavg()[0]
        with prepared(record, model, batch, device, int8_fp32=opts.int8_fp32) as (fn, inputs, extra):
            with PeakMemory(device) as mem:
                times = time_forward(fn, inputs, opts.runs, opts.warmup, device)
        row = {
            **common,
            "precision": precision,
            "precision_help": record.help,
            "channels_last": extra.get("channels_last", record.channels_last),
            **latency_stats(times, opts.batch),
            "peak_mem_mb": mem.peak_mb,
            "peak_mem_kind": mem.kind,
            "fast": extra.get("fast"),
            **{
                k: extra[k]
                for k in ("fast_form", "fast_form_why", "onnxruntime", "opset", "int8")
                if k in extra
            },
            "hardware": measured_on(device),
            "date": timestamp(),
            "load_avg_1m": [load_before, os.getloadavg()[0]],
        }
        rows.append(row)
        progress(_progress_line(row))
    del model
    return rows


def _progress_line(row: Mapping[str, Any]) -> str:
    fast = row.get("fast")
    note = ""
    if fast:
        note = f"  [folded {fast['folded']} BN, {fast['norms_left']} left, {fast['dtype']}"
        note += (
            f", inference form of {', '.join(fast['inference_forms'])}" if fast.get("inference_forms") else ""
        )
        note += f", compiled in {fast['compile_s']:.0f} s" if fast.get("compiled") else ""
        note += "]"
    if row.get("fast_form"):
        note += f"  [{row['fast_form']}: {row['fast_form_why']}]"
    if row.get("onnxruntime"):
        note += f"  [ONNX Runtime {row['onnxruntime']}{', int8 QDQ' if row.get('int8') else ''}]"
    return (
        f"  {row['model']} {row['precision']}: median {row['median_ms']:.1f} ms, p90 {row['p90_ms']:.1f} ms, "
        f"{row['throughput_img_s']:.2f} img/s, peak {row['peak_mem_mb']:.0f} MB{note}"
    )


# --- all models -------------------------------------------------------------------------------------------


def add_speedups(rows: list[dict[str, Any]]) -> None:
    """`speedup_vs_fp32` = fp32 median / this median, against the fp32 row of the same model and shape."""
    base = {
        (r["model"], tuple(r["size"]), r["batch"]): r["median_ms"] for r in rows if r["precision"] == "fp32"
    }
    for r in rows:
        ref = base.get((r["model"], tuple(r["size"]), r["batch"]))
        r["speedup_vs_fp32"] = ref / r["median_ms"] if ref else None


def format_table(rows: Sequence[Mapping[str, Any]]) -> str:
    head = (
        "model",
        "precision",
        "size",
        "batch",
        "median ms",
        "p90 ms",
        "img/s",
        "speed-up",
        "params",
        "GMACs",
        "peak MB",
    )
    lines = [head]
    for r in rows:
        speed = r.get("speedup_vs_fp32")
        lines.append(
            (
                r["model"], r["precision"], f"{r['size'][0]}x{r['size'][1]}", str(r["batch"]),
                f"{r['median_ms']:.1f}", f"{r['p90_ms']:.1f}", f"{r['throughput_img_s']:.2f}",
                f"{speed:.2f}x" if speed else "-", f"{r['params']:,}", f"{r['gmacs']:.1f}", f"{r['peak_mem_mb']:.0f}",
            )
        )  # fmt: skip
    widths = [max(len(line[i]) for line in lines) for i in range(len(head))]
    out = [
        "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(line, widths)))
        for line in lines
    ]
    out.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(out)


def run_bench(
    models: Sequence[str],
    opts: BenchOptions,
    json_path: str | Path | None = None,
    progress: Callable[[str], None] = print,
    experiments: Path | None = None,
) -> list[dict[str, Any]]:
    """Bench every model spec (`NAME` or `NAME[key=value;...]`) under `opts` and return the rows.

    With `json_path` the rows are written there as a JSON list, rewritten (atomically) after each
    model, so an interrupted bench keeps the finished rows. Bad options are one-line LusegErrors."""
    opts, device = _checked(opts)
    rows: list[dict[str, Any]] = []
    with torch_threads(opts.threads):
        for spec in models:
            rows += _bench_model(spec, opts, device, progress, experiments)
            add_speedups(rows)
            if json_path:
                write_json(json_path, rows)
    return rows


# --- CLI -------------------------------------------------------------------------------------------------


def _cmd(args: argparse.Namespace) -> int:
    if args.parity:
        with torch_threads(args.threads):
            forms = [n for n in args.precision.split(",") if n.strip() and n.strip() != "fp32"]
            result = run_parity(
                args.parity, args.split, args.checkpoint, args.device, args.batch, args.limit, args.data_root,
                precision=(forms or ["fast"])[-1].strip(), int8_fp32=parse_fp32_parts(args.int8_fp32),
            )  # fmt: skip
        print(format_parity(result))
        if args.json:
            write_json(args.json, result)
        return 0
    if not args.model:
        raise LusegError("bench: give --model M[,M...] (or --parity RUN)")
    opts = BenchOptions(
        size=parse_size(args.size, multiple=STRIDE) if args.size else None,
        batch=1 if args.batch is None else args.batch,
        precisions=tuple(args.precision.split(",")),
        runs=args.runs,
        warmup=args.warmup,
        device=args.device,
        profile=args.profile,
        recipe=args.recipe,
        overrides=tuple(args.set or ()),
        seed=args.seed,
        note=args.note,
        threads=args.threads,
        int8_fp32=parse_fp32_parts(args.int8_fp32),
    )

    def progress(text: str) -> None:
        print(text, flush=True)

    rows = run_bench(split_models(args.model), opts, args.json, progress=progress)
    print()
    print(format_table(rows))
    if args.json:
        print(f"wrote {len(rows)} rows to {args.json}")
    return 0


def register(commands: Any) -> None:
    p = commands.add(
        "bench", _cmd, "latency, throughput, parameters, GMACs and peak memory per model and precision"
    )
    p.add_argument(
        "--model", help="model config names, comma-separated; NAME[key=value;...] adds per-model overrides"
    )
    p.add_argument("--profile", default="paper", help="profile (default: paper = the reference settings)")
    p.add_argument(
        "--recipe",
        default=None,
        help="recipe name from the model YAML (default: the profile's, else reference)",
    )
    p.add_argument(
        "--size", help=f"input size, {SIZE_HELP}; multiples of {STRIDE} (default: the profile's data.size)"
    )
    p.add_argument("--batch", type=int, default=None, help="batch size (default 1)")
    p.add_argument(
        "--precision", default="fp32,fast", help=f"comma-separated, from: {', '.join(names('bench'))}"
    )
    p.add_argument("--runs", type=int, default=10, help="timed forwards per row (default 10)")
    p.add_argument("--warmup", type=int, default=2, help="untimed forwards before them (default 2)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default cpu)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random weights and inputs")
    p.add_argument("--json", metavar="FILE", help="write the rows (a JSON list) to FILE, atomically")
    p.add_argument("--note", help="free text stored in every row (e.g. how busy the machine was)")
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="config override for every model (repeatable)"
    )
    add_int8_fp32_flag(p)
    p.add_argument("--parity", metavar="RUN", help="instead: compare fp32 eager and fast on RUN's --split")
    p.add_argument("--split", default="test", help="--parity: the split (default test)")
    p.add_argument("--checkpoint", default="best", help="--parity: best or last (default best)")
    p.add_argument("--limit", type=int, default=None, help="--parity: first N images only")
    p.add_argument("--data-root", default=None, help="--parity: dataset folder, if it moved")
