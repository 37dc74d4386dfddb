"""The `luseg` command line: one sub-command table filled in by the modules that implement them.

Each provider module exposes `register(commands: Commands)`. Providers outside `luseg` (the simulator
in `data_tools`) are plug-ins loaded by name, so `luseg` never imports them directly (DESIGN §2).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from luseg.errors import LusegError
from luseg.plugins import import_optional

# Modules that add sub-commands, in help order. A provider that is not installed is skipped.
PROVIDERS = (
    "luseg.data.cli",
    "data_tools.cli",
    "luseg.training.cli",
    "luseg.evaluation.cli",
    "luseg.benchmark.params",
    "luseg.interop.import_weights",
    "luseg.interop.onnx_export",
    "luseg.experiment.cli",
    "luseg.report.cli",
    "luseg.benchmark.bench",
    "luseg.benchmark.bench_train",
    "luseg.viz.cli",
    "luseg.reproduce",
)

Handler = Callable[[argparse.Namespace], int | None]


class Commands:
    """Registers `name` (or `group name`, e.g. "data check") with its handler and returns its parser."""

    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self._sub = parser.add_subparsers(dest="command", metavar="COMMAND")
        self._groups: dict[str, argparse._SubParsersAction] = {}

    def add(self, name: str, handler: Handler, help: str) -> argparse.ArgumentParser:
        *group, leaf = name.split()
        sub = self._sub
        if group:
            (g,) = group
            if g not in self._groups:
                gp = self._sub.add_parser(g, help=f"{g} sub-commands")
                self._groups[g] = gp.add_subparsers(dest=f"{g}_command", metavar="COMMAND", required=True)
            sub = self._groups[g]
        parser = sub.add_parser(leaf, help=help, description=help)
        parser.set_defaults(handler=handler)
        return parser


def build_parser(providers: Sequence[str] = PROVIDERS) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="luseg", description="LuSeg lunar RGB-D obstacle segmentation: simulate, train, compare, view."
    )
    commands = Commands(parser)
    for name in providers:
        module = import_optional(name)
        if module is not None:
            module.register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "handler"):
        parser.print_help()
        return 1
    try:
        return int(args.handler(args) or 0)
    except LusegError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
