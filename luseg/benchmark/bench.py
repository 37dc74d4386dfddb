"""`luseg bench`: latency, throughput, parameters, MACs and peak memory per model and precision (issue 7).

Protocol (spec luseg.md §6, tooling.md §4.4): the model in eval mode under inference_mode; one random
batch prepared on the device beforehand in the setting's dtype and memory format (loading, copies to
the device, argmax and the confusion matrix are outside the timing, as in the reference demo);
`--warmup` untimed forwards, then `--runs` forwards timed one by one — CUDA: synchronize, event, forward,
event, synchronize; CPU: `time.perf_counter` around the forward. Rows give the median (= p50) and p90
(linear interpolation) of the timed runs, mean, std, every run, and throughput = batch / median.

Weights are random (latency does not depend on their values); the BatchNorm statistics are first set
from two random batches so that activations have a normal range. Every row says `weights: random`.

Cost columns: `params` = parameters of the inference network (`model.parameters()`; the LuSeg Stage II
teacher is outside the module tree and not counted); `gmacs` = `torch.utils.flop_counter.FlopCounterMode`
FLOPs / 2 for one forward at the bench size and batch, counted on the meta device (convolutions,
transposed convolutions, linear layers, matmuls, attention; not normalisation, activations or
interpolation), i.e. multiply-accumulates, the unit of spec luseg.md §1.8. Peak memory: on CPU the
process' peak resident set during the row's forwards (VmHWM after a reset through /proc/self/clear_refs;
where that is refused, ru_maxrss, the lifetime peak — `peak_mem_kind` says which); on CUDA
`torch.cuda.max_memory_allocated`. Every row records the hardware, the date and the 1-minute load
average before and after it (a busy machine makes CPU numbers noisy).

Precisions (`PRECISIONS`): fp32 (eager, NCHW; on CUDA with TF32 off), fp32_cl (eager, channels_last),
tf32 (CUDA: TF32 convolutions and matmuls — PyTorch's default for convolutions, as the reference ran),
bf16 (eager under bf16 autocast), fast_fp32 / fast / fast_compile (`luseg.inference.fast.make_fast`: BatchNorm
folded, channels_last, bf16 weights where native; + torch.compile), cuda_graphs (fast, replayed as a
CUDA graph). `--parity RUN` instead compares fp32 eager with `fast` on a trained run's split.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import platform
import resource
import socket
import statistics
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn.modules.batchnorm import _BatchNorm
from torch.utils.flop_counter import FlopCounterMode

from luseg.benchmark.params import build_meta
from luseg.config import parse_overrides, resolve
from luseg.errors import LusegError
from luseg.hardware import cpu_features, cpu_name, native_bf16
from luseg.inference.fast import CudaGraphModel, graph_digest, make_fast, parity, probe_batch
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
WEIGHTS_NOTE = "random (BatchNorm statistics set from random input); latency does not depend on the values"
GMACS_NOTE = "FlopCounterMode FLOPs / 2 (conv, conv-transpose, linear, matmul, attention), one forward"
PARITY_TARGETS = {"same_class": 0.995, "miou_delta_points": 0.2}  # issue 7 item 2


@dataclass(frozen=True)
class Precision:
    name: str
    devices: tuple[str, ...]
    channels_last: bool
    help: str


PRECISIONS = {
    p.name: p
    for p in (
        Precision("fp32", ("cpu", "cuda"), False, "eager fp32, NCHW (CUDA: TF32 off)"),
        Precision("fp32_cl", ("cpu", "cuda"), True, "eager fp32, channels_last"),
        Precision("tf32", ("cuda",), False, "eager, TF32 convolutions and matmuls"),
        Precision("bf16", ("cpu", "cuda"), False, "eager under bf16 autocast, NCHW"),
        Precision(
            "fast_fp32", ("cpu", "cuda"), True, "fast path in fp32 (BatchNorm folded, faster memory format)"
        ),
        Precision(
            "fast",
            ("cpu", "cuda"),
            True,
            "fast path: BatchNorm folded, faster memory format, bf16 where native",
        ),
        Precision("fast_compile", ("cpu", "cuda"), True, "fast + torch.compile (inductor)"),
        Precision("cuda_graphs", ("cuda",), True, "fast replayed as one CUDA graph"),
    )
}
FAST = {"fast_fp32": "fp32", "fast": "auto", "fast_compile": "auto", "cuda_graphs": "auto"}


# --- argument parsing ----------------------------------------------------------------------------------


def parse_size(text: str) -> tuple[int, int]:
    """'480x640' -> (480, 640); both sides positive multiples of 32."""
    parts = text.lower().replace("×", "x").split("x")
    try:
        h, w = (int(p) for p in parts)
    except ValueError:
        raise LusegError(f"--size {text!r}: expected HxW, e.g. 480x640") from None
    if h <= 0 or w <= 0 or h % STRIDE or w % STRIDE:
        raise LusegError(
            f"--size {text}: height and width must be positive multiples of {STRIDE} "
            f"(the decoders upsample x2 five times), e.g. 480x640"
        )
    return h, w


def parse_models(text: str) -> list[tuple[str, str, list[str]]]:
    """'luseg,luseg[model.contrastive_weight=0;k=v]' -> [(label, config name, overrides), ...]."""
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
    out = []
    for item in (i.strip() for i in items):
        if not item:
            raise LusegError(f"--model {text!r}: empty model name")
        name, _, rest = item.partition("[")
        overrides = [o.strip() for o in rest.rstrip("]").split(";") if o.strip()] if rest else []
        out.append((item, name.strip(), overrides))
    return out


def parse_precisions(text: str, device: torch.device) -> list[str]:
    names = [p.strip() for p in text.split(",") if p.strip()]
    for name in names:
        if name not in PRECISIONS:
            raise LusegError(f"--precision {name!r}: expected one of {', '.join(PRECISIONS)}")
        if device.type not in PRECISIONS[name].devices:
            raise LusegError(f"--precision {name}: needs --device {' or '.join(PRECISIONS[name].devices)}")
    if not names:
        raise LusegError("--precision: no precision given")
    return names


def pick_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        built = "with" if torch.version.cuda else "without"
        raise LusegError(
            f"--device cuda: no CUDA device is available (torch {torch.__version__}, built {built} CUDA)"
        )
    if name not in ("cpu", "cuda"):
        raise LusegError(f"--device {name!r}: expected cpu or cuda")
    return torch.device(name)


# --- hardware and measurement ---------------------------------------------------------------------------


def hardware(device: torch.device) -> dict[str, Any]:
    """What every row records about the machine it ran on."""
    caps = getattr(torch.cpu, "get_capabilities", dict)()
    cuda = device.type == "cuda"
    return {
        "cpu": cpu_name(),
        "cpu_flags": cpu_features(),
        "cpu_cores": os.cpu_count(),
        "physical_cores": caps.get("num_physical_cores"),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpu_amx_bf16": caps.get("amx_bf16"),
        "cpu_avx512_bf16": caps.get("avx512_bf16"),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "cuda": torch.version.cuda if cuda else None,
        "gpu": torch.cuda.get_device_name(device) if cuda else None,
        "bf16_native": native_bf16(device),
        "host": socket.gethostname(),
    }


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_forward(
    fn: Callable[[Mapping[str, Any]], Any],
    batch: Mapping[str, Any],
    runs: int,
    warmup: int,
    device: torch.device,
) -> list[float]:
    """Milliseconds of each of `runs` timed forwards after `warmup` untimed ones (module doc)."""
    times = []
    with torch.inference_mode():
        for _ in range(warmup):
            fn(batch)
        _sync(device)
        for _ in range(runs):
            if device.type == "cuda":
                start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
                torch.cuda.synchronize(device)
                start.record()
                fn(batch)
                end.record()
                torch.cuda.synchronize(device)
                times.append(start.elapsed_time(end))
            else:
                t0 = time.perf_counter()
                fn(batch)
                times.append((time.perf_counter() - t0) * 1e3)
    return times


def _vm_hwm_mb() -> float | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


class PeakMemory:
    """Peak memory of the enclosed code in MB: CUDA allocator peak, or the process' peak RSS on CPU."""

    def __init__(self, device: torch.device) -> None:
        self.device, self.peak_mb, self.kind = device, float("nan"), ""

    def __enter__(self) -> PeakMemory:
        if self.device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(self.device)
            self.kind = "torch.cuda.max_memory_allocated"
            return self
        try:  # Linux ≥ 4.0: writing 5 resets the peak RSS (VmHWM) of this process
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
            self.kind = "process peak RSS during the row (VmHWM)"
        except OSError:
            self.kind = "process lifetime peak RSS (ru_maxrss)"
        return self

    def __exit__(self, *exc: object) -> None:
        if self.device.type == "cuda":
            self.peak_mb = torch.cuda.max_memory_allocated(self.device) / 2**20
        elif self.kind.endswith("(VmHWM)"):
            self.peak_mb = _vm_hwm_mb() or float("nan")
        else:
            self.peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def count_gmacs(model_cfg: Mapping[str, Any], batch: Mapping[str, Any]) -> float:
    """GMACs (FlopCounterMode FLOPs / 2) of one eval forward of the model `model_cfg` on `batch`'s shapes,
    run on the meta device (no memory, no arithmetic)."""
    meta = build_meta(model_cfg).eval()
    meta_batch = {
        k: torch.empty(v.shape, dtype=v.dtype, device="meta")
        for k, v in batch.items()
        if isinstance(v, Tensor)
    }
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        meta(meta_batch)
    return counter.get_total_flops() / 2 / 1e9


def random_batch(size: tuple[int, int], batch: int, device: torch.device, seed: int = 0) -> dict[str, Tensor]:
    """rgb in [0,1] [B,3,H,W] and a normalised depth [B,1,H,W] in [0,1] (the dataset contract, DESIGN §3.1)."""
    gen = torch.Generator().manual_seed(seed)
    h, w = size
    rgb = torch.rand(batch, 3, h, w, generator=gen)
    depth = torch.rand(batch, 1, h, w, generator=gen)
    return {"rgb": rgb.to(device), "depth": depth.to(device)}


@torch.no_grad()
def calibrate_batchnorm(model: nn.Module, batches: Sequence[Mapping[str, Any]]) -> None:
    """Set every BatchNorm's running statistics to the average over `batches` (only the BatchNorms run
    in training mode; a random model then has activations of a normal range). Leaves `model` in eval."""
    norms = [m for m in model.modules() if isinstance(m, _BatchNorm) and m.track_running_stats]
    model.eval()
    saved = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over the calibration batches
        m.train()
    try:
        for batch in batches:
            model(dict(batch))
    finally:
        for m, momentum in zip(norms, saved):
            m.momentum = momentum
            m.eval()


# --- one model, one precision ----------------------------------------------------------------------------


@contextlib.contextmanager
def _cuda_flags(precision: str, device: torch.device) -> Iterator[None]:
    """TF32 off for strict fp32 and on otherwise; cudnn autotuning for the fast family (fixed shapes)."""
    if device.type != "cuda":
        yield
        return
    old = (
        torch.backends.cuda.matmul.allow_tf32,
        torch.backends.cudnn.allow_tf32,
        torch.backends.cudnn.benchmark,
    )
    tf32 = precision not in ("fp32", "fp32_cl")
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = tf32
    torch.backends.cudnn.benchmark = precision in FAST
    try:
        yield
    finally:
        (
            torch.backends.cuda.matmul.allow_tf32,
            torch.backends.cudnn.allow_tf32,
            torch.backends.cudnn.benchmark,
        ) = old


def _channels_last(batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
    return {
        k: v.contiguous(memory_format=torch.channels_last) if v.dim() == 4 else v for k, v in batch.items()
    }


@contextlib.contextmanager
def setting(
    precision: str, model: nn.Module, batch: dict[str, Tensor], device: torch.device
) -> Iterator[tuple[Callable[[Mapping[str, Any]], Any], dict[str, Tensor], dict[str, Any]]]:
    """(forward function, batch prepared for it, extra row fields) of `precision`; undone on exit."""
    with _cuda_flags(precision, device):
        if precision in ("fp32", "tf32"):
            yield model, batch, {}
        elif precision == "fp32_cl":
            model.to(memory_format=torch.channels_last)
            try:
                yield model, _channels_last(batch), {}
            finally:
                model.to(memory_format=torch.contiguous_format)
        elif precision == "bf16":

            def autocast_forward(b: Mapping[str, Any]) -> Any:
                with torch.autocast(device.type, dtype=torch.bfloat16):
                    return model(b)

            yield autocast_forward, batch, {}
        else:
            fast = make_fast(model, batch, dtype=FAST[precision], compile=precision == "fast_compile")
            fn = CudaGraphModel(fast, fast.inputs(batch)) if precision == "cuda_graphs" else fast
            yield fn, fast.inputs(batch), {"fast": asdict(fast.report), "channels_last": fast.channels_last}


def _row_stats(times: list[float], batch: int) -> dict[str, Any]:
    median = statistics.median(times)
    return {
        "median_ms": median,
        "p50_ms": median,
        "p90_ms": float(np.percentile(times, 90)),
        "mean_ms": statistics.fmean(times),
        "std_ms": statistics.stdev(times) if len(times) > 1 else 0.0,
        "min_ms": min(times),
        "latencies_ms": times,
        "throughput_img_s": batch * 1e3 / median,
    }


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


def bench_model(
    label: str,
    name: str,
    model_overrides: Sequence[str],
    opts: BenchOptions,
    progress: Callable[[str], None] = print,
    experiments: Path | None = None,
) -> list[dict[str, Any]]:
    """The rows of one model (one per precision), measured one after the other in this process."""
    device = pick_device(opts.device)
    overrides = parse_overrides([*opts.overrides, *model_overrides])
    kwargs = {"experiments": experiments} if experiments is not None else {}
    cfg = resolve(name, opts.profile, opts.recipe, overrides, **kwargs)
    size = opts.size or tuple(cfg.get("data", {}).get("size") or ())
    if len(size) != 2:
        raise LusegError(f"{name}: no --size and no data.size in profile {opts.profile!r}")
    size = parse_size(f"{size[0]}x{size[1]}")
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
        load_before = os.getloadavg()[0]
        with setting(precision, model, batch, device) as (fn, prepared, extra):
            with PeakMemory(device) as mem:
                times = time_forward(fn, prepared, opts.runs, opts.warmup, device)
        row = {
            **common,
            "precision": precision,
            "precision_help": PRECISIONS[precision].help,
            "channels_last": extra.get("channels_last", PRECISIONS[precision].channels_last),
            **_row_stats(times, opts.batch),
            "peak_mem_mb": mem.peak_mb,
            "peak_mem_kind": mem.kind,
            "fast": extra.get("fast"),
            "hardware": hardware(device),
            "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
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
    return (
        f"  {row['model']} {row['precision']}: median {row['median_ms']:.1f} ms, p90 {row['p90_ms']:.1f} ms, "
        f"{row['throughput_img_s']:.2f} img/s, peak {row['peak_mem_mb']:.0f} MB{note}"
    )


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
    models: Sequence[tuple[str, str, list[str]]],
    opts: BenchOptions,
    json_path: str | Path | None = None,
    progress: Callable[[str], None] = print,
    experiments: Path | None = None,
) -> list[dict[str, Any]]:
    """Bench every model (label, config name, overrides) under `opts`; the JSON file is rewritten
    (atomically) after each model, so an interrupted bench keeps the finished rows."""
    rows: list[dict[str, Any]] = []
    for label, name, overrides in models:
        rows += bench_model(label, name, overrides, opts, progress, experiments)
        add_speedups(rows)
        if json_path:
            write_json(json_path, rows)
    return rows


# --- parity of a trained run -----------------------------------------------------------------------------


def run_parity(
    run_dir: str | Path,
    split: str = "test",
    checkpoint: str = "best",
    device: str = "cpu",
    batch_size: int | None = None,
    limit: int | None = None,
    data_root: str | None = None,
) -> dict[str, Any]:
    """fp32 eager vs `fast` on every image of a trained run's `split` (`luseg.inference.fast.parity`)."""
    from luseg.data import build_dataset, make_loader
    from luseg.evaluation.evaluate import load_run_model
    from luseg.runs import Run

    dev = pick_device(device)
    run = Run(run_dir)
    model, cfg, _ = load_run_model(run, checkpoint, dev)
    model.eval()
    data_cfg = dict(cfg["data"])
    if limit is not None:
        data_cfg["limit"] = limit
    if data_root is not None:
        data_cfg["root"] = data_root
    dataset = build_dataset(data_cfg, split, train=False)
    bs = batch_size or int((cfg.get("eval") or {}).get("batch_size") or 1)
    loader = make_loader(dataset, bs, train=False, seed=0)
    fast = make_fast(model, next(iter(loader)))

    def reference(batch: Mapping[str, Any]) -> Mapping[str, Tensor]:
        inputs = {k: v.to(dev) for k, v in batch.items() if isinstance(v, Tensor)}
        return model(inputs)

    result = parity(reference, fast, loader)
    same_ok = result["same_class"] >= PARITY_TARGETS["same_class"]
    miou_ok = abs(result.get("miou_delta", float("nan"))) <= PARITY_TARGETS["miou_delta_points"]
    return {
        "run": str(run.path),
        "split": split,
        "checkpoint": checkpoint,
        "images": len(dataset),
        **result,
        "targets": PARITY_TARGETS,
        "targets_met": bool(same_ok and miou_ok),
        "fast": asdict(fast.report),
        "hardware": hardware(dev),
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
    }


def format_parity(r: Mapping[str, Any]) -> str:
    line = f"parity {r['run']} ({r['split']}, {r['images']} images): same class {100 * r['same_class']:.3f} % of {r['pixels']} px"
    if "miou_fast" in r:
        line += (
            f"; mIoU fp32 {100 * r['miou_reference']:.2f}, fast {100 * r['miou_fast']:.2f} "
            f"(delta {r['miou_delta']:+.2f} points)"
        )
    line += f"; targets (>= 99.5 %, |delta| <= 0.2): {'met' if r['targets_met'] else 'NOT met'}"
    fast = r["fast"]
    forms = f", inference form of {', '.join(fast['inference_forms'])}" if fast.get("inference_forms") else ""
    return (
        line + f"\nfast path: {fast['folded']} BN folded, {fast['norms_left']} left, {fast['dtype']}{forms}"
    )


# --- CLI -------------------------------------------------------------------------------------------------


def _cmd(args: argparse.Namespace) -> int:
    if args.threads is not None:
        if args.threads < 1:
            raise LusegError(f"--threads {args.threads}: must be >= 1")
        torch.set_num_threads(args.threads)
    if args.parity:
        result = run_parity(
            args.parity, args.split, args.checkpoint, args.device, args.batch, args.limit, args.data_root
        )
        print(format_parity(result))
        if args.json:
            write_json(args.json, result)
        return 0
    if not args.model:
        raise LusegError("bench: give --model M[,M...] (or --parity RUN)")
    device = pick_device(args.device)
    for flag, value, low in (
        ("--batch", args.batch, 1),
        ("--runs", args.runs, 1),
        ("--warmup", args.warmup, 0),
    ):
        if value is not None and value < low:
            raise LusegError(f"{flag} {value}: must be >= {low}")
    opts = BenchOptions(
        size=parse_size(args.size) if args.size else None,
        batch=args.batch or 1,
        precisions=tuple(parse_precisions(args.precision, device)),
        runs=args.runs,
        warmup=args.warmup,
        device=args.device,
        profile=args.profile,
        recipe=args.recipe,
        overrides=tuple(args.set or ()),
        seed=args.seed,
        note=args.note,
    )
    models = parse_models(args.model)

    def progress(text: str) -> None:
        print(text, flush=True)

    rows = run_bench(models, opts, args.json, progress)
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
    p.add_argument("--size", help="input HxW, multiples of 32 (default: the profile's data.size)")
    p.add_argument("--batch", type=int, default=None, help="batch size (default 1)")
    p.add_argument("--precision", default="fp32,fast", help=f"comma-separated, from: {', '.join(PRECISIONS)}")
    p.add_argument("--runs", type=int, default=10, help="timed forwards per row (default 10)")
    p.add_argument("--warmup", type=int, default=2, help="untimed forwards before them (default 2)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random weights and inputs")
    p.add_argument("--json", metavar="FILE", help="write the rows (a JSON list) to FILE, atomically")
    p.add_argument("--note", help="free text stored in every row (e.g. how busy the machine was)")
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="config override for every model (repeatable)"
    )
    p.add_argument("--parity", metavar="RUN", help="instead: compare fp32 eager and fast on RUN's --split")
    p.add_argument("--split", default="test", help="--parity: the split (default test)")
    p.add_argument("--checkpoint", default="best", help="--parity: best or last (default best)")
    p.add_argument("--limit", type=int, default=None, help="--parity: first N images only")
    p.add_argument("--data-root", default=None, help="--parity: dataset folder, if it moved")
