"""Optimizers with parameter groups, and learning-rate schedules.

Config (the `train:` section of a resolved config):
```
optimizer: {name: sgd|adamw|adam, lr, momentum, nesterov, weight_decay, betas, eps, no_decay_norm_bias}
schedule:  {name: exponential, gamma, warmup_iters, warmup_ratio}     # lr·γ^epoch, per epoch (reference)
           {name: poly, power, warmup_iters | warmup_epochs, warmup_ratio, min_lr_ratio}   # per iteration
           {name: constant}
```
Every schedule is a `LambdaLR` stepped once per *iteration*: the exponential one is a staircase that
changes at epoch boundaries, which is exactly the reference's `ExponentialLR` stepped after each epoch
(epoch e trains at lr0·γ^e), and one stepping rule keeps resume trivial (the state is an iteration count).
Only parameters with `requires_grad` are optimised, so a frozen teacher is never in the optimizer.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import nn

from luseg.errors import LusegError

_NORMS = (nn.modules.batchnorm._NormBase, nn.GroupNorm, nn.LayerNorm, nn.LocalResponseNorm)


def param_groups(model: nn.Module, weight_decay: float, no_decay_norm_bias: bool) -> list[dict[str, Any]]:
    """One group with weight decay and, if `no_decay_norm_bias`, one without it for norm weights and biases."""
    decay, no_decay, seen = [], [], set()
    for module in model.modules():
        for name, param in module.named_parameters(recurse=False):
            if not param.requires_grad or id(param) in seen:
                continue
            seen.add(id(param))
            exempt = no_decay_norm_bias and (isinstance(module, _NORMS) or name == "bias")
            (no_decay if exempt else decay).append(param)
    if not decay and not no_decay:
        raise LusegError("the model has no trainable parameters")
    groups = [{"params": decay, "weight_decay": weight_decay, "group": "decay"}]
    if no_decay:
        groups.append({"params": no_decay, "weight_decay": 0.0, "group": "no_decay"})
    return [g for g in groups if g["params"]]


def build_optimizer(model: nn.Module, cfg: Mapping[str, Any]) -> torch.optim.Optimizer:
    """SGD / AdamW / Adam over `param_groups(model, ...)` from the `train.optimizer` config."""
    cfg = dict(cfg)
    name = str(cfg.get("name", "sgd")).lower()
    lr = float(cfg.get("lr", 0.01))
    groups = param_groups(
        model, float(cfg.get("weight_decay", 0.0)), bool(cfg.get("no_decay_norm_bias", False))
    )
    if name == "sgd":
        return torch.optim.SGD(
            groups, lr=lr, momentum=float(cfg.get("momentum", 0.0)), nesterov=bool(cfg.get("nesterov", False))
        )
    if name in ("adamw", "adam"):
        cls = torch.optim.AdamW if name == "adamw" else torch.optim.Adam
        betas = tuple(float(b) for b in cfg.get("betas", (0.9, 0.999)))
        return cls(groups, lr=lr, betas=betas, eps=float(cfg.get("eps", 1e-8)))
    raise LusegError(f"train.optimizer.name {name!r}: expected sgd, adamw or adam")


def lr_factor(cfg: Mapping[str, Any], iters_per_epoch: int, epochs: int) -> Callable[[int], float]:
    """The schedule as a function of the iteration index (0-based) -> multiplier of the base lr."""
    cfg = dict(cfg or {"name": "constant"})
    name = str(cfg.get("name", "constant")).lower()
    ipe = max(1, int(iters_per_epoch))
    total = max(1, ipe * int(epochs))
    if name == "constant":
        return lambda it: 1.0
    warm = int(cfg.get("warmup_iters") or 0) or int(cfg.get("warmup_epochs") or 0) * ipe
    ratio = float(cfg.get("warmup_ratio", 1e-3))
    if name == "exponential":
        gamma = float(cfg.get("gamma", 0.95))
        return _warmed_up(lambda it: gamma ** (it // ipe), warm, ratio)
    if name == "poly":
        power = float(cfg.get("power", 0.9))
        floor = float(cfg.get("min_lr_ratio", 0.0))
        return _warmed_up(lambda it: floor + (1.0 - floor) * max(0.0, 1.0 - it / total) ** power, warm, ratio)
    raise LusegError(f"train.schedule.name {name!r}: expected exponential, poly or constant")


def _warmed_up(factor: Callable[[int], float], warm: int, ratio: float) -> Callable[[int], float]:
    """`factor` with a linear warm-up over the first `warm` iterations from ratio·f to f (mmseg's "linear")."""
    if warm <= 0:
        return factor
    return lambda it: factor(it) * (ratio + (1.0 - ratio) * it / warm if it < warm else 1.0)


def build_scheduler(
    optimizer: torch.optim.Optimizer, cfg: Mapping[str, Any] | None, iters_per_epoch: int, epochs: int
) -> torch.optim.lr_scheduler.LambdaLR:
    """A per-iteration LambdaLR; its state_dict holds only numbers (loads with weights_only=True)."""
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lr_factor(cfg or {}, iters_per_epoch, epochs))
