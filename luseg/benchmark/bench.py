"""`luseg bench`: latency, throughput, parameters, MACs and peak memory per model and precision.

Protocol: the model in eval mode under inference_mode; one random
batch prepared on the device beforehand in the setting's dtype and memory format (loading, copies to
the device, argmax and the confusion matrix are outside the timing, as in the reference demo);
`--warmup` untimed forwards, then `--runs` forwards timed one by one (`luseg.benchmark.measure`), each
precision in its own block, or with `--interleave` all of them prepared at once and timed round-robin
(one forward of each per round: side by side, which a busy machine needs).
Weights are random (`luseg.benchmark.synthetic`); every row says `weights: random`.

Cost columns: `params` = parameters of the inference network (`model.parameters()`; the LuSeg Stage II
teacher is outside the module tree and not counted); `gmacs` and peak memory as `measure` explains.
Every row records the hardware (`luseg.hardware.machine`), the date, the 1-minute load average
before and after it, and the CPUs other processes kept busy while it was timed (`neighbour_cpus`; a
busy machine makes CPU numbers noisy).

Precisions: the bench forms of `luseg.inference.precision.PRECISIONS` (fp32, fp32_cl, tf32, bf16,
fast_fp32, fast, fast_compile, cuda_graphs, onnxruntime, onnxruntime_int8; `int8_reference` only with
`--parity`). `fast` on a CPU is the form measured for this machine, model and size, or cached
(`luseg.inference.choice`; `--fast-form`): its row names it (`fast_form`, `fast_form_why`) and keeps
what was measured (`fast_choice`: every candidate's median and spread, parity, what was left out). `run_bench` is the programmatic entry (the sweep calls
it); `--parity RUN` instead compares fp32 eager with `fast` on a trained run's split
(`luseg.benchmark.parity`).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import functools
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from luseg.benchmark.bench_rows import add_speedups, format_table, progress_line
from luseg.benchmark.measure import (
    GMACS_NOTE,
    NeighbourLoad,
    PeakMemory,
    count_gmacs,
    latency_stats,
    measured_on,
    time_forward,
    time_round_robin,
    timestamp,
)
from luseg.benchmark.parity import format_parity, run_parity
from luseg.benchmark.synthetic import WEIGHTS_NOTE, calibrate_batchnorm, random_batch
from luseg.config import parse_overrides, resolve
from luseg.data.size import SIZE_HELP, parse_size, size_text
from luseg.distributed import pick_device
from luseg.errors import LusegError
from luseg.inference.choice import MODES, mode_of
from luseg.inference.choice_cache import config_id
from luseg.inference.cpu_forms import FORMS
from luseg.inference.fold import probe_batch
from luseg.inference.onnx_int8 import DEFAULT_FP32, add_int8_fp32_flag, parse_fp32_parts
from luseg.inference.precision import PRECISIONS, lookup, names, prepared
from luseg.inference.trace import graph_digest
from luseg.models.registry import build_model
from luseg.runs import write_json

# facts of a prepared form that its row keeps (`luseg.inference.precision.prepared`)
ROW_FACTS = ("fast_form", "fast_form_why", "fast_choice", "onnxruntime", "opset", "int8")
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
    fast_form: str | None = None  # `fast` on a CPU: auto, measure or a form (None: $LUSEG_FAST_FORM or auto)
    interleave: bool = False  # time the precisions round-robin, all prepared at once, instead of in blocks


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
    precisions = check_precisions(opts.precisions, device)
    if opts.interleave and len(set(precisions)) < len(precisions):
        raise LusegError(f"--interleave: a precision is given twice in {','.join(precisions)}")
    mode_of(opts.fast_form)  # a bad --fast-form or LUSEG_FAST_FORM fails here, before any row
    return dataclasses.replace(opts, precisions=precisions), device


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
    """The rows of one model (one per precision), measured in this process (in blocks, or interleaved)."""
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
    measured = _interleaved if opts.interleave else _in_blocks
    prepare = functools.partial(
        _prepared, batch=batch, device=device, opts=opts, progress=progress,
        model_id=config_id(cfg["model"]["name"], cfg["model"]),
    )  # fmt: skip
    rows = []
    for precision, times, mem, extra, machine_load in measured(model, prepare, opts, device):
        record = PRECISIONS[precision]
        row = {
            **common,
            "precision": precision,
            "precision_help": record.help,
            "channels_last": extra.get("channels_last", record.channels_last),
            **latency_stats(times, opts.batch),
            "peak_mem_mb": mem.peak_mb,
            "peak_mem_kind": mem.kind,
            "fast": extra.get("fast"),
            **{k: extra[k] for k in ROW_FACTS if k in extra},
            "interleaved": opts.interleave,
            "hardware": measured_on(device),
            "date": timestamp(),
            **machine_load,
        }
        rows.append(row)
        progress(progress_line(row))
    del model
    return rows


Measured = tuple[str, list[float], PeakMemory, dict[str, Any], dict[str, Any]]
Prepare = Callable[[str, nn.Module], contextlib.AbstractContextManager]


def _prepared(
    precision: str,
    model: nn.Module,
    *,
    batch: dict[str, Any],
    device: torch.device,
    opts: BenchOptions,
    progress: Callable[[str], None],
    model_id: str,
) -> contextlib.AbstractContextManager:
    """`prepared` for one row; `model_id` keys the measured choice of `fast` (`luseg.inference.choice`)."""
    return prepared(
        PRECISIONS[precision], model, batch, device, int8_fp32=opts.int8_fp32, model_id=model_id,
        fast_form=opts.fast_form, progress=progress,
    )  # fmt: skip


def _in_blocks(
    model: nn.Module, prepare: Prepare, opts: BenchOptions, device: torch.device
) -> Iterator[Measured]:
    """(precision, times, peak memory, facts, machine load) of each precision, prepared and timed in turn."""
    for precision in opts.precisions:
        load_before = os.getloadavg()[0]
        with prepare(precision, model) as (fn, inputs, extra):
            with PeakMemory(device) as mem, NeighbourLoad() as others:
                times = time_forward(fn, inputs, opts.runs, opts.warmup, device)
        yield precision, times, mem, extra, _machine_load(load_before, others)


def _interleaved(
    model: nn.Module, prepare: Prepare, opts: BenchOptions, device: torch.device
) -> Iterator[Measured]:
    """The same, every precision prepared at once and timed round-robin (`time_round_robin`)."""
    load_before = os.getloadavg()[0]
    with contextlib.ExitStack() as stack:
        opened = {}
        for precision in opts.precisions:
            # an eager channels_last form converts its model in place: it gets its own copy here
            own = copy.deepcopy(model) if PRECISIONS[precision].channels_last else model
            opened[precision] = stack.enter_context(prepare(precision, own))
        calls = {p: (fn, inputs) for p, (fn, inputs, _) in opened.items()}
        with NeighbourLoad() as others:
            times, memory = time_round_robin(calls, opts.runs, opts.warmup, device)
    load = _machine_load(load_before, others)
    for precision, (_, _, extra) in opened.items():
        yield precision, times[precision], memory[precision], extra, load


def _machine_load(load_before: float, others: NeighbourLoad) -> dict[str, Any]:
    """The row's record of other work: 1-minute load average before / after, and CPUs used by others."""
    return {"load_avg_1m": [load_before, os.getloadavg()[0]], "neighbour_cpus": others.cpus}


# --- all models -------------------------------------------------------------------------------------------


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
                fast_form=args.fast_form,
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
        fast_form=args.fast_form,
        interleave=args.interleave,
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
    p.add_argument(
        "--fast-form",
        choices=(*MODES, *FORMS),
        default=None,
        help="fast on a CPU: auto (the cached choice, else measure the candidates), measure (again), or a "
        "form to use without measuring (default: $LUSEG_FAST_FORM, else auto)",
    )
    p.add_argument(
        "--interleave",
        action="store_true",
        help="prepare every precision at once and time them round-robin (side by side on a busy machine)",
    )
    p.add_argument("--parity", metavar="RUN", help="instead: compare fp32 eager and fast on RUN's --split")
    p.add_argument("--split", default="test", help="--parity: the split (default test)")
    p.add_argument("--checkpoint", default="best", help="--parity: best or last (default best)")
    p.add_argument("--limit", type=int, default=None, help="--parity: first N images only")
    p.add_argument("--data-root", default=None, help="--parity: dataset folder, if it moved")
