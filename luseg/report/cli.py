"""`luseg report`: rebuild Tables I–V (Markdown + CSV) and the figures from a runs folder.

    luseg report --runs runs/ --out reports/ [--profile P] [--timestamp DATE] [--bench FILE ...] [--no-figures]

writes `reports/tables/{main,per_scene,npo,ablation,runtime}.{md,csv}` and `reports/figures/*.png`.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from luseg.atomic import atomic_write
from luseg.report.build import build_tables
from luseg.report.contents import TITLES
from luseg.report.figures import curves_figure, iou_figure

FIGURE_TABLES = ("main", "ablation", "npo")


def write_report(
    runs: str | Path,
    out: str | Path,
    profile: str | None = None,
    timestamp: str | None = None,
    figures: bool = True,
    bench: Sequence[Path] = (),
) -> list[Path]:
    """Write reports/tables/*.md|csv (and figures); returns the written paths."""
    out = Path(out)
    tables, collection = build_tables(runs, out, profile, timestamp, bench)
    if figures:  # a torn metrics.jsonl is refused before any table is written, not half-way through
        for name in FIGURE_TABLES:
            for row in collection.rows(name)[0]:
                for run in row.runs:
                    run.curves()
    written = []
    for name, table in tables.items():
        for suffix, text in ((".md", table.markdown()), (".csv", table.csv())):
            path = out / "tables" / f"{name}{suffix}"
            atomic_write(path, text)
            written.append(path)
    if figures:
        for name in FIGURE_TABLES:
            rows, _ = collection.rows(name)
            title = f"{TITLES[name]} — profile {collection.profile}"
            for draw, suffix in ((iou_figure, "iou"), (curves_figure, "curves")):
                path = draw(rows, title, out / "figures" / f"{name}_{suffix}.png")
                if path is not None:
                    written.append(path)
    return written


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=Path, default=Path("runs"), help="runs folder (default: runs)")
    p.add_argument("--out", type=Path, default=Path("reports"), help="output folder (default: reports)")
    p.add_argument("--profile", default=None, help="profile whose runs to report (default: the only one)")
    p.add_argument("--timestamp", default=None, help="date text for the headers (default: from env.json)")
    p.add_argument("--bench", type=Path, nargs="+", default=[], help="extra luseg bench JSON files")
    p.add_argument("--no-figures", dest="figures", action="store_false", help="tables only")


def _cmd_report(args: argparse.Namespace) -> int:
    written = write_report(args.runs, args.out, args.profile, args.timestamp, args.figures, args.bench)
    for path in written:
        print(f"wrote {path}")
    return 0


def register(commands) -> None:
    add_arguments(commands.add("report", _cmd_report, "rebuild Tables I-V and figures from run artefacts"))
