"""Table IV: the ablation (modalities, CDFM, contrast source) with each row's runtime and the CDFM effect.

The metric columns are those of `metric_table`; the latency columns are the fp32, batch-1 median of the
`luseg bench` row with the row's model and input size, one column per device; the delta columns compare
each row with the reference row (`luseg.report.deltas`). The CDFM effect is mIoU(λ = 1) − mIoU(λ = 0),
paired by seed (same Stage I teacher), with the two-level interval, the Student t interval, the
terrain-only interval and the per-seed values, beside the strength of the Stage I teacher itself.
"""

from __future__ import annotations

from collections.abc import Sequence

from luseg.report.bench_rows import BenchRow, config_size
from luseg.report.collect import Collection, Row
from luseg.report.contents import ABLATION_METRICS
from luseg.report.deltas import STAGE_ONE, Diff, add_delta_columns, is_default_luseg, is_lambda_zero, signed
from luseg.report.metric_table import metric_table
from luseg.report.stats import mean_std, paired_miou_difference
from luseg.report.table import Column, Table, mean_std_text, num, to_float
from luseg.report.training_length import training_values

RUNTIME_NOTE = (
    "- Runtime: median latency of the `luseg bench` row with the row's model config and input size "
    "(fp32, batch 1); the λ = 0 and contrast-source rows share LuSeg's inference network, hence its row."
)


def ablation_table(
    collection: Collection, bench: Sequence[BenchRow], timestamp: str | None, name: str = "ablation"
) -> Table | None:
    """Table IV, or (`name` "variants") the fusion variants against LuSeg: the same columns, each row's
    runtime and its difference to the reference row (None when no row has a finished run)."""
    table = metric_table(name, collection, timestamp, ABLATION_METRICS)
    if table is None:
        return None
    rows, manifest = collection.rows(name)
    add_latency_columns(table, rows, bench, collection.profile)
    table.notes.append(RUNTIME_NOTE)
    diffs = add_delta_columns(table, rows, manifest)
    table.notes.extend(cdfm_note(rows, diffs))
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
    lusegs = [r for r in rows if r.runs]
    on = next((r for r in lusegs if is_default_luseg(r)), None)
    off = next((r for r in lusegs if is_lambda_zero(r)), None)
    return on, off


def cdfm_note(rows: Sequence[Row], diffs: Sequence[Diff | None]) -> list[str]:
    """The note answering "does CDFM help here?": the paired difference with its intervals and per-seed
    values, and how strong the Stage I teacher both rows learn from is (none without a pair)."""
    on, off = _cdfm_rows(rows)
    diff = next((d for row, d in zip(rows, diffs, strict=True) if row is on), None) if on and off else None
    fixed_seeds = paired_miou_difference(on.runs, off.runs) if diff is not None else None
    if diff is None or fixed_seeds is None:
        return []
    per_seed = ", ".join(signed(100 * d) for d in diff["per_seed"])
    n = len(diff["per_seed"])
    t_text = (
        f"{signed(100 * diff['t_low'])} to {signed(100 * diff['t_high'])} "
        f"(n − 1 = {n - 1} degree{'' if n == 2 else 's'} of freedom)"
        if n > 1
        else "n/a (one seed)"
    )
    return [
        f"- **CDFM effect** (mIoU of `{on.label}` − `{off.label}`, paired by seed and Stage I teacher, seeds "
        f"{' '.join(map(str, diff['seeds']))}): **{signed(100 * diff['point'])}** points, 95% CI "
        f"{signed(100 * diff['low'])} to {signed(100 * diff['high'])} (two-level paired bootstrap: the seeds, "
        f"then {diff['n_groups']} test terrains or untagged images, {diff['n_boot']} resamples; the interval of "
        f"the Δ columns); Student t interval over the per-seed differences {t_text}; per seed {per_seed}. With "
        f"the seeds held fixed (test terrains only) the interval would be {signed(100 * fixed_seeds['low'])} to "
        f"{signed(100 * fixed_seeds['high'])}. {teacher_text(rows)}"
    ]


def teacher_text(rows: Sequence[Row]) -> str:
    """How good the Stage I teacher is: the RGB-only row is exactly the `luseg_rgb` teacher runs."""
    teachers = next((r for r in rows if r.model == STAGE_ONE and r.runs), None)
    if teachers is None:
        return f"Stage I teacher: no `{STAGE_ONE}` row with finished runs in this table."
    mean, std, _n = mean_std(run.metrics().get("mIoU") for run in teachers.runs)
    epochs = training_values(teachers)["epochs"]
    return (
        f"Stage I teacher (`{teachers.label}`, the {STAGE_ONE} runs both rows learn from; seeds "
        f"{' '.join(map(str, teachers.seeds))}): test mIoU {mean_std_text(100 * mean, 100 * std)}, "
        f"{num(epochs, '.1f')} epochs trained (mean)."
    )
