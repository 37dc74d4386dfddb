"""Table IV: the ablation (modalities, CDFM, contrast source) with each row's runtime and the CDFM effect.

The metric columns are those of `metric_table`; the latency columns are the fp32, batch-1 median of the
`luseg bench` row with the row's model and input size, one column per device; the CDFM effect is
mIoU(λ = 1) − mIoU(λ = 0), paired by seed (same Stage I teacher), with a paired terrain bootstrap.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from luseg.report.bench_rows import BenchRow, config_size
from luseg.report.collect import Collection, Row
from luseg.report.contents import ABLATION_METRICS
from luseg.report.metric_table import metric_table
from luseg.report.stats import paired_miou_difference
from luseg.report.table import Column, Table, num, to_float

RUNTIME_NOTE = (
    "- Runtime: median latency of the `luseg bench` row with the row's model config and input size "
    "(fp32, batch 1); the λ = 0 and contrast-source rows share LuSeg's inference network, hence its row."
)


def ablation_table(collection: Collection, bench: Sequence[BenchRow], timestamp: str | None) -> Table | None:
    """Table IV (None when no row has a finished run)."""
    table = metric_table("ablation", collection, timestamp, ABLATION_METRICS)
    if table is None:
        return None
    rows, _ = collection.rows("ablation")
    add_latency_columns(table, rows, bench, collection.profile)
    table.notes.append(RUNTIME_NOTE)
    table.notes.extend(cdfm_note(rows))
    return table


def add_latency_columns(table: Table, rows: Sequence[Row], bench: Sequence[BenchRow], profile: str) -> None:
    """One latency column per device that has fp32, batch-1 bench rows of this profile ("Latency ms" if none)."""
    fp32 = [b for b in bench if str(b.row.get("precision")) == "fp32" and b.batch == 1
            and b.row.get("profile") in (None, profile)]  # fmt: skip
    for device in sorted({b.device for b in fp32}) or [None]:
        values = []
        for row in rows:
            size = config_size(((row.config or {}).get("data") or {}).get("size"))
            match = [b for b in fp32 if b.device == device and b.model == row.model
                     and (b.size is None or size is None or b.size == size)]  # fmt: skip
            values.append(to_float(match[0].row["median_ms"]) if match else None)
        name, title = (
            (f"latency_ms_{device}", f"Latency ms ({device}, fp32, batch 1)")
            if device
            else ("latency_ms", "Latency ms")
        )
        table.add_column(name, values, Column(title, lambda r, n=name: _latency_cell(r[n])), csv_format=".2f")


def _latency_cell(value: float | None) -> str:
    return "not measured" if value is None else num(value)


def _cdfm_rows(rows: Sequence[Row]) -> tuple[Row | None, Row | None]:
    """The ablation's LuSeg row (λ > 0, contrast source depth) and its λ = 0 row."""

    def model_cfg(row: Row) -> dict[str, Any]:
        return (row.config or {}).get("model") or {}

    lusegs = [r for r in rows if r.model == "luseg" and r.runs]
    on = next((r for r in lusegs if model_cfg(r).get("contrastive_weight", 1.0) > 0
               and model_cfg(r).get("contrast_source", "depth") == "depth"), None)  # fmt: skip
    off = next((r for r in lusegs if model_cfg(r).get("contrastive_weight") == 0), None)
    return on, off


def cdfm_note(rows: Sequence[Row]) -> list[str]:
    """The note answering "does CDFM help here?": paired difference with its interval (none without a pair)."""
    on, off = _cdfm_rows(rows)
    diff = paired_miou_difference(on.runs, off.runs) if on and off else None
    if diff is None:
        return []
    per_seed = ", ".join(f"{100 * d:+.2f}" for d in diff["per_seed"])
    return [
        f"- **CDFM effect** (mIoU of `{on.label}` − `{off.label}`, paired by seed and Stage I teacher, seeds "
        f"{' '.join(map(str, diff['seeds']))}): **{100 * diff['point']:+.2f}** points, 95% CI "
        f"{100 * diff['low']:+.2f} to {100 * diff['high']:+.2f} (paired bootstrap over {diff['n_groups']} test "
        f"terrains or untagged images, {diff['n_boot']} resamples; per seed {per_seed}). The interval covers which "
        "terrains the test split holds; the per-seed values show the training noise."
    ]
