"""Weights from local files (nothing is ever downloaded): the one loader and its one mismatch report.

`load_weights(model, path, ...)` reads a state_dict (`read_state_dict`), passes it through the model's
`filter_fn(state, model)` (timm's `checkpoint_filter_fn`: the file's layout -> ours, e.g. a dropped
classifier, a channel-mean stem, the authors' key names) and loads it only if it then has exactly the
model's keys and shapes (`load_state`). A missing, torn or foreign file, and a file of another model or
size, are each one line naming the file; a mismatch names the first few missing, unexpected or
mis-shaped keys in the file's own names (`mismatch`).

`ReferenceCheckpoint` describes how the authors' released state_dict of one model maps onto ours: our
key prefixes the reference names differently, and the reference modules that are built but never
called (their keys are skipped). Each model keeps its table beside its builder and registers it with
`@register_model(..., reference=...)`; `luseg import-weights` finds it through the registry.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from luseg.errors import LusegError

# (the file's state_dict, the model) -> the state_dict in the model's names and layout.
FilterFn = Callable[[dict[str, Tensor], nn.Module], dict[str, Tensor]]


class WeightsMismatch(LusegError):
    """A state_dict that does not fit a model; the message is the detail, `load_state` adds the file."""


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


def _first(keys: list[str], n: int = 3) -> str:
    return f"{keys[:n]}" + (f" (+{len(keys) - n} more)" if len(keys) > n else "")


def mismatch(state: Mapping[str, Tensor], expected: Mapping[str, Tensor]) -> str:
    """ "" if `state` has exactly the keys and shapes of `expected`, else the first missing keys, else the
    first unexpected ones, else the first mis-shaped ones with both shapes (file first)."""
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    bad = [
        f"{k} {list(state[k].shape)} (here {list(expected[k].shape)})"
        for k in expected
        if k in state and state[k].shape != expected[k].shape
    ]
    if missing:
        return f"missing {_first(missing)}"
    if unexpected:
        return f"unexpected {_first(unexpected)}"
    return f"shape {_first(bad, 2)}" if bad else ""


def check_fits(state: Mapping[str, Tensor], expected: Mapping[str, Tensor]) -> None:
    """Raise WeightsMismatch with the `mismatch` report unless `state` fits `expected` exactly."""
    detail = mismatch(state, expected)
    if detail:
        raise WeightsMismatch(detail)


def load_state(
    model: nn.Module,
    state: dict[str, Tensor],
    path: str | Path,
    target: str,
    filter_fn: FilterFn | None = None,
) -> None:
    """Load `state` (read from `path`) into `model` through `filter_fn`, exactly, else one line
    "`path`: does not match `target` (the mismatch)"."""
    try:
        if filter_fn is not None:
            state = filter_fn(state, model)
        check_fits(state, model.state_dict())
    except WeightsMismatch as err:
        raise LusegError(f"{path}: does not match {target} ({err})") from None
    model.load_state_dict(state)


def load_weights(
    model: nn.Module, path: str | Path, *, file: str, target: str, filter_fn: FilterFn | None = None
) -> dict[str, Tensor]:
    """Read `path` (`file` names it in read errors: "pretrained MiT weights") and load it into `model`
    (`target` names the model in a mismatch: "the MiT variant"). Returns the state_dict as read."""
    state = read_state_dict(path, file)
    load_state(model, state, path, target, filter_fn)
    return state


# --- published reference checkpoints --------------------------------------------------------------


@dataclass(frozen=True)
class Rename:
    """Our key prefix `ours` is the reference's `reference`; `why` says what the layer is."""

    ours: str
    reference: str
    why: str


@dataclass(frozen=True)
class ReferenceCheckpoint:
    """How the authors' state_dict of one reference class maps onto one of our models, one key to one
    key: each of our keys gets its reference name by its longest matching `Rename` prefix (no match:
    the same name). Every one of our tensors must be in the file with its shape; reference keys without
    a counterpart are skipped only under `unused` (modules the reference builds and never calls)."""

    source: str  # reference repository, file and class
    renames: tuple[Rename, ...] = ()
    unused: tuple[str, ...] = ()  # reference key prefixes of modules built but never called: skipped
    unused_why: str = ""
    shape_keys: tuple[str, ...] = ()  # model config keys that decide the tensor shapes (for error lines)
    defaults: Mapping[str, Any] | None = None  # config the imported weights imply (before --set)

    def reference_name(self, key: str) -> str:
        """The reference's name of our key `key`."""
        best = max(
            (r for r in self.renames if key.startswith(r.ours)), key=lambda r: len(r.ours), default=None
        )
        return key if best is None else best.reference + key[len(best.ours) :]

    def reference_names(self, keys: list[str]) -> dict[str, str]:
        """{our key: reference key} for `keys`; one to one by construction (checked)."""
        table = {k: self.reference_name(k) for k in keys}
        if len(set(table.values())) != len(table):  # a table bug, not a user error
            raise AssertionError(f"{self.source}: two of our keys map to one reference key")
        return table

    def skipped(self, state: Mapping[str, Tensor], own: list[str]) -> list[str]:
        """The keys of `state` that belong to unused reference modules (no counterpart among `own`)."""
        mapped = set(self.reference_names(own).values())
        return [k for k in state if k not in mapped and self.unused and k.startswith(self.unused)]

    def filter(self, state: dict[str, Tensor], model: nn.Module) -> dict[str, Tensor]:
        """The `FilterFn` of a reference file: its state_dict in our names, unused modules left out.
        A mismatch is reported in the reference's names, the names a reader finds in the file."""
        own = model.state_dict()
        table = self.reference_names(list(own))
        skipped = set(self.skipped(state, list(own)))
        check_fits(
            {k: v for k, v in state.items() if k not in skipped}, {r: own[k] for k, r in table.items()}
        )
        return {ours: state[ref] for ours, ref in table.items()}
