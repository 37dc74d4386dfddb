"""How close an inference form's answers must be to eager fp32: the parity targets, and argmax agreement.

`PARITY_TARGETS` hold for every fp32 or bf16 form of the fast path, `INT8_PARITY_TARGETS` (looser) for
the ONNX Runtime int8 forms. `same_class` is the first target's measure on one pair of logits. The
second target, the mIoU change, needs labels; `luseg bench --parity RUN` checks both on a run's split
(`luseg.benchmark.parity`), the measured choice of `fast` checks `same_class` on its example batch
(`luseg.inference.choice`), which carries no labels.
"""

from __future__ import annotations

from torch import Tensor

PARITY_TARGETS = {"same_class": 0.995, "miou_delta_points": 0.2}  # the fast path vs fp32 eager
INT8_PARITY_TARGETS = {"same_class": 0.99, "miou_delta_points": 0.5}  # int8 forms: looser


def targets_for(int8: bool) -> dict[str, float]:
    """The parity targets of a form: the int8 ones for an int8 form, else the fast path's."""
    return dict(INT8_PARITY_TARGETS if int8 else PARITY_TARGETS)


def same_class(reference: Tensor, logits: Tensor) -> float:
    """Fraction of pixels where `logits` [B,C,H,W] and `reference` give the same argmax class."""
    if reference.shape != logits.shape:
        raise ValueError(f"same_class: logits {list(logits.shape)} vs reference {list(reference.shape)}")
    agree = reference.argmax(1) == logits.argmax(1)
    return int(agree.sum()) / agree.numel()  # a ratio of counts: exact at the targets' edges
