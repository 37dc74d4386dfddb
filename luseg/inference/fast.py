"""The fast inference path: a trained model turned into its fastest equivalent for inference.

`make_fast(model, example_batch)` returns a `FastModel` whose `forward(batch)` gives `{"logits": fp32}`
like the original in eval mode, built in these steps (each recorded in `FastModel.report`):

1. **Inference network only.** A copy in eval mode. Modules held outside the module tree (the LuSeg
   Stage II teacher) are dropped from the copy; auxiliary outputs are discarded, so only
   what produces `logits` is returned (and, compiled, only that is computed).
2. **BatchNorm folding and inference forms** (`luseg.inference.fold`), found on a crop of the example
   batch and checked in float64 against the unrewritten network.
3. **Memory format**: channels_last (NHWC) for weights and 4-D inputs, or NCHW. Convolution networks
   gain from NHWC, but some ops (e.g. bilinear upsampling on CPU) are slower in it, so by default
   (`channels_last="auto"`) both are timed on the example batch and the faster is kept.
4. **bf16 weights** where the hardware computes bf16 natively (CPU AMX-bf16 or AVX512-bf16, or a CUDA
   GPU with bf16): the whole folded network is cast to bf16, inputs are cast on entry, logits are
   returned in fp32. Casting the weights once is what makes this fast on CPU: under `torch.autocast`
   every forward re-casts every weight, and on this project's 2-core AMX CPU bf16 autocast measured
   no faster than fp32 eager at 480x640 (the reference runtimes are fp32; bf16 is this project's).
5. Optionally `torch.compile` (inductor, with weight freezing on CPU) and, on CUDA, CUDA-graph replay
   (`CudaGraphModel`).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn

from luseg.errors import LusegError
from luseg.hardware import native_bf16
from luseg.inference.fold import count_norms, probe_batch, rewrite_checked


@dataclass
class FastReport:
    """What `make_fast` did, for the bench rows and the evaluation logs."""

    folded: int = 0  # BatchNorms folded into the preceding layer
    inference_forms: list[str] = field(default_factory=list)  # modules swapped for their inference_form()
    norms_left: int = 0  # BatchNorms still in the network (not foldable)
    fold_rel_err: float | None = None  # folded vs unfolded float64, max |Δ| / max |logits|, on the probe crop
    dropped: list[str] = field(default_factory=list)  # out-of-tree modules removed (e.g. the teacher)
    dtype: str = "float32"
    channels_last: bool = True
    format_ms: dict[str, float] = field(default_factory=dict)  # "auto": one timed forward per format
    compiled: bool = False
    compile_s: float | None = None  # first-call time of the compiled model (compilation + one forward)
    cuda_graph: bool = False
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        parts = [f"folded {self.folded} BN", f"{self.norms_left} BN left", self.dtype]
        parts += [f"inference form of {', '.join(self.inference_forms)}"] if self.inference_forms else []
        parts += ["channels_last"] if self.channels_last else []
        parts += [
            f"compiled ({self.compile_s:.0f} s)" if self.compile_s is not None else "compiled"
        ] * self.compiled
        parts += ["cuda graph"] * self.cuda_graph
        parts += [f"dropped {', '.join(self.dropped)}"] if self.dropped else []
        return ", ".join(parts)


def _prepare(x: Tensor, device: torch.device, dtype: torch.dtype, channels_last: bool) -> Tensor:
    if not x.is_floating_point():
        return x.to(device)
    x = x.to(device, dtype)
    return x.contiguous(memory_format=torch.channels_last) if channels_last and x.dim() == 4 else x


class FastModel(nn.Module):
    """The inference network behind `make_fast`: forward(batch) -> {"logits": float32 [B, K, H, W]}."""

    def __init__(self, net: nn.Module, dtype: torch.dtype, channels_last: bool, report: FastReport) -> None:
        super().__init__()
        self.net = net
        self.device = next(net.parameters()).device
        self.dtype = dtype
        self.channels_last = channels_last
        self.report = report
        self._fn: Callable[[dict[str, Any]], Tensor] = self.logits

    def logits(self, inputs: dict[str, Any]) -> Tensor:
        return self.net(inputs)["logits"]

    def inputs(self, batch: Mapping[str, Any]) -> dict[str, Any]:
        """The tensor entries of `batch` on the network's device; floating ones in its dtype and memory format."""
        return {
            k: _prepare(v, self.device, self.dtype, self.channels_last)
            for k, v in batch.items()
            if isinstance(v, Tensor)
        }

    def set_channels_last(self, enabled: bool) -> None:
        fmt = torch.channels_last if enabled else torch.contiguous_format
        self.net.to(memory_format=fmt)
        self.channels_last = self.report.channels_last = enabled

    def pick_memory_format(self, example_batch: Mapping[str, Any]) -> None:
        """Time one forward (after one warm-up) in channels_last and in NCHW; keep the faster."""
        for enabled in (True, False):
            self.set_channels_last(enabled)
            inputs = self.inputs(example_batch)
            self(inputs)
            _sync(self.device)
            start = time.perf_counter()
            self(inputs)
            _sync(self.device)
            self.report.format_ms["channels_last" if enabled else "nchw"] = 1e3 * (
                time.perf_counter() - start
            )
        ms = self.report.format_ms
        self.set_channels_last(ms["channels_last"] <= ms["nchw"])

    def forward(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        with torch.inference_mode():
            inputs = self.inputs(batch)
            if self.report.compiled:  # one kind of input tensor, so the compiled graph's guards always hold
                inputs = {k: v if v.is_inference() else v.clone() for k, v in inputs.items()}
            logits = self._fn(inputs)
            return {"logits": logits.float().contiguous()}

    def compile_logits(self, example_batch: Mapping[str, Any], **options: Any) -> FastModel:
        """torch.compile the logits function (inductor; weight freezing on CPU) and run it once, timed."""
        device_type = next(self.net.parameters()).device.type
        opts = {"freezing": True} if device_type == "cpu" else {}
        opts.update(options)
        self._fn = torch.compile(self.logits, options=opts or None)
        self.report.compiled = True
        start = time.perf_counter()
        self(example_batch)
        self.report.compile_s = time.perf_counter() - start
        return self


class CudaGraphModel:
    """Replays one captured forward of `model` on static input buffers (CUDA only; fixed shapes).

    Inputs are copied into the buffers, the graph replays, and the logits are cloned (the buffers are
    reused by the next call). A batch of another shape is an error, never a silent re-capture.
    """

    def __init__(
        self, model: Callable[[Mapping[str, Any]], dict[str, Tensor]], example: Mapping[str, Any]
    ) -> None:
        self.model = model
        self.static = {k: v.clone() for k, v in example.items() if isinstance(v, Tensor)}
        stream = torch.cuda.Stream()
        stream.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(stream):  # warm-up off the default stream, as capture requires
            for _ in range(3):
                model(self.static)
        torch.cuda.current_stream().wait_stream(stream)
        self.graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(self.graph):
            self.out = model(self.static)["logits"]
        if isinstance(model, FastModel):
            model.report.cuda_graph = True

    def __call__(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        for key, buf in self.static.items():
            if batch[key].shape != buf.shape:
                raise LusegError(
                    f"CUDA graph captured for {key} {list(buf.shape)}, got {list(batch[key].shape)}"
                )
            buf.copy_(batch[key])
        self.graph.replay()
        return {"logits": self.out.clone()}


def _without_outside_modules(model: nn.Module) -> tuple[nn.Module, list[str]]:
    """A deep copy of `model` in which modules held outside the module tree (attributes set around
    nn.Module's registration, like the Stage II teacher) become None — they are never copied."""
    memo: dict[int, Any] = {}
    dropped = []
    for path, module in model.named_modules():
        for key, value in vars(module).items():
            if isinstance(value, nn.Module):
                memo[id(value)] = None
                dropped.append(f"{path}.{key}" if path else key)
    return copy.deepcopy(model, memo), dropped


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def fast_dtype(dtype: str | torch.dtype, device: torch.device) -> torch.dtype:
    """`make_fast`'s dtype: "auto" is bf16 where native on `device` (see `native_bf16`), else fp32."""
    if dtype == "auto":
        return torch.bfloat16 if native_bf16(device) else torch.float32
    if isinstance(dtype, str):
        if dtype not in ("bf16", "fp32"):
            raise LusegError(f"make_fast: dtype must be auto, bf16 or fp32, got {dtype!r}")
        return torch.bfloat16 if dtype == "bf16" else torch.float32
    return dtype


def make_fast(
    model: nn.Module,
    example_batch: Mapping[str, Any],
    *,
    dtype: str | torch.dtype = "auto",
    channels_last: bool | str = "auto",
    fold: bool = True,
    inference_forms: bool = True,
    compile: bool = False,
) -> FastModel:
    """The fastest inference equivalent of `model` (module doc): a FastModel on `model`'s device.

    `example_batch` is a batch as the model takes it (rgb [B,3,H,W], depth [B,1,H,W], …); a crop of its
    first sample is used to find and check the BatchNorm folds, the whole batch to pick the memory
    format and to compile. `dtype`: "auto" (bf16 where native, see `native_bf16`, else fp32), "bf16" or
    "fp32". `channels_last`: True, False or "auto" (time both, keep the faster). `fold=False` keeps the
    BatchNorms; `inference_forms=False` keeps the modules that offer an inference form; `compile=True`
    adds torch.compile (its first-call time is `report.compile_s`). `model` itself is not changed.
    """
    device = next(model.parameters()).device
    dtype = fast_dtype(dtype, device)
    example_batch = {k: v.to(device) if isinstance(v, Tensor) else v for k, v in example_batch.items()}
    net, dropped = _without_outside_modules(model)
    net = net.eval().float()
    if channels_last not in (True, False, "auto"):
        raise LusegError(f"make_fast: channels_last must be True, False or 'auto', got {channels_last!r}")
    report = FastReport(dropped=dropped, dtype=str(dtype).removeprefix("torch."))
    if fold or inference_forms:
        done = rewrite_checked(net, probe_batch(example_batch), fold, inference_forms)
        report.folded, report.inference_forms = done.folded, done.inference_forms
        report.fold_rel_err, report.notes = done.fold_rel_err, done.notes
    report.norms_left = count_norms(net)
    net = net.to(dtype=dtype)
    fast = FastModel(net, dtype, True, report)
    if channels_last == "auto":
        fast.pick_memory_format(example_batch)
    else:
        fast.set_channels_last(bool(channels_last))
    if compile:
        fast.compile_logits(example_batch)
    return fast


def fast_inference(model: nn.Module, **options: Any) -> Callable[[Mapping[str, Any]], Tensor]:
    """A function batch -> float32 logits that builds `make_fast(model, batch, **options)` on its first
    batch (the contract of `luseg.evaluation.evaluate.prepare_for_inference`); batches may live on any device."""
    fast: FastModel | None = None

    def infer(batch: Mapping[str, Any]) -> Tensor:
        nonlocal fast
        if fast is None:
            fast = make_fast(model, batch, **options)
        return fast(batch)["logits"]

    return infer
