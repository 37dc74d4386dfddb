"""The ONNX form of a model: export its inference network, and run the file in ONNX Runtime.

`export_onnx(model, size, path)` writes `InferenceNetwork(model)`: the model in eval mode taking the
two batch tensors `rgb` [B,3,H,W] and `depth` [B,1,H,W] and returning `logits` [B,3,H,W] only (a
LuSeg Stage II carries no teacher at inference, and the CDFM features are not computed).
H, W are fixed; the batch axis is dynamic. A model that ignores an input (luseg_rgb: depth) has no such
input in the file, and `feeds` copes.

Exporter: `torch.onnx.export(..., dynamo=False)` (the TorchScript tracer), opset 18. Measured with
torch 2.13 on the five models of the main table at smoke size: the tracer exports all five in 3-18 s
each once CLFT's antialiased bicubic position-embedding resize has a symbolic (`_bicubic_aa`: ONNX
Resize-18 cubic with antialias; a = -0.5 and exclude_outside, as torch's antialias kernel); the
torch.export (dynamo) exporter also exports all five with the same agreement, but needs `onnxscript`
and took 16-100 s per model on the same 2-core machine.

`session(path)` is what a deployment would run: the CPU execution provider with every graph
optimisation on, one inference at a time, `threads` intra-op threads (default: as many as torch uses,
so a comparison with PyTorch eager is at equal threads). `onnx` and `onnxruntime` are an optional extra
(`pip install -c constraints.txt '.[onnx]'`); without them every entry point is a one-line error.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Mapping
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from luseg.errors import LusegError

OPSET = 18  # Resize's antialias attribute (CLFT's position-embedding resample) needs opset 18
INPUTS = ("rgb", "depth")

INSTALL_HINT = "pip install -c constraints.txt 'luseg[onnx]' (onnx + onnxruntime)"


def require(module: str) -> ModuleType:
    """Import `module` (onnx, onnxruntime, onnxruntime.quantization) or fail with one line naming the extra."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise LusegError(
            f"ONNX export needs the `onnx` extra, {module} is not installed: {INSTALL_HINT}"
        ) from None


def session(path: str | Path, threads: int | None = None, *, fused: bool = True) -> Any:
    """An onnxruntime.InferenceSession of `path` on the CPU execution provider.

    `fused=False` turns every graph optimisation off: an int8 QDQ model then runs as written,
    DequantizeLinear -> fp32 op -> QuantizeLinear, so ONNX Runtime computes the int8 model's answers in
    fp32 arithmetic on the quantized values (`luseg.inference.onnx_int8`: its reference arithmetic)."""
    ort = require("onnxruntime")
    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads or torch.get_num_threads())
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    level = ort.GraphOptimizationLevel
    options.graph_optimization_level = level.ORT_ENABLE_ALL if fused else level.ORT_DISABLE_ALL
    try:
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as err:  # a missing, torn or foreign file: one line naming it
        detail = " ".join(str(err).split())[:200]
        raise LusegError(f"{path}: cannot load in ONNX Runtime ({detail})") from None


def feeds(sess: Any, batch: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The session's inputs taken from `batch` by name (a model that ignores depth has no depth input)."""
    out = {}
    for spec in sess.get_inputs():
        if spec.name not in batch:
            raise LusegError(f"ONNX model input {spec.name!r} is not in the batch (has: {', '.join(batch)})")
        value = batch[spec.name]
        value = value.numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
        out[spec.name] = np.ascontiguousarray(value, dtype=np.float32)
    return out


def run_logits(sess: Any, batch: Mapping[str, Any]) -> np.ndarray:
    """float32 logits [B, C, H, W] of one batch (dict of tensors or arrays keyed rgb / depth)."""
    return sess.run(["logits"], feeds(sess, batch))[0]


class InferenceNetwork(nn.Module):
    """rgb [B,3,H,W], depth [B,1,H,W] → logits [B,C,H,W]: the wrapped model's eval forward, logits only."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, rgb: Tensor, depth: Tensor) -> Tensor:
        return self.model({"rgb": rgb, "depth": depth})["logits"]


def _bicubic_aa(g, x, output_size, align_corners, scales_h=None, scales_w=None):
    """aten::_upsample_bicubic2d_aa (F.interpolate bicubic, antialias=True) as ONNX Resize-18."""
    from torch.onnx.symbolic_helper import _maybe_get_const

    def ints(values: list[int]):
        return g.op("Constant", value_t=torch.tensor(values, dtype=torch.int64))

    # Shape → Slice rather than Shape(start, end): the tracer's constant folding drops start/end.
    batch_channels = g.op("Slice", g.op("Shape", x), ints([0]), ints([2]), ints([0]))
    sizes = g.op("Concat", batch_channels, g.op("Cast", output_size, to_i=7), axis_i=0)  # 7 = INT64
    empty = g.op("Constant", value_t=torch.tensor([], dtype=torch.float32))
    corners = bool(_maybe_get_const(align_corners, "b"))
    return g.op(
        "Resize", x, empty, empty, sizes, mode_s="cubic", antialias_i=1, cubic_coeff_a_f=-0.5,
        exclude_outside_i=1, coordinate_transformation_mode_s="align_corners" if corners else "half_pixel",
    )  # fmt: skip


_symbolics_registered = False


def _register_symbolics() -> None:
    global _symbolics_registered
    if not _symbolics_registered:
        torch.onnx.register_custom_op_symbolic("aten::_upsample_bicubic2d_aa", _bicubic_aa, OPSET)
        _symbolics_registered = True


def export_onnx(model: nn.Module, size: tuple[int, int], path: str | Path, opset: int = OPSET) -> list[str]:
    """Write the ONNX model of `model`'s inference network at H, W = `size` (dynamic batch) to `path`;
    returns the names of the inputs the file has."""
    onnx = require("onnx")
    _register_symbolics()
    # eval() on the wrapper: the exporter puts the wrapper back in its own mode afterwards.
    net = InferenceNetwork(model).eval()
    h, w = size
    example = (torch.rand(2, 3, h, w), torch.rand(2, 1, h, w))  # batch 2: no size-1 specialisation
    dynamic = {name: {0: "batch"} for name in (*INPUTS, "logits")}
    with warnings.catch_warnings(), torch.no_grad():
        # The tracer warns on every shape check it freezes (H, W are fixed on purpose) and that it
        # is the legacy exporter (chosen on purpose, module docstring).
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            net, example, str(path), dynamo=False, opset_version=opset, input_names=list(INPUTS),
            output_names=["logits"], dynamic_axes=dynamic, do_constant_folding=True,
        )  # fmt: skip
    return [i.name for i in onnx.load(str(path), load_external_data=False).graph.input]
