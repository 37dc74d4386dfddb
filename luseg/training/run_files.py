"""The files a training run writes beside its checkpoints: config.yaml and env.json at the start,
timing.json at the end, and the `--force` wipe (run folder layout: luseg.runs).
Rank 0 writes; the others return.
"""

from __future__ import annotations

import resource
import shutil
from collections.abc import Mapping
from typing import Any

import torch

from luseg.distributed import Dist
from luseg.runs import Run, environment, read_json, write_json
from luseg.training.stopping import stop_record

# What the run store writes into a run folder (besides the checkpoints/ and eval/ folders).
ARTEFACTS = ("DONE", "config.yaml", "env.json", "metrics.jsonl", "timing.json", "viz.rrd")


def wipe(run: Run) -> None:
    """--force: remove this run's artefacts (only the files the run store writes)."""
    for name in ARTEFACTS:
        (run.path / name).unlink(missing_ok=True)
    for folder in ("checkpoints", "eval"):
        shutil.rmtree(run.path / folder, ignore_errors=True)


def write_start(run: Run, d: Dist, cfg: Mapping[str, Any]) -> None:
    """config.yaml (first attempt only) and env.json; a resumed run keeps its first record and lists the restarts."""
    if not d.main:
        return
    if not run.config.is_file():
        run.write_config(cfg)
    env = environment(d.device, d.world)
    if run.env.is_file():
        first = read_json(run.env)
        first.setdefault("resumed", []).append(
            {k: env[k] for k in ("start_time", "argv", "git_commit", "host")}
        )
        env = first
    write_json(run.env, env)


def _peak_memory_mb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def write_timing(run: Run, d: Dist, cfg: Mapping[str, Any]) -> None:
    """timing.json: training speed over every epoch in metrics.jsonl, and the set-up it ran on."""
    if not d.main:
        return
    records = run.read_metrics()
    train_s = sum(r["seconds"]["train"] for r in records)
    write_json(
        run.timing,
        {
            "train_seconds_per_epoch": train_s / max(len(records), 1),
            "val_seconds_per_epoch": sum(r["seconds"]["val"] for r in records) / max(len(records), 1),
            "train_images_per_s": sum(r["images"] for r in records) / max(train_s, 1e-9),
            "epochs": len(records),
            "stopped": stop_record(cfg["train"], records),
            "batch_size": cfg["train"]["batch_size"],
            "size": cfg["data"].get("size"),
            "precision": cfg["train"].get("precision", "fp32"),
            "channels_last": bool(cfg["train"].get("channels_last")),
            "device": str(d.device),
            "world_size": d.world,
            "threads": torch.get_num_threads(),
            "peak_memory_mb": _peak_memory_mb(d.device),
        },
    )
