"""`luseg bench --parity RUN`: does the fast inference path give a trained run's answers?

`parity(reference, fast, batches)` measures what the parity targets need: the fraction of pixels
with the same argmax class and the mIoU of each against the labels (luseg.metrics). `run_parity`
applies it to fp32 eager and a form as `luseg bench` builds it on every image of a run's split, and
checks the targets of `luseg.inference.agreement` (the int8 ones where the form is int8). `fast` on a
CPU takes its measured form there too, chosen at the split's input size and batch.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from luseg import IGNORE_INDEX, NUM_CLASSES
from luseg.benchmark.measure import measured_on, timestamp
from luseg.data import build_dataset, make_loader
from luseg.data.loader import evenly_spaced_batches
from luseg.distributed import pick_device
from luseg.errors import LusegError
from luseg.evaluation.evaluate import load_run_model
from luseg.inference.agreement import targets_for
from luseg.inference.cpu_forms import is_int8
from luseg.inference.onnx_int8 import DEFAULT_FP32
from luseg.inference.precision import lookup, may_run_int8, prepared
from luseg.metrics import ConfusionMatrix
from luseg.runs import Run


def parity(
    reference: Callable[[Mapping[str, Any]], Mapping[str, Tensor]],
    fast: Callable[[Mapping[str, Any]], Mapping[str, Tensor]],
    batches: Iterable[Mapping[str, Any]],
    *,
    num_classes: int = NUM_CLASSES,
    ignore_index: int = IGNORE_INDEX,
) -> dict[str, Any]:
    """Argmax agreement and mIoU of `reference` (fp32 eager) vs `fast` over `batches`.

    Returns `same_class` (fraction of all pixels, ignored ones included, with the same argmax),
    `same_class_labelled` (over pixels whose label is not `ignore_index`), `pixels`, and — when the
    batches carry `label` — `miou_reference`, `miou_fast`, `miou_delta` (fast − reference, in points of
    percent, on the two obstacle classes) and both confusion matrices.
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


def _calibration_frames(data_cfg: Mapping[str, Any], n: int) -> list[dict[str, Any]]:
    """`n` evenly spaced training frames, one per batch: the int8 forms' activation ranges (never test frames)."""
    return evenly_spaced_batches(build_dataset(data_cfg, "train", train=False), n)


def run_parity(
    run_dir: str | Path,
    split: str = "test",
    checkpoint: str = "best",
    device: str = "cpu",
    batch_size: int | None = None,
    limit: int | None = None,
    data_root: str | None = None,
    precision: str = "fast",
    calibration_frames: int = 16,
    int8_fp32: Sequence[str] = DEFAULT_FP32,
    fast_form: str | None = None,
) -> dict[str, Any]:
    """fp32 eager vs `precision` (as `luseg bench` builds it) on every image of a trained run's `split`."""
    dev = pick_device(device)
    run = Run(run_dir)
    model, cfg, _ = load_run_model(run, checkpoint, dev)
    model.eval()
    data_cfg = {**cfg["data"], **({"limit": limit} if limit is not None else {})}
    data_cfg.update({"root": data_root} if data_root is not None else {})
    dataset = build_dataset(data_cfg, split, train=False)
    bs = batch_size or int((cfg.get("eval") or {}).get("batch_size") or 1)
    loader = make_loader(dataset, bs, train=False, seed=0)
    form = lookup(precision, "bench", device=dev)
    may_int8 = may_run_int8(form, dev, fast_form)
    calibration = _calibration_frames({**data_cfg, "limit": None}, calibration_frames) if may_int8 else ()

    def reference(batch: Mapping[str, Any]) -> Mapping[str, Tensor]:
        return model({k: v.to(dev) for k, v in batch.items() if isinstance(v, Tensor)})

    example = next(iter(loader))
    with prepared(form, model, example, dev, calibration, int8_fp32, fast_form=fast_form) as (fast, _, facts):
        result = parity(reference, fast, loader)
    int8 = form.int8 or is_int8(facts.get("fast_form", ""))
    targets = targets_for(int8)
    same_ok = result["same_class"] >= targets["same_class"]
    miou_ok = abs(result.get("miou_delta", float("nan"))) <= targets["miou_delta_points"]
    return {
        "run": str(run.path),
        "split": split,
        "checkpoint": checkpoint,
        "precision": precision,
        "images": len(dataset),
        **result,
        "targets": targets,
        "targets_met": bool(same_ok and miou_ok),
        **facts,
        "hardware": measured_on(dev),
        "date": timestamp(),
    }


def format_parity(r: Mapping[str, Any]) -> str:
    line = f"parity {r['run']} ({r['split']}, {r['images']} images): same class {100 * r['same_class']:.3f} % of {r['pixels']} px"
    if "miou_fast" in r:
        line += (
            f"; mIoU fp32 {100 * r['miou_reference']:.2f}, {r['precision']} {100 * r['miou_fast']:.2f} "
            f"(delta {r['miou_delta']:+.2f} points)"
        )
    goal = r["targets"]
    line += f"; targets (>= {100 * goal['same_class']:g} %, |delta| <= {goal['miou_delta_points']:g}): "
    line += "met" if r["targets_met"] else "NOT met"
    if r.get("fast_form"):
        line += f"\nfast form: {r['fast_form']} ({r['fast_form_why']})"
    if r.get("onnxruntime"):
        int8 = r.get("int8") or {}
        line += f"\nONNX Runtime {r['onnxruntime']}" + (
            ", int8 QDQ calibrated on training frames" if int8 else ""
        )
        if int8:
            bits = 7 if int8.get("reduce_range") else 8
            kept = ", ".join(int8.get("fp32_parts") or ["nothing"])
            line += f", {bits}-bit weights, fp32 kept for {kept} ({int8.get('fp32_nodes', 0)} nodes)"
            line += f", arithmetic: {int8.get('arithmetic', 'ONNX Runtime int8 kernels')}"
    fast = r.get("fast")
    if fast:
        forms = (
            f", inference form of {', '.join(fast['inference_forms'])}" if fast.get("inference_forms") else ""
        )
        line += f"\nfast path: {fast['folded']} BN folded, {fast['norms_left']} left, {fast['dtype']}{forms}"
    return line
