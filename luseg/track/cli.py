"""`luseg track RUNS_OR_SWEEP [--mlflow [URI]] [--tensorboard [DIR]]`: run folders into the trackers.

Every run folder under RUNS_OR_SWEEP (a run, a sweep folder, a runs root, or a sweep manifest),
finished or not, becomes one MLflow run and/or one TensorBoard run (luseg.track.record says what of it
goes where). Rerunning it updates those runs in place. The MLflow store is `--mlflow URI`, else
MLFLOW_TRACKING_URI, else `sqlite:///<runs root>/mlflow.db`; with neither option, MLflow alone.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from luseg.errors import LusegError
from luseg.track.record import find_runs, read_record, runs_root

DEFAULT = "default"  # the value of a flag given without one


def default_store(path: Path) -> str:
    return f"sqlite:///{runs_root(path) / 'mlflow.db'}"


def register(commands: Any) -> None:
    p = commands.add(
        "track", _cmd_track, "export run folders to MLflow and/or TensorBoard (rerun to update in place)"
    )
    p.add_argument(
        "runs", type=Path, metavar="RUNS_OR_SWEEP", help="run, sweep or runs folder, or a manifest"
    )
    p.add_argument(
        "--mlflow", nargs="?", const=DEFAULT, default=None, metavar="URI",
        help="MLflow tracking URI (default: MLFLOW_TRACKING_URI, else sqlite:///<runs root>/mlflow.db)",
    )  # fmt: skip
    p.add_argument(
        "--tensorboard", nargs="?", const=DEFAULT, default=None, metavar="DIR", type=str,
        help="TensorBoard log folder (default: <runs root>/tensorboard); one run per <sweep>/<run_id>",
    )  # fmt: skip
    p.add_argument("--experiment", default=None, help="MLflow experiment (default: luseg/<sweep> per sweep)")


def trackers(args: argparse.Namespace) -> list[tuple[str, Any]]:
    """(what to print, exporter) for each tracker the options ask for (module docstring)."""
    out = []
    mlflow = args.mlflow or (None if args.tensorboard else DEFAULT)
    if mlflow is not None:
        from luseg.track.mlflow_export import MlflowExport

        uri = (
            mlflow if mlflow != DEFAULT else os.environ.get("MLFLOW_TRACKING_URI") or default_store(args.runs)
        )
        out.append((f"MLflow {uri}", MlflowExport(uri, args.experiment)))
    if args.tensorboard is not None:
        from luseg.track.tensorboard_export import TensorboardExport

        logdir = (
            Path(args.tensorboard) if args.tensorboard != DEFAULT else runs_root(args.runs) / "tensorboard"
        )
        out.append((f"TensorBoard {logdir}", TensorboardExport(logdir)))
    return out


def _cmd_track(args: argparse.Namespace) -> int:
    runs = find_runs(args.runs)
    exporters = trackers(args)
    failed: list[str] = []
    counts: dict[str, dict[str, int]] = {name: {} for name, _ in exporters}
    for run in runs:
        try:
            record = read_record(run)
        except LusegError as err:  # one unreadable folder does not stop the others
            failed.append(f"{run.path}: {err}")
            continue
        for name, exporter in exporters:
            outcome = _export(name, exporter.export, record)
            counts[name][outcome] = counts[name].get(outcome, 0) + 1
            print(f"{record.key}: {name.split()[0]} {outcome} ({record.status.lower()})")
    for name, tally in counts.items():
        shown = ", ".join(f"{n} {k}" for k, n in sorted(tally.items()))
        print(f"{name}: {sum(tally.values())} runs ({shown or 'none'}); view: {_viewer(name)}")
    for line in failed:
        print(f"failed: {line}", file=sys.stderr)
    return 1 if failed else 0


def _export(name: str, export: Callable[[Any], Any], record: Any) -> str:
    """One export; the tracker's own errors (server down, store locked) become one line."""
    try:
        result = export(record)
    except LusegError:
        raise
    except Exception as err:
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0][:300]
        raise LusegError(f"{name}: {reason}") from None
    return result[1] if isinstance(result, tuple) else "written"


def _viewer(name: str) -> str:
    kind, where = name.split(" ", 1)
    if kind == "MLflow":
        return f"mlflow ui --backend-store-uri {where}" if not where.startswith("http") else where
    return f"tensorboard --logdir {where}"
