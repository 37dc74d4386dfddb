"""Simulator benchmark (issue 3 "numbers this must reach"): frames/s in steady state with PNG writing, peak
memory of the whole process tree, CPU per frame and per stage, and the time a 5143-frame run would take.

    python -m data_tools.sim.bench_sim --frames 400 --workers 2 [--size 640x480] [--out DIR]

Steady state = frames finished between 10 % and 90 % of the run (excludes pool start-up and the tail where one
worker is idle). Timings depend on what else runs on the machine: the CPU-seconds per frame are the more
stable number, and `workers / cpu_per_frame` is what a quiet machine would reach if the run is CPU bound.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import tempfile
import threading
import time
from pathlib import Path

import psutil

from data_tools.sim.simulate import parse_size, simulate


class TreeMemory(threading.Thread):
    """Samples the summed RSS of this process and its children (the pool workers) every 0.1 s."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.peak = 0
        self._done = threading.Event()

    def run(self) -> None:
        me = psutil.Process()
        while not self._done.is_set():
            total = 0
            for p in [me, *me.children(recursive=True)]:
                try:
                    total += p.memory_info().rss
                except psutil.Error:
                    pass
            self.peak = max(self.peak, total)
            time.sleep(0.1)

    def stop(self) -> int:
        self._done.set()
        self.join()
        return self.peak


def bench(frames: int, workers: int, size: tuple[int, int] | None, out: Path | None, seed: int = 0) -> dict:
    tmp = None
    if out is None:
        tmp = Path(tempfile.mkdtemp(prefix="luseg-bench-"))
        out = tmp / "sim"
    stamps: list[float] = []
    mem = TreeMemory()
    mem.start()
    self_cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    kids_cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    try:
        summary = simulate(out, frames=frames, size=size, seed=seed, workers=workers, overwrite=True,
                           progress=False, on_tick=lambda n: stamps.extend([time.perf_counter()] * n))  # fmt: skip
    finally:
        peak = mem.stop()
    wall = time.perf_counter() - t0
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    me = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (kids.ru_utime + kids.ru_stime - kids_cpu0.ru_utime - kids_cpu0.ru_stime) + (
        me.ru_utime + me.ru_stime - self_cpu0.ru_utime - self_cpu0.ru_stime
    )
    a, b = int(0.1 * len(stamps)), max(int(0.9 * len(stamps)) - 1, 0)
    steady = (b - a) / max(stamps[b] - stamps[a], 1e-9) if b > a else frames / wall
    size_on_disk = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    if tmp is not None:
        shutil.rmtree(tmp, ignore_errors=True)
    per_frame = {k: round(1e3 * v / frames, 1) for k, v in summary["cpu_stages"].items()}
    return {
        "frames": frames,
        "terrains": summary["terrains"],
        "workers": workers,
        "size": list(size) if size else [640, 480],
        "wall_s": round(wall, 2),
        "fps_overall": round(frames / wall, 2),
        "fps_steady": round(steady, 2),
        "peak_rss_gb": round(peak / 2**30, 3),
        "cpu_s": round(cpu, 2),
        "cpu_ms_per_frame": round(1e3 * cpu / frames, 1),
        "cpu_ms_per_frame_by_stage": per_frame,
        "fps_if_cpu_bound": round(workers * frames / max(cpu, 1e-9), 2),
        "est_5143_frames_min": round(5143 / (frames / wall) / 60, 1),
        "est_5143_frames_min_if_cpu_bound": round(5143 * cpu / frames / workers / 60, 1),
        "mb_per_frame_on_disk": round(size_on_disk / frames / 2**20, 3),
        "load_avg_1min": round(psutil.getloadavg()[0], 2),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--size", default=None, help="WxH (default 640x480)")
    ap.add_argument("--out", default=None, help="keep the dataset here (default: a temporary folder)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    size = parse_size(args.size) if args.size else None
    res = bench(args.frames, args.workers, size, Path(args.out) if args.out else None, args.seed)
    print(json.dumps(res, indent=1))
    print(
        f"steady state {res['fps_steady']} frames/s ({res['workers']} workers, {res['size'][0]}x{res['size'][1]}, "
        f"PNG writing included), overall {res['fps_overall']} frames/s, peak RSS {res['peak_rss_gb']} GB, "
        f"{res['cpu_ms_per_frame']} CPU-ms/frame; 5143 frames ≈ {res['est_5143_frames_min']} min at this rate "
        f"(machine load {res['load_avg_1min']})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
