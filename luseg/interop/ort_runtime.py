"""Running an exported ONNX model in ONNX Runtime on the CPU: sessions, logits and latency (issue 14 item 2).

What a deployment would run: the CPU execution provider with every graph optimisation on, one
inference at a time, `threads` intra-op threads (default: as many as torch uses, so a comparison with
PyTorch eager is at equal threads). `ort_latency(path, ...)` is the programmatic timing a benchmark row
calls; it times random inputs of the model's own fixed size, so it needs nothing but the .onnx file.

`onnx` and `onnxruntime` are an optional extra (`pip install -c constraints.txt '.[onnx]'`); without
them every entry point here is a one-line error saying so. This module imports only foundation
modules, so any layer may call it.
"""

from __future__ import annotations

import importlib
import statistics
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import torch

from luseg.errors import LusegError

INSTALL_HINT = "pip install -c constraints.txt 'luseg[onnx]' (onnx + onnxruntime)"


def require(module: str) -> ModuleType:
    """Import `module` (onnx, onnxruntime, onnxruntime.quantization) or fail with one line naming the extra."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise LusegError(
            f"ONNX export needs the `onnx` extra, {module} is not installed: {INSTALL_HINT}"
        ) from None


def session(path: str | Path, threads: int | None = None) -> Any:
    """An onnxruntime.InferenceSession of `path` on the CPU execution provider."""
    ort = require("onnxruntime")
    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads or torch.get_num_threads())
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    try:
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as err:  # a missing, torn or foreign file: one line naming it
        detail = " ".join(str(err).split())[:200]
        raise LusegError(f"{path}: cannot load in ONNX Runtime ({detail})") from None


def feeds(sess: Any, batch: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The session's inputs taken from `batch` by name (a model that ignores depth has no depth input)."""
    out = {}
    for spec in sess.get_inputs():
        if spec.name not in batch:
            raise LusegError(f"ONNX model input {spec.name!r} is not in the batch (has: {', '.join(batch)})")
        value = batch[spec.name]
        value = value.numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
        out[spec.name] = np.ascontiguousarray(value, dtype=np.float32)
    return out


def run_logits(sess: Any, batch: Mapping[str, Any]) -> np.ndarray:
    """float32 logits [B, C, H, W] of one batch (dict of tensors or arrays keyed rgb / depth)."""
    return sess.run(["logits"], feeds(sess, batch))[0]


def time_calls(fn: Callable[[], Any], runs: int, warmup: int) -> list[float]:
    """Milliseconds of each of `runs` timed calls of `fn` after `warmup` untimed ones."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def latency_stats(times: list[float], batch: int) -> dict[str, Any]:
    """Median, p90, mean, min (ms), every latency and the throughput of a list of timings."""
    median = statistics.median(times)
    return {
        "median_ms": median,
        "p90_ms": float(np.percentile(times, 90)),
        "mean_ms": statistics.fmean(times),
        "min_ms": min(times),
        "latencies_ms": times,
        "throughput_img_s": batch * 1e3 / median,
    }


def input_shapes(sess: Any, batch: int) -> dict[str, list[int]]:
    """{input name: shape} of the session with the (dynamic) batch axis set to `batch`."""
    shapes = {}
    for spec in sess.get_inputs():
        dims = [d if isinstance(d, int) else None for d in spec.shape]
        if any(d is None for d in dims[1:]):
            raise LusegError(
                f"ONNX model input {spec.name!r} has a dynamic size {spec.shape}; expected fixed H, W"
            )
        shapes[spec.name] = [batch, *dims[1:]]
    return shapes


def ort_latency(
    path: str | Path, batch: int = 1, runs: int = 20, warmup: int = 3, threads: int | None = None
) -> dict[str, Any]:
    """Latency of the ONNX model `path` in ONNX Runtime (CPU EP) on random inputs of its own size.

    Returns `latency_stats` plus `batch`, `threads`, `inputs` (shapes), `onnxruntime` (version) and
    `provider`.
    """
    if runs < 1 or batch < 1:
        raise LusegError(f"ort_latency: runs and batch must be >= 1 (got runs={runs}, batch={batch})")
    ort = require("onnxruntime")
    sess = session(path, threads)
    rng = np.random.default_rng(0)
    shapes = input_shapes(sess, batch)
    inputs = {name: rng.random(shape, dtype=np.float32) for name, shape in shapes.items()}
    times = time_calls(lambda: sess.run(["logits"], inputs), runs, warmup)
    return {
        **latency_stats(times, batch),
        "batch": batch,
        "threads": sess.get_session_options().intra_op_num_threads,
        "inputs": shapes,
        "onnxruntime": ort.__version__,
        "provider": sess.get_providers()[0],
    }
