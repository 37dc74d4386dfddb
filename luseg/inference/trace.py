"""What one eval forward of a model does: every module entered and torch call made, in order.

`inference_graph(model, batch)` lists the executed modules and torch calls (with input shapes), so two
models can be shown to run the same graph (e.g. Stage II with and without CDFM, a training-only loss term);
`graph_digest` is its short hash (the `graph_sha` of bench rows). `trace_forward` also records, for
the BatchNorm folding of `luseg.inference.fold`, which layer produced each tensor and how often each
tensor's values were read, because `torch.fx.symbolic_trace` fails on these models (their forwards
branch on input shapes).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn
from torch.overrides import TorchFunctionMode
from torch.utils._pytree import tree_flatten

LAYERS = (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)  # layers a BatchNorm can be folded into
NORMS = (nn.BatchNorm1d, nn.BatchNorm2d)
# Tensor reads that look only at metadata, never at values: not "uses" of a layer's output.
_METADATA = frozenset(
    "__get__ dim size numel stride is_contiguous __len__ is_floating_point is_complex element_size "
    "data_ptr storage_offset nelement ndimension get_device has_names".split()
)


@dataclass
class Trace:
    """What one forward did: the ordered calls, and for the fold analysis who produced and read what."""

    calls: list[str] = field(default_factory=list)  # "<module path>:<torch function>[shapes]"
    readers: dict[int, int] = field(default_factory=dict)  # id(tensor) -> number of value reads
    produced: dict[str, list[Tensor]] = field(default_factory=dict)  # layer path -> its outputs
    consumed: dict[str, list[Tensor]] = field(default_factory=dict)  # norm path -> its inputs (kept alive)
    runs: dict[str, int] = field(default_factory=dict)  # module path -> calls


def _tensors(tree: Any) -> list[Tensor]:
    return [t for t in tree_flatten(tree)[0] if isinstance(t, Tensor)]


class _Recorder(TorchFunctionMode):
    """Counts value reads of every tensor (by identity) and logs each top-level torch call."""

    def __init__(self, trace: Trace, where: list[str]) -> None:
        super().__init__()
        self.trace, self.where = trace, where

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        name = getattr(func, "__name__", str(func))
        inputs = _tensors((args, kwargs))
        if name not in _METADATA:
            for t in inputs:
                self.trace.readers[id(t)] = self.trace.readers.get(id(t), 0) + 1
            shapes = ",".join("x".join(map(str, t.shape)) for t in inputs)
            self.trace.calls.append(f"{self.where[-1]}:{name}[{shapes}]")
        out = func(*args, **kwargs)
        seen = {id(t) for t in inputs}
        for t in _tensors(out):
            if id(t) not in seen:  # a new tensor (not an in-place result): start its count afresh
                self.trace.readers[id(t)] = 0
        return out


def trace_forward(model: nn.Module, batch: Mapping[str, Any]) -> Trace:
    """Run `model(batch)` once under no_grad, recording what it did (see `Trace`)."""
    trace, where = Trace(), [""]
    handles = []

    def pre(path: str, module: nn.Module):
        def hook(mod, args):
            where.append(path)
            trace.runs[path] = trace.runs.get(path, 0) + 1
            if isinstance(mod, NORMS) and args and isinstance(args[0], Tensor):
                trace.consumed.setdefault(path, []).append(args[0])  # kept alive: its id is never reused

        return hook

    def post(path: str):
        def hook(mod, args, out):
            where.pop()
            if isinstance(mod, LAYERS) and isinstance(out, Tensor):
                trace.produced.setdefault(path, []).append(out)  # kept alive: ids stay unique

        return hook

    for path, module in model.named_modules():
        handles.append(module.register_forward_pre_hook(pre(path or "<root>", module)))
        handles.append(module.register_forward_hook(post(path or "<root>")))
    try:
        with torch.no_grad(), _Recorder(trace, where):
            out = model(dict(batch))
        for t in _tensors(out):  # being returned is a read too (e.g. a conv output that is itself an output)
            trace.readers[id(t)] = trace.readers.get(id(t), 0) + 1
    finally:
        for h in handles:
            h.remove()
    return trace


def inference_graph(model: nn.Module, batch: Mapping[str, Any]) -> list[str]:
    """The eval-mode forward of `model` on `batch` as a list: every module entered and every torch call
    (with input shapes), in order. Equal lists = the same inference graph. Restores the training mode."""
    was_training = model.training
    model.eval()
    try:
        return trace_forward(model, batch).calls
    finally:
        model.train(was_training)


def graph_digest(model: nn.Module, batch: Mapping[str, Any]) -> str:
    """Short hash of `inference_graph` (what the bench rows record as `graph_sha`)."""
    return hashlib.sha256("\n".join(inference_graph(model, batch)).encode()).hexdigest()[:12]
