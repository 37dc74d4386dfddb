"""A tiny model registry (timm style): `@register_model("name")`, `build_model(cfg)`, `list_models()`.

A model config is a mapping with `name` plus the keyword arguments of the registered builder, e.g.
`{"name": "luseg", "encoder_depth": 152}`. On first use the registry imports every module of the
packages in `MODEL_PACKAGES` — LuSeg's own `luseg.models` and the `baselines` plug-in — so `luseg` never
imports the baselines by name, and a new fusion variant is one module dropped into either package (plus
its YAML in experiments/models/), with no list to edit.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from collections.abc import Callable, Mapping
from typing import Any

from torch import nn

from luseg.errors import LusegError
from luseg.plugins import import_optional

MODEL_PACKAGES = ("luseg.models", "baselines")

_REGISTRY: dict[str, Callable[..., nn.Module]] = {}
_loaded = False


def register_model(name: str) -> Callable[[Callable[..., nn.Module]], Callable[..., nn.Module]]:
    def decorator(builder: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _REGISTRY and _REGISTRY[name] is not builder:
            raise LusegError(f"model name {name!r} is registered twice")
        _REGISTRY[name] = builder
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


def model_module(name: str) -> str:
    """The module that registered `name` (tells the project's models from ones a test or user adds)."""
    _load_modules()
    if name not in _REGISTRY:
        raise LusegError(f"unknown model {name!r}")
    return _REGISTRY[name].__module__


def build_model(cfg: Mapping[str, Any]) -> nn.Module:
    """Build the registered model `cfg["name"]` with the remaining entries as keyword arguments."""
    _load_modules()
    kwargs = dict(cfg)
    name = kwargs.pop("name", None)
    if name not in _REGISTRY:
        raise LusegError(f"unknown model {name!r}; registered models: {', '.join(sorted(_REGISTRY))}")
    builder = _REGISTRY[name]
    try:  # check the keys before building, so a typo is a one-line error and real bugs stay visible
        inspect.signature(builder).bind(**kwargs)
    except TypeError as err:
        raise LusegError(f"model {name!r}: bad config ({err})") from err
    return builder(**kwargs)
