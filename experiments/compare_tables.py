"""Two builds of one results table side by side: what a change of recipe did to each row.

    git show COMMIT:reports/tables/ablation.csv > before.csv
    python experiments/compare_tables.py before.csv reports/tables/ablation.csv [--metric mIoU]

Rows are matched by their `method` label. Printed per row (Markdown): the seeds, the metric's mean ±
std over seeds before and after, the change of the mean, and of the std. Rows in only one file are
listed apart. Both builds score their own runs, so a row's change mixes the recipe's effect with seed
noise of that size; the std column is the point when the change is meant to reduce that noise.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path


def read_rows(path: Path) -> dict[str, dict[str, str]]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or "method" not in rows[0]:
        raise SystemExit(f"error: {path}: not a results table CSV (no 'method' column)")
    return {row["method"]: row for row in rows}


def _number(row: dict[str, str], key: str) -> float:
    value = row.get(key, "")
    return float(value) if value not in ("", None) else math.nan


def _cell(mean: float, std: float) -> str:
    return f"{mean:.2f}" + ("" if math.isnan(std) else f" ± {std:.2f}")


def _signed(value: float) -> str:
    return "" if math.isnan(value) else f"{value:+.2f}"


def compare(before: dict[str, dict[str, str]], after: dict[str, dict[str, str]], metric: str) -> list[str]:
    lines = [
        f"| Row | Seeds | {metric} before | {metric} after | Δ mean | Δ std |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for label in [m for m in after if m in before]:
        old, new = before[label], after[label]
        m0, s0 = _number(old, f"{metric}_mean"), _number(old, f"{metric}_std")
        m1, s1 = _number(new, f"{metric}_mean"), _number(new, f"{metric}_std")
        seeds = new.get("seeds", "").replace(" ", ",")
        lines.append(
            f"| {label} | {seeds} | {_cell(m0, s0)} | {_cell(m1, s1)} | {_signed(m1 - m0)} | {_signed(s1 - s0)} |"
        )
    only = sorted(set(before) ^ set(after))
    if only:
        lines.append("")
        lines.append(
            "In one file only: " + "; ".join(f"{m} ({'before' if m in before else 'after'})" for m in only)
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("before", type=Path)
    p.add_argument("after", type=Path)
    p.add_argument("--metric", default="mIoU", help="a column stem with _mean/_std, e.g. mIoU, iou_negative")
    args = p.parse_args(argv)
    for path in (args.before, args.after):
        if not path.is_file():
            print(f"error: {path}: no such file", file=sys.stderr)
            return 2
    print("\n".join(compare(read_rows(args.before), read_rows(args.after), args.metric)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
