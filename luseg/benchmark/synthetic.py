"""Random inputs and BatchNorm statistics for benchmarks with random weights.

Latency does not depend on the weights' values, so benchmarks build models with random weights and
time them on random batches; the BatchNorm statistics are first set from two random batches so that
activations have a normal range (`calibrate_batchnorm`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn
from torch.nn.modules.batchnorm import _BatchNorm

WEIGHTS_NOTE = "random (BatchNorm statistics set from random input); latency does not depend on the values"


def random_batch(size: tuple[int, int], batch: int, device: torch.device, seed: int = 0) -> dict[str, Tensor]:
    """rgb in [0,1] [B,3,H,W] and a normalised depth [B,1,H,W] in [0,1] (what the readers of luseg.data give)."""
    gen = torch.Generator().manual_seed(seed)
    h, w = size
    rgb = torch.rand(batch, 3, h, w, generator=gen)
    depth = torch.rand(batch, 1, h, w, generator=gen)
    return {"rgb": rgb.to(device), "depth": depth.to(device)}


@torch.no_grad()
def calibrate_batchnorm(model: nn.Module, batches: Sequence[Mapping[str, Any]]) -> None:
    """Set every BatchNorm's running statistics to the average over `batches` (only the BatchNorms run
    in training mode; a random model then has activations of a normal range). Leaves `model` in eval."""
    norms = [m for m in model.modules() if isinstance(m, _BatchNorm) and m.track_running_stats]
    model.eval()
    saved = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over the calibration batches
        m.train()
    try:
        for batch in batches:
            model(dict(batch))
    finally:
        for m, momentum in zip(norms, saved):
            m.momentum = momentum
            m.eval()
