"""A model in ONNX Runtime, called like the fast path: batch -> {"logits"}.

`ort_form(model, example, int8=..., calibration=...)` exports `model`'s inference network
(`luseg.inference.onnx`), quantizes it to int8 QDQ when asked (`luseg.inference.onnx_int8`, activation
ranges from `calibration`, which should be training frames), opens it in ONNX Runtime's CPU provider and
yields an `OrtModel`. The files live in a temporary folder for the block's duration.

`fast` on a CPU measures this form against the others (`luseg.inference.choice`); int8 is a candidate
there only where the CPU has VNNI (avx512_vnni / avx_vnni): u8 activations x s8 weights is what VNNI
multiplies natively.

The int8 form's answers can be checked on any CPU: `ort_form(..., int8=True, reference=True)` builds
the model a VNNI CPU runs (8-bit weights) and has ONNX Runtime execute it without fusing the QDQ nodes
into int8 kernels, i.e. every Conv / MatMul multiplies the dequantized int8 values in fp32 and the next
QuantizeLinear rounds the result back to uint8. That is what VNNI's exact int32 accumulation computes,
up to rounding ties; without VNNI the fused u8*s8 kernels saturate on 8-bit weights, which is why the
timed form uses 7 bits there (`luseg.inference.onnx_int8`).
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from luseg.inference.onnx import OPSET, export_onnx, require, run_logits, session
from luseg.inference.onnx_int8 import DEFAULT_FP32, quantize_int8

REFERENCE_ARITHMETIC = "reference: QDQ graph unfused, fp32 products of the quantized values (no speed)"


class OrtModel:
    """An ONNX Runtime session called like a model: batch -> {"logits": float32 tensor}."""

    def __init__(
        self, path: Path, facts: dict[str, Any], threads: int | None = None, fused: bool = True
    ) -> None:
        self.session = session(path, threads, fused=fused)
        self.facts = facts

    def __call__(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        return {"logits": torch.from_numpy(run_logits(self.session, batch))}


@contextmanager
def ort_form(
    model: nn.Module,
    example: Mapping[str, Any],
    *,
    int8: bool = False,
    calibration: Sequence[Mapping[str, Any]] = (),
    threads: int | None = None,
    reference: bool = False,
    keep_fp32: Sequence[str] = DEFAULT_FP32,
) -> Iterator[OrtModel]:
    """`model` exported at `example`'s H, W and opened in ONNX Runtime (int8: calibrated on `calibration`).

    `reference=True` (int8 only) quantizes with 8-bit weights, as on a VNNI CPU, and runs the QDQ graph
    unfused: the answers of the int8 model a VNNI CPU runs, on any CPU, at no meaningful speed.
    `keep_fp32`: the parts left in fp32 (`luseg.inference.onnx_int8.quantize_int8`)."""
    if reference and not int8:
        raise ValueError("ort_form: reference arithmetic is an int8 form")
    with tempfile.TemporaryDirectory(prefix="luseg-ort-") as tmp:
        path = Path(tmp) / "model.onnx"
        export_onnx(model, tuple(example["rgb"].shape[-2:]), path)
        facts: dict[str, Any] = {"onnxruntime": require("onnxruntime").__version__, "opset": OPSET}
        if int8:
            int8_path = Path(tmp) / "model-int8.onnx"
            facts["int8"] = quantize_int8(
                path,
                int8_path,
                calibration or [example],
                reduce_range=False if reference else None,
                keep_fp32=keep_fp32,
            )
            facts["int8"]["arithmetic"] = REFERENCE_ARITHMETIC if reference else "ONNX Runtime int8 kernels"
            path = int8_path
        yield OrtModel(path, facts, threads, fused=not reference)
