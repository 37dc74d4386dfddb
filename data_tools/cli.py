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
            if err.name != name:
                raise
            continue
        module.register(commands)
