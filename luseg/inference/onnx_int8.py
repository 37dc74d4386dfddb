"""Static int8 quantization of an exported ONNX model with ONNX Runtime, calibrated on real frames (issue 14).

`quantize_int8(fp32_path, out_path, frames)` runs ONNX Runtime's pre-processing (shape inference and
graph optimisation, as its quantization guide asks) and then `quantize_static` in the QDQ format:
per-channel int8 weights, uint8 activations, activation ranges from MinMax calibration over `frames`
(training frames of the run's dataset: the test frames stay unseen), fed one batch at a time.

Why these settings (ONNX Runtime's CPU guidance, `quantize_static`'s docstring): QDQ is the format
its CPU kernels are optimised for; u8 activations × s8 weights is the x86 pairing. On an x86 CPU
without VNNI (AVX2 only, e.g. this project's AMD EPYC machines) the u8×s8 multiply-add instruction
can saturate its 16-bit intermediate, so weights are quantized to 7 bits (`reduce_range`); with VNNI
they keep all 8. `reduce_range=None` picks by this machine's flags and the record says which.

Measured on the trained `cpu`-profile runs (96x128, 32 test frames, AMD EPYC AVX2 without VNNI), argmax
agreement with eager fp32 for reduce_range on / off: inconseg 98.9 % / 73.0 % (saturation), luseg
99.1 / 99.4, luseg_rgb 99.6 / 99.3, potcrackseg 98.2 / 97.9, clft 97.0 / 96.9; per-tensor weights were
no better, nor was quantizing only Conv / MatMul / Gemm. So the guidance holds where it matters most.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from luseg.hardware import cpu_features
from luseg.inference.onnx import feeds, require, session

VNNI_FLAGS = ("avx512_vnni", "avx_vnni")


def has_vnni() -> bool:
    return any(f in cpu_features() for f in VNNI_FLAGS)


class _Reader:
    """An ONNX Runtime CalibrationDataReader over batches, in the strided form (`__len__`, `set_range`)
    that makes the calibrator reduce each range of batches to min/max before reading the next one."""

    def __init__(self, fp32_path: Path, frames: Iterable[Mapping[str, Any]]) -> None:
        sess = session(fp32_path, threads=1)  # only for its input names
        self._feeds = [feeds(sess, batch) for batch in frames]
        self.count = sum(len(next(iter(f.values()))) for f in self._feeds)
        self._next: Iterator[dict] = iter(self._feeds)

    def __len__(self) -> int:
        return len(self._feeds)

    def set_range(self, start_index: int, end_index: int) -> None:
        self._next = iter(self._feeds[start_index:end_index])

    def get_next(self) -> dict | None:
        return next(self._next, None)


def _why(reduce: bool, auto: bool) -> str:
    if not auto:
        return "set by the caller"
    return "no VNNI on this CPU: 7-bit weights avoid u8*s8 saturation" if reduce else "VNNI on this CPU"


def quantize_int8(
    fp32_path: str | Path,
    out_path: str | Path,
    frames: Iterable[Mapping[str, Any]],
    *,
    reduce_range: bool | None = None,
    per_channel: bool = True,
) -> dict[str, Any]:
    """Write the int8 QDQ model of `fp32_path` to `out_path`, calibrated on `frames`; returns the settings."""
    q = require("onnxruntime.quantization")
    from onnxruntime.quantization.shape_inference import quant_pre_process

    fp32_path, out_path = Path(fp32_path), Path(out_path)
    reduce = (not has_vnni()) if reduce_range is None else bool(reduce_range)
    fd, tmp = tempfile.mkstemp(prefix=f".{out_path.name}.pre.", suffix=".tmp", dir=out_path.parent)
    os.close(fd)
    try:
        # ORT logs a root-logger warning for each rank-1 weight (BatchNorm1d) that cannot be quantized
        # per channel and falls back to per-tensor, as intended: keep the command's output readable.
        logging.disable(logging.WARNING)
        quant_pre_process(str(fp32_path), tmp)
        reader = _Reader(fp32_path, frames)
        q.quantize_static(
            tmp,
            str(out_path),
            reader,
            quant_format=q.QuantFormat.QDQ,
            per_channel=per_channel,
            reduce_range=reduce,
            activation_type=q.QuantType.QUInt8,
            weight_type=q.QuantType.QInt8,
            calibrate_method=q.CalibrationMethod.MinMax,
            # One batch at a time: its activations are reduced to min/max and merged before the next
            # batch runs, so memory holds one batch's activations, not every frame's (paper size: GBs).
            extra_options={"CalibStridedMinMax": 1},
        )
    finally:
        logging.disable(logging.NOTSET)
        Path(tmp).unlink(missing_ok=True)
    return {
        "method": "onnxruntime.quantization.quantize_static",
        "format": "QDQ",
        "weights": "int8 per-channel" if per_channel else "int8 per-tensor",
        "activations": "uint8 per-tensor",
        "calibration": "MinMax",
        "calibration_frames": reader.count,
        "reduce_range": reduce,
        "reduce_range_why": _why(reduce, reduce_range is None),
    }
