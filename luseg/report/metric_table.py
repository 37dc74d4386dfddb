"""Tables I (main) and III (NPO), and the base of IV: one row per method, test metrics over its seeds.

A cell is the mean ± sample std over the row's seeds of the metric recomputed from each run's confusion
counts (`RunInfo.metrics`); the mIoU 95 % interval is the terrain bootstrap of the seed-pooled counts
(`luseg.report.stats`); `epochs` and `plateau_gain` say how long the runs trained
(`luseg.report.training_length`). The helpers for a row's frame values and Markdown columns are shared
with the per-scene table.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from luseg.report.collect import Collection, Row
from luseg.report.contents import METRICS, TITLES
from luseg.report.header import dataset_name, header_block
from luseg.report.stats import BOOT_SEED, N_BOOT, mean_std, miou_ci, n_terrains
from luseg.report.table import Column, Table, interval_text, mean_std_column, text_column
from luseg.report.training_length import CSV_FORMATS, EPOCHS, PLATEAU_GAIN, training_values, windows_line
from luseg.report.training_length import NAMES as TRAINING_NAMES

Metrics = Sequence[tuple[str, str]]  # (metric key, column title)

# --- a row of runs as frame values and Markdown columns ----------------------------------------------


def row_values(row: Row) -> dict[str, Any]:
    """The frame values naming a row: label, model, number of finished runs, their seeds."""
    return {"method": row.label, "model": row.model, "n_runs": len(row.runs), "seeds": row.seeds}


def metric_values(row: Row, metrics: Metrics, scene: str | None = None) -> dict[str, float]:
    """`<key>_mean` and `<key>_std` in percent over the row's seeds (one scene's matrix when `scene`)."""
    values: dict[str, float] = {}
    for key, _ in metrics:
        mean, std, _n = mean_std(run.metrics(scene).get(key, math.nan) for run in row.runs)
        values[f"{key}_mean"], values[f"{key}_std"] = 100 * mean, 100 * std
    return values


def metric_names(metrics: Metrics) -> list[str]:
    return [f"{key}_{part}" for key, _ in metrics for part in ("mean", "std")]


def _seeds_cell(r: Mapping[str, Any]) -> str:
    """The seeds of the row's finished runs, or their count when some have no seed."""
    if not r["n_runs"]:
        return "not run"
    return ",".join(map(str, r["seeds"])) if len(r["seeds"]) == r["n_runs"] else str(r["n_runs"])


METHOD = text_column("Method", "method")
SEEDS = Column("Seeds", _seeds_cell)
MIOU_CI = Column("mIoU 95% CI", lambda r: interval_text(r["miou_ci_low"], r["miou_ci_high"]))

# --- the table ---------------------------------------------------------------------------------------


def metric_table(
    table: str, collection: Collection, timestamp: str | None, metrics: Metrics = METRICS
) -> Table | None:
    """The table of `table`'s rows (None when none has a finished run)."""
    rows, manifest = collection.rows(table)
    if not any(row.runs for row in rows):
        return None
    names = [
        "method",
        "model",
        "n_runs",
        "seeds",
        *metric_names(metrics),
        "miou_ci_low",
        "miou_ci_high",
        *TRAINING_NAMES,
        "runs",
    ]
    records = []
    for row in rows:
        low, high = miou_ci(row.runs) if row.runs else (math.nan, math.nan)
        records.append({**row_values(row), **metric_values(row, metrics), "miou_ci_low": 100 * low,
                        "miou_ci_high": 100 * high, **training_values(row),
                        "runs": [r.run_id for r in row.runs]})  # fmt: skip
    columns = [METHOD, SEEDS]
    for key, title in metrics:
        columns.append(mean_std_column(title, key))
        if key == "mIoU":
            columns.append(MIOU_CI)
    columns += [EPOCHS, PLATEAU_GAIN]
    extra = [_interval_note(rows), windows_line(rows)]
    header = header_block(collection.profile, rows, manifest, timestamp, extra)
    title = f"{TITLES[table]}: {dataset_name(manifest, rows)} test split"
    return Table.of(table, title, header, names, records, columns=columns, csv_formats=dict(CSV_FORMATS))


def _interval_note(rows: Sequence[Row]) -> str:
    groups, tagged = max((n_terrains(row.runs) for row in rows if row.runs), default=(0, False))
    unit = (
        f"the test split's terrains ({groups} terrains; frames of one trajectory are resampled together, "
        "since neighbouring frames are not independent"
        if tagged
        else f"test images ({groups} images; the names carry no terrain tag to group them by"
    )
    return (
        f"- mIoU 95% CI: percentile bootstrap over {unit}; {N_BOOT} resamples, seed {BOOT_SEED}); each image's "
        "counts are summed over the row's seeds (pooled), so it is the interval of the seed-pooled mIoU."
    )
