"""How `luseg bench` and `luseg bench-train` measure: timers, peak memory, MAC counts, the hardware record.

Timing: `--warmup` untimed forwards, then `--runs` forwards timed one
by one — CUDA: synchronize, event, forward, event, synchronize; CPU: `time.perf_counter` around the
forward. `time_round_robin` (`luseg bench --interleave`) does the same for several forms at once, one
forward of each per round, so that the load of a busy machine falls on all of them alike. `latency_stats` gives the median (= p50) and p90 (linear interpolation), mean, std, every run,
and throughput = batch / median.

GMACs: `torch.utils.flop_counter.FlopCounterMode` FLOPs / 2 for one forward, counted on the meta device
(convolutions, transposed convolutions, linear layers, matmuls, attention; not normalisation,
activations or interpolation), i.e. multiply-accumulates, the unit of the reference GMACs that
tests/test_luseg_models.py checks.

Neighbour load: the CPU time that *other* processes used while the rows were timed, in CPUs
(`NeighbourLoad`: the machine's busy time from /proc/stat minus this process' own CPU time, over the
wall time). Unlike the 1-minute load average, which still remembers work that ended before the bench
started, it covers exactly the timed stretch.

Peak memory: on CPU the process' peak resident set during the measured code (VmHWM after a reset
through /proc/self/clear_refs; where that is refused, ru_maxrss, the lifetime peak — `PeakMemory.kind`
says which); on CUDA `torch.cuda.max_memory_allocated`.
"""

from __future__ import annotations

import datetime
import os
import platform
import resource
import statistics
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.flop_counter import FlopCounterMode

from luseg.benchmark.params import build_meta
from luseg.hardware import machine

GMACS_NOTE = "FlopCounterMode FLOPs / 2 (conv, conv-transpose, linear, matmul, attention), one forward"


def measured_on(device: torch.device) -> dict[str, Any]:
    """What every row records about where it ran: the hardware record plus the torch and python versions."""
    return {**machine(device), "torch": torch.__version__, "python": platform.python_version()}


def timestamp() -> str:
    """The local date and time of a row, e.g. 2025-05-01T12:00:00+02:00."""
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn: Callable[[Mapping[str, Any]], Any], batch: Mapping[str, Any], device: torch.device) -> float:
    """Milliseconds of one forward (module doc)."""
    if device.type == "cuda":
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        torch.cuda.synchronize(device)
        start.record()
        fn(batch)
        end.record()
        torch.cuda.synchronize(device)
        return start.elapsed_time(end)
    t0 = time.perf_counter()
    fn(batch)
    return (time.perf_counter() - t0) * 1e3


def time_forward(
    fn: Callable[[Mapping[str, Any]], Any],
    batch: Mapping[str, Any],
    runs: int,
    warmup: int,
    device: torch.device,
) -> list[float]:
    """Milliseconds of each of `runs` timed forwards after `warmup` untimed ones (module doc)."""
    with torch.inference_mode():
        for _ in range(warmup):
            fn(batch)
        _sync(device)
        return [_timed(fn, batch, device) for _ in range(runs)]


Call = tuple[Callable[[Mapping[str, Any]], Any], Mapping[str, Any]]


def time_round_robin(
    calls: Mapping[str, Call], runs: int, warmup: int, device: torch.device
) -> tuple[dict[str, list[float]], dict[str, PeakMemory]]:
    """(milliseconds per call per round, peak memory of each call's first timed forward), interleaved.

    `warmup` untimed rounds, then `runs` rounds that time every (function, batch) of `calls` once, the
    order rotated by one each round: on a busy machine the load falls on all calls alike, which forms
    timed one block after another do not get."""
    names = list(calls)
    times: dict[str, list[float]] = {n: [] for n in names}
    memory: dict[str, PeakMemory] = {}
    with torch.inference_mode():
        for _ in range(warmup):
            for fn, batch in calls.values():
                fn(batch)
        _sync(device)
        for r in range(runs):
            for name in names[r % len(names) :] + names[: r % len(names)]:
                fn, batch = calls[name]
                if name in memory:
                    times[name].append(_timed(fn, batch, device))
                    continue
                with PeakMemory(device, interleaved=True) as memory[name]:
                    times[name].append(_timed(fn, batch, device))
    return times, memory


def latency_stats(times: list[float], batch: int) -> dict[str, Any]:
    """The latency columns of a row from its timed runs (milliseconds) and batch size (module doc)."""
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

    def __init__(self, device: torch.device, interleaved: bool = False) -> None:
        self.device, self.peak_mb, self.kind = device, float("nan"), ""
        self.interleaved = interleaved  # then measured over one forward, every interleaved form loaded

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
        if self.interleaved:
            self.kind += ", over its first timed forward with every interleaved form loaded"


def _machine_busy_s() -> float | None:
    """Seconds of CPU time every process together has used since boot (/proc/stat), None off Linux."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")  # guest time is already in user


class NeighbourLoad:
    """CPUs that other processes kept busy during the enclosed code (`cpus`; None where not measurable)."""

    def __enter__(self) -> NeighbourLoad:
        self.cpus: float | None = None
        self.seconds = 0.0
        self._start = (_machine_busy_s(), time.process_time(), time.perf_counter())
        return self

    def __exit__(self, *exc: object) -> None:
        busy, own, wall = _machine_busy_s(), time.process_time(), time.perf_counter()
        if busy is None or self._start[0] is None or wall <= self._start[2]:
            return
        self.seconds = wall - self._start[2]
        others = (busy - self._start[0]) - (own - self._start[1])
        self.cpus = round(max(others, 0.0) / self.seconds, 2)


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
