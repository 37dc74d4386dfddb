"""Tables I–V from a runs folder: each table's builder, a clear placeholder where runs are missing,
the line saying how far our ordering agrees with the paper's, and the paper's block under every table."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from luseg.report.ablation import ablation_table
from luseg.report.bench_rows import bench_files, load_bench
from luseg.report.collect import Collection
from luseg.report.contents import OPTIONAL_TABLES, TABLES, TITLES
from luseg.report.deltas import paper_ablation_rows
from luseg.report.header import dataset_name
from luseg.report.metric_table import metric_table
from luseg.report.ordering import ordering_line
from luseg.report.per_scene import per_scene_table
from luseg.report.published import published_block
from luseg.report.runtime import runtime_table
from luseg.report.table import Table
from luseg.sweep.wall_clock import wall_time_line


def build_tables(
    runs: str | Path,
    out: str | Path,
    profile: str | None = None,
    timestamp: str | None = None,
    bench: Sequence[Path] = (),
) -> tuple[dict[str, Table], Collection]:
    """Tables I–V (name -> Table, in TABLES order) and the runs they were built from."""
    runs, out = Path(runs), Path(out)
    collection = Collection(runs, profile)
    files = bench_files(runs, out, collection.profile, bench)
    bench_rows = load_bench(files)
    tables = {
        "main": metric_table("main", collection, timestamp) or _no_runs("main", collection.profile),
        "per_scene": per_scene_table(collection, timestamp) or _no_runs("per_scene", collection.profile),
        "npo": metric_table("npo", collection, timestamp) or _no_npo(collection.profile),
        "ablation": ablation_table(collection, bench_rows, timestamp)
        or _no_runs("ablation", collection.profile),
        "runtime": runtime_table(collection.profile, bench_rows, files, timestamp),
    }
    wall_time = wall_time_line(runs, collection.profile)
    if wall_time is not None and tables["main"].header:  # the job's cost, once, beside Table I's hardware
        tables["main"].header.insert(len(tables["main"].header) - 1, wall_time)
    if "variants" in collection.manifests:
        tables["variants"] = ablation_table(collection, bench_rows, timestamp, "variants") or _no_runs(
            "variants", collection.profile
        )
    ablation_rows, ablation_manifest = collection.rows("ablation")
    block = "NPO" if dataset_name(ablation_manifest, ablation_rows) == "NPO" else "LunarSeg"
    for name, table in tables.items():
        if name in OPTIONAL_TABLES:  # the paper has no such table: nothing to compare with
            continue
        line = ordering_line(name, table, paper_ablation_rows(ablation_rows), block)
        if line is not None:
            table.notes.append(line)
        table.published = published_block(name)
    return {name: tables[name] for name in (*TABLES, *OPTIONAL_TABLES) if name in tables}, collection


def _placeholder(name: str, title: str, profile: str, text: str) -> Table:
    return Table.of(name, title, [f"- Profile: {profile}"], ["method"], [], empty_text=text)


def _no_runs(name: str, profile: str) -> Table:
    sweep = "main" if name == "per_scene" else name
    text = (
        f"No finished runs for this table yet: run `luseg sweep experiments/sweeps/{sweep}.yaml --profile "
        f"{profile}` and rebuild the report."
    )
    return _placeholder(name, TITLES[name], profile, text)


def _no_npo(profile: str) -> Table:
    text = (
        "No NPO runs exist yet. NPO cannot be downloaded from the project's machines; with a copy of the release "
        "(layout: left/, depth/, labels/, train.txt, validation.txt, test.txt) run\n\n"
        f"    luseg sweep experiments/sweeps/npo.yaml --profile {profile} --npo-root /path/to/NPO\n\n"
        "and rebuild this report (`luseg report`)."
    )
    return _placeholder("npo", TITLES["npo"], profile, text)
