"""Model options: one frozen dataclass beside each registered builder declares what `model.*` may hold.

Each field is one keyword argument of the builder, with its type and its default, written once:
`@register_model(..., options=LusegOptions)` hands the class to the registry, the config schema
derives the rule of every `model.<field>` key from the field's type (and the `option(...)` bounds),
and the report and the viewer read a run's settings back through `options_of(cfg["model"])`, so no
caller repeats a default.
- `option(default, lo=, hi=, lo_open=, choices=)`: a field with the bounds the schema checks;
- `make_options(cls, model, values)`: the builder's instance (an unknown key is a one-line error);
- `read_options(cls, values)`: the same for a stored config, which may hold keys a builder dropped.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import MISSING, Field, dataclass, field, fields
from typing import Any

from luseg.errors import LusegError

RESNET_DEPTHS = (18, 34, 50, 101, 152)


@dataclass(frozen=True)
class Bounds:
    """What a field accepts beyond its type (the config schema turns it into its rule)."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False  # lo itself is excluded
    choices: tuple[Any, ...] | None = None


def option(default: Any, **bounds: Any) -> Any:
    """A dataclass field with `default` and the bounds of `Bounds` (a list default is stored as a tuple)."""
    if isinstance(default, list):
        default = tuple(default)
    return field(default=default, metadata={"bounds": Bounds(**bounds)})


def bounds_of(f: Field) -> Bounds:
    return f.metadata.get("bounds") or Bounds()


def option_names(cls: type) -> list[str]:
    return [f.name for f in fields(cls)]


def defaults_of(cls: type) -> dict[str, Any]:
    """Every field's default (the builder's behaviour where a config leaves the key out)."""
    return {f.name: f.default for f in fields(cls) if f.default is not MISSING}


def make_options(cls: type, model: str, values: Mapping[str, Any]) -> Any:
    """`cls(**values)`; a key that is not a field is named in one line."""
    unknown = sorted(set(values) - set(option_names(cls)))
    if unknown:
        raise LusegError(f"{model}: unknown option(s) {', '.join(unknown)}")
    return cls(**values)


def read_options(cls: type, values: Mapping[str, Any]) -> Any:
    """The options of a stored config: its keys that are fields over the defaults (others ignored,
    so a run stays readable after its builder drops an argument)."""
    names = set(option_names(cls))
    return cls(**{k: v for k, v in values.items() if k in names})
