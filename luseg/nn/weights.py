"""Weights from local files (nothing is ever downloaded): read a state_dict, load it exactly.

Every loader of the project (ResNet, MiT and ViT pretrained weights, the Stage I teacher, reference
checkpoints) reads through `read_state_dict`, so a missing, torn or foreign file is always one line
naming the file; `load_exact` is the strict match of the MiT and ViT loaders, with the first few
missing, unexpected or mis-shaped keys in the message.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import Tensor, nn

from luseg.errors import LusegError


def load_error(err: Exception) -> str:
    """One line for a `torch.load(weights_only=True)` failure (torch's own message is a page that
    suggests loading unsafely): a refused non-tensor object, or what is unreadable."""
    text = str(err)
    unsafe = re.search(r"Unsupported global: GLOBAL (\S+)", text)
    if unsafe:
        return (
            f"refused: the file holds non-tensor objects (pickled Python global {unsafe[1]}); "
            "only tensors and plain containers are loaded (weights_only=True)"
        )
    detail = re.search(r"WeightsUnpickler error:\s*(\S.*)", text)
    line = detail[1] if detail else next((s.strip() for s in text.splitlines() if s.strip()), "")
    return f"not a readable checkpoint ({type(err).__name__}: {line})"


def read_state_dict(path: str | Path, what: str) -> dict[str, Tensor]:
    """A state_dict from `path`: plain, or a checkpoint dict holding one under `model` / `state_dict` /
    `model_state_dict`; a DDP `module.` prefix is stripped. Loaded with weights_only=True; `what` names
    the file in errors ("Stage I teacher checkpoint", "pretrained MiT weights", ...)."""
    path = Path(path)
    if not path.is_file():
        raise LusegError(f"{path}: {what} not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a torn, foreign or unsafe file: one line
        raise LusegError(f"{path}: cannot read {what}: {load_error(err)}") from None
    for key in ("model", "state_dict", "model_state_dict"):
        if isinstance(state, Mapping) and isinstance(state.get(key), Mapping):
            state = state[key]
    if not isinstance(state, Mapping) or not all(isinstance(v, Tensor) for v in state.values()):
        raise LusegError(f"{path}: {what} is not a state_dict of tensors")
    state = dict(state)
    if state and all(k.startswith("module.") for k in state):
        state = {k.removeprefix("module."): v for k, v in state.items()}
    return state


def load_exact(model: nn.Module, state: Mapping[str, Tensor], path: str | Path, what: str) -> None:
    """Load `state` into `model` if it has exactly the model's keys and shapes, else a one-line LusegError
    "`path`: does not match the `what` (missing / unexpected / shape [first keys])"."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    extra = sorted(set(state) - set(own))
    bad = [k for k in own if k in state and state[k].shape != own[k].shape]
    if missing or extra or bad:
        detail = (
            (missing and f"missing {missing[:3]}")
            or (extra and f"unexpected {extra[:3]}")
            or f"shape {bad[:3]}"
        )
        raise LusegError(f"{path}: does not match the {what} ({detail})")
    model.load_state_dict(state)
