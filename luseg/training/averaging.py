"""Weight averaging: an exponential moving average (EMA) of the weights, used for validation and best.pt.

`train.ema: {decay: 0.99}` keeps, beside the network being trained, a copy whose every floating-point
entry of the state dict (weights and BatchNorm running statistics alike) follows

    averaged <- averaged + (1 - d_t) (live - averaged),   d_t = min(decay, (1 + t) / (10 + t))

after each optimizer step t (t = 0, 1, ...). The ramp (1 + t) / (10 + t) lets the copy follow the
randomly initialised start closely instead of remembering it for 1 / (1 - decay) steps. Integer
entries (BatchNorm's batch counter) are copied.

Why: the validation mIoU of one epoch's final weights moves by 1-5 points from epoch to epoch on the
cpu profile, and best.pt is the epoch where that noise happened to be high, so part of the seed spread
of a table row is the noise of a single step's weights. The average over the last ~1 / (1 - decay)
steps carries less of it. The training itself (the live weights, the optimizer, the data order) is
unchanged; only what is validated, selected and saved as best.pt is the average. last.pt holds both,
so a resumed run continues the same average.

Without `train.ema` (the reference and improved recipes) nothing is averaged and runs are exactly as
before.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn


class WeightAverage:
    """The EMA copy of a network; `update(live)` after each optimizer step."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:  # the config schema refuses these first, in one line
            raise ValueError(f"train.ema.decay must lie strictly between 0 and 1, got {decay}")
        self.decay, self.updates = float(decay), 0
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        # the state dict's entries share storage with the copy's tensors: split them once, not every step
        averaged = self.model.state_dict()
        self._floats = {k: v for k, v in averaged.items() if v.is_floating_point()}
        self._others = {k: v for k, v in averaged.items() if not v.is_floating_point()}

    @classmethod
    def from_config(cls, train_cfg: Mapping[str, Any], model: nn.Module) -> WeightAverage | None:
        cfg = train_cfg.get("ema")
        return cls(model, float(cfg["decay"])) if cfg else None

    def current_decay(self) -> float:
        return min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))

    @torch.no_grad()
    def update(self, live: nn.Module) -> None:
        current = live.state_dict()
        weight = 1.0 - self.current_decay()
        torch._foreach_lerp_(list(self._floats.values()), [current[k] for k in self._floats], weight)
        for key, value in self._others.items():
            value.copy_(current[key])
        self.updates += 1

    def state_dict(self) -> dict[str, Any]:
        return {"model": self.model.state_dict(), "updates": self.updates, "decay": self.decay}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.updates = int(state["updates"])
