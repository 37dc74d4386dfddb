"""Runs -> what a view shows: the test frames at one display size and each model's predictions.

Every model must be scored on the same samples of the same dataset (`check_same_data`); frames are
spread evenly over the split. Frames are shown at the largest input size of the runs (or the stored
size if any run uses it); each prediction is made at its own run's input size and resized to the frame
with nearest neighbours, so no class id is invented.

Depth is shown as the network reads it: the first run's `data.depth_mode` normalisation
(`luseg.data.depth`), because metres over a 1-60 m range hide the 2-10 m band where craters and rocks
are. The depth in metres travels beside it where the dataset knows the scale.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from luseg.errors import LusegError
from luseg.runs import Run


@dataclass
class Frame:
    """One test frame at display size: rgb uint8 [H,W,3], gt uint8 [H,W], and depth float32 [H,W] as
    the network reads it (normalised to [0, 1], 0 = no depth) with `encoding` saying how; `metres` is
    the stored depth in metres (0 = none), None where the dataset does not know the scale."""

    rgb: np.ndarray
    depth: np.ndarray
    gt: np.ndarray
    metres: np.ndarray | None = None
    name: str = ""
    scene: str = ""
    encoding: str = ""


def resize_labels(labels: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of class ids [H,W] to (H, W) (no ids are invented)."""
    from luseg.data.transforms import resize_nearest

    return resize_nearest(np.ascontiguousarray(labels), tuple(size))


def spread(n: int, k: int) -> list[int]:
    """Up to `k` indices spread evenly over range(n), first and last included."""
    if n <= 0:
        raise LusegError("no frames to show")
    return sorted({int(v) for v in np.rint(np.linspace(0, n - 1, min(k, n)))})


def frame_indices(n: int, frames: int) -> list[int]:
    """`frames` sample indices spread evenly over a split of `n` (all of them if fewer)."""
    if frames < 1:
        raise LusegError(f"--frames {frames}: must be at least 1")
    return spread(n, frames)


# --- the datasets of the runs ----------------------------------------------------------------------


def data_config(cfg: Mapping[str, Any], data_root: str | None) -> dict[str, Any]:
    """A run's data config for viewing: its own dataset (at `data_root` if it moved), no augmentation."""
    data = dict(cfg.get("data") or {})
    if data_root:
        data["root"] = str(data_root)
    data.pop("augment", None)
    return data


def display_size(cfgs: Sequence[Mapping[str, Any]]) -> list[int] | None:
    """The common display size: the largest input size (by area); None (stored size) if any run uses it."""
    sizes = [(c.get("data") or {}).get("size") for c in cfgs]
    if any(s is None for s in sizes):
        return None
    return list(max(sizes, key=lambda s: int(s[0]) * int(s[1])))


def check_same_data(runs: Sequence[tuple[str, Run]], datasets: Sequence[Any]) -> None:
    """All models must be scored on the same samples of the same dataset."""
    first_label, first = runs[0][0], datasets[0]
    for (label, run), ds in zip(runs[1:], datasets[1:]):
        if ds.dataset_name != first.dataset_name or list(ds.names) != list(first.names):
            raise LusegError(
                f"{run.path}: run {label!r} uses other data than {first_label!r} "
                f"({ds.dataset_name} {ds.split}, {len(ds)} samples vs {first.dataset_name}, {len(first)}); "
                "view runs of one dataset/split together"
            )


# --- frames and predictions -------------------------------------------------------------------------


def depth_encoding(mode: str, *, near_m: float, max_range_m: float) -> str:
    """How `luseg.data.depth.normalise` maps depth z in `mode`, in a few words ("inverse: 1 m / z")."""
    if mode == "inverse":
        return f"inverse: {near_m:g} m / z"
    if mode == "metric":
        return f"metric: z / {max_range_m:g} m"
    if mode == "max":
        return "max: z / image max"
    return mode


def load_frames(dataset: Any, indices: Sequence[int]) -> list[Frame]:
    """Frames at the dataset's (display) size: RGB uint8, the normalised depth of the dataset's
    `depth_mode`, and the depth in metres where the scale is known."""
    encoding = depth_encoding(dataset.depth_mode, near_m=dataset.near_m, max_range_m=dataset.max_range_m)
    out = []
    for i in indices:
        item = dataset[i]
        rgb = np.rint(item["rgb"].numpy().transpose(1, 2, 0) * 255).astype(np.uint8)
        label = item["label"].numpy().astype(np.uint8)
        metres = dataset.depth_metres(i)
        if metres is not None:  # nearest: no depth values invented
            metres = resize_labels(metres, label.shape).astype(np.float32)
        depth = item["depth"][0].numpy().astype(np.float32)
        out.append(Frame(rgb, depth, label, metres, item["name"], item["scene"], encoding))
    return out


def predict(
    run: Run, dataset: Any, indices: Sequence[int], *, checkpoint: str, device: Any, label: str
) -> np.ndarray:
    """uint8 [N,h,w] predictions (argmax of the logits) of a run's checkpoint on `indices`."""
    import torch
    from tqdm import tqdm

    from luseg.data import collate
    from luseg.evaluation.evaluate import load_run_model, prepare_for_inference

    model, cfg, _ = load_run_model(run, checkpoint, device)
    infer = prepare_for_inference(model, "fp32")
    batch_size = max(1, int((cfg.get("eval") or {}).get("batch_size") or 1))
    if dataset.size is None:  # stored sizes may differ from frame to frame: they cannot be stacked
        batch_size = 1
    chunks = [indices[i : i + batch_size] for i in range(0, len(indices), batch_size)]
    out = []
    for chunk in tqdm(chunks, desc=f"predict {label}", file=sys.stderr, leave=False, unit="batch"):
        logits = infer(collate([dataset[i] for i in chunk]))
        out.append(logits.argmax(1).to(torch.uint8).cpu().numpy())
    del model
    return np.concatenate(out)


def predictions_at(raw: np.ndarray, frames: Sequence[Frame]) -> list[np.ndarray]:
    """One model's predictions resized (nearest) to the display size of their frames."""
    return [resize_labels(p, f.gt.shape) for p, f in zip(raw, frames)]
