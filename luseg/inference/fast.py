"""The fast inference path: a trained model turned into its fastest equivalent for inference (issue 7).

`make_fast(model, example_batch)` returns a `FastModel` whose `forward(batch)` gives `{"logits": fp32}`
like the original in eval mode, built in these steps (each recorded in `FastModel.report`):

1. **Inference network only.** A copy in eval mode. Modules held outside the module tree (the LuSeg
   Stage II teacher, DESIGN §3.5) are dropped from the copy; auxiliary outputs are discarded, so only
   what produces `logits` is returned (and, compiled, only that is computed).
2. **BatchNorm folding.** Every BatchNorm whose input is the output of a Conv2d, ConvTranspose2d
   (groups 1) or Linear (2-D, then BatchNorm1d) that nothing else reads is folded into that layer and
   replaced by an identity. The pairs come from running the model once on a small crop of the example
   batch and watching every torch call (`find_fold_pairs`), because `torch.fx.symbolic_trace` fails on
   these models (their forwards branch on input shapes). A pair qualifies only when both modules ran
   exactly once and the layer's output had exactly one reader, the BatchNorm. Folding is done in
   float64 and checked there against the unfolded network on the same crop (relative error ≤
   `FOLD_RTOL`), else it is undone and the report says so; the weights are then rounded to fp32 once.
2b. **Inference forms.** A module may offer `inference_form()`: an equivalent module that computes the
   same eval-mode function more cheaply (e.g. PotCrackSeg's decoder, `baselines.potcrackseg.
   FusedDecoderHead`, which moves its 1×1 convs from the concatenated 1/4-scale maps to the stages' own
   grids). It is swapped in after the folds and checked with them, in float64, the same way.
3. **Memory format**: channels_last (NHWC) for weights and 4-D inputs, or NCHW. Convolution networks
   gain from NHWC, but some ops (e.g. bilinear upsampling on CPU) are slower in it, so by default
   (`channels_last="auto"`) both are timed on the example batch and the faster is kept.
4. **bf16 weights** where the hardware computes bf16 natively (CPU AMX-bf16 or AVX512-bf16, or a CUDA
   GPU with bf16): the whole folded network is cast to bf16, inputs are cast on entry, logits are
   returned in fp32. Casting the weights once is what makes this fast on CPU: under `torch.autocast`
   every forward re-casts every weight, and on this project's 2-core AMX CPU bf16 autocast measured
   no faster than fp32 eager at 480x640 (spec luseg.md §6 measures fp32; bf16 is this project's).
5. Optionally `torch.compile` (inductor, with weight freezing on CPU) and, on CUDA, CUDA-graph replay.

`parity(reference, fast, batches)` measures what the issue's parity targets need: the fraction of
pixels with the same argmax class and the mIoU of each against the labels (luseg.metrics).
`inference_graph(model, batch)` lists the executed modules and torch calls of an eval forward, so two
models can be shown to run the same graph (e.g. Stage II with and without CDFM, spec luseg.md §2.1).
"""

from __future__ import annotations

import copy
import hashlib
import time
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn
from torch.overrides import TorchFunctionMode
from torch.utils._pytree import tree_flatten

from luseg import IGNORE_INDEX, NUM_CLASSES
from luseg.errors import LusegError
from luseg.hardware import native_bf16
from luseg.metrics import ConfusionMatrix

FOLD_RTOL = 1e-8  # folded vs unfolded float64 logits: max |Δ| / max |logits| on the probe crop
PROBE_SIZE = 64  # side of the crop used to find fold pairs (structure does not depend on the size)
_LAYERS = (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)
_NORMS = (nn.BatchNorm1d, nn.BatchNorm2d)
# Tensor reads that look only at metadata, never at values: not "uses" of a layer's output.
_METADATA = frozenset(
    "__get__ dim size numel stride is_contiguous __len__ is_floating_point is_complex element_size "
    "data_ptr storage_offset nelement ndimension get_device has_names".split()
)


# --- tracing one eval forward ----------------------------------------------------------------------------


@dataclass
class _Trace:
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

    def __init__(self, trace: _Trace, where: list[str]) -> None:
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


def _trace(model: nn.Module, batch: Mapping[str, Any]) -> _Trace:
    trace, where = _Trace(), [""]
    handles = []

    def pre(path: str, module: nn.Module):
        def hook(mod, args):
            where.append(path)
            trace.runs[path] = trace.runs.get(path, 0) + 1
            if isinstance(mod, _NORMS) and args and isinstance(args[0], Tensor):
                trace.consumed.setdefault(path, []).append(args[0])  # kept alive: its id is never reused

        return hook

    def post(path: str):
        def hook(mod, args, out):
            where.pop()
            if isinstance(mod, _LAYERS) and isinstance(out, Tensor):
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
        return _trace(model, batch).calls
    finally:
        model.train(was_training)


def graph_digest(model: nn.Module, batch: Mapping[str, Any]) -> str:
    """Short hash of `inference_graph` (what the bench rows record as `graph_sha`)."""
    return hashlib.sha256("\n".join(inference_graph(model, batch)).encode()).hexdigest()[:12]


# --- BatchNorm folding ----------------------------------------------------------------------------------


def probe_batch(batch: Mapping[str, Any], size: int = PROBE_SIZE) -> dict[str, Any]:
    """The first sample of `batch` with its image-like tensors (≥ 3-D) cropped to the top-left `size`×`size`."""
    return {
        k: v[:1][..., :size, :size] if isinstance(v, Tensor) and v.dim() >= 3 else v for k, v in batch.items()
    }


def find_fold_pairs(model: nn.Module, batch: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(layer path, BatchNorm path) pairs that can be folded, found on one eval forward (module doc, step 2)."""
    modules = dict(model.named_modules())
    trace = _trace(model, batch)
    owner = {id(outs[0]): path for path, outs in trace.produced.items() if len(outs) == 1}
    pairs = []
    for bn_path, inputs in trace.consumed.items():
        bn = modules[bn_path]
        if len(inputs) != 1 or trace.runs.get(bn_path) != 1 or not _foldable_norm(bn):
            continue
        layer_path = owner.get(id(inputs[0]))
        if layer_path is None or trace.runs.get(layer_path) != 1 or trace.readers.get(id(inputs[0])) != 1:
            continue
        layer, out = modules[layer_path], trace.produced[layer_path][0]
        if _compatible(layer, bn, out):
            pairs.append((layer_path, bn_path))
    return pairs


def _foldable_norm(bn: nn.Module) -> bool:
    return isinstance(bn, _NORMS) and not bn.training and bn.running_mean is not None


def _compatible(layer: nn.Module, bn: nn.Module, out: Tensor) -> bool:
    if isinstance(layer, nn.Conv2d):
        return isinstance(bn, nn.BatchNorm2d)
    if isinstance(layer, nn.ConvTranspose2d):
        return isinstance(bn, nn.BatchNorm2d) and layer.groups == 1
    return isinstance(layer, nn.Linear) and isinstance(bn, nn.BatchNorm1d) and out.dim() == 2


@torch.no_grad()
def fold_into(layer: nn.Module, bn: nn.Module) -> None:
    """Fold eval-mode `bn` into the preceding `layer` in place: y = s·(Wx + b − μ) + β, s = γ/√(σ² + ε)."""
    w = layer.weight
    scale = bn.running_var.double().add(bn.eps).rsqrt()
    if bn.weight is not None:
        scale = scale * bn.weight.double()
    shift = -bn.running_mean.double() * scale
    if bn.bias is not None:
        shift = shift + bn.bias.double()
    if layer.bias is not None:
        shift = shift + layer.bias.double() * scale
    out_dim = 1 if isinstance(layer, nn.ConvTranspose2d) else 0  # ConvTranspose2d weight is [in, out, k, k]
    shape = [1] * w.dim()
    shape[out_dim] = -1
    layer.weight = nn.Parameter(w * scale.to(w.dtype).view(shape), requires_grad=w.requires_grad)
    layer.bias = nn.Parameter(shift.to(w.dtype), requires_grad=w.requires_grad)


def _replace(model: nn.Module, target: nn.Module, new: nn.Module) -> None:
    for parent in model.modules():
        for name, child in list(parent._modules.items()):
            if child is target:
                parent._modules[name] = new


def fold_batchnorms(model: nn.Module, batch: Mapping[str, Any]) -> list[tuple[str, str]]:
    """Fold every foldable BatchNorm of eval-mode `model` in place (see `find_fold_pairs`); returns the pairs."""
    pairs = find_fold_pairs(model, batch)
    modules = dict(model.named_modules())
    for layer_path, bn_path in pairs:
        fold_into(modules[layer_path], modules[bn_path])
        _replace(model, modules[bn_path], nn.Identity())
    return pairs


def count_norms(model: nn.Module) -> int:
    return sum(isinstance(m, _NORMS) for m in model.modules())


# --- the fast model --------------------------------------------------------------------------------------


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


def _rel_err(a: Tensor, b: Tensor) -> float:
    return float((a.double() - b.double()).abs().max() / b.double().abs().max().clamp_min(1e-12))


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
    if dtype == "auto":
        dtype = torch.bfloat16 if native_bf16(device) else torch.float32
    elif isinstance(dtype, str):
        if dtype not in ("bf16", "fp32"):
            raise LusegError(f"make_fast: dtype must be auto, bf16 or fp32, got {dtype!r}")
        dtype = torch.bfloat16 if dtype == "bf16" else torch.float32
    example_batch = {k: v.to(device) if isinstance(v, Tensor) else v for k, v in example_batch.items()}
    net, dropped = _without_outside_modules(model)
    net = net.eval().float()
    if channels_last not in (True, False, "auto"):
        raise LusegError(f"make_fast: channels_last must be True, False or 'auto', got {channels_last!r}")
    report = FastReport(dropped=dropped, dtype=str(dtype).removeprefix("torch."))
    if fold or inference_forms:
        _rewrite_checked(net, probe_batch(example_batch), report, fold, inference_forms)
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


def _swap_inference_forms(net: nn.Module) -> list[tuple[str, nn.Module, nn.Module]]:
    """Replace, in place, every module that offers `inference_form()` (outermost first) by that form;
    returns (path, original, form) for each, so the swap can be undone."""
    swapped: list[tuple[str, nn.Module, nn.Module]] = []
    for path, module in list(net.named_modules()):
        inside = any(path.startswith(f"{p}.") for p, _, _ in swapped)
        if not inside and callable(getattr(module, "inference_form", None)):
            form = module.inference_form()
            _replace(net, module, form)
            swapped.append((path or "<root>", module, form))
    return swapped


def _rewrite_checked(
    net: nn.Module, probe: Mapping[str, Any], report: FastReport, fold: bool, forms: bool
) -> None:
    """Fold (step 2) and swap in inference forms (step 2b) in place, in float64, and check the rewritten
    logits against the original ones on the probe crop (module doc).

    In float64 a correct rewrite changes the logits by ~1e-12 while a wrong one changes them by O(1), so
    the check is sharp even for 150-layer networks (whose fp32 re-association noise reaches ~1e-4).
    The weights are rounded to fp32 once, afterwards. A failed check undoes every rewrite.
    """
    probe64 = {
        k: v.double() if isinstance(v, Tensor) and v.is_floating_point() else v for k, v in probe.items()
    }
    net.double()
    saved, swapped = [], []
    try:
        with torch.no_grad():
            before = net(dict(probe64))["logits"]
            modules = dict(net.named_modules())
            pairs = find_fold_pairs(net, probe64) if fold else []
            saved = [
                (modules[lp], modules[lp].weight, modules[lp].bias, modules[bp], nn.Identity())
                for lp, bp in pairs
            ]
            for layer, _, _, bn, identity in saved:
                fold_into(layer, bn)
                _replace(net, bn, identity)
            swapped = _swap_inference_forms(net) if forms else []
            after = net(dict(probe64))["logits"]
    except RuntimeError as err:  # a model that cannot run in float64: leave it as it is, say why
        _undo(net, saved, swapped)
        net.float()
        report.notes.append(
            f"BatchNorm folding and inference forms skipped: the float64 check failed to run "
            f"({str(err).splitlines()[0]})"
        )
        return
    report.fold_rel_err = _rel_err(after, before)
    report.folded = len(pairs)
    report.inference_forms = [path for path, _, _ in swapped]
    if report.fold_rel_err > FOLD_RTOL:
        note = f"rewrites undone: rewritten logits differ by {report.fold_rel_err:.2e} (relative, float64)"
        warnings.warn(note, stacklevel=3)
        report.notes.append(note)
        report.folded, report.inference_forms = 0, []
        _undo(net, saved, swapped)
    net.float()


def _undo(net: nn.Module, saved: list, swapped: list) -> None:
    for _, original, form in reversed(swapped):
        _replace(net, form, original)
    for layer, weight, bias, bn, identity in saved:
        layer.weight, layer.bias = weight, bias
        _replace(net, identity, bn)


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


# --- parity -----------------------------------------------------------------------------------------------


def parity(
    reference: Callable[[Mapping[str, Any]], Mapping[str, Tensor]],
    fast: Callable[[Mapping[str, Any]], Mapping[str, Tensor]],
    batches: Iterable[Mapping[str, Any]],
    *,
    num_classes: int = NUM_CLASSES,
    ignore_index: int = IGNORE_INDEX,
) -> dict[str, Any]:
    """Argmax agreement and mIoU of `reference` (fp32 eager) vs `fast` over `batches` (issue 7 item 2).

    Returns `same_class` (fraction of all pixels, ignored ones included, with the same argmax),
    `same_class_labelled` (over pixels whose label is not `ignore_index`), `pixels`, and — when the
    batches carry `label` — `miou_reference`, `miou_fast`, `miou_delta` (fast − reference, in points of
    percent, on the two obstacle classes, DESIGN §3.2) and both confusion matrices.
    """
    same = total = same_lab = total_lab = 0
    cms = {
        "reference": ConfusionMatrix(num_classes, ignore_index),
        "fast": ConfusionMatrix(num_classes, ignore_index),
    }
    has_labels = False
    with torch.inference_mode():
        for batch in batches:
            pred_ref = reference(batch)["logits"].argmax(1).cpu()
            pred_fast = fast(batch)["logits"].argmax(1).cpu()
            agree = pred_ref == pred_fast
            same += int(agree.sum())
            total += agree.numel()
            label = batch.get("label")
            if isinstance(label, Tensor):
                has_labels = True
                valid = label.cpu() != ignore_index
                same_lab += int((agree & valid).sum())
                total_lab += int(valid.sum())
                cms["reference"].update(pred_ref, label)
                cms["fast"].update(pred_fast, label)
    if total == 0:
        raise LusegError("parity: no batches")
    out: dict[str, Any] = {"pixels": total, "same_class": same / total}
    if has_labels:
        ref, fst = cms["reference"].compute(), cms["fast"].compute()
        out.update(
            same_class_labelled=same_lab / total_lab if total_lab else float("nan"),
            miou_reference=ref["mIoU"],
            miou_fast=fst["mIoU"],
            miou_delta=100.0 * (fst["mIoU"] - ref["mIoU"]),
            confusion_reference=cms["reference"].matrix.tolist(),
            confusion_fast=cms["fast"].matrix.tolist(),
        )
    return out
