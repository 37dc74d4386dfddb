"""Each row's mIoU difference from the table's reference row, paired by seed (so by Stage I teacher).

The reference row:
- ablation: the λ = 0 row (LuSeg, `model.contrastive_weight == 0`) is the reference of every other
  LuSeg-family row: LuSeg's networks and variants (model names `luseg*`) and any model registered with
  LuSeg's Stage I network as its teacher;
- variants (the ablation table built from the `variants` sweep, or any ablation without a λ = 0 row): the
  LuSeg row with default options (λ > 0, contrast source depth) is the reference of every other row.

Columns: `delta_vs` (the reference's label), `delta_mean` (mean over the common seeds of the per-seed
mIoU difference, points), `delta_ci_low` / `delta_ci_high` (the two-level paired bootstrap's 95 %
interval: seeds, then test terrains; `luseg.bootstrap.two_level_paired_bootstrap`). The reference row,
rows outside the rule and rows without a seed in common with the reference get empty cells.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from luseg.models.registry import known_model, options_of
from luseg.report.collect import Row
from luseg.report.stats import BOOT_SEED, N_BOOT, two_level_difference
from luseg.report.table import Column, Table, finite

STAGE_ONE = "luseg_rgb"  # LuSeg's Stage I network: the teacher of every Stage II row
NAMES = ["delta_vs", "delta_mean", "delta_ci_low", "delta_ci_high"]
Diff = dict[str, Any]  # a `two_level_difference` result


def model_options(row: Row) -> Any:
    """The row's LuSeg options with the builder's defaults filled (None for another model)."""
    if row.model != "luseg":
        return None
    return options_of({**((row.config or {}).get("model") or {}), "name": "luseg"})


def is_lambda_zero(row: Row) -> bool:
    """LuSeg trained without the CDFM term."""
    o = model_options(row)
    return o is not None and o.contrastive_weight == 0


def is_default_luseg(row: Row) -> bool:
    """LuSeg as the paper trains it: the CDFM term on, contrasting the depth encoder."""
    o = model_options(row)
    return o is not None and o.contrastive_weight > 0 and o.contrast_source == "depth"


def is_luseg_family(row: Row) -> bool:
    """A row the λ = 0 row can stand in for: same networks, same Stage I teacher per seed."""
    if row.model is None:
        return False
    info = known_model(row.model)
    return row.model.startswith("luseg") or (info is not None and info.teacher == STAGE_ONE)


def reference_rule(
    rows: Sequence[Row], manifest: Mapping[str, Any] | None
) -> tuple[Row | None, Callable[[Row], bool], str]:
    """(the reference row, which rows are compared with it, the rule in words)."""
    with_runs = [r for r in rows if r.runs]
    off = next((r for r in with_runs if is_lambda_zero(r)), None)
    if off is not None and (manifest or {}).get("sweep") != "variants":
        return off, is_luseg_family, "the λ = 0 row, for every LuSeg-family row"
    base = next((r for r in with_runs if is_default_luseg(r)), None)
    return base, lambda _row: True, "the LuSeg row with default options, for every other row"


def delta_values(reference: Row | None, diff: Diff | None) -> dict[str, Any]:
    """The CSV values of one row (points; all empty without a difference)."""
    if reference is None or diff is None:
        return dict.fromkeys(NAMES)
    return {"delta_vs": reference.label, "delta_mean": 100 * diff["point"],
            "delta_ci_low": 100 * diff["low"], "delta_ci_high": 100 * diff["high"]}  # fmt: skip


def signed(value: Any) -> str:
    return f"{value:+.2f}" if finite(value) else "n/a"


def _delta_cell(r: Mapping[str, Any], reference: str | None) -> str:
    if reference is not None and r["method"] == reference:
        return "reference"
    return signed(r["delta_mean"]) if r["delta_vs"] is not None else "n/a"


def _delta_ci_cell(r: Mapping[str, Any], reference: str | None) -> str:
    if reference is not None and r["method"] == reference:
        return ""
    if r["delta_vs"] is None or not finite(r["delta_ci_low"]):
        return "n/a"
    return f"{signed(r['delta_ci_low'])} to {signed(r['delta_ci_high'])}"


def add_delta_columns(
    table: Table, rows: Sequence[Row], manifest: Mapping[str, Any] | None
) -> list[Diff | None]:
    """The four delta values (CSV), their two Markdown columns, the resolution line in the header and the
    notes; returns each row's difference (for the notes that quote them)."""
    reference, compared, rule = reference_rule(rows, manifest)
    diffs = [
        two_level_difference(row.runs, reference.runs)
        if reference is not None and row is not reference and row.runs and compared(row)
        else None
        for row in rows
    ]
    values = [delta_values(reference, d) for d in diffs]
    for name in NAMES:
        table.add_values(name, [v[name] for v in values])
    ref_label = reference.label if reference else None
    table.columns += [
        Column("Δ mIoU vs reference", lambda r: _delta_cell(r, ref_label)),
        Column("Δ mIoU 95% CI", lambda r: _delta_ci_cell(r, ref_label)),
    ]
    table.header.insert(-1, resolution_line(rows, diffs))  # before the closing "Numbers" line
    table.notes.extend(delta_notes(reference, rule, rows, diffs))
    return diffs


def resolution_line(rows: Sequence[Row], diffs: Sequence[Diff | None]) -> str:
    """The smallest difference this table can tell from zero: half the width of the reference
    comparison's interval (the CDFM row's when there is one, else the first compared row's)."""
    compared = [(row, d) for row, d in zip(rows, diffs, strict=True) if d is not None and finite(d["low"])]
    if not compared:
        return "- Resolution: n/a (no row shares a seed with the reference row, so no paired interval)."
    row, diff = next(((r, d) for r, d in compared if is_default_luseg(r)), compared[0])
    half = 100 * (diff["high"] - diff["low"]) / 2
    return (
        f"- Resolution: differences smaller than ±{half:.2f} points are within the interval of the "
        f"`{row.label}` row (half the width of its two-level 95% interval vs the reference row), so this table "
        "cannot tell them from zero."
    )


def delta_notes(
    reference: Row | None, rule: str, rows: Sequence[Row], diffs: Sequence[Diff | None]
) -> list[str]:
    """What the delta columns are, and the Student t interval of each compared row beside them."""
    if reference is None:
        return ["- Δ mIoU: n/a (no reference row with finished runs in this table)."]
    lines = [
        f"- Δ mIoU vs reference: mIoU of the row − mIoU of `{reference.label}` (the reference: {rule}), in points, "
        "over the seeds both rows ran, paired by seed and so by Stage I teacher. The Δ 95% CI column is a two-level "
        "paired bootstrap: the common seeds are resampled with replacement, then the test terrains (the same ones "
        "for both rows); each resampled seed's difference comes from its counts pooled over the resampled "
        f"terrains, and the resample's value is their mean ({N_BOOT} resamples, seed {BOOT_SEED}). It covers "
        "both the training noise between seeds and which terrains the test split holds."
    ]
    t_parts = [f"`{row.label}` {_t_text(d)}" for row, d in zip(rows, diffs, strict=True) if d is not None]
    if t_parts:
        lines.append(
            "- Student t interval over the per-seed differences (n − 1 degrees of freedom, 95%; needs 2 seeds), "
            f"beside the bootstrap one in the column: {'; '.join(t_parts)}."
        )
    return lines


def _t_text(diff: Diff) -> str:
    n = len(diff["per_seed"])
    if not finite(diff["t_low"]):
        return f"n/a ({n} seed)"
    return f"{signed(100 * diff['t_low'])} to {signed(100 * diff['t_high'])} ({n} seeds)"


def paper_ablation_rows(rows: Sequence[Row]) -> dict[str, str]:
    """The paper's Table IV rows -> the labels of our rows that answer the same question (first match)."""
    picks: dict[str, Callable[[Row], bool]] = {
        "Depth only": lambda r: r.model == "luseg_depth",
        "RGB only": lambda r: r.model == STAGE_ONE,
        "RGB+depth": is_lambda_zero,
        "RGB+depth+CDFM": is_default_luseg,
    }
    found = {paper: next((r for r in rows if r.runs and pick(r)), None) for paper, pick in picks.items()}
    return {paper: row.label for paper, row in found.items() if row is not None}
