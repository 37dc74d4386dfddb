"""The main job end to end on the smoke profile: simulate -> sweeps -> tables -> rerun recording.

This is what `nox -s reproduce_tables -- --profile smoke` runs, in a temporary working folder.
"""

from pathlib import Path

import pytest

from luseg.cli import main
from luseg.reproduce import reproduce

METHODS = ("PotCrackSeg", "CLFT", "InconSeg", "LuSeg")
ABLATION = ("Depth only", "RGB only", "no CDFM", "contrast source rgb")


@pytest.mark.slow
def test_smoke_pipeline(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    runs, reports = Path("runs"), Path("reports")
    assert reproduce("smoke", runs_root=runs, reports=reports) == 0

    main_md = (reports / "tables" / "main.md").read_text()
    for method in METHODS:
        assert f"| {method} " in main_md
    assert "\n- Profile: smoke\n" in main_md  # the header line of luseg.report.header
    assert "LunarSeg-sim" in main_md
    ablation_md = (reports / "tables" / "ablation.md").read_text()
    for row in ABLATION:
        assert row in ablation_md
    for name in ("main", "per_scene", "npo", "ablation", "runtime"):
        assert (reports / "tables" / f"{name}.csv").stat().st_size > 0
    # Every finished run holds test counts; nothing is left half-done.
    done = sorted(runs.glob("*/*/DONE"))
    assert len(done) >= 8
    assert all((d.parent / "eval" / "test_counts.npz").is_file() for d in done)

    # Rerunning is a no-op: every run is skipped, the tables come out byte-identical.
    before = {p: p.read_bytes() for p in (reports / "tables").iterdir()}
    assert reproduce("smoke", runs_root=runs, reports=reports) == 0
    assert {p: p.read_bytes() for p in (reports / "tables").iterdir()} == before

    # Every model of the main sweep side by side in one rerun recording.
    rrd = tmp_path / "main.rrd"
    assert main(["view", str(runs / "main"), "--out", str(rrd), "--frames", "2"]) == 0
    assert rrd.stat().st_size > 0
