"""Scene-family presets HF/HR/LF/LR (high or low sun, flat or rough surface): load `scenes.yaml`, merge a
user's copy over it, resolve one family's parameters and draw per-terrain values from `[low, high]` ranges.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from luseg.errors import LusegError
from luseg.yamlfile import load_yaml, merge

PRESETS = Path(__file__).with_name("scenes.yaml")
SECTIONS = (
    "camera",
    "terrain",
    "craters",
    "rocks",
    "trajectory",
    "sun",
    "render",
    "photometry",
    "sensor",
    "labels",
)


def load_presets(config: str | Path | None = None) -> dict[str, Any]:
    """The shipped presets, with the user's YAML (if any) deep-merged over them, validated."""
    presets = load_yaml(PRESETS)
    source = PRESETS
    if config is not None:
        source = Path(config)
        presets = merge(presets, load_yaml(source))
    _validate(presets, source)
    return presets


def _validate(p: Mapping[str, Any], source: Path) -> None:
    for key in ("defaults", "illumination", "surface", "families"):
        if not isinstance(p.get(key), Mapping):
            raise LusegError(f"{source}: missing mapping '{key}'")
    for fam, spec in p["families"].items():
        if not isinstance(spec, Mapping):
            raise LusegError(f"{source}: families.{fam} must be a mapping")
        for part in ("illumination", "surface"):
            name = spec.get(part)
            if name not in p[part]:
                raise LusegError(f"{source}: families.{fam}.{part} = {name!r} is not defined under '{part}'")
    for name in ("mix", "splits"):
        table = p["defaults"].get(name)
        if not isinstance(table, Mapping) or not table:
            raise LusegError(f"{source}: defaults.{name} must be a non-empty mapping")
        for k, v in table.items():
            if not isinstance(v, int | float) or v < 0:
                raise LusegError(f"{source}: defaults.{name}.{k} must be a non-negative number")
    if set(p["defaults"]["splits"]) != {"train", "validation", "test"}:
        raise LusegError(f"{source}: defaults.splits needs exactly train, validation, test")


def family_params(presets: Mapping[str, Any], family: str) -> dict[str, Any]:
    """All parameter sections for one family: defaults < illumination < surface < the family's own keys."""
    if family not in presets["families"]:
        known = ", ".join(sorted(presets["families"]))
        raise LusegError(f"unknown scene family {family!r} (known: {known})")
    spec = dict(presets["families"][family])
    out = {k: v for k, v in presets["defaults"].items() if k in SECTIONS}
    out = merge(out, presets["illumination"][spec.pop("illumination")])
    out = merge(out, presets["surface"][spec.pop("surface")])
    out = merge(out, spec)
    for section in SECTIONS:
        if not isinstance(out.get(section), Mapping):
            raise LusegError(f"family {family}: parameter section '{section}' missing or not a mapping")
    return out


def parse_families(text: str | None, presets: Mapping[str, Any]) -> list[str]:
    """`HF,HR` -> ['HF', 'HR'] (validated, order kept, duplicates removed); None -> every family in the mix."""
    if text is None:
        names = [f for f in presets["defaults"]["mix"] if f in presets["families"]]
        return sorted(names)
    names = []
    for raw in text.split(","):
        name = raw.strip()
        if not name:
            continue
        if name not in presets["families"]:
            known = ", ".join(sorted(presets["families"]))
            raise LusegError(f"--scenes: unknown scene family {name!r} (known: {known})")
        if name not in names:
            names.append(name)
    if not names:
        raise LusegError("--scenes: no scene family given")
    return names


def draw(value: Any, rng: np.random.Generator) -> float:
    """A number stays a number; a [low, high] pair becomes a uniform draw."""
    if isinstance(value, list | tuple):
        if len(value) != 2:
            raise LusegError(f"expected a number or a [low, high] range, got {value!r}")
        lo, hi = float(value[0]), float(value[1])
        return lo if hi <= lo else float(rng.uniform(lo, hi))
    return float(value)


def draw_int(value: Any, rng: np.random.Generator) -> int:
    """Integer range [low, high] inclusive, or a plain integer."""
    if isinstance(value, list | tuple):
        lo, hi = int(value[0]), int(value[1])
        return lo if hi <= lo else int(rng.integers(lo, hi + 1))
    return int(value)
