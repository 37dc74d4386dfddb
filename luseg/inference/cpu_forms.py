"""The forms `fast` can take on a CPU, by name, and how each is opened on a model and an example batch.

  eager_fp32       the model itself, in eval mode: the baseline, always a candidate, so the measured
                   choice (`luseg.inference.choice`) is never slower than eager
  torch_fp32_nchw  the torch fast path (`luseg.inference.fast.make_fast`: BatchNorm folded, inference
  torch_fp32_cl    forms) in fp32, NCHW or channels_last
  torch_bf16_nchw  the same with bf16 weights: a candidate only where bf16 is native (AMX-bf16 /
  torch_bf16_cl    AVX512-bf16), elsewhere every bf16 product is emulated
  ort_fp32         the exported network (`luseg.inference.onnx`) in ONNX Runtime's CPU provider, fp32
  ort_int8         the same, static int8 QDQ (`luseg.inference.onnx_int8`): a candidate only where the CPU
                   has VNNI, since without it the weights drop to 7 bits and the kernels gain nothing

`candidates(flags, bf16_native, onnxruntime)` lists the candidates of a CPU (pure, from its flags) and
why each other form is not one. `FormSet` opens forms and keeps them open together; the two memory
formats of one dtype share one folded copy, switched by `Form.activate` before each call (outside any
timing), and `keep_only` frees every other copy once the choice is made.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from torch import Tensor, nn

from luseg.errors import LusegError
from luseg.inference.fast import FastModel, make_fast
from luseg.inference.onnx_int8 import DEFAULT_FP32, VNNI_FLAGS
from luseg.inference.ort_form import ort_form

FORMS = (
    "eager_fp32",
    "torch_fp32_nchw",
    "torch_fp32_cl",
    "torch_bf16_nchw",
    "torch_bf16_cl",
    "ort_fp32",
    "ort_int8",
)
BASELINE = "eager_fp32"
Forward = Callable[[Mapping[str, Any]], Any]


def is_int8(form: str) -> bool:
    return form == "ort_int8"


def check_form(name: str, key: str = "fast form") -> str:
    """`name` if it is a form of FORMS, else a one-line error listing them."""
    if name not in FORMS:
        raise LusegError(f"{key} {name!r}: expected one of {', '.join(FORMS)}")
    return name


def candidates(
    flags: Sequence[str], bf16_native: bool, onnxruntime: bool
) -> tuple[tuple[str, ...], dict[str, str]]:
    """(the candidate forms of a CPU with these relevant flags, {other form: why it is not one})."""
    left_out: dict[str, str] = {}
    if not bf16_native:
        left_out.update(dict.fromkeys(("torch_bf16_nchw", "torch_bf16_cl"), "no native bf16 on this CPU"))
    if not onnxruntime:
        left_out.update(dict.fromkeys(("ort_fp32", "ort_int8"), "onnxruntime is not installed"))
    elif not any(f in flags for f in VNNI_FLAGS):
        left_out["ort_int8"] = "no VNNI on this CPU (int8 would need 7-bit weights and gains nothing)"
    return tuple(f for f in FORMS if f not in left_out), left_out


@dataclass
class Form:
    """One opened form: call `activate()` (untimed), then `fn(inputs)` gives {"logits": ...}."""

    name: str
    fn: Forward
    inputs: Mapping[str, Any]
    facts: dict[str, Any] = field(default_factory=dict)  # what a bench row records about it
    activate: Callable[[], None] = lambda: None

    def __call__(self) -> Any:
        return self.fn(self.inputs)


def _group(name: str) -> str:
    """Forms of one group share what they are built from (the torch forms of one dtype: one folded copy)."""
    return name.rsplit("_", 1)[0] if name.startswith("torch_") else name


class FormSet:
    """The forms of one model on one example batch, opened on demand and closed together (module doc)."""

    def __init__(
        self,
        model: nn.Module,
        batch: Mapping[str, Any],
        calibration: Sequence[Mapping[str, Any]] = (),
        int8_fp32: Sequence[str] = DEFAULT_FP32,
    ) -> None:
        self.model, self.batch = model, batch
        self.calibration, self.int8_fp32 = calibration, int8_fp32
        self._stacks: dict[str, contextlib.ExitStack] = {}
        self._built: dict[str, Any] = {}  # group -> its FastModel or OrtModel (None for eager)
        self._opened: dict[str, Form] = {}

    def __enter__(self) -> FormSet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.keep_only(None)

    def open(self, name: str) -> Form:
        """The form `name`, built once (its group's shared copy too)."""
        if name not in self._opened:
            group = _group(check_form(name))
            if group not in self._built:
                stack = contextlib.ExitStack()
                try:
                    self._built[group] = self._build(group, stack)
                except BaseException:
                    stack.close()
                    raise
                self._stacks[group] = stack
            self._opened[name] = self._form(name, self._built[group])
        return self._opened[name]

    def keep_only(self, name: str | None) -> None:
        """Close every group but that of `name` (all of them for None)."""
        keep = _group(name) if name else None
        for group in [g for g in self._stacks if g != keep]:
            self._stacks.pop(group).close()
            self._built.pop(group, None)
            self._opened = {n: f for n, f in self._opened.items() if _group(n) != group}

    def _build(self, group: str, stack: contextlib.ExitStack) -> Any:
        if group == "eager_fp32":
            was_training = self.model.training
            self.model.eval()
            stack.callback(self.model.train, was_training)
            return None
        if group.startswith("torch_"):
            return make_fast(self.model, self.batch, dtype=group.split("_")[1], channels_last=False)
        int8 = is_int8(group)
        return stack.enter_context(
            ort_form(
                self.model, self.batch, int8=int8, calibration=self.calibration, keep_fp32=self.int8_fp32
            )
        )

    def _form(self, name: str, built: Any) -> Form:
        tensors = {k: v for k, v in self.batch.items() if isinstance(v, Tensor)}
        if name == "eager_fp32":
            return Form(name, self.model, tensors)
        if isinstance(built, FastModel):
            channels_last = name.endswith("_cl")
            built.set_channels_last(channels_last)
            facts = {"fast": asdict(built.report), "channels_last": channels_last}
            return Form(
                name, built, built.inputs(self.batch), facts, lambda: built.set_channels_last(channels_last)
            )
        return Form(name, built, tensors, dict(built.facts))
