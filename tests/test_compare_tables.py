"""experiments/compare_tables.py: two builds of a table, row by row."""

from __future__ import annotations

from pathlib import Path

from conftest import experiment_script


def script():
    return experiment_script("compare_tables")


def write(path: Path, rows: list[tuple[str, str, str, str]]) -> Path:
    lines = ["method,seeds,mIoU_mean,mIoU_std"] + [",".join(f'"{v}"' for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_rows_are_matched_by_label_with_the_change_of_mean_and_std(tmp_path, capsys):
    before = write(tmp_path / "a.csv", [("LuSeg", "0 1 2", "37.0", "2.5"), ("Old row", "0", "10", "")])
    after = write(tmp_path / "b.csv", [("New row", "0", "5", ""), ("LuSeg", "0 1 2", "38.5", "1.0")])
    assert script().main([str(before), str(after)]) == 0
    out = capsys.readouterr().out
    assert "| LuSeg | 0,1,2 | 37.00 ± 2.50 | 38.50 ± 1.00 | +1.50 | -1.50 |" in out
    assert "In one file only: New row (after); Old row (before)" in out


def test_a_missing_or_foreign_file_is_one_line(tmp_path, capsys):
    assert script().main([str(tmp_path / "none.csv"), str(tmp_path / "none.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    try:
        script().main([str(tmp_path / "x.csv"), str(tmp_path / "x.csv")])
    except SystemExit as stop:
        assert "not a results table CSV" in str(stop)
    else:
        raise AssertionError("a CSV without a method column was accepted")
