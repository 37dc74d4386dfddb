"""How long each row's runs trained, and whether they were still improving when they stopped.

Both numbers come from the epoch records of each run's metrics.jsonl (`RunInfo.curves()`):

- `epochs`: the number of epoch records, averaged over the row's seeds;
- `plateau_gain`: per run, the best validation mIoU of its last K epoch records minus the best of the
  records before them, in points; the row shows the largest over its seeds, so one seed still climbing
  is enough to flag the row. K is the run config's `train.plateau.window` when the config has a
  `train.plateau` mapping, else 5. A run with K records or fewer has no value (nothing before the
  window to compare with). A gain near 0 says the last K epochs added nothing; a large one says the
  budget cut the run short.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from luseg.report.collect import Row, RunInfo
from luseg.report.table import Column, num
from luseg.training.stopping import plateau_gain as trainer_plateau_gain

DEFAULT_PLATEAU_WINDOW = 5
NAMES = ["epochs", "plateau_gain"]
CSV_FORMATS = {"epochs": ".2f"}


def epoch_records(run: RunInfo) -> list[dict[str, Any]]:
    """The run's metrics.jsonl records that close an epoch."""
    return [r for r in run.curves() if "epoch" in r]


def plateau_window(config: Mapping[str, Any]) -> int:
    """K: `train.plateau.window` of the run config, else the default."""
    window = _plateau(config).get("window")
    return DEFAULT_PLATEAU_WINDOW if window is None else int(window)


def plateau_gain(records: Sequence[Mapping[str, Any]], window: int) -> float:
    """Best validation mIoU of the last `window` records − best of the earlier ones, in points (NaN with
    `window` records or fewer). The trainer's own plateau rule computes it, so the column shows the very
    number a run with `train.plateau` was stopped on (an undefined validation mIoU counts as the worst)."""
    gain = trainer_plateau_gain([_val_miou(r) for r in records], window)
    return math.nan if gain is None else float(gain)


def _val_miou(record: Mapping[str, Any]) -> float:
    value = (record.get("val") or {}).get("mIoU")
    return float(value) if isinstance(value, int | float) else math.nan


def training_values(row: Row) -> dict[str, float]:
    """The row's `epochs` (mean over seeds) and `plateau_gain` (max over seeds; NaN when no seed has one)."""
    per_run = [epoch_records(run) for run in row.runs]
    epochs = sum(map(len, per_run)) / len(per_run) if per_run else math.nan
    gains = [
        plateau_gain(recs, plateau_window(run.config)) for run, recs in zip(row.runs, per_run, strict=True)
    ]
    finite = [g for g in gains if math.isfinite(g)]
    return {"epochs": epochs, "plateau_gain": max(finite) if finite else math.nan}


def windows_line(rows: Sequence[Row]) -> str:
    """The header line that defines both columns, with the window(s) K the runs used and, for runs
    trained with the plateau rule, the gain below which the trainer stopped them."""
    configs = [run.config for row in rows for run in row.runs]
    windows = sorted({plateau_window(cfg) for cfg in configs})
    shown = ", ".join(map(str, windows)) or str(DEFAULT_PLATEAU_WINDOW)
    text = (
        "- Epochs: epoch records in each run's metrics.jsonl, mean over the row's seeds. Plateau gain: best "
        f"validation mIoU of a run's last K epochs minus the best before them (K = {shown}), in points, the "
        "largest over the row's seeds; n/a for runs of K epochs or fewer. Near 0: the last epochs added "
        "nothing; large: the run was still improving when it stopped."
    )
    gains = sorted({float(g) for cfg in configs if (g := _plateau(cfg).get("min_gain")) is not None})
    if gains:
        text += f" Runs with the plateau rule stop once this gain is below {', '.join(f'{g:g}' for g in gains)} points."
    return text


def _plateau(config: Mapping[str, Any]) -> Mapping[str, Any]:
    plateau = (config.get("train") or {}).get("plateau")
    return plateau if isinstance(plateau, Mapping) else {}


EPOCHS = Column("Epochs", lambda r: num(r["epochs"], ".1f"))
PLATEAU_GAIN = Column("Plateau gain", lambda r: num(r["plateau_gain"]))
