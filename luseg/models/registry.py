"""The model registry (timm style): `@register_model(name, label=..., order=..., teacher=...)`,
`build_model(cfg)`, `list_models()`, `model_info(name)`, `options_of(model_cfg)`.

A model config is a mapping with `name` plus the keyword arguments of the registered builder, e.g.
`{"name": "luseg", "encoder_depth": 152}`; the builder declares them, with types and defaults, in its
options dataclass (`options=`, see `luseg.models.options`). The metadata a table, the viewer and the trainer need lives
beside the builder, as timm keeps `default_cfg` beside each model:
  label    how tables and the viewer name the model ("LuSeg");
  order    its place in the paper's table order (lower first; unordered models follow, by label);
  teacher  for a Stage II student, the model config (`experiments/models/<teacher>.yaml`) whose trained
           best.pt is its frozen teacher; the trainer trains or reuses that run;
  reference  how the authors' released checkpoint maps onto the model (a `luseg.nn.weights.
           ReferenceCheckpoint`, whose `filter` is timm's `checkpoint_filter_fn`), for `luseg
           import-weights`; None where nothing was released.
On first use the registry imports every module of the packages in `MODEL_PACKAGES` — LuSeg's own
`luseg.models` and the `baselines` plug-in — so `luseg` never imports the baselines by name, and a new
fusion variant is one module dropped into either package (plus its YAML in experiments/models/ and a
sweep row), with no list to edit.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from torch import nn

from luseg.errors import LusegError
from luseg.models.options import option_names, read_options
from luseg.nn.weights import ReferenceCheckpoint
from luseg.plugins import import_optional

MODEL_PACKAGES = ("luseg.models", "baselines")
UNORDERED = 1000  # the `order` of a model registered without one: after the paper's models


@dataclass(frozen=True)
class ModelInfo:
    name: str
    builder: Callable[..., nn.Module]
    label: str
    order: int = UNORDERED
    teacher: str | None = None
    reference: ReferenceCheckpoint | None = None
    options: type | None = None  # the builder's options dataclass (luseg.models.options)

    @property
    def module(self) -> str:
        return self.builder.__module__


_REGISTRY: dict[str, ModelInfo] = {}
_loaded = False


def register_model(
    name: str,
    *,
    label: str | None = None,
    order: int = UNORDERED,
    teacher: str | None = None,
    reference: ReferenceCheckpoint | None = None,
    options: type | None = None,
) -> Callable[[Callable[..., nn.Module]], Callable[..., nn.Module]]:
    def decorator(builder: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _REGISTRY and _REGISTRY[name].builder is not builder:
            raise LusegError(f"model name {name!r} is registered twice")
        _REGISTRY[name] = ModelInfo(name, builder, label or name, order, teacher, reference, options)
        return builder

    return decorator


def _load_modules() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for name in MODEL_PACKAGES:
        package = import_optional(name)
        if package is None:
            continue
        for info in pkgutil.iter_modules(package.__path__, prefix=f"{name}."):
            importlib.import_module(info.name)


def list_models() -> list[str]:
    _load_modules()
    return sorted(_REGISTRY)


def model_info(name: str) -> ModelInfo:
    _load_modules()
    if name not in _REGISTRY:
        raise LusegError(f"unknown model {name!r}; registered models: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name]


def known_model(name: str) -> ModelInfo | None:
    """`model_info(name)`, or None for a name no package registers (an old run, a foreign config)."""
    _load_modules()
    return _REGISTRY.get(name)


def with_reference() -> list[str]:
    """The models whose authors released a checkpoint that `luseg import-weights` can map."""
    _load_modules()
    return sorted(n for n, info in _REGISTRY.items() if info.reference is not None)


def display_rank(name: str) -> tuple[int, str]:
    """Sort key of a model in tables and the viewer: registered order, then label."""
    info = known_model(name)
    return (info.order, info.label) if info else (UNORDERED, name)


def display_label(name: str) -> str:
    info = known_model(name)
    return info.label if info else name


def options_of(cfg: Mapping[str, Any]) -> Any:
    """The options dataclass of the model config `cfg` with every default filled (keys the builder no
    longer takes are ignored, so an old run stays readable); None for a model without one."""
    info = known_model(str(cfg.get("name")))
    return None if info is None or info.options is None else read_options(info.options, cfg)


def option_keys(info: ModelInfo) -> list[str]:
    """The keys a model config of `info` may hold besides `name` (the config schema of `model.`)."""
    return option_names(info.options) if info.options is not None else builder_arguments(info.builder)


def builder_arguments(builder: Callable[..., nn.Module]) -> list[str]:
    """The keyword arguments of a builder registered without an options dataclass (a plug-in's). A
    class whose `__init__` forwards `**kwargs` also takes its bases' arguments."""
    targets = (
        [c.__init__ for c in builder.__mro__ if "__init__" in vars(c)]
        if inspect.isclass(builder)
        else [builder]
    )
    names: list[str] = []
    for target in targets:
        params = list(inspect.signature(target).parameters.values())
        names += [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break
    return [n for n in dict.fromkeys(names) if n != "self"]


def build_model(cfg: Mapping[str, Any]) -> nn.Module:
    """Build the registered model `cfg["name"]` with the remaining entries as keyword arguments."""
    kwargs = dict(cfg)
    info = model_info(kwargs.pop("name", None))
    builder = info.builder
    unknown = sorted(set(kwargs) - set(option_keys(info))) if info.options is not None else []
    if unknown:
        raise LusegError(f"model {cfg.get('name')!r}: bad config (unknown option(s) {', '.join(unknown)})")
    try:  # check the keys before building, so a typo is a one-line error and real bugs stay visible
        inspect.signature(builder).bind(**kwargs)
    except TypeError as err:
        raise LusegError(f"model {cfg.get('name')!r}: bad config ({err})") from err
    return builder(**kwargs)
