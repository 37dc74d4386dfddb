"""Generating a LunarSeg-sim dataset with the procedural lunar RGB-D simulator (`simulate`; the `luseg
simulate` command around it is data_tools.simulate_cli).

Terrains (one rover trajectory each) are rendered by a process pool; every random number is derived from
(seed, terrain index[, frame index]), so the same arguments give byte-identical image/depth/label files
whatever `--workers` is. Frames are written atomically as they come; split files, per-scene split files and
`scenes.csv` follow, and `simulate.json` comes last: a folder without it is a run still going or one cut short
(no sweep trains on it), and the same command resumes it, keeping the terrains whose frames are all written
(data_tools.sim.writer). While it writes, the run holds the dataset folder's lock that its caller passes in
(`lock`: the command and `luseg reproduce` pass `luseg.sweep.locks.dataset_lock`, which this layer may
not import): a second `luseg simulate` into the same folder is refused in one line naming the PID, and
`luseg reproduce` waits for it. Ctrl-C and SIGTERM stop the workers and say so in one line (exit 130).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from data_tools.sim import labels, scenes, writer
from data_tools.sim import plan as planning
from data_tools.sim.pipeline import DATASET, TerrainJob, finished_job
from data_tools.sim.pool import run_jobs
from luseg.errors import LusegError
from luseg.yamlfile import stable_hash

SIZE_RANGE = (16, 8192)  # pixels per side
# `luseg.data.size` is imported where it is used: importing `luseg.data` loads torch, and a spawned pool worker
# re-imports the parent's main module (this one's importers), which must stay light.


def image_size(size: tuple[int, int] | str | None) -> tuple[int, int] | None:
    """(height, width) from a (height, width) pair or a HEIGHTxWIDTH string (`luseg.data.size`), range-checked."""
    from luseg.data.size import parse_size

    if size is None:
        return None
    h, w = parse_size(size) if isinstance(size, str) else (int(size[0]), int(size[1]))
    lo, hi = SIZE_RANGE
    if min(h, w) < lo or max(h, w) > hi:
        raise LusegError(f"--size {h}x{w} (HEIGHTxWIDTH) is out of range ({lo}..{hi} per side)")
    return h, w


def resolve(
    presets: dict, families: list[str], size: tuple[int, int] | None, clearance: float | None
) -> dict[str, dict]:
    """Per-family parameters with the command-line overrides applied: size (height, width), clearance."""
    out = {}
    for fam in families:
        p = scenes.family_params(presets, fam)
        if size is not None:
            p["camera"]["height"], p["camera"]["width"] = size
        if clearance is not None:
            p["labels"]["clearance_m"] = float(clearance)
        out[fam] = p
    return out


def simulate(
    out: str | Path,
    frames: int = 5143,
    scene_list: str | None = None,
    size: tuple[int, int] | str | None = None,
    seed: int = 0,
    workers: int | None = None,
    split: str = "terrain",
    clearance: float | None = None,
    config: str | Path | None = None,
    frames_per_terrain: int | None = None,
    extra_test_terrains: int = 0,
    overwrite: bool = False,
    progress: bool = True,
    on_tick=None,
    lock: Callable[[str | Path], contextlib.AbstractContextManager] | None = None,
) -> dict:
    """Generate the dataset; returns a summary (frames, splits, seconds, class pixel fractions).

    size: (height, width) or a HEIGHTxWIDTH string like `--size` (default: the presets' 480x640).
    clearance: the label clearance (m), written into every family's parameters (default: the presets').
    extra_test_terrains: whole test terrains added after the proportional split (data_tools.sim.plan); the
        record's `frames` counts them, `extra_test_terrains` says how many there are.
    lock: the dataset folder's lock, held while writing (None: no lock; module docstring).
    """
    size = image_size(size)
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
    if extra_test_terrains < 0:
        raise LusegError(f"--extra-test-terrains must be >= 0, got {extra_test_terrains}")
    if extra_test_terrains and split != "terrain":
        raise LusegError("--extra-test-terrains needs --split terrain (a random split has no test terrains)")
    plans = planning.build_plan(
        frames, families, defaults["mix"], defaults["splits"], fpt, split, int(extra_test_terrains)
    )
    made = sum(len(p.names) for p in plans)
    splits = planning.assign_splits(plans, defaults["splits"], seed)
    scene_of = {n: p.family for p in plans for n in p.names}
    jobs = [TerrainJob(p.index, p.family, p.names, int(seed), params[p.family]) for p in plans]
    request = stable_hash({"jobs": [(j.index, j.names, j.params) for j in jobs], "split": split,
                           "seed": int(seed), "code": _code_hash()}, length=16)  # fmt: skip
    with lock(out) if lock is not None else contextlib.nullcontext():
        t0 = time.perf_counter()
        results = _write_frames(
            Path(out), jobs, splits, scene_of, request, overwrite, (workers, progress, on_tick)
        )
        seconds = time.perf_counter() - t0
        summary = _summary(results, plans, splits, families)
        _write_record(Path(out), {
            "dataset": DATASET,
            "frames": made,
            "extra_test_terrains": int(extra_test_terrains),
            # What was asked, in `luseg simulate` flag names: what `luseg reproduce` compares with the
            # dataset YAML before it trains on a folder that is already there.
            "arguments": {
                "frames": int(frames), "size": _size_made(params, families), "seed": int(seed),
                "split": split, "scenes": scene_list, "clearance_m": clearance,
                "config": str(config) if config else None, "frames_per_terrain": fpt,
                "extra_test_terrains": int(extra_test_terrains),
            },
            "scenes": families,
            "size": [size[1], size[0]] if size else None,  # [W, H]: the record the report reads as W×H
            "seed": int(seed),
            "split": split,
            "clearance_m": _effective_clearance(params),  # what the labels used: --clearance-m or the presets'
            "frames_per_terrain": fpt,
            "terrains": len(plans),
            "config": str(config) if config else None,
            "presets_hash": stable_hash(presets),
            "presets": presets,
            **summary,
        })  # fmt: skip
    return {
        **summary,
        "seconds": seconds,
        "terrains": len(plans),
        "frames": made,
        "workers": workers,
        "cpu_stages": _stage_sums(results, "cpu"),
        "wall_stages": _stage_sums(results, "wall"),
    }


def _write_frames(
    root: Path, jobs: list[TerrainJob], splits, scene_of, request: str, overwrite: bool, pool
) -> list[dict]:
    """Every job's frames, then the split files: resumed where a cut-short run of the same request left
    off. `pool` is run_jobs' (workers, progress, on_tick). An interrupt is one line (what is left, what to do)."""
    # The manifest (every file this run writes) goes down before the first frame, so --overwrite can
    # later replace exactly this dataset, even an interrupted one (data_tools.sim.writer).
    planned = [*writer.frame_files(scene_of), *writer.index_files(splits, scene_of), writer.DONE_FILE]
    kept = []
    if writer.prepare_out(root, overwrite, planned, request):
        kept = [r for r in (finished_job(j, root) for j in jobs) if r is not None]
        print(f"resuming {root}: {len(kept)} of {len(jobs)} terrains are already written", file=sys.stderr)
    done = {r["index"] for r in kept}
    try:
        results = kept + run_jobs([j for j in jobs if j.index not in done], str(root), *pool)
    except BaseException as err:
        writer.remove_temporaries(root, planned)
        if isinstance(err, KeyboardInterrupt):
            raise KeyboardInterrupt(
                f"interrupted: {root} is incomplete (no {writer.DONE_FILE} yet; nothing trains on it); "
                "rerun the same command to finish it"
            ) from None
        raise
    writer.write_index(root, splits, scene_of)
    return sorted(results, key=lambda r: r["index"])


def _write_record(root: Path, record: dict) -> None:
    """simulate.json, the completion marker: written after every other file of the dataset."""
    text = json.dumps(record, indent=1, sort_keys=True) + "\n"
    writer.atomic_write(root / writer.DONE_FILE, text.encode())


def _code_hash() -> str:
    """A hash of the simulator's source files: a resumed run keeps only frames this same code made."""
    h = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.name.encode() + path.read_bytes())
    return h.hexdigest()[:16]


def _stage_sums(results: list[dict], key: str) -> dict[str, float]:
    """Seconds per stage summed over the jobs (`run_job`'s "cpu" or "wall" entries)."""
    stages: dict[str, float] = {}
    for r in results:
        for k, v in r.get(key, {}).items():
            stages[k] = stages.get(k, 0.0) + v
    return stages


def _effective_clearance(params: dict[str, dict]) -> float | dict[str, float]:
    """The obstacle clearance the labels were made with: one value, or one per family if they differ."""
    values = {fam: labels.clearance(p) for fam, p in params.items()}
    return next(iter(values.values())) if len(set(values.values())) == 1 else values


def _size_made(params: dict, families: list[str]) -> str:
    """HEIGHTxWIDTH of the frames, as `--size` spells it (the presets' camera when no size was asked)."""
    cam = params[families[0]]["camera"]
    return f"{int(cam['height'])}x{int(cam['width'])}"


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
