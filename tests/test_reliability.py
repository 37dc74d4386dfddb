"""One owner per run folder, every fault one line, nothing left behind.

The lock tests use real processes: a small driver script (written to tmp) registers a tiny model whose
forward waits for a gate file, so the first process is known to hold its run folder while the second
one tries. Everything else runs in-process through `luseg.cli.main` on a toy dataset.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
import yaml
from conftest import TINY_RECIPE, TinyRGBD
from processes import gated_model_source, lock_pid, wait_until

import luseg.training.trainer
from luseg.cli import main
from luseg.config import resolve
from luseg.config_schema import check_config
from luseg.data.toy import write_toy_dataset
from luseg.errors import LusegError
from luseg.models.registry import register_model
from luseg.runs import Run, RunBusy, run_lock
from luseg.training.trainer import TrainingInterrupted, train

try:
    register_model("gated_tiny")(TinyRGBD)  # the driver's model, without the gate
except LusegError:
    pass

DRIVER = (
    gated_model_source("gated_tiny")
    + """
import sys

from luseg.cli import main

sys.exit(main(sys.argv[1:]))
"""
)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """(experiments folder, toy dataset root, driver script)."""
    base = tmp_path_factory.mktemp("reliability")
    data = write_toy_dataset(base / "toy", n_train=4, n_val=2, n_test=2, size=(32, 32))
    exp = base / "experiments"
    for sub in ("models", "recipes", "profiles", "datasets", "sweeps"):
        (exp / sub).mkdir(parents=True)
    (exp / "recipes" / "tiny.yaml").write_text(TINY_RECIPE)
    (exp / "models" / "tiny.yaml").write_text(
        "model: {name: gated_tiny}\nrecipes: {reference: recipes/tiny.yaml}\n"
    )
    (exp / "profiles" / "tiny.yaml").write_text(
        f"data: {{dataset: lunarseg, root: {data}, size: [32, 32], limit: null, num_workers: 0}}\n"
    )
    (exp / "datasets" / "toy.yaml").write_text(
        f"name: Toy\nrelease: real\nlayout: lunarseg\nprofiles:\n  tiny:\n    root: {data}\n"
    )
    (exp / "sweeps" / "grid.yaml").write_text(
        "name: grid\ntable: main\ndataset: toy\nseeds: {tiny: [0, 1]}\nruns:\n  - {label: Tiny, model: tiny}\n"
    )
    driver = base / "driver.py"
    driver.write_text(textwrap.dedent(DRIVER))
    return exp, data, driver


def train_args(exp: Path, out: Path, *sets: str) -> list[str]:
    return ["train", "--model", "tiny", "--profile", "tiny", "--out", str(out), "--experiments", str(exp),
            "--device", "cpu", "--set", "threads=1", *sets]  # fmt: skip


def one_error_line(capsys) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in err[0], err
    return err[0]


def start(driver: Path, args: list[str], gate: Path) -> subprocess.Popen:
    env = {**os.environ, "LUSEG_TEST_GATE": str(gate), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, str(driver), *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip


def holder(run: Path) -> int | None:
    """The PID written in a run folder's lock file (read only: the test never takes the lock)."""
    return lock_pid(run / ".lock")


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}  # fmt: skip


# --- one owner per run folder (two real processes) -------------------------------------------------


def test_a_second_writer_is_refused_and_changes_nothing(setup, tmp_path, capsys):
    exp, _, driver = setup
    run, gate = tmp_path / "run", tmp_path / "gate"
    first = start(driver, train_args(exp, run), gate)
    try:
        wait_until(lambda: holder(run) == first.pid and (run / "env.json").is_file(), [first], "first train")
        before = snapshot(run)
        assert main(train_args(exp, run)) == 2  # the same command again, from another process
        assert one_error_line(capsys) == f"error: run folder {run} is in use by PID {first.pid}"
        assert main(["evaluate", str(run), "--checkpoint", "last", "--device", "cpu"]) == 2
        assert one_error_line(capsys) == f"error: run folder {run} is in use by PID {first.pid}"
        assert snapshot(run) == before
        gate.touch()
        _, err = first.communicate(timeout=120)
    finally:
        gate.touch()
        first.kill() if first.poll() is None else None
    assert first.returncode == 0, err
    records = Run(run).read_metrics()
    assert [r["epoch"] for r in records] == [1, 2] and Run(run).is_done()
    assert "resumed" not in json.loads((run / "env.json").read_text())
    with run_lock(run):  # released by the OS when the first process exited
        pass


def test_two_launches_of_one_sweep_train_each_run_once(setup, tmp_path):
    exp, _, driver = setup
    runs, gate = tmp_path / "runs", tmp_path / "gate"
    args = ["sweep", str(exp / "sweeps" / "grid.yaml"), "--profile", "tiny", "--runs-root", str(runs),
            "--experiments", str(exp), "--device", "cpu", "--set", "threads=1"]  # fmt: skip
    procs = [start(driver, args, gate) for _ in range(2)]
    try:
        folders = lambda: sorted((runs / "grid").glob("tiny-*"))  # noqa: E731
        # Each launch holds one run and waits at the gate: the second found the first's run in use.
        wait_until(
            lambda: len(folders()) == 2 and {holder(f) for f in folders()} == {p.pid for p in procs},
            procs,
            "two sweeps",
        )
        gate.touch()
        outputs = [p.communicate(timeout=180) for p in procs]
    finally:
        gate.touch()
        for p in procs:
            p.kill() if p.poll() is None else None
    assert [p.returncode for p in procs] == [0, 0], outputs
    text = "\n".join(out for out, _ in outputs)
    assert "skipped: in use by PID" in text and "coming back to it" in text and "waiting for PID" in text
    for out, _ in outputs:  # a run another launch holds is never announced as "training" first
        lines = out.splitlines()
        for i, line in enumerate(lines):
            if "skipped: in use by PID" in line:
                item = line.split(":")[0]
                assert not any(x.startswith(item) and ": training" in x for x in lines[:i]), out
    assert sum(out.count("sweep: 1 run now, 1 already done") for out, _ in outputs) == 2
    for folder in folders():
        run = Run(folder)
        assert run.is_done() and [r["epoch"] for r in run.read_metrics()] == [1, 2]
        assert "resumed" not in json.loads(run.env.read_text())  # trained once, never "resumed"


def test_run_lock_is_reentrant_in_one_process_and_cleans_stale_temporaries(tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    stale = [run / ".metrics.jsonl.ab12.tmp", run / "checkpoints" / ".last.pt.x9y8.tmp"]
    for p in stale:
        p.write_bytes(b"torn")
    (run / "notes.tmp").write_text("not ours")  # not an atomic-write temporary: kept
    with run_lock(run), run_lock(run):
        assert not any(p.exists() for p in stale) and (run / "notes.tmp").exists()
    assert isinstance(RunBusy(run, 7), LusegError) and str(RunBusy(run, 7)).endswith("in use by PID 7")


# --- every config value checked before anything is written -----------------------------------------

BAD_SETS = [
    ("train.epochs=abc", "train.epochs: expected an integer >= 1"),
    ("train.batch_size=abc", "train.batch_size: expected an integer >= 1"),
    ("train.optimizer.lr=abc", "train.optimizer.lr: expected a number > 0"),
    ("seed=abc", "seed: expected an integer in [0, 4294967295]"),
    ("threads=abc", "threads: expected an integer >= 1 or null"),
    ("train=5", "train: expected a mapping, got 5"),
    ("model.num_classes=abc", "model.num_classes: expected an integer >= 1"),  # a key gated_tiny takes
    ("train.grad_clip=abc", "train.grad_clip: expected a number >= 0 or null"),
    ("train.epochs=2.5", "train.epochs: expected an integer >= 1, got 2.5 (float)"),
    ("train.deterministic=maybe", "train.deterministic: expected true or false, got 'maybe'"),
    ("eval.batch_size=0", "eval.batch_size: expected an integer >= 1 or null, got 0"),
    ("train.epochs=-1", "train.epochs: expected an integer >= 1, got -1"),
    ("data.depth_mode=bogus", "data.depth_mode: expected one of max, metric, inverse or null"),
]


@pytest.mark.parametrize(("setting", "message"), BAD_SETS)
def test_a_bad_value_is_one_line_and_writes_nothing(setup, tmp_path, capsys, setting, message):
    exp, _, _ = setup
    run = tmp_path / "run"
    assert main(train_args(exp, run, setting)) == 2
    assert one_error_line(capsys).startswith(f"error: {message}")
    assert not run.exists()


def test_after_a_failed_first_attempt_the_corrected_rerun_starts(setup, tmp_path, capsys, monkeypatch):
    exp, _, _ = setup
    run = tmp_path / "run"
    assert main(train_args(exp, run, "train.epochs=-1")) == 2
    capsys.readouterr()
    # A failure after set-up, in epoch 1 of a first attempt, leaves nothing either.
    real = luseg.training.trainer.train_epoch

    def fail(*a, **k):
        raise LusegError("deliberate failure in epoch 1")

    monkeypatch.setattr(luseg.training.trainer, "train_epoch", fail)
    assert main(train_args(exp, run, "train.optimizer.lr=0.5")) == 2
    assert "error: deliberate failure in epoch 1" in capsys.readouterr().err.splitlines()
    assert sorted(p.name for p in run.iterdir()) == [".lock"]
    monkeypatch.setattr(luseg.training.trainer, "train_epoch", real)
    assert main(train_args(exp, run, "train.epochs=1", "eval.test_after_train=false")) == 0
    assert Run(run).is_done() and len(Run(run).read_metrics()) == 1


def test_config_check_accepts_every_shipped_config_and_the_depth_modes():
    from luseg.config import EXPERIMENTS, load_yaml

    for model in sorted(EXPERIMENTS.glob("models/*.yaml")):
        for recipe in load_yaml(model).get("recipes", {}):
            for profile in ("smoke", "cpu", "paper"):
                check_config(resolve(model.stem, profile, recipe))
    for mode in ("max", "metric", "inverse"):
        check_config({"data": {"depth_mode": mode}})
    check_config({"train": {"optimizer": {"lr": "1e-3"}}, "extra": {"unknown": "keys are fine"}})


def test_devices_torch_does_not_have_are_one_line(setup, tmp_path, capsys):
    exp, _, _ = setup
    bad = (
        ["tpu", "cuda:7"] if torch.cuda.is_available() and torch.cuda.device_count() < 8 else ["tpu", "cuda"]
    )
    for device in bad:
        args = [a if a != "cpu" else device for a in train_args(exp, tmp_path / "run")]
        assert main(args) == 2
        assert one_error_line(capsys).startswith(f"error: --device {device}")
        assert not (tmp_path / "run").exists()
    assert main(["evaluate", str(tmp_path), "--device", "tpu"]) == 2
    assert "unknown device" in one_error_line(capsys)
    rgb, depth = tmp_path / "a.png", tmp_path / "b.png"  # never read: the device is checked first
    predict = ["predict", "--run", str(tmp_path), "--rgb", str(rgb), "--depth", str(depth), "--labels"]
    assert main([*predict, str(tmp_path / "p.png"), "--device", "tpu"]) == 2
    assert "unknown device" in one_error_line(capsys)
    assert main(["evaluate", str(tmp_path), "--batch-size", "0", "--device", "cpu"]) == 2
    assert one_error_line(capsys).startswith("error: --batch-size: expected an integer >= 1, got 0")


def test_a_non_dict_and_an_unsafe_checkpoint_are_one_line(setup, tmp_path, capsys):
    exp, _, _ = setup
    run = Run(tmp_path / "run")
    run.write_config(resolve("tiny", "tiny", "reference", experiments=exp))
    run.checkpoints.mkdir()
    torch.save([1, 2, 3], run.best)
    assert main(["evaluate", str(run.path), "--device", "cpu"]) == 2
    assert (
        one_error_line(capsys)
        == f"error: {run.best}: not a luseg checkpoint (it holds a list, expected a dict)"
    )

    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (exec, (f"open({str(marker)!r}, 'w')",))

    torch.save({"model": Payload()}, run.best)
    assert main(["evaluate", str(run.path), "--device", "cpu"]) == 2
    line = one_error_line(capsys)
    assert line.startswith(f"error: {run.best}: refused: the file holds non-tensor objects")
    assert "weights_only=False" not in line and not marker.exists()


# --- files: stale temporaries, permissions ---------------------------------------------------------


def test_stale_temporaries_go_and_files_follow_the_umask(setup, tmp_path):
    exp, _, _ = setup
    run = Run(tmp_path / "run")
    (run.path / "checkpoints").mkdir(parents=True)
    stale = run.path / "checkpoints" / ".last.pt.k2j3h4.tmp"  # what a crash during a save leaves
    stale.write_bytes(b"half a checkpoint")
    old = os.umask(0o027)
    try:
        cfg = resolve("tiny", "tiny", "reference", {"train.epochs": 1, "threads": 1}, experiments=exp)
        train(cfg, run.path, experiments=exp)
    finally:
        os.umask(old)
    assert run.is_done() and not stale.exists() and not list(run.path.rglob("*.tmp"))
    for path in (run.config, run.env, run.metrics, run.last, run.best, run.done, run.eval_json("test")):
        assert path.stat().st_mode & 0o777 == 0o640, path


# --- small items -----------------------------------------------------------------------------------


def test_an_unknown_profile_lists_the_known_ones(setup):
    exp, _, _ = setup
    with pytest.raises(LusegError, match=r"no profile 'nope' .*known: tiny\)"):
        resolve("tiny", "nope", experiments=exp)


def test_data_check_fails_on_an_empty_train_split(tmp_path, capsys):
    root = write_toy_dataset(tmp_path / "toy", n_train=2, n_val=1, n_test=1, size=(16, 16))
    (root / "train.txt").write_text("")
    assert main(["data", "check", str(root), "--quiet"]) == 2
    assert one_error_line(capsys) == f"error: {root / 'train.txt'}: empty split (no sample names)"
    assert capsys.readouterr().out == ""


def test_an_interrupt_in_epoch_1_names_no_missing_checkpoint(setup, tmp_path):
    exp, _, _ = setup
    cfg = resolve("tiny", "tiny", "reference", {"threads": 1}, experiments=exp)

    def interrupt(info):
        raise KeyboardInterrupt

    with pytest.raises(TrainingInterrupted) as caught:
        train(cfg, tmp_path / "run", experiments=exp, callback=interrupt)
    assert "last.pt" not in str(caught.value) and "before the first checkpoint" in str(caught.value)
    assert not (tmp_path / "run" / "config.yaml").exists()


def test_params_takes_several_pairs_per_set(capsys):
    argv = [
        "params",
        "luseg",
        "--profile",
        "smoke",
        "--set",
        "model.encoder_depth=18",
        "model.contrastive_weight=0",
    ]
    assert main(argv) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("total trainable parameters of luseg")
    assert main([*argv[:4], "--set", "model.encoder_depth=19"]) == 2
    assert "model.encoder_depth: expected one of 18, 34, 50, 101, 152" in one_error_line(capsys)


# --- the intra-op thread count is part of the run (docs/reproducibility.md) ------------------------


def test_a_resumed_run_keeps_its_thread_count_and_a_change_is_warned(setup, tmp_path, capsys):
    exp, _, _ = setup
    cfg = resolve("tiny", "tiny", "reference", {"train.stop_after_epochs": 1}, experiments=exp)
    torch.set_num_threads(1)
    run = Run(train(cfg, tmp_path / "run", experiments=exp))
    assert json.loads(run.env.read_text())["threads"] == 1
    torch.set_num_threads(2)  # the process default changed: the run keeps the count it started with
    train({**cfg, "train": {**cfg["train"], "stop_after_epochs": None}}, run.path, experiments=exp)
    assert torch.get_num_threads() == 1 and "warning" not in capsys.readouterr().err
    other = Run(train({**cfg, "threads": 2}, tmp_path / "other", experiments=exp))
    torch.set_num_threads(1)
    train(
        {**cfg, "threads": 1, "train": {**cfg["train"], "stop_after_epochs": None}},
        other.path,
        experiments=exp,
    )
    assert "was started with 2 threads and continues with 1" in capsys.readouterr().err
    assert yaml.safe_load(other.config.read_text())["threads"] == 2  # the first attempt's config stays
