"""A tiny model registry (timm style): `@register_model("name")`, `build_model(cfg)`, `list_models()`.

A model config is a mapping with `name` plus the keyword arguments of the registered builder, e.g.
`{"name": "luseg", "encoder_depth": 152}`. Modules that register models are imported on first use:
LuSeg's own (`MODEL_MODULES`) and plug-ins such as `baselines` (`PLUGINS`), so `luseg` never imports
the baselines directly and a new fusion variant is one module plus one line here or in a plug-in.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from typing import Any

from torch import nn

from luseg.errors import LusegError
from luseg.plugins import import_optional

MODEL_MODULES = ("luseg.models.luseg",)
PLUGINS = ("baselines",)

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
    for module in MODEL_MODULES + PLUGINS:
        import_optional(module)


def list_models() -> list[str]:
    _load_modules()
    return sorted(_REGISTRY)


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
