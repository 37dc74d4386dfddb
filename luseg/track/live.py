"""Live logging during training: after every epoch, the run folder is exported again to the trackers
that the run's config (`train.track.mlflow: URI`, `train.track.tensorboard: DIR`) or the environment
(`MLFLOW_TRACKING_URI`, when the config names no MLflow store) asks for.

It is the same exporter as `luseg track` (luseg.track.mlflow_export, tensorboard_export) fed with the
same record of the folder, written a moment before, so the curves a researcher watches live are the
ones a later export finds already there. A tracker is never allowed to stop a training: the first
failure of one (not installed, server down, store locked) prints one warning line, and that tracker is
then left alone for the rest of the run. The run folder keeps every number either way, and
`luseg track` exports it later.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Callable, Mapping
from typing import Any, TextIO

from tqdm import tqdm

from luseg.runs import Run
from luseg.track.record import read_record

Exporter = Any  # MlflowExport | TensorboardExport: anything with .export(record)


@dataclasses.dataclass
class Target:
    """One tracker a run logs to: its name for the warning line, how to open it, and the open exporter."""

    name: str
    open: Callable[[], Exporter]
    exporter: Exporter | None = None
    off: bool = False


def targets(cfg: Mapping[str, Any], environ: Mapping[str, str] = os.environ) -> list[Target]:
    """The trackers `cfg` and `environ` ask for (module docstring), not opened yet."""
    track = (cfg.get("train") or {}).get("track") or {}
    uri = track.get("mlflow") or environ.get("MLFLOW_TRACKING_URI")
    logdir = track.get("tensorboard")
    out = []
    if uri:
        out.append(Target(f"MLflow at {uri}", lambda: _mlflow(uri)))
    if logdir:
        out.append(Target(f"TensorBoard in {logdir}", lambda: _tensorboard(logdir)))
    return out


class LiveTracking:
    """The trackers of one training run; `update()` after every epoch and at the end (rank 0 only)."""

    def __init__(self, run: Run, trackers: list[Target], err: TextIO | None = None) -> None:
        self.run, self.trackers, self.err = run, trackers, err
        self.started = False  # an epoch has been exported

    @classmethod
    def start(cls, cfg: Mapping[str, Any], run: Run, enabled: bool = True) -> LiveTracking:
        """The live tracking of `run` (none where `enabled` is false: the other ranks of a DDP run)."""
        return cls(run, targets(cfg) if enabled else [])

    def update(self, status: str | None = None) -> None:
        """Export the run folder as it is now to every tracker still on; `status` overrides the one the
        folder tells (KILLED for a stopped training, FAILED for one that raised). A training that ends
        before its first epoch is exported to nothing: its folder is removed (luseg.training.trainer)."""
        live = [t for t in self.trackers if not t.off]
        if not live or (status is not None and not self.started):
            return
        self.started = True
        try:
            record = read_record(self.run)
        except Exception as err:  # a folder it cannot read now is no reason to stop training
            for t in live:
                self._off(t, err)
            return
        if status is not None:
            record = dataclasses.replace(record, status=status)
        for t in live:
            try:
                if t.exporter is None:
                    t.exporter = t.open()
                t.exporter.export(record)
            except Exception as err:  # any failure of a tracker: warn once, train on
                self._off(t, err)

    def _off(self, target: Target, err: BaseException) -> None:
        target.off = True
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
        # tqdm.write: the line goes above the trainer's progress bar, not after it on the same line.
        tqdm.write(
            f"warning: live logging to {target.name} is off for this run ({reason}); the run folder keeps "
            "every number: `luseg track` exports it later",
            file=self.err or sys.stderr,
        )


def _mlflow(uri: str) -> Exporter:
    from luseg.track.mlflow_export import MlflowExport

    return MlflowExport(uri)


def _tensorboard(logdir: str) -> Exporter:
    from luseg.track.tensorboard_export import TensorboardExport

    return TensorboardExport(logdir)
