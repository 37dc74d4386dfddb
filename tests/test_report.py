"""Tables I–V from run artefacts (luseg.report).

The golden test rebuilds the tables from the fixture runs folder tests/fixtures/runs (written by
tests/make_report_fixture.py) and compares them byte for byte with tests/fixtures/expected/. The other
tests recompute numbers from the counts files independently and check the honest-label branches
(no NPO runs, no bench rows, GPU rows, no manifest).
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from luseg.bootstrap import bootstrap_miou
from luseg.cli import main as cli_main
from luseg.errors import LusegError
from luseg.metrics import SplitCounts, compute_metrics
from luseg.report.bench_rows import config_size
from luseg.report.build import build_tables
from luseg.report.cli import write_report
from luseg.report.contents import TABLES
from luseg.report.stats import mean_std
from luseg.report.table import (
    Table,
    markdown_table,
    mean_std_column,
    mean_std_text,
    number_column,
    text_column,
)

HERE = Path(__file__).resolve().parent
FIXTURE = HERE / "fixtures" / "runs"
EXPECTED = HERE / "fixtures" / "expected"


def copy_fixture(tmp_path: Path) -> Path:
    runs = tmp_path / "runs"
    shutil.copytree(FIXTURE, runs, symlinks=True)
    return runs


def manifest_rows(runs: Path, sweep: str, label: str) -> list[dict]:
    manifest = json.loads((runs / sweep / "sweep-smoke.json").read_text())
    return [r for r in manifest["rows"] if r["label"] == label]


def counts_of(runs: Path, rid: str) -> SplitCounts:
    (path,) = [p for p in runs.glob(f"*/{rid}/eval/test_counts.npz")]
    return SplitCounts.load_npz(path)


def table_row(markdown: str, label: str) -> list[str]:
    for line in markdown.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells and cells[0] == label:
            return cells
    raise AssertionError(f"no row {label!r}")


def table_cell(markdown: str, label: str, title: str) -> str:
    """The cell of row `label` under the column titled `title` (our table: the first one in the text)."""
    return table_row(markdown, label)[table_row(markdown, "Method").index(title)]


# --- golden files ------------------------------------------------------------------------------------


def test_tables_match_the_golden_files_byte_for_byte(tmp_path):
    out = tmp_path / "reports"
    write_report(FIXTURE, out, "smoke", figures=False)
    names = sorted(p.name for p in (out / "tables").iterdir())
    assert names == sorted(f"{t}{s}" for t in TABLES for s in (".md", ".csv"))
    for name in names:
        got, want = (out / "tables" / name).read_bytes(), (EXPECTED / name).read_bytes()
        assert got == want, (
            f"{name} differs from tests/fixtures/expected/{name} (python tests/make_report_fixture.py)"
        )
    # Regenerating from the same runs gives the same bytes (no clock, no dict-order dependence).
    write_report(FIXTURE, tmp_path / "again", "smoke", figures=False)
    for name in names:
        assert (tmp_path / "again" / "tables" / name).read_bytes() == (out / "tables" / name).read_bytes()


def test_numbers_are_recomputed_from_the_counts_files(tmp_path):
    tables, _ = build_tables(FIXTURE, tmp_path / "reports", "smoke")
    md = tables["main"].markdown()
    # LuSeg, two seeds: per-seed mIoU from the counts, mean ± sample std, bootstrap over pooled images.
    rows = manifest_rows(FIXTURE, "main", "LuSeg")
    counts = [counts_of(FIXTURE, r["run_id"]) for r in rows]
    mious = [compute_metrics(c.total.matrix)["mIoU"] for c in counts]
    cells = table_row(md, "LuSeg")
    assert cells[1] == "0,1"
    assert cells[9] == f"{100 * np.mean(mious):.2f} ± {100 * np.std(mious, ddof=1):.2f}"
    pooled = counts[0].images + counts[1].images  # same test images in the same order
    boot = bootstrap_miou(pooled, n_boot=1000, seed=0)
    assert cells[10] == f"{100 * boot['low']:.2f}–{100 * boot['high']:.2f}"
    # The unfinished CLFT seed is left out and named.
    assert table_row(md, "CLFT")[1] == "0"
    (missing,) = [r["path"] for r in manifest_rows(FIXTURE, "main", "CLFT") if r["seed"] == 1]
    assert f"without DONE or test counts: {missing}" in md
    # CSV holds the same numbers with more digits.
    csv_row = next(line for line in tables["main"].csv().splitlines() if line.startswith("LuSeg,"))
    assert f"{100 * np.mean(mious):.4f}" in csv_row.split(",")


def test_per_scene_rows_come_from_the_scene_matrices(tmp_path):
    tables, _ = build_tables(FIXTURE, tmp_path / "reports", "smoke")
    md = tables["per_scene"].markdown()
    (row,) = [r for r in manifest_rows(FIXTURE, "main", "InconSeg") if r["seed"] == 0][:1]
    counts = counts_of(FIXTURE, row["run_id"])
    other = counts_of(
        FIXTURE, next(r["run_id"] for r in manifest_rows(FIXTURE, "main", "InconSeg") if r["seed"] == 1)
    )
    for scene in ("LR", "LF", "HR", "HF"):
        values = [compute_metrics(c.scenes[scene].matrix)["iou_positive"] for c in (counts, other)]
        line = next(x for x in md.splitlines() if x.startswith(f"| {scene} ") and "| InconSeg " in x)
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[3] == "2"  # images of that scene
        assert cells[8] == f"{100 * np.mean(values):.2f} ± {100 * np.std(values, ddof=1):.2f}"
    assert md.index("| LR ") < md.index("| LF ") < md.index("| HR ") < md.index("| HF ")


def test_headers_state_profile_dataset_seeds_hardware_date_and_rules(tmp_path):
    tables, _ = build_tables(FIXTURE, tmp_path / "reports", "smoke")
    header = "\n".join(tables["main"].header)
    for text in ("Profile: smoke", "LunarSeg-sim", "generator seed 7", "48 frames", "64x96 (HxW)", "Seeds: 0, 1", "x86_64 (cpu, 2 threads",
                 "2025-06-01 to 2025-06-02", "nanmean over the", "best validation mIoU"):  # fmt: skip
        assert text in header, text
    md = tables["main"].markdown()
    ours, paper = md.split("## The paper's numbers")
    luseg = (
        "| LuSeg       |   94.12 |   88.35 |  93.81 |   98.91 |   97.23 |  98.59 | 96.52 | 92.79 | 96.20 |"
    )
    assert "88.35" not in ours and luseg in paper
    assert "ImageNet-pretrained, 480×640 inputs" in paper and "not given" not in md
    tables, _ = build_tables(FIXTURE, tmp_path / "reports", "smoke", timestamp="2030-01-01")
    assert "- Date: 2030-01-01" in tables["main"].markdown()


def test_ablation_runtime_column_matches_bench_rows_by_model_and_size(tmp_path):
    tables, _ = build_tables(FIXTURE, tmp_path / "reports", "smoke")
    md = tables["ablation"].markdown()
    bench = json.loads((FIXTURE / "runtime" / "bench-smoke.json").read_text())
    fp32 = {b["model"]: b["median_ms"] for b in bench if b["precision"] == "fp32"}
    assert "Latency ms (cpu, fp32, batch 1)" in md
    latency = "Latency ms (cpu, fp32, batch 1)"
    assert table_cell(md, "Depth only", latency) == f"{fp32['luseg_depth']:.2f}"
    assert table_cell(md, "RGB only", latency) == f"{fp32['luseg_rgb']:.2f}"
    assert table_cell(md, "RGB+depth, no CDFM (λ = 0)", latency) == f"{fp32['luseg']:.2f}"
    # The RGB-only and LuSeg rows live in main/ (shared runs), found by run id.
    assert "10 finished runs of the 10" in md


# --- honest labels when something is missing ---------------------------------------------------------


def test_no_npo_runs_and_no_bench_rows_say_so(tmp_path):
    runs = copy_fixture(tmp_path)
    shutil.rmtree(runs / "npo")
    shutil.rmtree(runs / "runtime")
    tables, _ = build_tables(runs, tmp_path / "reports", "smoke")
    npo = tables["npo"].markdown()
    assert "No NPO runs exist yet" in npo and "--npo-root" in npo and "83.74" in npo  # the paper's InconSeg
    assert "Ordering agreement" not in npo  # no NPO rows of ours to order
    runtime = tables["runtime"].markdown()
    assert "no GPU numbers exist yet" in runtime and "No bench rows yet" in runtime
    assert table_cell(tables["ablation"].markdown(), "Depth only", "Latency ms") == "not measured"


def test_gpu_rows_from_reports_bench_get_their_own_column(tmp_path):
    out = tmp_path / "reports"
    (out / "bench").mkdir(parents=True)
    row = {"model": "luseg", "size": "64x96", "batch": 1, "precision": "fp32", "device": "cuda",
           "median_ms": 3.25, "p90_ms": 3.5, "hardware": {"device_name": "NVIDIA H100"}}  # fmt: skip
    (out / "bench" / "gpu.json").write_text(json.dumps({"rows": [row]}))
    tables, _ = build_tables(FIXTURE, out, "smoke")
    runtime = tables["runtime"].markdown()
    assert (
        "no GPU numbers" not in runtime and "NVIDIA H100" in runtime and "reports/bench/gpu.json" in runtime
    )
    ablation = tables["ablation"].markdown()
    assert "Latency ms (cuda, fp32, batch 1)" in ablation
    cpu, cuda = "Latency ms (cpu, fp32, batch 1)", "Latency ms (cuda, fp32, batch 1)"
    assert [table_cell(ablation, "RGB+depth+CDFM (LuSeg)", t) for t in (cpu, cuda)] == ["22.50", "3.25"]
    assert [table_cell(ablation, "Depth only", t) for t in (cpu, cuda)] == ["29.50", "not measured"]
    (out / "bench" / "bad.json").write_text("{not json")
    with pytest.raises(LusegError, match=r"bad\.json"):
        build_tables(FIXTURE, out, "smoke")


def test_without_manifests_rows_are_grouped_by_config_and_teachers_left_out(tmp_path):
    runs = copy_fixture(tmp_path)
    for path in runs.glob("*/sweep-*.json"):
        path.unlink()
    tables, _ = build_tables(runs, tmp_path / "reports", "smoke")
    md = tables["main"].markdown()
    assert "no sweep manifest" in md
    labels = tables["main"].methods
    assert labels == ["PotCrackSeg", "CLFT", "InconSeg", "LuSeg"]  # the luseg_rgb teachers are not rows
    assert table_row(md, "LuSeg")[1] == "0,1"


def test_profile_must_be_named_when_several_exist(tmp_path):
    runs = copy_fixture(tmp_path)
    manifest = json.loads((runs / "main" / "sweep-smoke.json").read_text())
    (runs / "main" / "sweep-cpu.json").write_text(json.dumps({**manifest, "profile": "cpu", "rows": []}))
    with pytest.raises(LusegError, match="pass --profile"):
        build_tables(runs, tmp_path / "reports")
    tables, _ = build_tables(runs, tmp_path / "reports", "smoke")
    assert not tables["main"].frame.empty


def test_markdown_table_pads_and_aligns():
    text = markdown_table(["Method", "mIoU"], [["A", "1.00"], ["Longer", "10.00"]])
    assert text == "| Method |  mIoU |\n| ------ | ----: |\n| A      |  1.00 |\n| Longer | 10.00 |\n"


def test_one_frame_renders_to_markdown_and_csv_with_fixed_formats():
    columns = [text_column("Method", "method"), mean_std_column("mIoU", "mIoU"), number_column("ms", "ms")]
    records = [
        {
            "method": "A, b",
            "mIoU_mean": 51.38992,
            "mIoU_std": 1.3115,
            "ms": 22.5,
            "runs": ["r1", "r2"],
            "n": 3,
        },
        {"method": "C", "mIoU_mean": 40.0, "mIoU_std": math.nan, "ms": None, "runs": [], "n": None},
    ]
    names = ["method", "mIoU_mean", "mIoU_std", "ms", "runs", "n"]
    table = Table.of("t", "T", ["- x"], names, records, columns=columns, csv_formats={"ms": ".2f"})
    assert table.csv() == (
        'method,mIoU_mean,mIoU_std,ms,runs,n\n"A, b",51.3899,1.3115,22.50,r1 r2,3\nC,40.0000,,,,\n'
    )
    assert table.markdown() == (
        "# T\n\n- x\n\n| Method |         mIoU |    ms |\n| ------ | -----------: | ----: |\n"
        "| A, b   | 51.39 ± 1.31 | 22.50 |\n| C      |        40.00 |   n/a |\n"
    )
    with pytest.raises(ValueError, match="extra"):
        Table.of("t", "T", [], ["method"], [{"method": "A", "extra": 1}])


def test_bench_sizes_read_height_first_from_lists_and_text():
    assert config_size([64, 96]) == config_size("64x96") == (64, 96)
    assert config_size(None) is None
    with pytest.raises(LusegError, match="HEIGHTxWIDTH"):
        config_size("64 by 96")


# --- command line and figures ------------------------------------------------------------------------


def test_luseg_report_cli_in_process_and_as_a_subprocess_write_tables_and_figures(tmp_path, capsys):
    out = tmp_path / "reports"
    assert cli_main(["report", "--runs", str(FIXTURE), "--out", str(out), "--profile", "smoke"]) == 0
    assert "wrote" in capsys.readouterr().out
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert figures == [f"{t}_{k}.png" for t in ("ablation", "main", "npo") for k in ("curves", "iou")]
    for name in figures:
        assert (out / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("main.md", "runtime.csv"):
        assert (out / "tables" / name).read_bytes() == (EXPECTED / name).read_bytes()
    rc = subprocess.run(
        [sys.executable, "-m", "luseg.cli", "report", "--runs", str(FIXTURE), "--out", str(tmp_path / "m"),
         "--profile", "smoke", "--no-figures"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert rc.returncode == 0, rc.stderr
    assert (tmp_path / "m" / "tables" / "ablation.md").read_bytes() == (EXPECTED / "ablation.md").read_bytes()
    assert not (tmp_path / "m" / "figures").exists()
    assert cli_main(["report", "--runs", str(tmp_path / "nowhere"), "--out", str(out)]) == 2


def test_metric_means_skip_nan_seeds():
    m, s, n = mean_std([0.5, math.nan])
    assert (m, n) == (0.5, 1) and math.isnan(s)
    assert mean_std_text(100 * m, 100 * s) == "50.00"
    assert mean_std_text(*mean_std([])[:2]) == "n/a"
    m, s, n = mean_std([0.1, 0.3])
    assert (round(m, 6), round(s, 6), n) == (0.2, round(float(np.std([0.1, 0.3], ddof=1)), 6), 2)
    assert mean_std_text(100 * m, 100 * s) == f"20.00 ± {100 * s:.2f}"


def test_runtime_rows_of_int8_forms_say_what_stayed_in_fp32():
    from luseg.report.bench_rows import BenchRow
    from luseg.report.runtime import runtime_table

    base = {"model": "luseg", "size": [480, 640], "batch": 1, "device": "cpu", "median_ms": 100.0}
    rows = [
        BenchRow("a.json", {**base, "precision": "fp32", "median_ms": 400.0}),
        BenchRow(
            "a.json", {**base, "precision": "onnxruntime_int8", "int8": {"fp32_parts": ["gates", "stems"]}}
        ),
        BenchRow(
            "a.json", {**base, "precision": "onnxruntime_int8", "int8": {"format": "QDQ"}}
        ),  # before the switch
    ]
    text = runtime_table("paper", rows, [("a.json", Path("a.json"))], "2026-12-17").markdown()
    assert "onnxruntime_int8 (fp32: gates, stems)" in text and "onnxruntime_int8 (all int8)" in text
    assert "4.00×" in text  # the int8 rows still compare with their setting's fp32 row


def test_runtime_fast_rows_name_the_form_that_ran():
    from luseg.report.bench_rows import BenchRow
    from luseg.report.runtime import runtime_table

    base = {"model": "luseg", "size": [96, 128], "batch": 1, "device": "cpu"}
    measured = {"fast_form": "torch_fp32_cl", "fast_form_why": "measured"}
    rows = [
        BenchRow("a.json", {**base, "precision": "fp32", "median_ms": 30.0}),
        BenchRow("a.json", {**base, "precision": "fast", "median_ms": 20.0, **measured}),
        BenchRow("a.json", {**base, "precision": "fast", "median_ms": 25.0}),  # a row from before forms
    ]
    table = runtime_table("cpu", rows, [("a.json", Path("a.json"))], "2026-12-22")
    text = table.markdown()
    assert "fast (torch_fp32_cl, measured)" in text and "1.50×" in text
    assert "| fast " in text  # the old row keeps its plain precision


def test_runtime_rows_timed_on_a_busy_machine_are_named_in_the_header():
    from luseg.report.bench_rows import BenchRow
    from luseg.report.runtime import runtime_table

    base = {"model": "luseg", "size": [480, 640], "batch": 1, "device": "cpu", "median_ms": 100.0,
            "hardware": {"cpu_cores": 2}}  # fmt: skip
    quiet = BenchRow("a.json", {**base, "precision": "fp32", "load_avg_1m": [0.4, 1.1]})
    busy = BenchRow("a.json", {**base, "precision": "fast", "load_avg_1m": [1.8, 3.6]})
    text = runtime_table("paper", [quiet, busy], [("a.json", Path("a.json"))], "2026-12-21").markdown()
    assert "- Busy machine:" in text and "fast (1-minute load 3.6 on 2 CPUs)" in text and "fp32 (" not in text
    assert "Busy machine" not in runtime_table("paper", [quiet], [], "2026-12-21").markdown()
    # A row that measured its neighbours is judged by them, not by a load average that remembers earlier work.
    alone = BenchRow(
        "a.json", {**base, "precision": "fp32", "load_avg_1m": [2.5, 2.3], "neighbour_cpus": 0.02}
    )
    shared = BenchRow(
        "a.json", {**base, "precision": "fast", "load_avg_1m": [0.1, 0.4], "neighbour_cpus": 0.9}
    )
    text = runtime_table("paper", [alone, shared], [], "2026-12-21").markdown()
    assert "fast (other processes used 0.90 of 2 CPUs)" in text and "fp32 (" not in text


def test_the_selection_line_says_when_the_runs_kept_a_weight_average():
    from luseg.report.collect import RunInfo
    from luseg.report.header import SELECTION, selection_line

    def run(ema):
        train = {"epochs": 1} | ({"ema": {"decay": ema}} if ema else {})
        return RunInfo(
            Path("r"), "id", {"train": train}, {}, {"checkpoint": "best", "selected_on": "validation"}
        )

    assert selection_line([run(None)]) == SELECTION
    averaged = selection_line([run(0.99), run(0.99)])
    assert (
        averaged.startswith(SELECTION) and "moving average of the weights (train.ema, decay 0.99)" in averaged
    )
    assert "some runs: the live weights" in selection_line([run(0.99), run(None)])
