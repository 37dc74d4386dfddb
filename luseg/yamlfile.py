"""YAML files and nested mappings, at the bottom of the import layers so that the configs and the
simulator's presets share one reader: `load_yaml` (a missing, non-UTF-8 or bad file is one line naming
it), `merge` (deep; a dotted key `a.b: 1` means the nested one), `expand_dotted`, and `stable_hash` (a
short hash that does not depend on key order: the basis of run ids and of the simulator's record).
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from luseg.atomic import read_text
from luseg.errors import LusegError


def load_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise LusegError(f"{path}: config file not found")
    try:
        data = yaml.safe_load(read_text(path))  # a non-UTF-8 file is one line naming it
    except yaml.YAMLError as err:
        raise LusegError(f"{path}: invalid YAML ({str(err).splitlines()[0]})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise LusegError(f"{path}: expected a mapping at the top level")
    return data


def expand_dotted(d: Mapping[str, Any]) -> dict[str, Any]:
    """{'a.b': 1} -> {'a': {'b': 1}}, recursively."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        value = expand_dotted(value) if isinstance(value, Mapping) else value
        *parents, leaf = str(key).split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise LusegError(f"config key {key!r} conflicts with a non-mapping value")
        if isinstance(value, dict) and isinstance(node.get(leaf), dict):
            node[leaf] = merge(node[leaf], value)
        else:
            node[leaf] = value
    return out


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge: mappings merge key by key, anything else in `override` replaces."""
    out = copy.deepcopy(dict(base))
    for key, value in expand_dotted(override).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def stable_hash(value: Mapping[str, Any], length: int = 10) -> str:
    """Short stable hash of `value` (sorted-key JSON)."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:length]
