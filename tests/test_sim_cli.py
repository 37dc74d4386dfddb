"""`luseg simulate`, `luseg data stats`, `luseg data preview`: layout, splits, determinism, and what an
interrupted or killed run leaves (real processes: Ctrl-C, SIGTERM, kill -9 of the run or of one worker)."""

import csv
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from processes import assert_all_gone, descendants, stop, wait_until

from data_tools.sim import plan as planning
from data_tools.sim.scenes import load_presets
from luseg.cli import main
from luseg.sweep.datasets import dataset_state

# A small terrain and image keep every run to seconds; the rules exercised are those of the full size.
TINY = """
defaults:
  terrain: {size: 384, coarse_size: 256}
  trajectory: {frames_per_terrain: 3}
"""
SUBDIRS = ("image", "depth", "label", "meta")


@pytest.fixture(scope="module")
def tiny_config(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "tiny.yaml"
    path.write_text(TINY)
    return path


def simulate(out: Path, cfg: Path, *extra: str) -> int:
    args = ["simulate", "--out", str(out), "--frames", "12", "--size", "48x64", "--seed", "3"]
    return main([*args, "--config", str(cfg), "--quiet", *extra])


@pytest.fixture(scope="module")
def runs(tmp_path_factory, tiny_config) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("sim")
    one, two = base / "w1", base / "w2"
    assert simulate(one, tiny_config, "--workers", "1") == 0
    assert simulate(two, tiny_config, "--workers", "2") == 0
    return one, two


def files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def test_byte_identical_whatever_the_worker_count(runs):
    one, two = runs
    assert files(one) == files(two)
    for rel in files(one):
        if rel.split("/")[0] in SUBDIRS or rel.endswith((".txt", ".csv")):
            assert (one / rel).read_bytes() == (two / rel).read_bytes(), rel


def test_layout_and_encodings(runs):
    root = runs[0]
    names = sorted(p.stem for p in (root / "image").glob("*.png"))
    assert len(names) == 12
    assert all(re.fullmatch(r"(HF|HR|LF|LR)_t\d{4}_f\d{4}", n) for n in names)
    for n in names:
        rgb = cv2.imread(str(root / "image" / f"{n}.png"), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(root / "depth" / f"{n}.png"), cv2.IMREAD_UNCHANGED)
        label = cv2.imread(str(root / "label" / f"{n}.png"), cv2.IMREAD_UNCHANGED)
        assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8
        assert depth.shape == (48, 64) and depth.dtype == np.uint16
        assert label.shape == (48, 64) and label.dtype == np.uint8
        assert set(np.unique(label)) <= {0, 1, 2}
        assert (depth[:20] == 0).mean() > 0.9  # sky above the horizon: no surface
        assert (label[depth == 0] == 0).all()  # sky is background
        assert (root / "meta" / f"{n}.json").is_file()
    with (root / "scenes.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["name", "scene"] and sorted(r[0] for r in rows[1:]) == names
    split_names = [
        n for s in ("train", "validation", "test") for n in (root / f"{s}.txt").read_text().split()
    ]
    assert sorted(split_names) == names
    per_scene = sorted(n for p in root.glob("*_*.txt") for n in p.read_text().split())
    assert per_scene == names
    # --size is HEIGHTxWIDTH (luseg.data.size); simulate.json keeps its [W, H] record, read by the report.
    assert json.loads((root / "simulate.json").read_text())["size"] == [64, 48]


def test_splits_are_terrain_disjoint(runs):
    root = runs[0]
    terrain_split = {}
    for s in ("train", "validation", "test"):
        for n in (root / f"{s}.txt").read_text().split():
            t = n.split("_f")[0]
            assert terrain_split.setdefault(t, s) == s, f"terrain {t} in two splits"


def test_passes_data_check(runs):
    pytest.importorskip("luseg.data.cli")
    assert main(["data", "check", str(runs[0]), "--layout", "lunarseg", "--quiet"]) == 0


def test_refuses_a_non_empty_out(tmp_path, tiny_config, capsys):
    out = tmp_path / "full"
    out.mkdir()
    (out / "keep.txt").write_text("user data")
    # Not a simulator dataset (no manifest): refused, with or without --overwrite, and left as it was.
    for extra in ((), ("--overwrite",)):
        assert simulate(out, tiny_config, "--workers", "1", *extra) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and "simulate-manifest.json" in err[0]
        assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_overwrite_replaces_only_the_files_the_simulator_wrote(tmp_path, tiny_config, capsys):
    out = tmp_path / "sim"
    assert simulate(out, tiny_config, "--workers", "1") == 0
    manifest = json.loads((out / "simulate-manifest.json").read_text())["files"]
    written = [rel for rel in files(out) if rel != "simulate-manifest.json"]
    assert sorted(manifest) == written  # the manifest lists exactly what the run wrote
    assert json.loads((out / "simulate.json").read_text())["clearance_m"] == 0.1  # the value in effect
    # A user's files beside the dataset, one of them in a layout folder with a layout-like name.
    (out / "notes.txt").write_text("mine")
    (out / "train_extra.txt").write_text("mine")
    (out / "image" / "my_photo.png").write_bytes(b"mine")
    assert simulate(out, tiny_config, "--workers", "1") == 2  # a dataset, but no --overwrite
    assert "--overwrite" in capsys.readouterr().err
    assert simulate(out, tiny_config, "--workers", "1", "--frames", "4", "--overwrite") == 0
    for rel in ("notes.txt", "train_extra.txt", "image/my_photo.png"):
        assert (out / rel).read_bytes() == b"mine", rel
    assert (
        len(list((out / "image").glob("*.png"))) == 4 + 1
        and len((out / "train.txt").read_text().split()) <= 4
    )
    assert set(json.loads((out / "simulate-manifest.json").read_text())["files"]) == set(files(out)) - {
        "simulate-manifest.json", "notes.txt", "train_extra.txt", "image/my_photo.png"
    }  # fmt: skip
    # A file the next run would write but the manifest does not list is never replaced.
    names = (out / "train.txt").read_text().split()
    (out / "simulate-manifest.json").write_text(json.dumps({"files": ["train.txt"]}))
    assert simulate(out, tiny_config, "--workers", "1", "--frames", "4", "--overwrite") == 2
    assert f"image/{names[0]}.png: exists and was not written" in capsys.readouterr().err
    assert (out / "notes.txt").exists() and (out / "image" / f"{names[0]}.png").exists()


def test_random_split_and_bad_arguments(tmp_path, tiny_config, capsys):
    out = tmp_path / "rand"
    assert simulate(out, tiny_config, "--workers", "1", "--split", "random", "--scenes", "LF") == 0
    counts = [len((out / f"{s}.txt").read_text().split()) for s in ("train", "validation", "test")]
    assert counts == planning.apportion(12, [3085, 1028, 1030])
    assert main(["simulate", "--out", str(tmp_path / "x"), "--scenes", "XX"]) == 2
    assert main(["simulate", "--out", str(tmp_path / "y"), "--size", "big"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 2


def test_stats_and_preview(runs, tmp_path, capsys):
    root = runs[0]
    assert main(["data", "stats", str(root), "--out", str(tmp_path / "stats.png")]) == 0
    out = capsys.readouterr().out
    for fam in ("HF", "HR", "LF", "LR", "total"):
        assert fam in out
    assert "negative %" in out and cv2.imread(str(tmp_path / "stats.png")) is not None
    assert main(["data", "preview", str(root), "--out", str(tmp_path / "sheet.png"), "--per-scene", "2"]) == 0
    sheet = cv2.imread(str(tmp_path / "sheet.png"))
    assert sheet is not None and sheet.shape[1] > 3 * 320


def test_plan_reproduces_the_paper_proportions():
    d = load_presets()["defaults"]
    plans = planning.build_plan(5143, ["HF", "HR", "LF", "LR"], d["mix"], d["splits"], 48)
    splits = planning.assign_splits(plans, d["splits"], 0)
    assert {k: len(v) for k, v in splits.items()} == {"train": 3085, "validation": 1028, "test": 1030}
    fam = {f: sum(len(p.names) for p in plans if p.family == f) for f in ("HF", "HR", "LF", "LR")}
    assert fam == dict(zip(("HF", "HR", "LF", "LR"), planning.apportion(5143, [812, 1144, 1270, 1650])))
    for f in fam:  # every family in every split
        assert {p.split for p in plans if p.family == f} == {"train", "validation", "test"}
    names = [n for p in plans for n in p.names]
    assert len(set(names)) == 5143 and names == sorted(names)
    assert max(len(p.names) for p in plans) <= 48


def test_extra_test_terrains_add_test_terrains_and_change_nothing_else(runs, tmp_path, tiny_config, capsys):
    base, more = runs[0], tmp_path / "more"
    assert simulate(more, tiny_config, "--workers", "1", "--extra-test-terrains", "3") == 0
    for s in ("train", "validation"):  # the same frames, byte for byte: training does not change
        assert (more / f"{s}.txt").read_bytes() == (base / f"{s}.txt").read_bytes()
        for n in (base / f"{s}.txt").read_text().split():
            for sub, ext in (("image", "png"), ("depth", "png"), ("label", "png")):
                assert (more / sub / f"{n}.{ext}").read_bytes() == (base / sub / f"{n}.{ext}").read_bytes()
    old_test = set((base / "test.txt").read_text().split())
    new_test = set((more / "test.txt").read_text().split())
    added = new_test - old_test
    assert old_test < new_test and len(added) == 3 * 3  # 3 terrains of frames_per_terrain = 3 frames
    terrains = {n.split("_f")[0] for n in added}
    families = {t.split("_")[0] for t in terrains}
    assert len(terrains) == 3 and families == {"HF", "HR", "LF"}  # the families in turn
    record = json.loads((more / "simulate.json").read_text())
    assert record["frames"] == 12 + 9 and record["extra_test_terrains"] == 3
    assert record["split_frames"]["test"] == len(new_test)
    assert simulate(tmp_path / "neg", tiny_config, "--extra-test-terrains", "-1") == 2
    assert simulate(tmp_path / "rnd", tiny_config, "--extra-test-terrains", "2", "--split", "random") == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 2
    assert not (tmp_path / "neg").exists() and not (tmp_path / "rnd").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_interrupted_run_leaves_no_torn_files(tmp_path, tiny_config, sig):
    out = tmp_path / "cut"
    # Enough frames that the run is still going when the signal comes, even on a fast, quiet machine.
    cmd = [sys.executable, "-m", "luseg.cli", "simulate", "--out", str(out), "--frames", "2000", "--size", "48x64",
           "--config", str(tiny_config), "--workers", "1", "--quiet"]  # fmt: skip
    # A job started in the background inherits an ignored SIGINT (and Python then keeps it ignored):
    # restore the default so the simulator sees Ctrl-C whatever launched the test run.
    reset = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=reset)
    deadline = time.time() + 120
    while time.time() < deadline and len(list((out / "meta").glob("*.json"))) < 4 and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(sig)
    proc.wait(timeout=60)
    assert proc.returncode == (130 if sig == signal.SIGINT else -signal.SIGKILL)
    assert not (out / "train.txt").exists() and not (out / "scenes.csv").exists()  # index is written last
    for sub in ("image", "depth", "label"):
        for p in (out / sub).glob("*.png"):
            assert cv2.imread(str(p), cv2.IMREAD_UNCHANGED) is not None, p  # whole files or none
    for p in (out / "meta").glob("*.json"):
        json.loads(p.read_text())
    if sig == signal.SIGINT:
        assert not [p for p in out.rglob("*") if ".tmp-" in p.name]  # temporaries cleaned up


def test_a_run_killed_with_sigkill_is_resumed_by_the_same_command(tmp_path, tiny_config, capsys):
    out = tmp_path / "sim"
    args = ["simulate", "--out", str(out), "--frames", "60", "--size", "32x32", "--seed", "3", "--workers", "1",
            "--config", str(tiny_config), "--quiet"]  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-m", "luseg.cli", *args], stderr=subprocess.DEVNULL)
    try:
        wait_until(lambda: len(list((out / "meta").glob("*.json"))) >= 7, [proc], "simulation under way")
        proc.kill()
        proc.wait(timeout=30)
    finally:
        stop(proc)
    assert dataset_state(out) == "incomplete"  # no simulate.json: no sweep trains on it
    kept = {p.name: p.stat().st_mtime_ns for p in (out / "image").glob("*.png")}
    assert main(args) == 0  # no --overwrite needed: the folder never was a dataset
    err = capsys.readouterr().err
    assert "resuming" in err and "terrains are already written" in err
    assert dataset_state(out) == "ready" and len(list((out / "image").glob("*.png"))) == 60
    # The frames of whole terrains were kept as they were (only the last, partial terrain was redone).
    assert sum((out / "image" / name).stat().st_mtime_ns == t for name, t in kept.items()) >= 6
    assert main(["data", "check", str(out), "--layout", "lunarseg", "--quiet"]) == 0


def _simulating(tmp_path: Path, tiny_config: Path) -> tuple[subprocess.Popen, Path]:
    """`luseg simulate` with two workers, once its first frames are on disk."""
    out = tmp_path / "sim"
    cmd = [sys.executable, "-m", "luseg.cli", "simulate", "--out", str(out), "--frames", "600", "--size", "32x32",
           "--config", str(tiny_config), "--workers", "2", "--quiet"]  # fmt: skip
    reset = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, preexec_fn=reset
    )
    wait_until(lambda: len(list((out / "meta").glob("*.json"))) >= 4, [proc], "simulation under way")
    return proc, out


def _pool_workers(pid: int) -> list:
    return [c for c in descendants(pid) if "spawn_main" in " ".join(c.cmdline())]


def test_sigterm_stops_the_workers_in_one_line(tmp_path, tiny_config):
    proc, out = _simulating(tmp_path, tiny_config)
    try:
        children = descendants(proc.pid)
        assert len(_pool_workers(proc.pid)) == 2
        proc.send_signal(signal.SIGTERM)  # what a scheduler sends
        _, err = proc.communicate(timeout=30)
    finally:
        stop(proc)
    assert proc.returncode == 130
    assert err.strip() == (
        f"interrupted: {out} is incomplete (no simulate.json yet; nothing trains on it); "
        "rerun the same command to finish it"
    )  # the whole of stderr: no leaked-semaphore warning either
    assert_all_gone(children)
    assert dataset_state(out) == "incomplete"


def test_a_killed_pool_worker_fails_the_run_naming_its_terrain(tmp_path, tiny_config):
    proc, out = _simulating(tmp_path, tiny_config)
    try:
        children = descendants(proc.pid)
        victim = _pool_workers(proc.pid)[0]
        victim.kill()
        _, err = proc.communicate(timeout=30)  # the pool used to wait for it forever
    finally:
        stop(proc)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"error: simulation worker PID {victim.pid} died (killed by SIGKILL) while rendering terrain "
    ), err
    assert lines[0].endswith("frames); rerun the same command to finish the dataset")
    assert_all_gone(children)
    assert dataset_state(out) == "incomplete"


def test_the_dataset_markers_are_the_ones_luseg_reads():
    """luseg reaches the simulator only as a plug-in, so it names the manifest and the marker itself."""
    from data_tools.sim import writer
    from luseg.sweep import datasets

    assert (datasets.SIM_MANIFEST, datasets.SIM_DONE) == (writer.MANIFEST, writer.DONE_FILE)
