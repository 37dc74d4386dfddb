"""Where the measured choice of `fast` is kept: one small JSON file per user, one entry per key.

The file is `$LUSEG_FAST_CACHE` when set, else `$XDG_CACHE_HOME/luseg/fast_forms.json` (by default
`~/.cache/luseg/fast_forms.json`). An entry's key is everything that can change which form is fastest:
the CPU (name, microarchitecture, the relevant flags and a digest of all of them, since two CPUs of one
name can differ), torch's thread count, the torch and onnxruntime versions, the model (its name and a
hash of its config, or of its parameter shapes) and the shapes of the input tensors. A home folder
shared between machines therefore keeps one entry per machine kind.

It is a cache: a file that cannot be read or parsed is treated as empty and replaced on the next store
(writes are atomic, `luseg.atomic`), and concurrent writers can only lose each other's entries, which
are then measured again.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from luseg.atomic import atomic_write
from luseg.hardware import cpu_features, cpu_flags, cpu_name, microarchitecture

ENV_CACHE = "LUSEG_FAST_CACHE"
VERSION = 1  # bumped when the candidates or the timing protocol change: older entries are then misses


def cache_path() -> Path:
    """The cache file (module doc)."""
    if os.environ.get(ENV_CACHE):
        return Path(os.environ[ENV_CACHE]).expanduser()
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "luseg" / "fast_forms.json"


def _digest(obj: Any, n: int = 12) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:n]


def structure_id(model: nn.Module) -> str:
    """A model's identity when its caller gives none: its class and the names and shapes of its parameters."""
    shapes = [[k, list(v.shape), str(v.dtype)] for k, v in model.state_dict().items()]
    return f"{type(model).__qualname__}:{_digest(shapes)}"


def config_id(name: str, config: Mapping[str, Any]) -> str:
    """A model's identity from its registry name and resolved model config."""
    return f"{name}:{_digest(config)}"


def onnxruntime_version() -> str | None:
    try:
        return importlib.metadata.version("onnxruntime")
    except importlib.metadata.PackageNotFoundError:
        return None


def cache_key(model_id: str, batch: Mapping[str, Any]) -> dict[str, Any]:
    """The key of a choice of `fast` for the model `model_id` on `batch`'s shapes, on this machine."""
    return {
        "version": VERSION,
        "cpu": cpu_name(),
        "cpu_microarch": microarchitecture(),
        "cpu_flags": cpu_features(),
        "cpu_flags_sha": _digest(sorted(cpu_flags())),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "onnxruntime": onnxruntime_version(),
        "model": model_id,
        "inputs": {k: list(v.shape) for k, v in sorted(batch.items()) if isinstance(v, Tensor)},
    }


def _entries(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    entries = data.get("entries") if isinstance(data, dict) else None
    return entries if isinstance(entries, dict) else {}


def load(path: Path, key: Mapping[str, Any]) -> dict[str, Any] | None:
    """The choice stored under `key`, or None."""
    entry = _entries(path).get(_digest(key, 16))
    if isinstance(entry, dict) and entry.get("key") == key and isinstance(entry.get("choice"), dict):
        return entry["choice"]
    return None


def store(path: Path, key: Mapping[str, Any], choice: Mapping[str, Any]) -> None:
    """Keep `choice` under `key` (the file's other entries stay)."""
    entries = _entries(path)
    entries[_digest(key, 16)] = {"key": dict(key), "choice": dict(choice)}
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, json.dumps({"entries": entries}, indent=1, sort_keys=True) + "\n")
