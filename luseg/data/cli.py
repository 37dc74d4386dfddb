"""`luseg data check ROOT --layout lunarseg|npo`.

Exit 0 with a one-line summary; on the first fault a DatasetError, which `luseg.cli` prints as one
line ("error: <path>: <fault>") with exit code 2.
"""

from __future__ import annotations

import argparse

from luseg.data.build import DATASETS
from luseg.data.check import STANDARD_SPLITS, check_dataset


def _check(args: argparse.Namespace) -> int:
    splits = tuple(args.split) if args.split else STANDARD_SPLITS
    report = check_dataset(args.root, args.layout, splits=splits, progress=False if args.quiet else None)
    print(report.summary())
    return 0


def register(commands) -> None:
    parser = commands.add(
        "data check",
        _check,
        help="validate every sample of a dataset's split files (exit 2 on the first fault)",
    )
    parser.add_argument("root", help="dataset folder")
    parser.add_argument("--layout", choices=sorted(DATASETS), default="lunarseg", help="on-disk layout")
    parser.add_argument(
        "--split",
        action="append",
        metavar="NAME",
        help=f"check only this split file (repeatable; default: {', '.join(STANDARD_SPLITS)}, all required)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
