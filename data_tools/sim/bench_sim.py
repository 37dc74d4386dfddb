"""Simulator benchmark: frames/s in steady state with PNG writing, the per-terrain set-up apart, peak memory of
the whole process tree, CPU per frame and per stage, and the time a 5143-frame run would take.

    python -m data_tools.sim.bench_sim --frames 200 --workers 2 [--size 480x640] [--out DIR] [--json FILE]

Steady state = rendering along a trajectory on a terrain that exists: every worker's wall seconds in the frame
stages (render, shade, image, labels, meta, write), summed over the jobs, give `fps_steady` = workers x frames /
those seconds; the per-terrain set-up (relief, craters, rocks, shadows, trajectory) is `setup_s_per_terrain`.
`fps_overall` is frames / wall time of the whole run, set-ups and pool start included. Timings depend on what
else runs on the machine: CPU seconds per frame are the more stable number, and `fps_steady_if_cpu_bound`
(workers / CPU seconds per steady frame) is what a quiet machine reaches. The record names the CPU (model,
relevant flags, microarchitecture: `luseg.hardware.machine`).

Unlike the rest of this package, this script may import the experiment layer: it runs the simulator into a
folder the way the command does, under the dataset folder's lock (tests/test_architecture.py places it).
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import shutil
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import psutil

from data_tools.sim.simulate import simulate

# luseg.data.size, luseg.sweep.locks and luseg.hardware load torch: imported where they are used, because
# every spawned pool worker re-imports this module when it is the main one, and would carry torch (seconds,
# ~0.25 GB) for nothing.
SETUP = "terrain"  # the pipeline's per-terrain set-up stage; every other stage is per frame
DEFAULT_SIZE = (480, 640)


class TreeMemory(threading.Thread):
    """Samples the summed RSS of this process and of its children (the pool workers) every 0.1 s."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.peak = 0
        self.peak_children = 0
        self._done = threading.Event()

    def run(self) -> None:
        me = psutil.Process()
        while not self._done.is_set():
            own, children = 0, 0
            for p in [me, *me.children(recursive=True)]:
                try:
                    rss = p.memory_info().rss
                except psutil.Error:
                    continue
                own, children = (own + rss, children) if p.pid == me.pid else (own, children + rss)
            self.peak = max(self.peak, own + children)
            self.peak_children = max(self.peak_children, children)
            time.sleep(0.1)

    def stop(self) -> tuple[int, int]:
        self._done.set()
        self.join()
        return self.peak, self.peak_children


def _cpu_seconds(before: tuple) -> float:
    """CPU seconds of this process and its finished children since `before` (two getrusage records)."""
    now = (resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN))
    return sum(b.ru_utime + b.ru_stime - a.ru_utime - a.ru_stime for a, b in zip(before, now))


def bench(frames: int, workers: int, size: tuple[int, int] | None, out: Path | None, seed: int = 0) -> dict:
    """Simulate `frames` frames of (height, width) `size` with `workers` processes and measure (module doc)."""
    from luseg.data.size import size_text
    from luseg.hardware import machine
    from luseg.sweep.locks import dataset_lock

    tmp = None
    if out is None:
        tmp = Path(tempfile.mkdtemp(prefix="luseg-bench-"))
        out = tmp / "sim"
    stamps: list[float] = []
    mem = TreeMemory()
    mem.start()
    usage0 = (resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN))
    t0 = time.perf_counter()
    try:
        summary = simulate(out, frames=frames, size=size, seed=seed, workers=workers, overwrite=True,
                           progress=False, on_tick=lambda n: stamps.extend([time.perf_counter()] * n),
                           lock=dataset_lock)  # fmt: skip
    finally:
        peak, peak_children = mem.stop()
    wall = time.perf_counter() - t0
    cpu = _cpu_seconds(usage0)
    a, b = int(0.1 * len(stamps)), max(int(0.9 * len(stamps)) - 1, 0)
    window = (b - a) / max(stamps[b] - stamps[a], 1e-9) if b > a else frames / wall
    size_on_disk = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    if tmp is not None:
        shutil.rmtree(tmp, ignore_errors=True)
    cpu_stages, wall_stages = summary["cpu_stages"], summary["wall_stages"]
    terrains = summary["terrains"]
    frame_cpu = sum(v for k, v in cpu_stages.items() if k != SETUP)
    frame_wall = sum(v for k, v in wall_stages.items() if k != SETUP)
    return {
        "frames": frames,
        "terrains": terrains,
        "workers": workers,
        "size_hw": size_text(size or DEFAULT_SIZE),
        "fps_steady": round(workers * frames / max(frame_wall, 1e-9), 2),
        "fps_steady_if_cpu_bound": round(workers * frames / max(frame_cpu, 1e-9), 2),
        "steady_cpu_ms_per_frame": round(1e3 * frame_cpu / frames, 1),
        "steady_cpu_ms_per_frame_by_stage": {
            k: round(1e3 * v / frames, 1) for k, v in cpu_stages.items() if k != SETUP
        },
        "setup_s_per_terrain": round(wall_stages.get(SETUP, 0.0) / max(terrains, 1), 2),
        "setup_cpu_s_per_terrain": round(cpu_stages.get(SETUP, 0.0) / max(terrains, 1), 2),
        "wall_s": round(wall, 2),
        "fps_overall": round(frames / wall, 2),
        "fps_window_10_90": round(window, 2),  # frames finished between 10 % and 90 % of the run, set-ups in
        "cpu_s": round(cpu, 2),
        "cpu_ms_per_frame": round(1e3 * cpu / frames, 1),
        "est_5143_frames_min": round(5143 / (frames / wall) / 60, 1),
        "peak_rss_gb": round(peak / 2**30, 3),
        "peak_rss_workers_gb": round(peak_children / 2**30, 3),
        "mb_per_frame_on_disk": round(size_on_disk / frames / 2**20, 3),
        "load_avg_1min": round(psutil.getloadavg()[0], 2),
        "hardware": {**machine("cpu"), **versions()},
    }


def versions() -> dict[str, str]:
    """The libraries whose kernels the simulator's time is spent in."""
    return {"numpy": np.__version__, "opencv": cv2.__version__, "python": platform.python_version()}


def main(argv: list[str] | None = None) -> int:
    from luseg.data.size import SIZE_HELP, parse_size

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--size", default=None, help=f"{SIZE_HELP} (default 480x640)")
    ap.add_argument("--out", default=None, help="keep the dataset here (default: a temporary folder)")
    ap.add_argument("--json", default=None, help="also write the record to this JSON file")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    size = parse_size(args.size) if args.size else None
    res = bench(args.frames, args.workers, size, Path(args.out) if args.out else None, args.seed)
    text = json.dumps(res, indent=1)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    hw = res["hardware"]
    print(
        f"steady state {res['fps_steady']} frames/s ({res['fps_steady_if_cpu_bound']} if CPU bound; "
        f"{res['workers']} workers, {res['size_hw']} HxW, PNG writing included), set-up "
        f"{res['setup_s_per_terrain']} s per terrain, overall {res['fps_overall']} frames/s, peak RSS "
        f"{res['peak_rss_gb']} GB; 5143 frames ≈ {res['est_5143_frames_min']} min at this rate "
        f"(CPU {hw['cpu']} [{', '.join(hw['cpu_flags']) or 'no avx2/avx512'}], machine load {res['load_avg_1min']})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
