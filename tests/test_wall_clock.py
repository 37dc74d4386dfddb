"""`<runs-root>/reproduce-<profile>.jsonl`: every `luseg reproduce` invocation is timed, resumed and shared
folders are summed without double counting, and Table I's header states the result."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

import luseg.reproduce as reproduce_module
from luseg.sweep import wall_clock

HERE = Path(__file__).parent


def write_lines(runs: Path, *lines: dict) -> None:
    """Invocation lines as `record` writes them, with chosen times (seconds after 2026-12-22 00:00 UTC)."""
    with open(wall_clock.path_for(runs, "cpu"), "a", encoding="utf-8") as f:
        for line in lines:
            start = 1_797_897_600 + line.pop("at")
            full = {
                "schema": wall_clock.SCHEMA, "profile": "cpu", "started": wall_clock._iso(start),
                "ended": wall_clock._iso(start + line["seconds"]), "exit_code": 0, "finished_at_start": 0,
                "finished_at_end": 20, "jobs": 2, "load_avg_1m": 0.1,
                "machine": {"cpu": "AMD EPYC", "cpu_microarch": "Zen 3", "cpu_flags": ["avx2"], "cpu_cores": 2},
            }  # fmt: skip
            f.write(json.dumps({**full, **line}) + "\n")


def test_one_invocation_from_an_empty_folder(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    write_lines(runs, {"at": 0, "seconds": 2 * 3600 + 14 * 60})
    line = wall_clock.wall_time_line(runs, "cpu")
    assert "**2 h 14 min**" in line and "one invocation" in line and "from an empty runs folder" in line
    assert "AMD EPYC (Zen 3), flags avx2, 2 CPUs" in line and "2 training processes" in line
    assert "not finished" not in line
    assert wall_clock.wall_time_line(runs, "smoke") is None  # another profile has no record


def test_resumed_and_overlapping_invocations_are_merged_not_summed(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    write_lines(
        runs,
        {"at": 0, "seconds": 3600, "exit_code": 130, "finished_at_end": 8},  # stopped by Ctrl-C
        {"at": 7200, "seconds": 1800, "finished_at_start": 8},  # resumed later
        {"at": 7800, "seconds": 1800, "finished_at_start": 8},  # a second process on the same folder
    )
    line = wall_clock.wall_time_line(runs, "cpu")
    assert "**1 h 40 min**" in line  # 60 min + the union of [120, 150] and [130, 160] min: 40
    assert "3 invocations (resumed)" in line and "from an empty runs folder" in line


def test_a_cut_line_and_a_no_op_rerun_are_left_out(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    write_lines(runs, {"at": 0, "seconds": 600, "finished_at_start": 3, "exit_code": 1})
    write_lines(runs, {"at": 900, "seconds": 12, "finished_at_start": 20})  # found everything finished
    with open(wall_clock.path_for(runs, "cpu"), "a") as f:
        f.write('{"schema": "luseg.reproduce_time/1", "started": "2026-12-2')  # a crash mid-write
    line = wall_clock.wall_time_line(runs, "cpu")
    assert "**10 min**" in line and "one invocation" in line
    assert "the first starting with 3 finished runs" in line and "exited with 1" in line
    (runs / "reproduce-cpu.jsonl").write_text("")
    write_lines(runs, {"at": 0, "seconds": 12, "finished_at_start": 20})
    assert wall_clock.wall_time_line(runs, "cpu") is None


def test_record_counts_finished_runs_once_and_appends(tmp_path):
    runs = tmp_path / "runs"
    (runs / "main" / "luseg-1").mkdir(parents=True)
    (runs / "main" / "luseg-1" / "DONE").write_text("")
    (runs / "ablation").mkdir()
    (runs / "ablation" / "luseg-1").symlink_to(runs / "main" / "luseg-1")  # one run in two sweeps
    assert wall_clock.finished_runs(runs) == 1
    for code in (130, 0):
        wall_clock.record(runs, "cpu", started=1_797_897_600.0, exit_code=code, jobs=2, finished_at_start=0)
    lines = wall_clock.load(runs, "cpu")
    assert [line["exit_code"] for line in lines] == [130, 0]
    assert lines[0]["finished_at_end"] == 1 and lines[0]["machine"]["cpu_cores"]


@pytest.mark.parametrize("stop, code", [(KeyboardInterrupt, 130), (RuntimeError, 1)])
def test_reproduce_times_an_invocation_that_stops(tmp_path, monkeypatch, stop, code):
    def sweeps(*args, **kwargs):
        raise stop()

    monkeypatch.setattr(reproduce_module, "build_plan", lambda *a, **k: None)
    monkeypatch.setattr(reproduce_module, "make_data", lambda plan, profile: False)
    monkeypatch.setattr(reproduce_module, "run_plan", sweeps)
    with pytest.raises(stop):
        reproduce_module.reproduce("cpu", runs_root=tmp_path / "runs", reports=tmp_path / "reports", jobs=1)
    (line,) = wall_clock.load(tmp_path / "runs", "cpu")
    assert line["exit_code"] == code and line["jobs"] == 1 and not (tmp_path / "reports").exists()


def test_table_one_states_the_wall_time_in_its_header(tmp_path):
    from luseg.report.build import build_tables

    runs = tmp_path / "runs"
    shutil.copytree(HERE / "fixtures" / "runs", runs, symlinks=True)
    before = build_tables(runs, tmp_path / "reports", "smoke")[0]["main"].header
    with open(wall_clock.path_for(runs, "smoke"), "w") as f:
        line = {"schema": wall_clock.SCHEMA, "started": "2026-12-22T00:49:17+00:00", "seconds": 5400.0,
                "exit_code": 0, "finished_at_start": 0, "finished_at_end": 9, "jobs": 2, "machine": {}}  # fmt: skip
        f.write(json.dumps(line) + "\n")
    header = build_tables(runs, tmp_path / "reports", "smoke")[0]["main"].header
    assert header[:-1] == [*before[:-1], header[-2]] and header[-1] == before[-1]  # before "Numbers"
    assert header[-2].startswith("- Wall time (`luseg reproduce`") and "**1 h 30 min**" in header[-2]
