"""Prediction on one RGB-D frame through a trained run, as a colour overlay (`luseg predict`).

The frame is prepared by the run's dataset's own code (the same PNG readers and validation, then
`luseg.data.item_from_arrays` with the run's `data` settings: size, depth mode and scale), the
prediction (argmax of the logits) is resized back to the input image size with nearest neighbour,
and obstacle pixels are blended with the paper's palette (luseg.CLASS_COLORS: negative (0,163,226),
positive (173,69,31)); background pixels keep the RGB, since its palette colour is black.

`--logits FILE.npy` saves the float32 logits [C, H, W] before softmax at the input image size: as the
model computes them when the run's `data.size` is the input size (no resampling at all, e.g. an imported
run at 480x640 on 640x480 PNGs), else bilinearly resized (align_corners False) from the run's size.
"""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from luseg import CLASS_COLORS
from luseg.atomic import atomic_write
from luseg.data import RawSample, item_from_arrays, item_recipe
from luseg.data.files import check_same_size, read_depth, read_rgb
from luseg.data.transforms import resize_nearest
from luseg.errors import LusegError
from luseg.evaluation.evaluate import load_run_model, prepare_for_inference
from luseg.runs import Run


def frame_item(rgb_path: Path, depth_path: Path, data_cfg: dict) -> tuple[dict, np.ndarray]:
    """(a one-sample batch prepared like the run's dataset, the original RGB as uint8 [H,W,3])."""
    recipe = item_recipe(data_cfg)
    rgb = read_rgb(rgb_path)
    depth = read_depth(depth_path)
    check_same_size(rgb_path, rgb.shape, {depth_path: depth})
    label = np.zeros(rgb.shape[:2], np.uint8)  # a frame has no ground truth; the item contract wants one
    raw = RawSample(rgb=rgb, depth=depth, label=label)
    item = item_from_arrays(raw, recipe, name=rgb_path.stem)
    batch = {k: (v[None] if isinstance(v, torch.Tensor) else [v]) for k, v in item.items()}
    view = rgb if rgb.dtype == np.uint8 else (rgb / 257).astype(np.uint8)
    return batch, view


def overlay(rgb: np.ndarray, pred: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """RGB uint8 [H,W,3] with each obstacle class blended in its palette colour."""
    palette = np.array(CLASS_COLORS, dtype=np.float32)
    out = rgb.astype(np.float32)
    obstacle = pred > 0
    out[obstacle] = (1 - alpha) * out[obstacle] + alpha * palette[pred[obstacle]]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def run_frame(
    run_dir: str | Path,
    rgb_path: str | Path,
    depth_path: str | Path,
    checkpoint: str = "best",
    precision: str = "fp32",
    device: str = "cpu",
) -> tuple[torch.Tensor, np.ndarray]:
    """(float32 logits [1, C, h, w] at the run's data.size, the input RGB as uint8 [H, W, 3])."""
    model, cfg, _ = load_run_model(Run(run_dir), checkpoint, device)
    batch, view = frame_item(Path(rgb_path), Path(depth_path), cfg["data"])
    return prepare_for_inference(model, precision)(batch), view


def class_ids(logits: torch.Tensor, size: tuple[int, int]) -> np.ndarray:
    """Argmax at the model's size, then nearest-neighbour to `size`: uint8 [H, W]."""
    return resize_nearest(logits.argmax(1)[0].to(torch.uint8).cpu().numpy(), size)


def logits_at(logits: torch.Tensor, size: tuple[int, int]) -> np.ndarray:
    """float32 [C, H, W] at `size`: unchanged when the sizes agree, else bilinear (align_corners False)."""
    if tuple(logits.shape[-2:]) != tuple(size):
        logits = F.interpolate(logits.float(), size=tuple(size), mode="bilinear", align_corners=False)
    return logits[0].float().cpu().numpy()


def write_png(path: Path, image: np.ndarray) -> None:
    if path.suffix.lower() != ".png":
        raise LusegError(f"{path}: output must be a .png file")
    if image.ndim == 3:
        image = image[:, :, ::-1]  # OpenCV writes BGR
    ok, data = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise LusegError(f"{path}: could not encode the PNG")
    atomic_write(path, data.tobytes())


def write_npy(path: Path, array: np.ndarray) -> None:
    if path.suffix.lower() != ".npy":
        raise LusegError(f"{path}: logits must be written to a .npy file")
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    atomic_write(path, buffer.getvalue())
