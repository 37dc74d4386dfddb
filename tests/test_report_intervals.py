"""The report's comparisons: the two-level paired bootstrap, the Student t interval, Kendall's τ-b, the
trained-epochs and plateau-gain columns, the delta columns against the reference row, the paper's blocks
and the Markdown escaping of cell text (luseg.bootstrap, luseg.report)."""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
import sys
from itertools import product
from pathlib import Path

import numpy as np
import pytest
import yaml

from luseg.bootstrap import group_sums, paired_bootstrap_difference, two_level_paired_bootstrap
from luseg.metrics import SplitCounts, compute_metrics
from luseg.report.build import build_tables
from luseg.report.collect import Row, RunInfo
from luseg.report.deltas import NAMES as DELTA_NAMES
from luseg.report.ordering import kendall_tau_b, ordering_line, tau_values
from luseg.report.published import paper_tables, published_block
from luseg.report.stats import student_t_quantile, t_interval, two_level_difference
from luseg.report.table import Table, markdown_table, mean_std_column, text_column
from luseg.report.training_length import plateau_gain, training_values, windows_line
from luseg.runs import Run

HERE = Path(__file__).resolve().parent
FIXTURE = HERE / "fixtures" / "runs"
PAPER_SOURCE = Path("/work/shared/fixtures/published/luseg_paper_tables.yaml")
sys.path.insert(0, str(HERE))
import make_report_fixture as fixture  # noqa: E402  (the golden fixture's run writer)


def terrain(tp_neg: int, fn_neg: int, tp_pos: int, fn_pos: int) -> np.ndarray:
    """A terrain's 3x3 counts whose only errors are obstacle pixels predicted as background, so that
    IoU(neg) = tp_neg / (tp_neg + fn_neg) and IoU(pos) = tp_pos / (tp_pos + fn_pos)."""
    m = np.zeros((3, 3), np.int64)
    m[0, 0], m[1, 1], m[1, 0], m[2, 2], m[2, 0] = 100, tp_neg, fn_neg, tp_pos, fn_pos
    return m


PERFECT, HALF = terrain(4, 0, 4, 0), terrain(2, 2, 2, 2)  # mIoU 1 and 0.5
# Two seeds that disagree: seed 0 gains on terrain 0 (+0.25 overall), seed 1 loses everywhere (-0.5).
TOY = [
    (np.stack([PERFECT, HALF]), np.stack([HALF, HALF])),
    (np.stack([HALF, HALF]), np.stack([PERFECT, PERFECT])),
]


def miou(matrix: np.ndarray) -> float:
    return compute_metrics(matrix)["mIoU"]


# --- the two-level paired bootstrap ----------------------------------------------------------------------


def test_two_level_bootstrap_equals_the_hand_computation_on_two_seeds_and_two_terrains():
    # By hand: a resample draws seeds (0,0), (1,1) or one of each, and terrains likewise. Seed 0's
    # difference is +0.5 on terrains (0,0) (1 vs 0.5), 0 on (1,1), +0.25 mixed; seed 1's is -0.5 always.
    # So the resample values run from -0.5 (seeds (1,1)) to +0.5 (seeds (0,0), terrains (0,0)), and each
    # of the 16 equally likely draws has probability 1/16 > 2.5 %: the percentiles are those extremes.
    got = two_level_paired_bootstrap(TOY, n_boot=1000, seed=0)
    assert got["per_seed"] == pytest.approx([0.25, -0.5])
    assert got["point"] == pytest.approx(-0.125)
    assert (got["low"], got["high"]) == (pytest.approx(-0.5), pytest.approx(0.5))
    assert (got["n_seeds"], got["n_groups"], got["n_boot"]) == (2, 2, 1000)
    # The same 16 values, enumerated with the metrics module instead of the vectorised sums.
    values = []
    for seeds, terrains in product(product((0, 1), repeat=2), product((0, 1), repeat=2)):
        per_seed = [
            miou(TOY[s][0][list(terrains)].sum(0)) - miou(TOY[s][1][list(terrains)].sum(0)) for s in seeds
        ]
        values.append(np.mean(per_seed))
    assert (min(values), max(values)) == (pytest.approx(got["low"]), pytest.approx(got["high"]))
    # Seeds held fixed (terrain-only), by hand: terrains (0,0) -> (0.5 - 0.5) / 2 = 0, (1,1) -> -0.25,
    # mixed -> -0.125, so [-0.25, 0]: a quarter as wide, since it cannot see the seeds disagree.
    fixed = paired_bootstrap_difference(TOY, n_boot=1000, seed=0)
    assert (fixed["low"], fixed["high"]) == (pytest.approx(-0.25), pytest.approx(0.0))
    # Deterministic: a fixed generator seed.
    assert two_level_paired_bootstrap(TOY, n_boot=1000, seed=0) == got


def test_two_level_interval_is_at_least_as_wide_as_the_terrain_one_when_seeds_disagree():
    rng = np.random.default_rng(3)
    pairs = []
    for offset in (-0.15, 0.0, 0.15):  # the seeds disagree on the sign of the difference
        base = rng.integers(200, 400, size=(8, 3, 3))
        a, b = base.copy(), base.copy()
        shift = (offset * a[:, 1, 1]).astype(np.int64)  # move correct negatives to background in b or a
        target = b if offset > 0 else a
        target[:, 1, 1] -= np.abs(shift)
        target[:, 1, 0] += np.abs(shift)
        pairs.append((a, b))
    two = two_level_paired_bootstrap(pairs, n_boot=1000, seed=0)
    one = paired_bootstrap_difference(pairs, n_boot=1000, seed=0)
    assert two["point"] == pytest.approx(one["point"])
    assert two["high"] - two["low"] > 2 * (one["high"] - one["low"])
    # When the seeds agree exactly the seed level adds nothing: about the width of terrains alone (the
    # two draw their terrains from different random streams, hence not to the last digit).
    same = [pairs[2], pairs[2]]
    two, one = two_level_paired_bootstrap(same), paired_bootstrap_difference(same)
    assert two["high"] - two["low"] == pytest.approx(one["high"] - one["low"], rel=0.1)


def test_student_t_interval_uses_n_minus_one_degrees_of_freedom():
    for dof, value in ((1, 12.7062047), (2, 4.3026527), (4, 2.7764451), (10, 2.2281389), (30, 2.0422725)):
        assert student_t_quantile(0.975, dof) == pytest.approx(value, abs=1e-6)
    low, high = t_interval([0.25, -0.5])  # mean -0.125, s = 0.75 / sqrt(2), n = 2
    half = 12.7062047 * (0.75 / math.sqrt(2)) / math.sqrt(2)
    assert (low, high) == (pytest.approx(-0.125 - half), pytest.approx(-0.125 + half))
    assert all(math.isnan(v) for v in t_interval([0.3]))


def info(seed: int, pairs_index: int, side: int) -> RunInfo:
    """A RunInfo whose test counts are one toy seed's terrains as two images named by terrain."""
    counts = SplitCounts(keep_images=True)
    counts.add_images(TOY[pairs_index][side], ["", ""], ["LR_t0_f0", "LR_t1_f0"])
    return RunInfo(Path("nowhere"), f"r{seed}{side}", {"seed": seed}, {}, {}, _counts=counts)


def test_rows_are_paired_by_seed_and_need_a_common_seed():
    row = [info(0, 0, 0), info(1, 1, 0)]
    reference = [info(1, 1, 1), info(0, 0, 1)]  # another order: pairing is by seed
    diff = two_level_difference(row, reference)
    assert diff["seeds"] == [0, 1] and diff["per_seed"] == pytest.approx([0.25, -0.5])
    assert (diff["low"], diff["high"]) == (pytest.approx(-0.5), pytest.approx(0.5))
    assert diff["t_low"] == pytest.approx(t_interval([0.25, -0.5])[0])
    assert two_level_difference([info(0, 0, 0)], [info(1, 1, 1)]) is None  # no seed in common
    one = two_level_difference([info(0, 0, 0)], reference)
    assert one["seeds"] == [0] and math.isnan(one["t_low"])


# --- Kendall's τ-b ---------------------------------------------------------------------------------------


def test_kendall_tau_b_on_known_orderings():
    assert kendall_tau_b([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert kendall_tau_b([1, 2, 3, 4], [40, 30, 20, 10]) == pytest.approx(-1.0)
    # One tie in y: 5 concordant pairs, 0 discordant, 6 pairs of which 1 tied in y -> 5 / sqrt(6 * 5).
    assert kendall_tau_b([1, 2, 3, 4], [1, 2, 2, 3]) == pytest.approx(5 / math.sqrt(30))
    assert kendall_tau_b([1, 2, 3, 4], [2, 1, 3, 4]) == pytest.approx(4 / 6)  # one swap
    assert math.isnan(kendall_tau_b([1, 2], [3, 3])) and math.isnan(kendall_tau_b([1], [1]))
    assert tau_values(4) == pytest.approx([-1, -2 / 3, -1 / 3, 0, 1 / 3, 2 / 3, 1])


def test_ordering_line_of_a_reversed_table_and_of_too_few_rows():
    def main_table(values: dict[str, float]) -> Table:
        records = [{"method": k, "mIoU_mean": v} for k, v in values.items()]
        return Table.of("main", "T", [], ["method", "mIoU_mean"], records)

    paper_order = {"PotCrackSeg": 4.0, "CLFT": 5.0, "InconSeg": 3.0, "LuSeg": 1.0}  # paper: L > I > P > C
    line = ordering_line("main", main_table(paper_order))
    assert "Kendall τ = -1.00 over 4 methods" in line and "-0.33, 0.00, 0.33" in line
    assert "not a target" in line
    assert "n/a (1 methods in both tables" in ordering_line("main", main_table({"LuSeg": 50.0, "Mine": 1.0}))
    assert ordering_line("npo", main_table({"LuSeg": 50.0})) is None  # npo: only with 2 matching rows
    assert "Kendall τ = 1.00 over 2 methods" in ordering_line("npo", main_table({"LuSeg": 9.0, "CLFT": 1.0}))


# --- epochs and plateau gain -----------------------------------------------------------------------------


def curve_run(
    folder: Path, seed: int, curve: list[float], plateau: dict | None = None, model: str = "luseg"
) -> RunInfo:
    """A finished fixture run whose metrics.jsonl holds one epoch record per validation mIoU of `curve`."""
    cfg = fixture.config(model, seed)
    if plateau is not None:
        cfg["train"]["plateau"] = plateau
    rid = fixture.write_run(folder, cfg, model)
    run = Run(folder / rid)
    run.write_metrics([{"epoch": i + 1, "val": {"mIoU": v}, "best": True} for i, v in enumerate(curve)])
    return RunInfo(run.path, rid, cfg, {}, {})


def test_epochs_and_plateau_gain_of_known_curves(tmp_path):
    flat = [0.1, 0.2, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]
    climbing = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]
    a, b = curve_run(tmp_path, 0, flat), curve_run(tmp_path, 1, climbing[:6])
    assert training_values(Row("x", [a], 1)) == {"epochs": 8.0, "plateau_gain": pytest.approx(0.0)}
    # Max over seeds: seed 1's last 5 of 6 epochs reach 0.6 against 0.1 before: +50 points. Epochs: mean.
    assert training_values(Row("x", [a, b], 2)) == {"epochs": 7.0, "plateau_gain": pytest.approx(50.0)}
    # K from the config's train.plateau.window; a run of K epochs or fewer has no value.
    c = curve_run(tmp_path, 2, climbing, plateau={"window": 3, "min_gain": 0.5})
    assert training_values(Row("x", [c], 1))["plateau_gain"] == pytest.approx(30.0)  # 0.8 - 0.5
    header = windows_line([Row("x", [a, c], 2)])
    assert "(K = 3, 5)" in header and "stop once this gain is below 0.5 points" in header
    assert math.isnan(plateau_gain([{"epoch": i, "val": {"mIoU": 0.5}} for i in range(5)], 5))
    short = curve_run(tmp_path, 3, flat[:5])
    assert math.isnan(training_values(Row("x", [short], 1))["plateau_gain"])


def test_the_main_table_carries_epochs_and_plateau_gain_in_csv_and_markdown(tmp_path):
    runs, flat = tmp_path / "runs", [0.1, 0.2, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]
    for seed in (0, 1):
        curve_run(runs / "main", seed, flat)
        # Seed 1 stops at 7 epochs, where its last 5 (0.3) still beat the 0.2 before them: +10 points.
        curve_run(runs / "main", seed, flat[: 8 - seed], model="potcrackseg")
    tables, _ = build_tables(runs, tmp_path / "reports", "smoke")
    records = csv_records(tables["main"])
    assert (records["LuSeg"]["epochs"], records["LuSeg"]["plateau_gain"]) == ("8.00", "0.0000")
    assert (records["PotCrackSeg"]["epochs"], records["PotCrackSeg"]["plateau_gain"]) == ("7.50", "10.0000")
    md = tables["main"].markdown()
    assert table_line(md, "LuSeg").endswith("|    8.0 |         0.00 |")
    assert table_line(md, "PotCrackSeg").endswith("|    7.5 |        10.00 |")
    assert "| Epochs | Plateau gain |" in md and "(K = 5)" in md


def table_line(markdown: str, label: str) -> str:
    return next(x for x in markdown.splitlines() if x.startswith(f"| {label} "))


# --- the delta columns -----------------------------------------------------------------------------------


def csv_records(table: Table) -> dict[str, dict[str, str]]:
    return {r["method"]: r for r in csv.DictReader(io.StringIO(table.csv()))}


def test_ablation_deltas_are_paired_two_level_differences_from_the_lambda_zero_row(tmp_path):
    tables, collection = build_tables(FIXTURE, tmp_path / "reports", "smoke")
    rows = {row.label: row for row in collection.rows("ablation")[0]}
    records = csv_records(tables["ablation"])
    reference = "RGB+depth, no CDFM (λ = 0)"
    assert [records[reference][k] for k in DELTA_NAMES] == ["", "", "", ""]  # the reference row itself
    for label in ("Depth only", "RGB only", "RGB+depth+CDFM (LuSeg)"):
        pairs = []
        for seed in (0, 1):
            run = next(r for r in rows[label].runs if r.seed == seed)
            ref = next(r for r in rows[reference].runs if r.seed == seed)
            names = run.counts.image_names
            pairs.append((group_sums(run.counts.images, names)[0], group_sums(ref.counts.images, names)[0]))
        want = two_level_paired_bootstrap(pairs, n_boot=1000, seed=0)
        per_seed = [miou(a.sum(0)) - miou(b.sum(0)) for a, b in pairs]
        got = records[label]
        assert got["delta_vs"] == reference
        assert float(got["delta_mean"]) == pytest.approx(100 * np.mean(per_seed), abs=1e-4)
        assert float(got["delta_ci_low"]) == pytest.approx(100 * want["low"], abs=1e-4)
        assert float(got["delta_ci_high"]) == pytest.approx(100 * want["high"], abs=1e-4)
    md = tables["ablation"].markdown()
    cdfm = records["RGB+depth+CDFM (LuSeg)"]
    half = (float(cdfm["delta_ci_high"]) - float(cdfm["delta_ci_low"])) / 2
    assert f"differences smaller than ±{half:.2f} points are within the interval of the `RGB+depth+CDFM" in md
    note = next(x for x in md.splitlines() if x.startswith("- **CDFM effect**"))
    low, high = (float(cdfm[k]) for k in ("delta_ci_low", "delta_ci_high"))
    assert f"95% CI {low:+.2f} to {high:+.2f} (two-level" in note and "Student t interval" in note
    # The Stage I teacher: the RGB-only row's luseg_rgb runs, their test mIoU and trained epochs.
    teacher = [100 * miou(r.counts.total.matrix) for r in rows["RGB only"].runs]
    assert f"test mIoU {np.mean(teacher):.2f} ± {np.std(teacher, ddof=1):.2f}, 3.0 epochs trained" in note


def test_in_the_variants_table_luseg_is_the_reference_of_every_other_row(tmp_path):
    runs = tmp_path / "runs"
    shutil.copytree(FIXTURE, runs, symlinks=True)
    path = runs / "ablation" / "sweep-smoke.json"
    manifest = json.loads(path.read_text())
    path.write_text(json.dumps({**manifest, "sweep": "variants"}))  # rows shown in the ablation table
    tables, _ = build_tables(runs, tmp_path / "reports", "smoke")
    records = csv_records(tables["ablation"])
    assert records["RGB+depth+CDFM (LuSeg)"]["delta_vs"] == ""
    others = [label for label in records if label != "RGB+depth+CDFM (LuSeg)"]
    assert {records[label]["delta_vs"] for label in others} == {"RGB+depth+CDFM (LuSeg)"}
    # The same pair read the other way round: the ablation's CDFM delta with its sign turned.
    ablation = csv_records(build_tables(FIXTURE, tmp_path / "r", "smoke")[0]["ablation"])
    lambda_zero = float(records["RGB+depth, no CDFM (λ = 0)"]["delta_mean"])
    assert lambda_zero == pytest.approx(-float(ablation["RGB+depth+CDFM (LuSeg)"]["delta_mean"]), abs=1e-4)
    assert "**CDFM effect**" not in tables["ablation"].markdown()  # no λ = 0 reference: no CDFM pair


def test_a_variants_sweep_gets_a_table_of_its_own_with_luseg_as_reference(tmp_path):
    """A sweep with `table: variants` (experiments/sweeps/variants.yaml) feeds its own table, written
    only when such a sweep exists; the paper has no such table, so it has no paper block."""
    runs = tmp_path / "runs"
    shutil.copytree(FIXTURE, runs, symlinks=True)
    assert "variants" not in build_tables(runs, tmp_path / "r0", "smoke")[0]
    manifest = json.loads((runs / "ablation" / "sweep-smoke.json").read_text())
    (runs / "variants").mkdir()
    (runs / "variants" / "sweep-smoke.json").write_text(
        json.dumps({**manifest, "sweep": "variants", "table": "variants"})
    )
    tables, _ = build_tables(runs, tmp_path / "reports", "smoke")
    records = csv_records(tables["variants"])
    assert records["RGB+depth+CDFM (LuSeg)"]["delta_vs"] == ""
    assert {records[k]["delta_vs"] for k in records if k != "RGB+depth+CDFM (LuSeg)"} == {
        "RGB+depth+CDFM (LuSeg)"
    }
    assert tables["variants"].title.startswith("Fusion variants against LuSeg")
    assert not tables["variants"].published and list(tables)[-1] == "variants"


# --- the paper's blocks ----------------------------------------------------------------------------------


def test_every_table_shows_the_papers_own_numbers_in_a_block_of_its_own(tmp_path):
    tables, _ = build_tables(FIXTURE, tmp_path / "reports", "smoke")
    expected = {
        "main": ["90.56", "92.79"],
        "per_scene": ["| LR    | LuSeg       | 96.21 | 92.13 | 95.86 |"],
        "npo": ["83.74", "85.25"],
        "ablation": [
            "| Depth only     | 95.61 | 90.92 | 95.14 |      10.46 |",  # LunarSeg block
            "| Depth only     | 87.99 | 69.49 | 80.95 |       7.69 |",  # NPO block
        ],
        "runtime": ["| InconSeg    |      23.87 | 41.9 |"],
    }
    for name, texts in expected.items():
        ours, paper = tables[name].markdown().split("## The paper's numbers")
        for text in texts:
            assert text in paper and text not in ours, (name, text)
        assert "not given" not in paper
    assert published_block("ablation")[-1].startswith("The paper's rows and ours: Depth only ↔ `Depth only`")


@pytest.mark.skipif(not PAPER_SOURCE.is_file(), reason="the transcription's source is not on this machine")
def test_the_data_file_holds_the_papers_numbers_unchanged():
    source = yaml.safe_load(PAPER_SOURCE.read_text())
    assert paper_tables() == source


# --- Markdown escaping -----------------------------------------------------------------------------------


def test_a_pipe_or_a_line_break_in_a_label_cannot_shift_the_columns():
    records = [{"method": "Pot | Crack", "mIoU_mean": 40.0, "mIoU_std": 1.5},
               {"method": "two\nlines", "mIoU_mean": 30.0, "mIoU_std": math.nan}]  # fmt: skip
    columns = [text_column("Method", "method"), mean_std_column("mIoU | all", "mIoU")]
    table = Table.of("t", "T", ["- x"], ["method", "mIoU_mean", "mIoU_std"], records, columns=columns)
    assert table.markdown() == (
        "# T\n\n- x\n\n"
        "| Method       |  mIoU \\| all |\n"
        "| ------------ | -----------: |\n"
        "| Pot \\| Crack | 40.00 ± 1.50 |\n"
        "| two lines    |        30.00 |\n"
    )
    assert table.csv() == 'method,mIoU_mean,mIoU_std\nPot | Crack,40.0000,1.5000\n"two\nlines",30.0000,\n'
    assert markdown_table(["a|b"], [["x\r\ny"]]) == "| a\\|b |\n| ---- |\n| x y  |\n"


def test_a_pipe_in_a_sweep_label_keeps_every_row_of_the_report_aligned(tmp_path):
    runs = tmp_path / "runs"
    shutil.copytree(FIXTURE, runs, symlinks=True)
    path = runs / "main" / "sweep-smoke.json"
    manifest = json.loads(path.read_text())
    for entry in manifest["rows"]:
        entry["label"] = "Pot | Crack" if entry["label"] == "PotCrackSeg" else entry["label"]
    path.write_text(json.dumps(manifest))
    tables, _ = build_tables(runs, tmp_path / "reports", "smoke")
    md = tables["main"].markdown()
    lines = [x for x in md.split("## The paper")[0].splitlines() if x.startswith("| ")]
    unescaped = {x.replace("\\|", "").count("|") for x in lines}
    assert unescaped == {15} and any(x.startswith("| Pot \\| Crack ") for x in lines)
