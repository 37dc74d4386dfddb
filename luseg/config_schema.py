"""The config schema: which keys a resolved config may hold, and what each accepts.

`RULES` maps every dotted key outside `model.` that the trainer, evaluator, data readers and tools read
to what it accepts. A `model.` key is known when it is a field of the options dataclass registered
with the builder of `model.name` (`luseg.models.options`), and `model_rules` derives its rule from the
field's type and bounds, so a model's keys are declared once, beside its builder, never here.
- `check_keys(cfg)`: a key that is neither is a one-line error naming it and the closest valid key
  ("unknown config key 'train.epoch' (did you mean 'train.epochs'?)"), so a typo in a YAML file or a
  `--set` override can never silently train the default.
- `check_config(cfg)`: every key of the table that the config holds has the right type, range or
  choice ("train.epochs: expected an integer >= 1, got 'abc' (str)"). No coercion: 2.5 is not an
  integer, `maybe` is not a boolean. YAML 1.1 reads `1e-3` (no dot) as a string, so a number key also
  takes a string that is a finite float.
`luseg.config.resolve` runs both, so every command refuses a bad config before it writes anything.

`check_device(name)` checks a `--device` request against what this torch can run on.
"""

from __future__ import annotations

import math
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

from luseg.data.depth import DEPTH_MODES
from luseg.errors import LusegError
from luseg.models.options import bounds_of


@dataclass(frozen=True)
class Rule:
    kind: str  # int | number | bool | str | mapping | size | any
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False  # lo itself is excluded (> instead of >=)
    choices: tuple[Any, ...] | None = None
    null: bool = False  # None (YAML null) is accepted

    def expects(self) -> str:
        if self.choices is not None:
            text = "one of " + ", ".join(str(c) for c in self.choices)
        else:
            text = {
                "int": "an integer",
                "number": "a number",
                "bool": "true or false",
                "str": "a string",
                "mapping": "a mapping",
                "size": "[height, width] (two integers >= 1)",
                "any": "any value",
            }[self.kind]
            if self.lo is not None and self.hi is not None:
                text += f" in {'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}]"
            elif self.lo is not None:
                text += f" {'>' if self.lo_open else '>='} {_num(self.lo)}"
        return text + (" or null" if self.null else "")

    def accepts(self, value: Any) -> bool:
        if value is None:
            return self.null
        if self.choices is not None:
            return any(type(value) is type(c) and value == c for c in self.choices)
        if self.kind == "any":
            return True
        if self.kind == "mapping":
            return isinstance(value, Mapping)
        if self.kind == "bool":
            return isinstance(value, bool)
        if self.kind == "str":
            return isinstance(value, str)
        if self.kind == "size":
            return (
                isinstance(value, Sequence)
                and not isinstance(value, str)
                and len(value) == 2
                and all(_is_int(v) and v >= 1 for v in value)
            )
        if self.kind == "int":
            if not _is_int(value):
                return False
            number = float(value)
        else:
            number = _as_number(value)
            if number is None:
                return False
        if self.lo is not None and (number < self.lo or (self.lo_open and number == self.lo)):
            return False
        return self.hi is None or number <= self.hi


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else str(x)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _as_number(value: Any) -> float | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        number = float(value)
    elif isinstance(value, str):
        try:
            number = float(value)
        except ValueError:
            return None
    else:
        return None
    return number if math.isfinite(number) else None


SEED_MAX = 2**32 - 1
INT1 = Rule("int", lo=1)
INT1_NULL = Rule("int", lo=1, null=True)
INT0_NULL = Rule("int", lo=0, null=True)
BOOL = Rule("bool")
POSITIVE = Rule("number", lo=0, lo_open=True)
POSITIVE_NULL = Rule("number", lo=0, lo_open=True, null=True)
FRACTION = Rule("number", lo=0, hi=1)

# Sections first: `train=5` is reported on `train`, not on `train.epochs`.
RULES: dict[str, Rule] = {
    # written by `luseg.config.resolve` and the tools, not by YAML files
    "profile": Rule("str"),
    "recipe": Rule("str"),
    "model_config": Rule("str"),
    "teacher_model": Rule(
        "str", null=True
    ),  # Stage I model config of a student (default: its registry teacher)
    "imported": Rule("mapping"),
    "teacher_run": Rule(
        "str"
    ),  # the run id of an explicit `--teacher RUN` (luseg.training.teacher)  # provenance of a published checkpoint (luseg import-weights)
    "train": Rule("mapping"),
    "eval": Rule("mapping", null=True),
    "data": Rule("mapping"),
    "model": Rule("mapping"),
    "train.optimizer": Rule("mapping", null=True),
    "train.schedule": Rule("mapping", null=True),
    "data.augment": Rule("mapping", null=True),
    # numpy's legacy seeding takes [0, 2**32) and torch's 64-bit seed needs headroom for the per-rank
    # and per-epoch offsets added to it, so a seed outside this range is refused before training starts.
    "seed": Rule("int", lo=0, hi=SEED_MAX),
    "threads": INT1_NULL,
    "train.epochs": INT1,
    "train.batch_size": INT1,
    "train.stop_after_epochs": INT0_NULL,
    "train.plateau": Rule("mapping", null=True),  # stop on flat validation mIoU (luseg.training.stopping)
    "train.plateau.window": INT1,
    "train.plateau.min_gain": Rule("number", lo=0),  # points of mIoU
    "train.plateau.min_epochs": INT0_NULL,
    "train.grad_clip": Rule("number", lo=0, null=True),  # 0 or null: no clipping
    "train.ema": Rule("mapping", null=True),  # validate / select an EMA of the weights (training.averaging)
    "train.ema.decay": Rule("number", lo=0, hi=0.99999, lo_open=True),
    "train.precision": Rule("str", choices=("fp32", "bf16", "amp")),
    "train.deterministic": BOOL,
    "train.channels_last": BOOL,
    "train.ddp_find_unused": BOOL,
    # live logging (luseg.track.live): where to, never what is trained (runs.NON_SEMANTIC)
    "train.track": Rule("mapping", null=True),
    "train.track.mlflow": Rule("str", null=True),  # an MLflow tracking URI
    "train.track.tensorboard": Rule("str", null=True),  # a TensorBoard log folder
    "train.optimizer.name": Rule("str", choices=("sgd", "adamw", "adam")),
    "train.optimizer.lr": POSITIVE,
    "train.optimizer.momentum": FRACTION,
    "train.optimizer.weight_decay": Rule("number", lo=0),
    "train.optimizer.eps": POSITIVE,
    "train.optimizer.nesterov": BOOL,
    "train.optimizer.no_decay_norm_bias": BOOL,
    "train.optimizer.betas": Rule("any"),
    "train.schedule.name": Rule("str", choices=("exponential", "poly", "constant")),
    "train.schedule.gamma": POSITIVE,
    "train.schedule.power": Rule("number", lo=0),
    "train.schedule.warmup_iters": INT0_NULL,
    "train.schedule.warmup_epochs": INT0_NULL,
    "train.schedule.warmup_ratio": FRACTION,
    "train.schedule.min_lr_ratio": FRACTION,
    "eval.batch_size": INT1_NULL,
    "eval.precision": Rule("str", choices=("fp32", "bf16", "fp16", "amp", "fast", "fast_compile"), null=True),
    "eval.test_after_train": BOOL,
    "eval.num_workers": INT0_NULL,
    "data.root": Rule("str", null=True),
    "data.dataset": Rule("str"),
    "data.augment.hflip": FRACTION,  # flip probability
    "data.augment.scale": Rule("any"),  # [lo, hi] or null, checked by luseg.data.transforms
    "data.augment.crop": Rule("any"),
    "data.augment.brightness": FRACTION,
    "data.augment.contrast": FRACTION,
    "data.size": Rule("size", null=True),
    "data.limit": INT1_NULL,
    "data.num_workers": INT0_NULL,
    "data.cache": BOOL,
    "data.depth_mode": Rule("str", choices=DEPTH_MODES, null=True),
    "data.max_range_m": POSITIVE_NULL,
    "data.near_m": POSITIVE_NULL,
    "data.depth_scale_m": POSITIVE_NULL,
    "model.name": Rule("str"),
}

FREE_FORM = ("imported",)  # mappings whose inner keys are data, not settings

_MISSING = object()


def _lookup(cfg: Mapping[str, Any], dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return _MISSING
        node = node[part]
    return node


def check_value(key: str, value: Any, rule: Rule) -> None:
    """One LusegError line naming `key` when `value` breaks `rule`."""
    if not rule.accepts(value):
        raise LusegError(f"{key}: expected {rule.expects()}, got {value!r} ({type(value).__name__})")


def check_config(cfg: Any, rules: Mapping[str, Rule] | None = None) -> None:
    """Check the keys of `rules` (default: `RULES` and the rules of the config's model) that `cfg`
    holds (module docstring); raise on the first bad one."""
    if not isinstance(cfg, Mapping):
        raise LusegError(f"config: expected a mapping, got {type(cfg).__name__}")
    if rules is None:
        model = cfg.get("model")
        rules = {**RULES, **model_rules(model.get("name") if isinstance(model, Mapping) else None)}
    for key, rule in rules.items():
        value = _lookup(cfg, key)
        if value is not _MISSING:
            check_value(key, value, rule)


# What every config that training writes into a run folder holds (`luseg.config.resolve` sets the
# names, every recipe the seed and epochs). config.yaml is written with sorted keys, so a file cut
# short loses its last sections first: `train` and the names above it are what give a cut away.
RUN_KEYS = ("model.name", "model_config", "profile", "recipe", "seed", "train.epochs")


def check_run_config(cfg: Mapping[str, Any]) -> None:
    """A run folder's stored config: every `RUN_KEYS` entry present, no unknown key outside `model.`,
    every value valid.
    One LusegError line for the first fault (the caller adds the file name)."""
    absent = [key for key in RUN_KEYS if _lookup(cfg, key) is _MISSING]
    if absent:
        raise LusegError(
            f"not a complete run config (no {', '.join(map(repr, absent))}): the file is cut short or "
            "was not written by luseg train"
        )
    # Model keys are left to the model's builder: a run stays readable by the report and the viewer
    # after a builder drops an argument, and `build_model` names any key it cannot take.
    check_keys({**cfg, "model": {"name": cfg["model"]["name"]}})
    check_config(cfg)


def _leaf_keys(cfg: Mapping[str, Any], prefix: str = "") -> list[str]:
    out = []
    for key, value in cfg.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping) and value and dotted not in FREE_FORM:
            out.extend(_leaf_keys(value, f"{dotted}."))
        else:
            out.append(dotted)
    return out


def model_keys(name: Any) -> set[str] | None:
    """`model.<option>` for every option the registered builder of `name` declares (None: unknown model)."""
    from luseg.models.registry import known_model, option_keys

    info = known_model(str(name))
    return None if info is None else {"model.name", *(f"model.{a}" for a in option_keys(info))}


def closest_key(key: str, known: Sequence[str]) -> str | None:
    """The valid key a typo most likely meant: same last part first (`backbone` -> `model.backbone`), then by spelling."""
    import difflib

    leaf = key.rsplit(".", 1)[-1]
    same_leaf = [k for k in known if k.rsplit(".", 1)[-1] == leaf]
    if same_leaf:
        return same_leaf[0]
    match = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if match:
        return match[0]
    leaves = {k.rsplit(".", 1)[-1]: k for k in known}
    match = difflib.get_close_matches(leaf, list(leaves), n=1, cutoff=0.75)
    return leaves[match[0]] if match else None


# Keys every segmentation model takes by contract, checked even for a model registered without an
# options dataclass (a user's quick experiment, a test's tiny network).
CONTRACT_MODEL_RULES = {"model.num_classes": INT1}


def model_rules(name: Any) -> dict[str, Rule]:
    """`model.<field>` -> its rule, for every field of the options dataclass of model `name` (for an
    unknown model or one without a dataclass, only the contract's keys: its builder checks the rest)."""
    from luseg.models.registry import known_model

    info = known_model(str(name)) if name is not None else None
    if info is None or info.options is None:
        return dict(CONTRACT_MODEL_RULES)
    hints = typing.get_type_hints(info.options)
    return {f"model.{f.name}": _field_rule(hints[f.name], bounds_of(f)) for f in fields(info.options)}


_KINDS = {int: "int", float: "number", bool: "bool", str: "str"}


def _field_rule(hint: Any, bounds: Any) -> Rule:
    """The rule of an options field: its type (X | None accepts null; Literal gives the choices; a
    mapping type is a mapping; anything else is checked by the builder) and its `option(...)` bounds."""
    args = (
        typing.get_args(hint)
        if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union
        else (hint,)
    )
    null = type(None) in args
    rest = [a for a in args if a is not type(None)]
    kind, choices = "any", bounds.choices
    if len(rest) == 1:
        one = rest[0]
        if typing.get_origin(one) is typing.Literal:
            kind, choices = "str", typing.get_args(one)
        elif one in _KINDS:
            kind = _KINDS[one]
        elif (typing.get_origin(one) or one) in (Mapping, dict):
            kind = "mapping"
    return Rule(kind, lo=bounds.lo, hi=bounds.hi, lo_open=bounds.lo_open, choices=choices, null=null)


def check_keys(cfg: Mapping[str, Any], rules: Mapping[str, Rule] = RULES) -> None:
    """Refuse, in one line, the first key of `cfg` that no rule and no model builder defines."""
    model = cfg.get("model") if isinstance(cfg.get("model"), Mapping) else {}
    allowed = model_keys(model.get("name"))  # None: an unregistered model, named by build_model instead
    known = sorted({k for k in rules if not k.startswith("model.")} | (allowed or set()))
    for key in _leaf_keys(cfg):
        if key.startswith("model.") and (allowed is None or key in allowed):
            continue
        if key in rules and not key.startswith("model."):
            continue
        hint = closest_key(key, known)
        where = f" of model {model.get('name')!r}" if key.startswith("model.") else ""
        raise LusegError(
            f"unknown config key {key!r}{where}" + (f" (did you mean {hint!r}?)" if hint else "")
        )


def check_device(requested: str | None) -> None:
    """Refuse, in one line, a device this torch cannot use (`cuda` without CUDA, `cuda:3` of 1 GPU, `tpu`)."""
    import torch

    if requested in (None, "", "auto"):
        return
    try:
        device = torch.device(requested)
    except (RuntimeError, TypeError, ValueError):
        raise LusegError(f"--device {requested}: unknown device (expected cpu, cuda or cuda:N)") from None
    if device.type == "cpu":
        return
    if device.type == "cuda":
        if not torch.cuda.is_available():
            why = "this torch is built without CUDA" if torch.version.cuda is None else "no GPU is visible"
            raise LusegError(
                f"--device {requested}: CUDA is not available ({why}, torch {torch.__version__})"
            )
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise LusegError(f"--device {requested}: there {'is' if count == 1 else 'are'} {count} GPU(s)")
        return
    if device.type == "mps" and torch.backends.mps.is_available():
        return
    usable = "cpu, cuda" if torch.cuda.is_available() else "cpu"
    raise LusegError(f"--device {requested}: this torch cannot run on {device.type} (usable: {usable})")
