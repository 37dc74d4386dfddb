"""Static int8 quantization of an exported ONNX model with ONNX Runtime, calibrated on real frames.

`quantize_int8(fp32_path, out_path, frames)` runs ONNX Runtime's pre-processing (shape inference and
graph optimisation, as its quantization guide asks) and then `quantize_static` in the QDQ format:
per-channel int8 weights, uint8 activations, activation ranges from MinMax calibration over `frames`
(training frames of the run's dataset: the test frames stay unseen), fed one batch at a time.

Why these settings (ONNX Runtime's CPU guidance, `quantize_static`'s docstring): QDQ is the format
its CPU kernels are optimised for; u8 activations × s8 weights is the x86 pairing. On an x86 CPU
without VNNI (AVX2 only, e.g. this project's AMD EPYC machines) the u8×s8 multiply-add instruction
can saturate its 16-bit intermediate, so weights are quantized to 7 bits (`reduce_range`); with VNNI
they keep all 8. `reduce_range=None` picks by this machine's flags and the record says which. (Measured
on the AVX2-only EPYC, trained seed-0 `cpu` runs, 160 test images: 8-bit weights in the fused kernels
agree with fp32 on 75.4 % of InconSeg's pixels and 98.1 % of LuSeg's, against 98.9 % and 99.2 % for the
same file in reference arithmetic, `luseg.inference.ort_form`: that gap is the saturation.)

Two parts stay in fp32 by default (`keep_fp32=("gates", "stems")`; `()` is ONNX Runtime's own choice,
every node it can quantize). They were found by keeping node groups in fp32 one at a time and measuring
the agreement with eager fp32 (`experiments/int8_sensitivity.py`, trained seed-0 `cpu` runs, 160 test
images, 8-bit weights in reference arithmetic), and are checked by `luseg bench --parity`:
- gates (`gate_nodes`): a squeeze-excitation gate is a per-channel vector (global pool, two FCs, sigmoid)
  that scales a whole feature map, so one uint8 step on the sigmoid's input moves every pixel of that
  channel; LuSeg's and InconSeg's decoders apply five in a row. Excluding the encoders, the fusion or the
  last ConvTranspose changed LuSeg's agreement by < 0.05 points; excluding the gates took it from 99.23 %
  (+1.20 mIoU points) to 99.65 % (+0.01).
- stems (`stem_nodes`): each input up to its second layer. The transformers lose most there: PotCrackSeg
  97.76 % -> 98.97 % with only the depth encoder's patch embedding in fp32, CLFT 94.49 % -> 96.58 % with
  only its embedding; the attention, MLPs, GELUs, LayerNorms or residual Adds in fp32, one group at a
  time, recovered < 0.15 points each, and the input tensor itself (the first layer only) < 0.1.
Both parts together: LuSeg 99.67 % (-0.02), InconSeg 99.18 % (-0.07), PotCrackSeg 99.54 % (-0.03), CLFT
98.08 % (-0.17; its full-resolution head in fp32 as well: 98.98 %, still short). Their cost: LuSeg at paper settings (480x640, AVX2, 7-bit weights, 2 threads) took
4008 ms against 3874 ms with every node in int8, +3 %, inside this machine's spread between runs.
Other calibrations (Percentile, Entropy; 4 or 64 frames instead of 16) moved agreement by < 0.4 points.
"""

from __future__ import annotations

import logging
import os
import re
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from luseg.errors import LusegError
from luseg.hardware import cpu_features
from luseg.inference.onnx import feeds, require, session

VNNI_FLAGS = ("avx512_vnni", "avx_vnni")
COMPUTE_OPS = ("Conv", "ConvTranspose", "MatMul", "Gemm")  # the layers that bound a stem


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


def _float_shapes(model: Any) -> dict[str, list[int | None]]:
    """Every float tensor's shape from the model's shape inference (None for a symbolic dimension);
    integer tensors (shape arithmetic) are left out: there is nothing to quantize in them."""
    out = {}
    for info in (*model.graph.value_info, *model.graph.input, *model.graph.output):
        t = info.type.tensor_type
        if t.HasField("shape") and t.elem_type == 1:  # TensorProto.FLOAT
            out[info.name] = [d.dim_value if d.HasField("dim_value") else None for d in t.shape.dim]
    return out


def gate_nodes(model: Any) -> list[str]:
    """Names of the nodes whose every output is a per-channel vector ([B, C], or [B, C, 1, 1]): the
    channel-attention gates (squeeze-excitation: pool, FCs, sigmoid), which `gates="fp32"` keeps in fp32."""
    shapes = _float_shapes(model)

    def vector(name: str) -> bool:
        shape = shapes.get(name)
        return shape is not None and len(shape) >= 2 and all(d == 1 for d in shape[2:])

    return [n.name for n in model.graph.node if n.output and all(vector(o) for o in n.output)]


def stem_nodes(model: Any) -> list[str]:
    """Names of the nodes of each input's stem: from the graph input through its first Conv / MatMul /
    Gemm, then every op after it up to (not including) the next such layer, following float tensors only.
    For a CNN that is the first conv and its pooling; for a transformer the patch embedding, its norm and
    the residual stream (the Adds and LayerNorms between the blocks' linear layers), where a few
    outlier channels set a per-tensor uint8 range too wide for all the others."""
    shapes = _float_shapes(model)
    consumers: dict[str, list[Any]] = {}
    for node in model.graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    frontier = [(i.name, 0) for i in model.graph.input]  # (tensor, compute layers passed on the way)
    seen: set[str] = set()
    out = []
    while frontier:
        tensor, passed = frontier.pop()
        for node in consumers.get(tensor, []):
            compute = node.op_type in COMPUTE_OPS
            if node.name in seen or (compute and passed):
                continue
            seen.add(node.name)
            out.append(node.name)
            frontier.extend((o, passed + compute) for o in node.output if o in shapes)
    return out


FP32_PARTS = {"gates": gate_nodes, "stems": stem_nodes}  # what `keep_fp32` may name
DEFAULT_FP32 = ("gates", "stems")


def parse_fp32_parts(text: str, flag: str = "--int8-fp32") -> tuple[str, ...]:
    """'gates,stems' -> ('gates', 'stems'); 'none' -> (): the `--int8-fp32` flag, one-line errors."""
    parts = tuple(p.strip() for p in text.split(",") if p.strip())
    if parts == ("none",):
        return ()
    unknown = [p for p in parts if p not in FP32_PARTS]
    if unknown or not parts:
        raise LusegError(f"{flag} {text!r}: expected none or a comma list of {', '.join(FP32_PARTS)}")
    return parts


def add_int8_fp32_flag(parser: Any) -> None:
    """The `--int8-fp32 PARTS` flag of `luseg bench` and `luseg export` (a string: `parse_fp32_parts` reads
    it in the command, so a bad value is the usual one-line error, exit 2)."""
    parser.add_argument(
        "--int8-fp32", default=",".join(DEFAULT_FP32), metavar="PARTS",
        help="int8 forms: parts kept in fp32, from gates (channel attention) and stems (each input up to "
        "its second layer, residual stream included); default gates,stems; none = all int8, ORT's default",
    )  # fmt: skip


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
    keep_fp32: Iterable[str] = DEFAULT_FP32,
    fp32_matching: str | None = None,
) -> dict[str, Any]:
    """Write the int8 QDQ model of `fp32_path` to `out_path`, calibrated on `frames`; returns the settings.

    `keep_fp32` names the parts left in fp32 (`FP32_PARTS`: "gates", "stems"; module docstring); ()
    quantizes every node ONNX Runtime can, its own default. `fp32_matching`, a regular expression, also
    keeps every node whose name (after ONNX Runtime's pre-processing) it finds (experiments/int8_sensitivity.py)."""
    keep_fp32 = tuple(keep_fp32)
    unknown = [p for p in keep_fp32 if p not in FP32_PARTS]
    if unknown:
        raise LusegError(f"int8 keep_fp32 {unknown[0]!r}: expected parts of {', '.join(FP32_PARTS)}")
    q = require("onnxruntime.quantization")
    onnx = require("onnx")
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
        pre = onnx.load(tmp)
        fp32_nodes = {name for part in keep_fp32 for name in FP32_PARTS[part](pre)}
        if fp32_matching:
            fp32_nodes |= {n.name for n in pre.graph.node if re.search(fp32_matching, n.name)}
        fp32_nodes = sorted(fp32_nodes)
        del pre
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
            nodes_to_exclude=fp32_nodes,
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
        "fp32_parts": list(keep_fp32),
        **({"fp32_matching": fp32_matching} if fp32_matching else {}),
        "fp32_nodes": len(fp32_nodes),
    }
