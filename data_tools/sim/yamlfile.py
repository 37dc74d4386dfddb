"""The simulator's own YAML reading, merging and hashing, so that it sits below `luseg.config`.

The simulator reads one kind of YAML file, its scene presets (`scenes.yaml` and a user's copy merged over
it). These three functions behave exactly as `luseg.config.load_yaml`, `merge` and `config_hash` do, so a
user's presets file is read, merged and hashed as before (and `presets_hash` in simulate.json keeps its
value); tests/test_sim_layers.py checks that they agree.
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from luseg.errors import LusegError


def load_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping in YAML file `path` ({} for an empty file); a missing or bad file is one line."""
    path = Path(path)
    try:
        with path.open() as f:
            data = yaml.safe_load(f)
    except FileNotFoundError:
        raise LusegError(f"{path}: config file not found") from None
    except yaml.YAMLError as err:
        raise LusegError(f"{path}: invalid YAML ({str(err).splitlines()[0]})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise LusegError(f"{path}: expected a mapping at the top level")
    return data


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge: mappings merge key by key, anything else in `override` replaces. A dotted key
    (`defaults.mix.HF: 2`) in `override` means the nested one."""
    out = copy.deepcopy(dict(base))
    for key, value in _expand_dotted(override).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _expand_dotted(d: Mapping[str, Any]) -> dict[str, Any]:
    """{'a.b': 1} -> {'a': {'b': 1}}, recursively."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        value = _expand_dotted(value) if isinstance(value, Mapping) else value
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


def stable_hash(value: Mapping[str, Any], length: int = 10) -> str:
    """A short hash of `value` that does not depend on key order (sorted-key JSON)."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:length]
