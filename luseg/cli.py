"""The `luseg` command line: one sub-command table filled in by the modules that implement them.

Each provider module exposes `register(commands: Commands)`. Providers outside `luseg` (the simulator
in `data_tools`) are plug-ins loaded by name, so `luseg` never imports them directly.

Every command handles SIGTERM (what a scheduler or `kill` sends) as it handles Ctrl-C: it stops at a
safe point, prints one line saying what stopped and how to go on, and exits with 130 (`EXIT_CODES`).
"""

from __future__ import annotations

import argparse
import errno
import sys
from collections.abc import Callable, Sequence

from luseg.errors import LusegError
from luseg.plugins import import_optional
from luseg.runs import check_name
from luseg.training.interrupts import sigterm_as_interrupt

# Modules that add sub-commands, in help order. A provider that is not installed is skipped.
PROVIDERS = (
    "luseg.data.cli",
    "data_tools.cli",
    "luseg.training.cli",
    "luseg.evaluation.cli",
    "luseg.benchmark.params",
    "luseg.interop.import_weights",
    "luseg.interop.onnx_export",
    "luseg.sweep.cli",
    "luseg.report.cli",
    "luseg.benchmark.bench",
    "luseg.benchmark.bench_train",
    "luseg.viz.cli",
    "luseg.reproduce",
    "luseg.track.cli",
)

Handler = Callable[[argparse.Namespace], int | None]

# One code per kind of ending, the same for every command (shown under each command's --help).
EXIT_CODES = (
    "Exit codes: 0 done; 1 some of the work failed (listed at the end); 2 a usage or input error, told "
    "in one line; 130 interrupted by Ctrl-C or SIGTERM: the command stops at a safe point, keeps what "
    "it finished and says in one line what stopped; rerun the same command to resume."
)
# Options whose values name configs (experiments/<kind>/<name>.yaml; comma-separated lists too). A
# name becomes part of file and folder names, so a path there is refused before the command starts.
NAMED_OPTIONS = ("model", "profile", "recipe", "dataset")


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
        parser = sub.add_parser(leaf, help=help, description=help, epilog=EXIT_CODES)
        parser.set_defaults(handler=handler)
        return parser


def build_parser(providers: Sequence[str] = PROVIDERS) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="luseg", epilog=EXIT_CODES,
        description="LuSeg lunar RGB-D obstacle segmentation: simulate, train, compare, view.",
    )  # fmt: skip
    commands = Commands(parser)
    for name in providers:
        module = import_optional(name)
        if module is not None:
            module.register(commands)
    return parser


def check_names(args: argparse.Namespace) -> None:
    """Refuse a path given where an option names a config (`NAMED_OPTIONS`): one line, exit 2.

    Only the names are checked: `luseg bench --model 'luseg[model.contrastive_weight=0.0]'` carries
    per-model overrides in brackets, whose values (and bracket errors) are the command's own business.
    """
    for dest in NAMED_OPTIONS:
        value = getattr(args, dest, None)
        if isinstance(value, str):
            for part in _top_level_parts(value):
                check_name(part.split("[", 1)[0].strip(), f"--{dest}")


def _top_level_parts(value: str) -> list[str]:
    """`value` split at the commas outside brackets ("a,b[x=1,y=2]" -> ["a", "b[x=1,y=2]"])."""
    parts, depth, start = [], 0, 0
    for i, char in enumerate(value):
        depth += {"[": 1, "]": -1}.get(char, 0)
        if char == "," and depth <= 0:
            parts.append(value[start:i])
            start = i + 1
    return [*parts, value[start:]]


def interrupted(args: argparse.Namespace, err: KeyboardInterrupt) -> str:
    """The one line of an interrupted command: its own message (a training run says what last.pt
    holds), else which command stopped and how to go on."""
    text = str(err).strip()
    if text.startswith("interrupted"):
        return text.splitlines()[0]
    return f"interrupted: luseg {args.command} stopped at a safe point; rerun the same command to resume"


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "handler"):
        parser.print_help()
        return 1
    try:
        with sigterm_as_interrupt():  # a scheduler's SIGTERM ends the command the way Ctrl-C does
            check_names(args)
            return int(args.handler(args) or 0)
    except LusegError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        print(interrupted(args, err), file=sys.stderr)
        return 130
    except OSError as err:
        # A full disk met outside luseg's own writers (a library writing its file itself) is still one line.
        if err.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        print(f"error: no space left on device while writing {err.filename or 'a file'}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
