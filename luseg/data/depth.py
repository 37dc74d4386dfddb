"""Depth encodings and the two normalisation modes.

On disk depth is a single-channel 8- or 16-bit PNG, 0 = no depth. A dataset knows (or not) the metric
scale of its codes, `scale_m` = metres per code:
  - LunarSeg 16-bit: millimetres (the simulator's encoding), scale_m = 0.001;
  - 8-bit depth, and NPO (units undocumented): scale unknown, scale_m = None.

Modes:
  - `max`: depth / the image's own maximum (the reference behaviour), guarded: an all-zero map stays
    zero instead of 0/0 = NaN.
  - `metric`: metres / `max_range_m`, clipped to [0, 1]. Where the scale is unknown, "metres" follow
    the full-scale convention: the largest code of the dtype (255 or 65535) stands for `max_range_m`,
    so the normalised value is code / dtype maximum. This keeps `metric` a fixed, per-dataset linear
    map (unlike `max`, which changes from frame to frame) without inventing units.
  - `inverse` (project switch): d = min(1, near_m / metres), no depth (sky) = 0. A linear map
    squashes the 2-10 m band where the obstacles are into a few hundredths when the far field reaches
    ~65 m; inverse depth spends the range on the near field (1 m -> 1, 2 m -> 0.5, 10 m -> 0.1) and
    keeps the sky at 0, next to the far field rather than next to the rover. Unknown scale: the
    full-scale convention of `metric`.
"""

from __future__ import annotations

import numpy as np

from luseg.errors import LusegError

DEPTH_MODES = ("max", "metric", "inverse")
DEFAULT_DEPTH_MODE = "max"  # what a null or missing data.depth_mode means, for every reader
# 65.535 m = the largest uint16 millimetre code, so the default agrees with the full-scale convention.
DEFAULT_MAX_RANGE_M = 65.535
# `inverse` mode: the distance mapped to 1.0 (nearer is clipped to 1).
DEFAULT_NEAR_M = 1.0


def check_mode(mode: str, max_range_m: float) -> None:
    if mode not in DEPTH_MODES:
        raise LusegError(f"data.depth_mode: {mode!r} is not one of {', '.join(DEPTH_MODES)}")
    if not max_range_m > 0:
        raise LusegError(f"data.max_range_m: must be > 0, got {max_range_m!r}")


def code_maximum(dtype: np.dtype) -> int:
    return int(np.iinfo(dtype).max)


def to_metres(raw: np.ndarray, scale_m: float | None) -> np.ndarray | None:
    """Depth in metres (float32, 0 = no depth) where the scale is known, else None (for display)."""
    if scale_m is None:
        return None
    return raw.astype(np.float32) * np.float32(scale_m)


def normalise(
    raw: np.ndarray, mode: str, *, scale_m: float | None, max_range_m: float, near_m: float = DEFAULT_NEAR_M
) -> np.ndarray:
    """Raw integer depth codes [H,W] -> float32 [H,W] in [0, 1] for the network."""
    depth = raw.astype(np.float32)
    if mode == "max":
        peak = float(depth.max()) if depth.size else 0.0
        return depth / np.float32(peak) if peak > 0 else np.zeros_like(depth)
    if scale_m is None:
        metres = depth * np.float32(max_range_m / code_maximum(raw.dtype))
    else:
        metres = depth * np.float32(scale_m)
    if mode == "metric":
        return np.clip(metres / np.float32(max_range_m), 0.0, 1.0)
    if mode == "inverse":
        if not near_m > 0:
            raise LusegError(f"data.near_m: must be > 0, got {near_m!r}")
        inv = np.float32(near_m) / np.maximum(metres, np.float32(1e-6))
        return np.where(metres > 0, np.minimum(inv, np.float32(1.0)), np.float32(0.0)).astype(np.float32)
    raise LusegError(f"data.depth_mode: {mode!r} is not one of {', '.join(DEPTH_MODES)}")
