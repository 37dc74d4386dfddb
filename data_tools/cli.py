"""`luseg` sub-commands provided by data_tools (loaded by `luseg.cli` as a plug-in)."""

from __future__ import annotations

from luseg.plugins import import_optional

# Each module exposes register(commands: luseg.cli.Commands).
MODULES = (
    "data_tools.simulate_cli",  # luseg simulate
    "data_tools.npo_import",  # luseg data import-npo-samples
    "data_tools.stats",  # luseg data stats
    "data_tools.preview",  # luseg data preview
)


def register(commands) -> None:
    for name in MODULES:
        module = import_optional(name)
        if module is not None:
            module.register(commands)
