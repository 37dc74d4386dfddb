"""Importing optional modules by name: CLI providers and model plug-ins (e.g. `baselines`)."""

from __future__ import annotations

import importlib
from types import ModuleType


def import_optional(name: str) -> ModuleType | None:
    """Import `name`, or return None when that module (or a package above it) is not installed.

    Any other ModuleNotFoundError — the module exists but something it imports is missing — is a real
    error and propagates.
    """
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as err:
        missing = err.name
        if missing is not None and (name == missing or name.startswith(missing + ".")):
            return None
        raise
