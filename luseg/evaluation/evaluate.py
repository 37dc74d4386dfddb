"""Evaluation: confusion counts of a split, and the eval files of a run.

Every sample of the split is counted exactly once: batches are formed in order without drop_last
(unlike the reference test loader, which drops the last incomplete batch), and under DDP each rank
takes `indices[rank::world]` and the counts are summed across ranks (`luseg.distributed.reduce_counts`).
The counts file `eval/<split>_counts.npz` (total, per scene, per image, written by
`luseg.metrics.SplitCounts`) is the
source of truth; `eval/<split>.json` holds the metrics computed from it. `evaluate_run` is what
`luseg evaluate RUN` runs (luseg.evaluation.cli).

`prepare_for_inference(model, precision)` is the one place that decides how a model runs at test
time (eager fp32, bf16 autocast, fp16 autocast on CUDA); a faster compiled path plugs in there.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import Dataset, Subset

from luseg import CLASS_NAMES, IGNORE_INDEX, NUM_CLASSES
from luseg.config import merge
from luseg.config_schema import INT1, check_value
from luseg.data import build_dataset, make_loader
from luseg.distributed import Dist, eval_indices, own_run, reduce_counts
from luseg.errors import LusegError
from luseg.inference.precision import autocast, lookup, names
from luseg.metrics import SplitCounts, absent_classes
from luseg.models.registry import build_model
from luseg.runs import Run, load_checkpoint, model_label, run_id, write_json

PRECISIONS = names("evaluate")  # the --precision choices (luseg.inference.precision)
SCHEMA = "luseg.eval/1"


def to_device(batch: Mapping[str, Any], device: torch.device, channels_last: bool = False) -> dict[str, Any]:
    out = {}
    for key, value in batch.items():
        if isinstance(value, torch.Tensor):
            value = value.to(device, non_blocking=True)
            if channels_last and value.dim() == 4:
                value = value.contiguous(memory_format=torch.channels_last)
        out[key] = value
    return out


def prepare_for_inference(
    model: nn.Module, precision: str = "fp32", channels_last: bool = False
) -> Callable[[Mapping[str, Any]], torch.Tensor]:
    """A function batch -> float32 logits [B, C, H, W] running `model` in eval mode under no_grad.

    `fp32` (eager), `bf16` (autocast), `fp16` (CUDA autocast), and `fast` / `fast_compile`: the fast
    inference path of `luseg.inference.fast` (BN folded, bf16 weights where the CPU has native bf16, the faster
    memory format; `fast_compile` adds torch.compile).
    """
    # a training precision (amp) evaluates as its inference twin; fp16 on a CPU is refused here
    form = lookup(precision, "evaluate", "train", device=next(model.parameters()).device)
    if form.fast is not None:
        from luseg.inference.fast import fast_inference

        return torch.no_grad()(fast_inference(model, dtype=form.fast, compile=form.compile))
    model.eval()
    if channels_last:
        model.to(memory_format=torch.channels_last)
    device = next(model.parameters()).device

    @torch.no_grad()
    def infer(batch: Mapping[str, Any]) -> torch.Tensor:
        with autocast(device, precision):
            logits = model(to_device(batch, device, channels_last))["logits"]
        return logits.float()

    return infer


def count_split(
    model: nn.Module,
    dataset: Dataset,
    *,
    batch_size: int,
    precision: str = "fp32",
    channels_last: bool = False,
    num_workers: int = 0,
    dist: Dist | None = None,
    keep_images: bool = True,
    progress: str | None = None,
) -> SplitCounts:
    """Confusion counts of `model` on every sample of `dataset` (sharded and summed under DDP)."""
    dist = dist or Dist()
    indices = eval_indices(len(dataset), dist)
    shard = Subset(dataset, indices) if dist.world > 1 else dataset
    infer = prepare_for_inference(model, precision, channels_last)
    counts = SplitCounts(NUM_CLASSES, IGNORE_INDEX, keep_images=keep_images)
    loader = make_loader(shard, batch_size, train=False, seed=0, num_workers=num_workers)
    batches = loader
    if progress and dist.main:
        from tqdm import tqdm

        batches = tqdm(loader, desc=progress, file=sys.stderr, leave=False, dynamic_ncols=True)
    for batch in batches:
        pred = infer(batch).argmax(1)
        counts.update(pred, batch["label"].to(pred.device), batch["scene"], batch["name"])
    return reduce_counts(dist, counts, indices)


def summarise(counts: SplitCounts, meta: Mapping[str, Any]) -> dict[str, Any]:
    """The eval/<split>.json record: `meta` + metrics of the split and of each scene, from the counts."""
    summary = counts.summary()
    n_per_scene: dict[str, int] = {}
    for scene in counts.image_scenes:
        n_per_scene[scene] = n_per_scene.get(scene, 0) + 1
    return {
        "schema": SCHEMA,
        **dict(meta),
        "classes": list(CLASS_NAMES),
        "ignore_index": IGNORE_INDEX,
        "average": "nanmean",
        "n_images": len(counts.image_names) if counts.keep_images else None,
        "metrics": summary["total"],
        "absent_classes": [CLASS_NAMES[i] for i in absent_classes(counts.total.matrix)],
        "pixels": int(counts.total.matrix.sum()),
        "scenes": {
            scene: {"n_images": n_per_scene.get(scene), "metrics": metrics}
            for scene, metrics in summary["scenes"].items()
        },
    }


def write_eval(run: Run, split: str, counts: SplitCounts, meta: Mapping[str, Any]) -> dict[str, Any]:
    """Write eval/<split>_counts.npz then eval/<split>.json (both atomic); returns the JSON record."""
    counts.save_npz(run.eval_counts(split))
    record = summarise(counts, {"split": split, **meta})
    write_json(run.eval_json(split), record)
    return record


def inference_config(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The model config for test time: a Stage I teacher is a training-only input."""
    model_cfg = dict(cfg["model"])
    if "teacher_checkpoint" in model_cfg:
        model_cfg["teacher_checkpoint"] = None
    return model_cfg


def load_run_model(
    run: Run, checkpoint: str = "best", device: torch.device | str = "cpu"
) -> tuple[nn.Module, dict[str, Any], dict[str, Any]]:
    """(model with the checkpoint's weights, the run's config, the checkpoint dict) of a run folder."""
    cfg = run.read_config()
    path = run.checkpoint(checkpoint)
    if not path.is_file():
        raise LusegError(f"{path}: no {checkpoint} checkpoint (is the run trained? see {run.metrics})")
    ckpt = load_checkpoint(path, map_location="cpu")
    model = build_model(inference_config(cfg))
    try:
        model.load_state_dict(ckpt["model"], strict=True)
    except (RuntimeError, KeyError) as err:
        detail = " ".join(str(err).split())[:300]
        raise LusegError(
            f"{path}: weights do not fit model {cfg['model'].get('name')!r} ({detail})"
        ) from None
    return model.to(device), cfg, ckpt


def evaluate_run(
    run_dir: str | Path,
    split: str = "test",
    checkpoint: str = "best",
    precision: str = "fp32",
    *,
    data_root: str | None = None,
    device: str | torch.device | None = None,
    dist: Dist | None = None,
    batch_size: int | None = None,
) -> dict[str, Any]:
    """Evaluate a run's checkpoint on `split`; rank 0 writes eval/<split>.json + counts (for a precision
    other than fp32: eval/<split>_<precision>.json). Returns the record."""
    from luseg.distributed import pick_device

    if batch_size is not None:
        check_value("--batch-size", batch_size, INT1)
    dist = dist or Dist(device=pick_device(device))
    run = Run(run_dir)
    # Read (and schema-check) the config before the lock: a missing, cut or foreign config.yaml is one
    # line, and no folder or file is made for it.
    run.read_config()
    with own_run(dist, run):  # one writer per run folder; a refusal writes nothing
        return _evaluate(run, split, checkpoint, precision, data_root, dist, batch_size)


def _evaluate(run: Run, split, checkpoint, precision, data_root, dist: Dist, batch_size) -> dict[str, Any]:
    model, cfg, ckpt = load_run_model(run, checkpoint, dist.device)
    data_cfg = merge(cfg["data"], {"root": data_root}) if data_root else cfg["data"]
    dataset = build_dataset(data_cfg, split, train=False, seed=int(cfg.get("seed", 0)))
    counts = count_split(
        model,
        dataset,
        batch_size=int(batch_size or (cfg.get("eval") or {}).get("batch_size") or 1),
        precision=precision,
        num_workers=int(data_cfg.get("num_workers") or 0),
        dist=dist,
        progress=f"eval {split}",
    )
    meta = {
        "run_id": run_id(cfg),
        "model": model_label(cfg),
        "dataset": data_cfg.get("dataset"),
        "profile": cfg.get("profile"),
        "recipe": cfg.get("recipe"),
        "seed": cfg.get("seed"),
        "checkpoint": checkpoint,
        "checkpoint_epoch": int(ckpt.get("epoch", -1)),
        "selected_on": ckpt.get("selected_on", "validation") if checkpoint == "best" else "last epoch",
        "precision": precision,
        "device": str(dist.device),
        "world_size": dist.world,
    }
    # The tables read the fp32 eager counts; other precisions sit beside them (eval/test_fast.json).
    name = split if precision == "fp32" else f"{split}_{precision}"
    if dist.main:
        return write_eval(run, name, counts, meta)
    return summarise(counts, {"split": name, **meta})
