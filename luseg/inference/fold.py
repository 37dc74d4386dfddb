"""BatchNorm folding and inference forms: the exact rewrites of a network that the fast path makes.

1. **BatchNorm folding.** Every BatchNorm whose input is the output of a Conv2d, ConvTranspose2d
   (groups 1) or Linear (2-D, then BatchNorm1d) that nothing else reads is folded into that layer and
   replaced by an identity. The pairs come from running the model once on a small crop of the example
   batch and watching every torch call (`luseg.inference.trace`). A pair qualifies only when both
   modules ran exactly once and the layer's output had exactly one reader, the BatchNorm.
2. **Inference forms.** A module may offer `inference_form()`: an equivalent module that computes the
   same eval-mode function more cheaply (e.g. PotCrackSeg's decoder, `baselines.potcrackseg.
   FusedDecoderHead`, which moves its 1×1 convs from the concatenated 1/4-scale maps to the stages' own
   grids). It is swapped in after the folds.

`rewrite_checked` does both in float64 and checks the result against the unrewritten network on the
same crop (relative error ≤ `FOLD_RTOL`), else undoes them and says so; the weights are then rounded
to fp32 once.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn

from luseg.inference.trace import NORMS, trace_forward

FOLD_RTOL = 1e-8  # folded vs unfolded float64 logits: max |Δ| / max |logits| on the probe crop
PROBE_SIZE = 64  # side of the crop used to find fold pairs (structure does not depend on the size)


def probe_batch(batch: Mapping[str, Any], size: int = PROBE_SIZE) -> dict[str, Any]:
    """The first sample of `batch` with its image-like tensors (≥ 3-D) cropped to the top-left `size`×`size`."""
    return {
        k: v[:1][..., :size, :size] if isinstance(v, Tensor) and v.dim() >= 3 else v for k, v in batch.items()
    }


def find_fold_pairs(model: nn.Module, batch: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(layer path, BatchNorm path) pairs that can be folded, found on one eval forward (module doc, step 1)."""
    modules = dict(model.named_modules())
    trace = trace_forward(model, batch)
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
    return isinstance(bn, NORMS) and not bn.training and bn.running_mean is not None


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


def count_norms(model: nn.Module) -> int:
    return sum(isinstance(m, NORMS) for m in model.modules())


@dataclass
class Rewrite:
    """What `rewrite_checked` did (copied into the fast path's report)."""

    folded: int = 0  # BatchNorms folded into the preceding layer
    inference_forms: list[str] = field(default_factory=list)  # modules swapped for their inference_form()
    fold_rel_err: float | None = None  # rewritten vs original float64, max |Δ| / max |logits|, on the probe
    notes: list[str] = field(default_factory=list)


def rel_err(a: Tensor, b: Tensor) -> float:
    return float((a.double() - b.double()).abs().max() / b.double().abs().max().clamp_min(1e-12))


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


def rewrite_checked(
    net: nn.Module, probe: Mapping[str, Any], fold: bool = True, forms: bool = True
) -> Rewrite:
    """Fold (step 1) and swap in inference forms (step 2) in place, in float64, and check the rewritten
    logits against the original ones on the probe crop (module doc). Leaves `net` in fp32.

    In float64 a correct rewrite changes the logits by ~1e-12 while a wrong one changes them by O(1), so
    the check is sharp even for 150-layer networks (whose fp32 re-association noise reaches ~1e-4).
    The weights are rounded to fp32 once, afterwards. A failed check undoes every rewrite.
    """
    report = Rewrite()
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
        return report
    report.fold_rel_err = rel_err(after, before)
    report.folded = len(pairs)
    report.inference_forms = [path for path, _, _ in swapped]
    if report.fold_rel_err > FOLD_RTOL:
        note = f"rewrites undone: rewritten logits differ by {report.fold_rel_err:.2e} (relative, float64)"
        warnings.warn(note, stacklevel=3)
        report.notes.append(note)
        report.folded, report.inference_forms = 0, []
        _undo(net, saved, swapped)
    net.float()
    return report


def _undo(net: nn.Module, saved: list, swapped: list) -> None:
    for _, original, form in reversed(swapped):
        _replace(net, form, original)
    for layer, weight, bias, bn, identity in saved:
        layer.weight, layer.bias = weight, bias
        _replace(net, identity, bn)
