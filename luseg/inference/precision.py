"""The one list of precisions: every way this project computes a model's numbers, and where each is offered.

A precision is either an *eager* form (the model as built, optionally under autocast and/or in
channels_last) or an *inference form* through the fast path (`luseg.inference.fast.make_fast`: BatchNorm
folded, bf16 weights where native, optionally compiled or replayed as a CUDA graph). `PRECISIONS` says
for each name which devices run it and where it is offered: `luseg bench` (all forms), `luseg evaluate`
/ `predict`, and training (`train.precision`; `amp` is fp16 autocast with a gradient scaler).

On a CPU, `luseg bench`'s `fast` (and `--parity`) take the form `luseg.inference.choice` measured for
this machine, model and input size: the fastest of eager fp32, the folded torch path (NCHW or
channels_last), ONNX Runtime fp32, ONNX Runtime int8 (VNNI only) and bf16 (native only) that meets the
parity targets, so it is never slower than eager; the choice is cached. `luseg evaluate --precision fast`
stays on the torch fast path (`fast_inference`: folded, bf16 where native, else fp32, the faster memory
format): the same arithmetic as `fast_fp32`/bf16, no timing of other forms during an evaluation and no
int8 calibration frames. `int8_reference` is the int8 model a VNNI CPU runs, computed in reference
arithmetic (`ort_form`): its answers on any CPU, for `--parity` only, never timed.

`lookup` turns a name into its record with a one-line error listing the valid names; `autocast` gives
the autocast context of an eager form; `prepared` turns a model and a batch into the forward function of
any form (what `luseg bench` times).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import Tensor, nn

from luseg.errors import LusegError
from luseg.inference import choice
from luseg.inference import ort_form as ort
from luseg.inference.fast import CudaGraphModel, make_fast

USES = ("bench", "evaluate", "train")


@dataclass(frozen=True)
class Precision:
    """One precision: its name, `--help` text, devices, where it is offered and how it computes."""

    name: str
    help: str
    devices: tuple[str, ...] = ("cpu", "cuda")
    bench: bool = True  # offered by `luseg bench`
    evaluate: bool = False  # offered by `luseg evaluate` / `luseg predict`
    train: bool = False  # offered as `train.precision`
    autocast: torch.dtype | None = None  # eager forms: the autocast dtype (None: no autocast)
    channels_last: bool = False  # eager forms: model and inputs in channels_last (the fast path times both)
    tf32: bool = True  # CUDA: TF32 convolutions and matmuls allowed while benchmarked
    fast: str | None = None  # inference form: the fast path with this `make_fast` dtype ("fp32", "auto")
    compile: bool = False  # inference form + torch.compile
    cuda_graph: bool = False  # inference form replayed as one CUDA graph
    grad_scaler: bool = False  # training: scale the loss (fp16 gradients underflow)
    onnx: bool = False  # exported to ONNX and run in ONNX Runtime (what a deployment runs; CPU only)
    int8: bool = False  # ONNX Runtime static int8 (QDQ), calibrated on the frames given
    reference: bool = False  # int8 answers in reference arithmetic (ort_form): for --parity, never timed


CUDA = ("cuda",)
# fmt: off
_TABLE = (
    Precision("fp32", "eager fp32, NCHW (CUDA: TF32 off)", evaluate=True, train=True, tf32=False),
    Precision("fp32_cl", "eager fp32, channels_last", channels_last=True, tf32=False),
    Precision("tf32", "eager, TF32 convolutions and matmuls", devices=CUDA),
    Precision("bf16", "eager under bf16 autocast, NCHW", evaluate=True, train=True, autocast=torch.bfloat16),
    Precision("fp16", "eager under fp16 autocast", devices=CUDA, bench=False, evaluate=True,
              autocast=torch.float16),
    Precision("amp", "fp16 autocast with a gradient scaler (the training name of fp16)", devices=CUDA,
              bench=False, train=True, autocast=torch.float16, grad_scaler=True),
    Precision("fast_fp32", "fast path in fp32 (BatchNorm folded, faster memory format)", fast="fp32"),
    Precision("fast", "CPU: the fastest form that keeps parity, measured once per machine, model and size, "
              "cached (evaluate: the torch fast path); CUDA: fast path, bf16 where native",
              evaluate=True, fast="auto"),
    Precision("fast_compile", "torch fast path (bf16 where native) + torch.compile (inductor)", evaluate=True,
              fast="auto", compile=True),
    Precision("cuda_graphs", "fast replayed as one CUDA graph", devices=CUDA, fast="auto", cuda_graph=True),
    Precision("onnxruntime", "exported to ONNX (luseg export), run by ONNX Runtime's CPU provider, fp32",
              devices=("cpu",), onnx=True),
    Precision("onnxruntime_int8", "onnxruntime with static int8 (QDQ) calibrated on the timed batch",
              devices=("cpu",), onnx=True, int8=True),
    Precision("int8_reference", "the int8 model a VNNI CPU runs (8-bit weights) in reference arithmetic "
              "(QDQ unfused): its answers on any CPU, --parity only", devices=("cpu",), onnx=True, int8=True,
              reference=True),
)
# fmt: on
PRECISIONS: dict[str, Precision] = {p.name: p for p in _TABLE}


def names(*uses: str, device: torch.device | str | None = None) -> tuple[str, ...]:
    """The precisions offered by any of `uses` (all when none is given), that run on `device` if given."""
    unknown = set(uses) - set(USES)
    if unknown:
        raise ValueError(f"precision uses {sorted(unknown)}: expected {', '.join(USES)}")
    kind = torch.device(device).type if device is not None else None
    return tuple(
        p.name
        for p in PRECISIONS.values()
        if (not uses or any(getattr(p, use) for use in uses)) and (kind is None or kind in p.devices)
    )


def lookup(
    name: str, *uses: str, device: torch.device | str | None = None, key: str = "precision"
) -> Precision:
    """The record of `name`, offered by one of `uses` (any, when none is given) and runnable on `device`.

    Errors are one line naming `key` (the flag or config key) and the valid names."""
    if name not in names(*uses):
        raise LusegError(f"{key} {name!r}: expected one of {', '.join(names(*uses))}")
    p = PRECISIONS[name]
    if device is not None and torch.device(device).type not in p.devices:
        kind = torch.device(device).type
        need = "a CUDA device" if p.devices == ("cuda",) else f"device {' or '.join(p.devices)}"
        usable = ", ".join(names(*uses, device=kind))
        raise LusegError(f"{key} {name} needs {need}; on {kind} use one of {usable}")
    return p


def autocast(device: torch.device, precision: str | Precision) -> contextlib.AbstractContextManager:
    """The autocast context of an eager precision on `device` (a null context where it has none)."""
    p = lookup(precision if isinstance(precision, str) else precision.name, device=device)
    if p.autocast is None:
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=p.autocast)


@contextlib.contextmanager
def cuda_flags(precision: Precision, device: torch.device) -> Iterator[None]:
    """TF32 as the precision says; cudnn autotuning for the inference forms (fixed shapes). CUDA only."""
    if device.type != "cuda":
        yield
        return
    old = (
        torch.backends.cuda.matmul.allow_tf32,
        torch.backends.cudnn.allow_tf32,
        torch.backends.cudnn.benchmark,
    )
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = precision.tf32
    torch.backends.cudnn.benchmark = precision.fast is not None
    try:
        yield
    finally:
        (
            torch.backends.cuda.matmul.allow_tf32,
            torch.backends.cudnn.allow_tf32,
            torch.backends.cudnn.benchmark,
        ) = old


def channels_last_batch(batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """`batch` with its 4-D tensors in channels_last."""
    return {
        k: v.contiguous(memory_format=torch.channels_last) if v.dim() == 4 else v for k, v in batch.items()
    }


Forward = Callable[[Mapping[str, Any]], Any]


def chooses_cpu_form(p: Precision, device: torch.device) -> bool:
    """Whether `p` on `device` takes the measured choice of `luseg.inference.choice` (`fast` on a CPU)."""
    return p.fast == "auto" and not p.compile and device.type == "cpu"


def may_run_int8(p: Precision, device: torch.device, fast_form: str | None = None) -> bool:
    """Whether `p` on `device` may run an ONNX Runtime int8 form (its caller then gives calibration frames)."""
    return p.int8 or (chooses_cpu_form(p, device) and choice.may_take_int8(fast_form))


@contextlib.contextmanager
def prepared(
    precision: str | Precision,
    model: nn.Module,
    batch: dict[str, Tensor],
    device: torch.device,
    calibration: Sequence[Mapping[str, Any]] = (),
    int8_fp32: Sequence[str] = ort.DEFAULT_FP32,
    model_id: str | None = None,
    fast_form: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> Iterator[tuple[Forward, dict[str, Tensor], dict[str, Any]]]:
    """(forward function, `batch` prepared for it, facts for a bench row) of `model` in `precision`.

    Eager forms run `model` itself (moved to channels_last for the block where the form says so); an
    inference form builds the fast path on `batch` and reports what it did (`fast`, `channels_last`).
    `fast` on a CPU takes the form `luseg.inference.choice.fast_on_cpu` measured or cached for `model_id`
    (the cache key's model; default its parameter shapes) at `batch`'s shapes, and says which
    (`fast_form`, `fast_form_why`, `fast_choice`); `fast_form` is auto, measure or a form name (default:
    LUSEG_FAST_FORM, else auto); `progress` hears a line before it measures. The ONNX Runtime forms
    calibrate int8 on `calibration` (training frames), or on `batch` itself when none are given (enough
    for timing, not for parity), with the parts named by `int8_fp32` left in fp32
    (`luseg.inference.onnx_int8.FP32_PARTS`).
    Everything done to `model` and to the CUDA flags is undone on exit."""
    p = precision if isinstance(precision, Precision) else lookup(precision, device=device)
    if chooses_cpu_form(p, device):
        with choice.fast_on_cpu(
            model, batch, calibration=calibration, int8_fp32=int8_fp32, model_id=model_id, mode=fast_form,
            progress=progress,
        ) as prepared_form:  # fmt: skip
            yield prepared_form
        return
    if p.onnx:  # ONNX Runtime; int8 calibrated on `calibration`, else `batch` (timing only)
        with ort.ort_form(
            model, batch, int8=p.int8, calibration=calibration, reference=p.reference, keep_fp32=int8_fp32
        ) as session:
            yield session, batch, dict(session.facts)
        return
    with cuda_flags(p, device):
        if p.fast is not None:
            fast = make_fast(model, batch, dtype=p.fast, compile=p.compile)
            fn = CudaGraphModel(fast, fast.inputs(batch)) if p.cuda_graph else fast
            yield fn, fast.inputs(batch), {"fast": asdict(fast.report), "channels_last": fast.channels_last}
            return
        if p.autocast is None:
            fn = model
        else:

            def fn(b: Mapping[str, Any]) -> Any:
                with autocast(device, p):
                    return model(b)

        if not p.channels_last:
            yield fn, batch, {}
            return
        model.to(memory_format=torch.channels_last)
        try:
            yield fn, channels_last_batch(batch), {}
        finally:
            model.to(memory_format=torch.contiguous_format)
