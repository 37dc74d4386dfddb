"""`luseg simulate`: generate a LunarSeg-sim dataset with the procedural lunar RGB-D simulator (issue 3).

Terrains (one rover trajectory each) are rendered by a process pool; every random number is derived from
(seed, terrain index[, frame index]), so the same arguments give byte-identical image/depth/label files
whatever `--workers` is. Frames are written atomically as they come; split files, per-scene split files and
`scenes.csv` are written last, so a folder without them is an interrupted run.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import queue
import signal
import sys
import time
from pathlib import Path

from data_tools.sim import plan as planning
from data_tools.sim import scenes, writer
from data_tools.sim.pipeline import DATASET, TerrainJob, run_job
from luseg.config import config_hash
from luseg.errors import LusegError

_TICKS = None  # worker-side progress queue (set by the pool initializer)


def parse_size(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise LusegError(f"--size: expected WIDTHxHEIGHT like 640x480, got {text!r}") from None
    if w < 16 or h < 16 or w > 8192 or h > 8192:
        raise LusegError(f"--size: {w}x{h} is out of range (16..8192 per side)")
    return w, h


def resolve(
    presets: dict, families: list[str], size: tuple[int, int] | None, clearance: float | None
) -> dict[str, dict]:
    """Per-family parameters with the command-line overrides applied."""
    out = {}
    for fam in families:
        p = scenes.family_params(presets, fam)
        if size is not None:
            p["camera"]["width"], p["camera"]["height"] = size
        if clearance is not None:
            p["labels"]["clearance_m"] = float(clearance)
        out[fam] = p
    return out


def _init_worker(ticks) -> None:
    global _TICKS
    _TICKS = ticks
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # Ctrl-C is handled by the parent alone (it terminates the pool and removes temporary files).
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _tick(n: int) -> None:
    _TICKS.put(n)


def _run_in_worker(item: tuple[TerrainJob, str]) -> dict:
    job, out = item
    return run_job(job, out, tick=_tick)


def simulate(
    out: str | Path,
    frames: int = 5143,
    scene_list: str | None = None,
    size: tuple[int, int] | None = None,
    seed: int = 0,
    workers: int | None = None,
    split: str = "terrain",
    clearance: float | None = None,
    config: str | Path | None = None,
    frames_per_terrain: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    on_tick=None,
) -> dict:
    """Generate the dataset; returns a summary (frames, splits, seconds, class pixel fractions)."""
    if frames < 1:
        raise LusegError(f"--frames must be >= 1, got {frames}")
    if clearance is not None and not clearance > 0:
        raise LusegError(f"--clearance-m must be > 0, got {clearance}")
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise LusegError(f"--workers must be >= 1, got {workers}")
    presets = scenes.load_presets(config)
    families = scenes.parse_families(scene_list, presets)
    params = resolve(presets, families, size, clearance)
    defaults = presets["defaults"]
    fpt = int(frames_per_terrain or defaults["trajectory"]["frames_per_terrain"])
    if fpt < 1:
        raise LusegError(f"--frames-per-terrain must be >= 1, got {fpt}")
    plans = planning.build_plan(frames, families, defaults["mix"], defaults["splits"], fpt, split)
    splits = planning.assign_splits(plans, defaults["splits"], seed)
    scene_of = {n: p.family for p in plans for n in p.names}
    root = Path(out)
    # The manifest (every file this run writes) goes down before the first frame, so --overwrite can
    # later replace exactly this dataset, even an interrupted one (data_tools.sim.writer).
    planned = [*writer.frame_files(scene_of), *writer.index_files(splits, scene_of), "simulate.json"]
    writer.prepare_out(root, overwrite, planned)
    jobs = [TerrainJob(p.index, p.family, p.names, int(seed), params[p.family]) for p in plans]
    t0 = time.perf_counter()
    try:
        results = _run_jobs(jobs, str(root), workers, progress, on_tick)
    except BaseException:
        writer.remove_temporaries(root, planned)
        raise
    seconds = time.perf_counter() - t0
    writer.write_index(root, splits, scene_of)
    summary = _summary(results, plans, splits, families)
    record = {
        "dataset": DATASET,
        "frames": frames,
        "scenes": families,
        "size": list(size) if size else None,
        "seed": int(seed),
        "split": split,
        "clearance_m": _effective_clearance(params),  # what the labels used: --clearance-m or the presets'
        "frames_per_terrain": fpt,
        "terrains": len(plans),
        "config": str(config) if config else None,
        "presets_hash": config_hash(presets),
        "presets": presets,
        **summary,
    }
    writer.atomic_write(
        root / "simulate.json", (json.dumps(record, indent=1, sort_keys=True) + "\n").encode()
    )
    stages: dict[str, float] = {}
    for r in results:
        for k, v in r.get("cpu", {}).items():
            stages[k] = stages.get(k, 0.0) + v
    return {
        **summary,
        "seconds": seconds,
        "terrains": len(plans),
        "frames": frames,
        "workers": workers,
        "cpu_stages": stages,
    }


def _effective_clearance(params: dict[str, dict]) -> float | dict[str, float]:
    """The obstacle clearance the labels were made with: one value, or one per family if they differ."""
    values = {fam: float(p["labels"]["clearance_m"]) for fam, p in params.items()}
    return next(iter(values.values())) if len(set(values.values())) == 1 else values


def _run_jobs(jobs: list[TerrainJob], out: str, workers: int, progress: bool, on_tick) -> list[dict]:
    from tqdm import tqdm

    total = sum(len(j.names) for j in jobs)
    bar = tqdm(
        total=total, unit="frame", desc="simulate", file=sys.stderr, disable=not progress, smoothing=0.1
    )

    def tick(n: int) -> None:
        bar.update(n)
        if on_tick is not None:
            on_tick(n)

    try:
        if workers == 1 or len(jobs) == 1:
            return [run_job(j, out, tick=tick) for j in jobs]
        ctx = mp.get_context("spawn")  # no inherited threads or state: workers start clean and identical
        ticks = ctx.Queue()
        # Longest jobs first keeps both workers busy to the end.
        order = sorted(jobs, key=lambda j: -len(j.names))
        with ctx.Pool(min(workers, len(jobs)), initializer=_init_worker, initargs=(ticks,)) as pool:
            pending = pool.map_async(_run_in_worker, [(j, out) for j in order], chunksize=1)
            while not pending.ready():
                try:
                    tick(ticks.get(timeout=0.2))
                except queue.Empty:
                    pass
            results = pending.get()
            while True:
                try:
                    tick(ticks.get_nowait())
                except queue.Empty:
                    break
        return sorted(results, key=lambda r: r["index"])
    finally:
        bar.close()


def _summary(results: list[dict], plans, splits: dict[str, list[str]], families: list[str]) -> dict:
    counts = {n: c for r in results for n, c in r["counts"].items()}
    fam_of = {n: p.family for p in plans for n in p.names}
    ratios = {}
    for fam in families:
        tot = [0, 0, 0]
        for n, c in counts.items():
            if fam_of[n] == fam:
                tot = [a + b for a, b in zip(tot, c)]
        s = max(sum(tot), 1)
        ratios[fam] = [round(v / s, 6) for v in tot]
    return {
        "split_frames": {k: len(v) for k, v in splits.items()},
        "family_frames": {f: sum(1 for n in fam_of if fam_of[n] == f) for f in families},
        "class_pixel_fraction": ratios,
        "frames_with_negative": sum(1 for c in counts.values() if c[1] > 0),
        "frames_with_positive": sum(1 for c in counts.values() if c[2] > 0),
    }


def _handler(args: argparse.Namespace) -> int:
    size = parse_size(args.size) if args.size else None
    summary = simulate(
        args.out,
        frames=args.frames,
        scene_list=args.scenes,
        size=size,
        seed=args.seed,
        workers=args.workers,
        split=args.split,
        clearance=args.clearance_m,
        config=args.config,
        frames_per_terrain=args.frames_per_terrain,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    fps = summary["frames"] / max(summary["seconds"], 1e-9)
    print(
        f"wrote {summary['frames']} frames ({summary['terrains']} terrains) to {args.out} in "
        f"{summary['seconds']:.1f} s ({fps:.1f} frames/s, {summary['workers']} workers); "
        f"splits {summary['split_frames']}"
    )
    for fam, r in summary["class_pixel_fraction"].items():
        print(
            f"  {fam}: background {100 * r[0]:.2f} %  negative {100 * r[1]:.2f} %  positive {100 * r[2]:.2f} %"
        )
    return 0


def register(commands) -> None:
    p = commands.add(
        "simulate", _handler, "generate a LunarSeg-sim RGB-D dataset (procedural lunar simulator)"
    )
    p.add_argument("--out", required=True, help="output folder (LunarSeg layout)")
    p.add_argument("--frames", type=int, default=5143, help="number of frames (default: the paper's 5143)")
    p.add_argument("--scenes", default=None, help="scene families, comma-separated (default HF,HR,LF,LR)")
    p.add_argument("--size", default=None, help="image size WxH (default 640x480, 90 deg horizontal FOV)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--split", choices=("terrain", "random"), default="terrain",
                   help="terrain-disjoint splits (default) or the paper's frame-level random split")  # fmt: skip
    p.add_argument("--clearance-m", type=float, default=None, help="obstacle height/depth threshold (0.10)")
    p.add_argument("--config", default=None, help="scene-preset YAML merged over data_tools/scenes.yaml")
    p.add_argument("--frames-per-terrain", type=int, default=None, help="trajectory length in frames (64)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the dataset an earlier `luseg simulate` wrote in --out (only the files it wrote)")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")
