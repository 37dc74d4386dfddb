"""`luseg` sub-commands provided by data_tools (loaded by `luseg.cli` as a plug-in)."""

from __future__ import annotations

import importlib

# Each module exposes register(commands: luseg.cli.Commands).
MODULES = (
    "data_tools.simulate",  # luseg simulate
    "data_tools.npo_import",  # luseg data import-npo-samples
    "data_tools.stats",  # luseg data stats
    "data_tools.preview",  # luseg data preview
)


def register(commands) -> None:
    for name in MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if not _is_self_or_parent(err.name, name):
                raise
            continue
        module.register(commands)


def _is_self_or_parent(missing: str | None, module: str) -> bool:
    """True when the ModuleNotFoundError is about `module` itself (or a package above it)."""
    return missing is not None and (module == missing or module.startswith(missing + "."))
