"""`fast` on a CPU: the candidate forms measured once per machine, model and input size, the fastest kept.

Which form is fastest depends on the CPU, the model and the size more than flags can tell (on an
AVX2-only Zen 3, the folded torch path ran slower than eager at 480x640 while ONNX Runtime fp32 ran
faster), so `fast_on_cpu` measures instead of guessing:

1. **Candidates** (`luseg.inference.cpu_forms.candidates`): eager fp32 itself, the folded torch path in
   both memory formats, ONNX Runtime fp32, ONNX Runtime int8 only where there is VNNI, bf16 only where
   native. A form that fails to build is left out, with its one-line reason.
2. **Parity**: each candidate's first forward on the example batch (also its warm-up) is compared with
   eager fp32's; one with fewer pixels of the same class than its target (`luseg.inference.agreement`:
   99.5 %, int8 99 %) is left out. The batch has no labels, so the mIoU target is `--parity`'s to check.
3. **Timing**: the survivors round-robin, one forward each per round, the order rotated every round,
   so that a busy machine slows them alike (`round_robin`): at least `MIN_ROUNDS` rounds, then more
   until the fastest one's slowest forward beats every other's fastest, at most `MAX_ROUNDS` rounds and
   about `BUDGET_S` seconds of timing after the minimum.
4. **Pick**: the lowest median (`pick`). Eager is a candidate, so the choice is never slower than eager
   by its own measurement; a tie keeps the earlier form of `FORMS`.
5. **Cache** (`luseg.inference.choice_cache`): the choice, with every candidate's median and spread, is
   stored under its key, and the next call with the same key reuses it without timing ("cached").

`LUSEG_FAST_FORM` (or `luseg bench --fast-form`) changes this: `auto` (the default) is the above,
`measure` measures again and replaces the stored choice, a form name uses that form ("forced").
Cost, measured on the AVX2-only Zen 3 (2 threads, a busy machine) for LuSeg at 480x640: see README.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import statistics
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch
from torch import nn

from luseg.errors import LusegError
from luseg.hardware import cpu_features, native_bf16
from luseg.inference import choice_cache as cache
from luseg.inference.agreement import same_class, targets_for
from luseg.inference.cpu_forms import BASELINE, FORMS, Form, FormSet, candidates, is_int8
from luseg.inference.onnx_int8 import DEFAULT_FP32

ENV_FORM = "LUSEG_FAST_FORM"
MODES = ("auto", "measure")
MIN_ROUNDS, MAX_ROUNDS, BUDGET_S = 3, 7, 120.0


@dataclass
class Choice:
    """The form `fast` takes, why, and what was measured to pick it (JSON-able: the row's `fast_choice`)."""

    form: str
    why: str  # "measured", "cached" (measured before, same key) or "forced" (a form named by the user)
    median_ms: dict[str, float] = field(default_factory=dict)  # per timed candidate
    spread_ms: dict[str, list[float]] = field(default_factory=dict)  # per timed candidate: [min, max]
    rounds: int = 0
    same_class: dict[str, float] = field(default_factory=dict)  # per candidate checked against eager
    excluded: dict[str, str] = field(default_factory=dict)  # candidate -> why it was not timed
    not_candidates: dict[str, str] = field(default_factory=dict)  # form -> why this CPU does not try it
    cpu_flags: list[str] = field(default_factory=list)
    cost_s: float = 0.0  # building, checking and timing every candidate
    measured_at: str = ""


def mode_of(mode: str | None) -> str:
    """The mode asked for (argument, else LUSEG_FAST_FORM, else auto), checked in one line."""
    mode = mode or os.environ.get(ENV_FORM) or "auto"
    if mode not in MODES and mode not in FORMS:
        raise LusegError(
            f"fast form {mode!r} (--fast-form / {ENV_FORM}): expected {', '.join(MODES + FORMS)}"
        )
    return mode


def round_robin(
    calls: Mapping[str, Form],
    *,
    min_rounds: int = MIN_ROUNDS,
    max_rounds: int = MAX_ROUNDS,
    budget_s: float = BUDGET_S,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, list[float]]:
    """Milliseconds of each call per round, interleaved (module doc, step 3)."""
    names = list(calls)
    times: dict[str, list[float]] = {n: [] for n in names}
    start = clock()
    for r in range(max_rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            calls[name].activate()
            t0 = clock()
            calls[name]()
            times[name].append(1e3 * (clock() - t0))
        if r + 1 >= min_rounds and (separated(times) or clock() - start > budget_s):
            break
    return times


def separated(times: Mapping[str, Sequence[float]]) -> bool:
    """Whether the fastest form by median has its slowest time below every other form's fastest."""
    best = pick(times)
    return all(max(times[best]) < min(t) for n, t in times.items() if n != best)


def pick(times: Mapping[str, Sequence[float]]) -> str:
    """The form with the lowest median; a tie keeps the earlier form of FORMS."""
    return min(times, key=lambda n: (statistics.median(times[n]), FORMS.index(n)))


def check_parity(forms: Mapping[str, Form]) -> tuple[dict[str, Form], dict[str, float], dict[str, str]]:
    """(forms meeting their same-class target against eager, the agreement of each, why each other failed)."""
    reference = forms[BASELINE]()["logits"].float()
    kept, agreement, failed = {BASELINE: forms[BASELINE]}, {BASELINE: 1.0}, {}
    for name, form in forms.items():
        if name == BASELINE:
            continue
        form.activate()
        agreement[name] = same_class(reference, form()["logits"].float())
        goal = targets_for(is_int8(name))["same_class"]
        if agreement[name] >= goal:
            kept[name] = form
        else:
            failed[name] = f"parity: same class {100 * agreement[name]:.3f} % < {100 * goal:g} %"
    return kept, agreement, failed


def _open_all(forms: FormSet, names: Sequence[str]) -> tuple[dict[str, Form], dict[str, str]]:
    """The candidates that build, and a one-line reason for each that does not (eager always builds)."""
    opened, failed = {}, {}
    for name in names:
        try:
            opened[name] = forms.open(name)
        except Exception as err:  # an export or a kernel this form lacks: the others are still candidates
            if name == BASELINE:
                raise
            failed[name] = f"build failed: {' '.join(str(err).split())[:200]}"
    return opened, failed


def measure(forms: FormSet, names: Sequence[str], **timing: Any) -> Choice:
    """Build, check and time the candidate forms `names` (module doc, steps 1-4)."""
    start = time.perf_counter()
    opened, excluded = _open_all(forms, names)
    with torch.inference_mode():
        kept, agreement, failed = check_parity(opened)
        times = round_robin(kept, **timing)
    best = pick(times)
    return Choice(
        form=best,
        why="measured",
        median_ms={n: statistics.median(t) for n, t in times.items()},
        spread_ms={n: [min(t), max(t)] for n, t in times.items()},
        rounds=len(times[best]),
        same_class=agreement,
        excluded={**excluded, **failed},
        cost_s=time.perf_counter() - start,
        measured_at=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
    )


def this_cpu_candidates() -> tuple[tuple[str, ...], dict[str, str]]:
    return candidates(cpu_features(), native_bf16("cpu"), cache.onnxruntime_version() is not None)


def decide(
    forms: FormSet,
    key: Mapping[str, Any],
    mode: str,
    path: Path,
    progress: Callable[[str], None] | None = None,
    **timing: Any,
) -> Choice:
    """The choice for `key` under `mode`: forced, stored at `path`, or measured now (and then stored);
    `progress` hears one line before a measurement starts."""
    if mode in FORMS:
        return Choice(mode, "forced", cpu_flags=cpu_features())
    stored = cache.load(path, key) if mode == "auto" else None
    if stored is not None and stored.get("form") in FORMS:
        known = {f.name for f in fields(Choice)}
        return Choice(**{**{k: v for k, v in stored.items() if k in known}, "why": "cached"})
    names, left_out = this_cpu_candidates()
    if progress:
        progress(
            f"  fast: measuring {', '.join(names)} (once for this machine, model and size; cache {path})"
        )
    choice = measure(forms, names, **timing)
    choice.not_candidates, choice.cpu_flags = left_out, cpu_features()
    cache.store(path, key, asdict(choice))
    return choice


@contextlib.contextmanager
def fast_on_cpu(
    model: nn.Module,
    batch: Mapping[str, Any],
    *,
    calibration: Sequence[Mapping[str, Any]] = (),
    int8_fp32: Sequence[str] = DEFAULT_FP32,
    model_id: str | None = None,
    mode: str | None = None,
    progress: Callable[[str], None] | None = None,
    **timing: Any,
) -> Iterator[tuple[Any, Mapping[str, Any], dict[str, Any]]]:
    """(forward, inputs, facts) of the form `fast` takes for `model` on `batch` (module doc).

    `model_id` names the model in the cache key (default: its class and parameter shapes); `mode`:
    auto, measure or a form name (default: LUSEG_FAST_FORM, else auto); `progress` hears a line before a
    measurement; `timing`: `round_robin`'s limits.
    The facts are the chosen form's own plus `fast_form`, `fast_form_why` and `fast_choice`."""
    mode = mode_of(mode)
    path = cache.cache_path()
    key = cache.cache_key(model_id or cache.structure_id(model), batch)
    with FormSet(model, batch, calibration, int8_fp32) as forms:
        choice = decide(forms, key, mode, path, progress, **timing)
        try:
            form = forms.open(choice.form)
        except LusegError as err:
            raise LusegError(f"fast form {choice.form} ({choice.why}): {err}") from None
        forms.keep_only(choice.form)
        form.activate()
        record = {**asdict(choice), "cache": str(path), "key": key}
        facts = {**form.facts, "fast_form": choice.form, "fast_form_why": choice.why, "fast_choice": record}
        yield form.fn, form.inputs, facts


def may_take_int8(mode: str | None = None) -> bool:
    """Whether `fast` on this CPU may take the int8 form (its caller then gives calibration frames)."""
    mode = mode_of(mode)
    return is_int8(mode) or (mode in MODES and "ort_int8" in this_cpu_candidates()[0])
