"""Damaged inputs and refused outputs: each is the right result or one line, exit 2, nothing half-written.

A run folder's config.yaml cut short or not written by luseg, non-UTF-8 and torn files, a full disk
(simulated by making a write fail with ENOSPC, and for real on a 64 KiB tmpfs where the machine allows
mounting one), seeds no RNG accepts, outputs that name a folder or sit under a file, `luseg view` with
no viewer to open, and the report's thread-count line. Runs come from the report's fixture folder.
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

import luseg.atomic
from luseg.atomic import atomic_torch_save, atomic_write, check_writable
from luseg.cli import main
from luseg.config_schema import SEED_MAX, check_config
from luseg.errors import LusegError
from luseg.runs import Run

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "runs"


@pytest.fixture
def runs(tmp_path: Path) -> Path:
    shutil.copytree(FIXTURE, tmp_path / "runs")
    return tmp_path / "runs"


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def first_run(runs: Path, model: str) -> Path:
    return sorted((runs / "main").glob(f"{model}-*"))[0]


def cut(path: Path, lines: int = 12) -> None:
    path.write_text("".join(path.read_text().splitlines(keepends=True)[:lines]))


def report(runs: Path, out: Path, *extra: str) -> int:
    return main(["report", "--runs", str(runs), "--out", str(out), "--profile", "smoke", *extra])


# --- a cut or foreign config.yaml ------------------------------------------------------------------


def test_read_config_refuses_a_cut_or_foreign_config(runs):
    run = Run(first_run(runs, "inconseg"))
    cut(run.config)
    with pytest.raises(LusegError, match=rf"{run.config}: not a complete run config \(no 'model.name'"):
        run.read_config()
    run.config.write_text("name: something else\nversion: 3\n")
    with pytest.raises(LusegError, match=r"config.yaml: not a complete run config"):
        run.read_config()
    run.config.write_text(Path(FIXTURE / "main" / run.path.name / "config.yaml").read_text() + "epochz: 3\n")
    with pytest.raises(LusegError, match=r"config.yaml: unknown config key 'epochz'"):
        run.read_config()


def test_report_names_a_finished_run_it_cannot_use(runs, tmp_path, capsys):
    broken = first_run(runs, "inconseg")
    cut(broken / "config.yaml")
    assert report(runs, tmp_path / "reports", "--no-figures") == 0
    main_md = (tmp_path / "reports" / "tables" / "main.md").read_text()
    runs_line = next(line for line in main_md.splitlines() if line.startswith("- Runs:"))
    assert f"finished but not used: main/{broken.name} (config.yaml: not a complete run config" in runs_line
    assert "6 finished runs of the 8" in runs_line  # the cut run is planned, not counted as finished


def test_report_names_a_run_of_another_profile(runs, tmp_path):
    run = Run(first_run(runs, "inconseg"))
    run.config.write_text(run.config.read_text().replace("profile: smoke", "profile: cpu"))
    assert report(runs, tmp_path / "reports", "--no-figures") == 0
    text = (tmp_path / "reports" / "tables" / "main.md").read_text()
    assert f"main/{run.path.name} (profile cpu, not smoke)" in text


def test_evaluate_refuses_a_cut_config_before_writing(runs, capsys):
    run = Run(first_run(runs, "inconseg"))
    before = run.eval_json("test").read_bytes()
    cut(run.config)
    assert main(["evaluate", str(run.path), "--device", "cpu"]) == 2
    assert f"{run.config}: not a complete run config" in one_line(capsys)
    assert run.eval_json("test").read_bytes() == before


# --- non-UTF-8 and torn files ----------------------------------------------------------------------


def test_non_utf8_config_and_metrics_are_one_line(runs):
    run = Run(first_run(runs, "clft"))
    run.metrics.write_bytes(b'{"epoch": 1, "note": "\xff"}\n')
    with pytest.raises(LusegError, match=rf"{run.metrics}: not UTF-8 text \(byte 0xff at offset 22\)"):
        run.read_metrics()
    run.config.write_bytes(run.config.read_bytes().replace(b"clft", b"cl\xe9ft"))
    with pytest.raises(LusegError, match=rf"{run.config}: not UTF-8 text"):
        run.read_config()


def test_a_torn_metrics_line_names_file_and_line(runs, tmp_path, capsys):
    run = Run(first_run(runs, "luseg"))
    lines = run.metrics.read_text().splitlines()
    run.metrics.write_text("\n".join([*lines[:2], lines[2][:15]]) + "\n")
    with pytest.raises(LusegError, match=rf"{run.metrics}: line 3 is not valid JSON"):
        run.read_metrics()
    assert report(runs, tmp_path / "reports") == 2  # the figures read the curves
    assert f"{run.metrics}: line 3 is not valid JSON" in one_line(capsys)
    assert not (tmp_path / "reports").exists()  # refused before the first table was written


# --- a full disk -----------------------------------------------------------------------------------


def full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_enospc_in_an_atomic_write_is_one_line_and_keeps_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "metrics.jsonl"
    target.write_text("old\n")
    monkeypatch.setattr(luseg.atomic.os, "fsync", full_disk)
    with pytest.raises(LusegError, match=f"^no space left on device while writing {target}$"):
        atomic_write(target, "new\n")
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.jsonl"]  # no temporary left behind


def test_torch_save_short_write_is_the_enospc_line(tmp_path, monkeypatch):
    def short_write(obj, f):
        raise RuntimeError("[enforce fail at inline_container.cc:603] . unexpected pos 4160 vs 4054")

    monkeypatch.setattr(luseg.atomic.torch, "save", short_write)
    target = tmp_path / "checkpoints" / "last.pt"
    with pytest.raises(LusegError, match=f"^no space left on device while writing {target}$"):
        atomic_torch_save({"w": torch.zeros(3)}, target)
    assert list(target.parent.iterdir()) == []


def test_report_on_a_full_disk_is_one_line(runs, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(luseg.atomic.os, "fsync", full_disk)
    assert report(runs, tmp_path / "reports", "--no-figures") == 2
    assert one_line(capsys).startswith("error: no space left on device while writing ")


def test_enospc_from_outside_luseg_writers_is_one_line(monkeypatch, capsys):
    def handler(args):
        raise OSError(errno.ENOSPC, "No space left on device", "/x/viz.rrd")

    import luseg.report.cli as report_cli

    monkeypatch.setattr(report_cli, "register", lambda c: c.add("report", handler, "r"))
    assert main(["report"]) == 2
    assert one_line(capsys) == "error: no space left on device while writing /x/viz.rrd"


@pytest.fixture
def tiny_tmpfs(tmp_path: Path):
    folder = tmp_path / "small"
    folder.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root and mount(8)")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"this machine does not allow mounting a tmpfs: {done.stderr.decode().strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=False)


def test_a_real_full_tmpfs(tiny_tmpfs):
    target = tiny_tmpfs / "checkpoints" / "best.pt"
    with pytest.raises(LusegError, match=f"^no space left on device while writing {target}$"):
        atomic_torch_save({"model": torch.zeros(256, 1024)}, target)  # 1 MiB into 64 KiB
    with pytest.raises(LusegError, match=f"^no space left on device while writing {tiny_tmpfs / 'm.jsonl'}$"):
        atomic_write(tiny_tmpfs / "m.jsonl", "x" * (1 << 20))
    assert [p for p in tiny_tmpfs.rglob("*") if p.is_file()] == []


# --- seeds -----------------------------------------------------------------------------------------


def test_seed_range_is_checked_at_config_time(tmp_path, capsys):
    check_config({"seed": SEED_MAX})
    for bad in (10**20, 2**32, -1):
        with pytest.raises(LusegError, match=rf"^seed: expected an integer in \[0, {SEED_MAX}\]"):
            check_config({"seed": bad})
    argv = ["train", "--model", "luseg_rgb", "--profile", "smoke", "--out", str(tmp_path / "r")]
    assert main([*argv, "--set", "seed=100000000000000000000"]) == 2  # refused by resolve, before training
    assert "seed: expected an integer in [0, 4294967295]" in one_line(capsys)
    assert not (tmp_path / "r").exists()


# --- outputs that cannot become files --------------------------------------------------------------


def test_check_writable(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(LusegError, match=f"^cannot write {tmp_path}: it is a folder"):
        check_writable(tmp_path)
    with pytest.raises(LusegError, match="is a file, not a folder"):
        check_writable(tmp_path / "file" / "out.png")
    check_writable(tmp_path / "new" / "deeper" / "out.png")  # folders are made on write


def test_predict_and_export_refuse_a_folder(runs, tmp_path, capsys):
    run = str(first_run(runs, "inconseg"))
    frame = ["--rgb", str(tmp_path / "a.png"), "--depth", str(tmp_path / "b.png")]
    assert main(["predict", "--run", run, *frame, "--out", str(tmp_path)]) == 2
    assert one_line(capsys) == f"error: cannot write {tmp_path}: it is a folder (give a file name)"
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    assert main(["export", run, "--out", str(tmp_path)]) == 2
    assert one_line(capsys) == f"error: cannot write {tmp_path}: it is a folder (give a file name)"


def test_predict_refuses_a_read_only_folder(runs, tiny_tmpfs, capsys):
    subprocess.run(["mount", "-o", "remount,ro", str(tiny_tmpfs)], check=True)
    run = str(first_run(runs, "inconseg"))
    frame = ["--rgb", "a.png", "--depth", "b.png"]
    assert main(["predict", "--run", run, *frame, "--out", str(tiny_tmpfs / "o.png")]) == 2
    assert (
        one_line(capsys)
        == f"error: cannot write {tiny_tmpfs / 'o.png'}: {tiny_tmpfs} is read-only for this user"
    )


# --- luseg view without a viewer -------------------------------------------------------------------


@pytest.mark.parametrize("which, display", [(None, ":0"), ("/usr/bin/rerun", None)])
def test_view_without_a_viewer_says_how_to_get_a_recording(runs, monkeypatch, capsys, which, display):
    monkeypatch.setattr("luseg.viz.cli.shutil.which", lambda name: which)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if display:
        monkeypatch.setenv("DISPLAY", display)
    else:
        monkeypatch.delenv("DISPLAY", raising=False)
    assert main(["view", str(runs / "main")]) == 2
    err = one_line(capsys)
    assert "cannot open a viewer" in err and "--out FILE.rrd" in err
    assert ("PATH" in err) == (which is None)


# --- threads ---------------------------------------------------------------------------------------


def test_report_flags_rows_with_mixed_thread_counts(runs, tmp_path):
    run = Run(first_run(runs, "inconseg"))
    env = run.env.read_text().replace('"threads": 2', '"threads": 1')
    run.env.write_text(env)
    assert report(runs, tmp_path / "reports", "--no-figures") == 0
    text = (tmp_path / "reports" / "tables" / "main.md").read_text()
    line = next(x for x in text.splitlines() if x.startswith("- Threads:"))
    assert line.startswith("- Threads: mixed (1 and 2) — the rows were trained with different thread counts")
    assert "InconSeg 1 and 2" in line and "PotCrackSeg 2" in line


def test_a_non_utf8_experiment_yaml_is_one_line(tmp_path):
    from luseg.config import load_yaml

    path = tmp_path / "recipe.yaml"
    path.write_bytes(b"train: {epochs: 3}\n# caf\xe9\n")
    with pytest.raises(LusegError, match=r"recipe\.yaml: not UTF-8 text \(byte 0xe9"):
        load_yaml(path)
    with pytest.raises(LusegError, match="config file not found"):
        load_yaml(tmp_path / "missing.yaml")


def test_nothing_trains_on_an_unfinished_simulation(tmp_path):
    from luseg.data import build_dataset
    from luseg.data.files import SIM_MANIFEST

    (tmp_path / SIM_MANIFEST).write_text("{}")  # the simulator's file list, and no simulate.json yet
    with pytest.raises(LusegError, match=r"an unfinished simulation \(no simulate\.json yet\)"):
        build_dataset({"dataset": "lunarseg", "root": str(tmp_path)}, "train", train=True)
