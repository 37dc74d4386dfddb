"""The generic trainer (luseg.training), optimizers and schedules (luseg.training.optim).

A tiny registered model (one conv + BN + dropout + 1x1 head, cross-entropy) trains on a toy
LunarSeg-layout dataset written to tmp, so every test trains for real in about a second. The helpers
at the top are shared with test_evaluate.py and test_ddp.py.
"""

from __future__ import annotations

import io
import json
import math
import os
import signal
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
import yaml
from torch import nn

import luseg.atomic
import luseg.training.checkpoint
import luseg.training.trainer
from luseg.config import resolve
from luseg.data.toy import write_toy_dataset
from luseg.errors import LusegError
from luseg.models.registry import register_model
from luseg.runs import Run, run_id
from luseg.training.optim import build_optimizer, build_scheduler, lr_factor, param_groups
from luseg.training.trainer import TrainingInterrupted, train

# --- shared helpers ---------------------------------------------------------------------------------


class TinySeg(nn.Module):
    """RGB-D in, 3-class logits out; dropout makes the RNG state matter for resume."""

    def __init__(self, width: int = 8, dropout: float = 0.2, num_classes: int = 3) -> None:
        super().__init__()
        self.stem = nn.Conv2d(4, width, 3, padding=1)
        self.bn = nn.BatchNorm2d(width)
        self.drop = nn.Dropout2d(dropout)
        self.head = nn.Conv2d(width, num_classes, 1)

    def forward(self, batch):
        x = torch.cat([batch["rgb"], batch["depth"]], dim=1)
        return {"logits": self.head(self.drop(F.relu(self.bn(self.stem(x)))))}

    def loss(self, outputs, batch):
        logits = outputs["logits"].float()
        ce = F.cross_entropy(logits, batch["label"], ignore_index=255)
        reg = 1e-3 * logits.pow(2).mean()
        return {"total": ce + reg, "ce": ce, "reg": reg}


try:
    register_model("tiny_seg")(TinySeg)
except LusegError:  # imported a second time under another module name
    pass

RECIPE = """
train:
  epochs: 3
  batch_size: 2
  optimizer: {name: sgd, lr: 0.1, momentum: 0.9, weight_decay: 1.0e-4, no_decay_norm_bias: true}
  schedule: {name: exponential, gamma: 0.5}
  grad_clip: 5.0
  precision: fp32
  channels_last: false
  deterministic: true
eval:
  batch_size: 2
data:
  depth_mode: max
  augment: {hflip: 0.5}
seed: 0
"""


def write_experiments(root: Path, data_root: Path) -> Path:
    """An experiments/ folder with model `tiny` (recipe `reference`) and profile `tiny` (32x32)."""
    (root / "models").mkdir(parents=True)
    (root / "recipes").mkdir()
    (root / "profiles").mkdir()
    (root / "models" / "tiny.yaml").write_text(
        "model: {name: tiny_seg, width: 8}\nrecipes: {reference: recipes/tiny.yaml}\n"
    )
    (root / "recipes" / "tiny.yaml").write_text(RECIPE)
    (root / "profiles" / "tiny.yaml").write_text(
        f"data: {{dataset: lunarseg, root: {data_root}, size: [32, 32], limit: null, num_workers: 0}}\n"
        "threads: 1\n"
    )
    return root


@pytest.fixture(autouse=True)
def restore_threads():
    """The runs here set `threads: 1` (a busy 2-core machine runs tiny nets faster on one thread);
    the process-wide setting is restored after each test."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """(experiments folder, toy dataset root): 8 train, 4 validation, 5 test images of 32x32."""
    base = tmp_path_factory.mktemp("train")
    data = write_toy_dataset(base / "toy", size=(32, 32))
    return write_experiments(base / "experiments", data), data


def tiny_config(experiments: Path, **overrides) -> dict:
    return resolve("tiny", "tiny", "reference", overrides, experiments=experiments)


def state_dicts_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def load(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


# --- artefacts -------------------------------------------------------------------------------------


def test_run_artefacts_and_done_last(setup, tmp_path, monkeypatch):
    experiments, _ = setup
    cfg = tiny_config(experiments)
    written: list[str] = []
    real_write_with = luseg.atomic.write_with

    def spy(path, write):  # every artefact goes through luseg.atomic.write_with
        written.append(Path(path).name)
        real_write_with(path, write)

    monkeypatch.setattr(luseg.atomic, "write_with", spy)
    run = Run(train(cfg, tmp_path / "run", experiments=experiments))

    assert written[-1] == "DONE" and written.count("DONE") == 1
    assert written[:2] == ["config.yaml", "env.json"]
    assert written.count("last.pt") == 3 and written.count("metrics.jsonl") == 3
    assert written.index("test_counts.npz") < written.index("test.json") < written.index("DONE")
    assert not list(run.path.rglob("*.tmp"))

    stored = yaml.safe_load(run.config.read_text())
    assert stored == json.loads(json.dumps(cfg)) and run_id(stored) == run_id(cfg)
    assert run_id(cfg).startswith("tiny-")

    env = json.loads(run.env.read_text())
    assert env["deterministic_algorithms"] is True and env["world_size"] == 1
    assert {"git_commit", "git_dirty", "torch", "numpy", "python", "host", "threads", "argv"} <= set(env)

    records = [json.loads(line) for line in run.metrics.read_text().splitlines()]
    assert [r["epoch"] for r in records] == [1, 2, 3]
    assert [r["iteration"] for r in records] == [4, 8, 12]  # 8 images / batch 2, drop_last
    assert [r["lr"] for r in records] == pytest.approx([0.1, 0.05, 0.025])  # exponential, per epoch
    for r in records:
        assert set(r["loss"]) == {"total", "ce", "reg"}
        assert r["loss"]["total"] == pytest.approx(r["loss"]["ce"] + r["loss"]["reg"], rel=1e-5)
        assert 0 <= r["val"]["mIoU"] <= 1 and {"iou_negative", "iou_positive", "mAcc", "mF1"} <= set(r["val"])
        assert r["images"] == 8 and r["seconds"]["train"] > 0 and r["images_per_s"] > 0
    assert records[-1]["loss"]["total"] < records[0]["loss"]["total"]

    last, best = load(run.last), load(run.best)
    assert last["epoch"] == 3 and last["iteration"] == 12 and len(last["rng"]) == 1
    assert {"model", "optimizer", "scheduler", "scaler"} <= set(last)
    assert best["selected_on"] == "validation" and set(best) >= {"model", "epoch", "val_mIoU"}

    timing = json.loads(run.timing.read_text())
    assert (
        timing["epochs"] == 3 and timing["train_images_per_s"] > 0 and timing["train_seconds_per_epoch"] > 0
    )

    test = json.loads(run.eval_json("test").read_text())
    assert test["n_images"] == 5 and test["checkpoint"] == "best" and test["selected_on"] == "validation"
    assert test["checkpoint_epoch"] == best["epoch"]
    assert sum(s["n_images"] for s in test["scenes"].values()) == 5


def test_best_checkpoint_is_chosen_on_validation_never_test(setup, tmp_path, monkeypatch):
    experiments, _ = setup
    # A high learning rate makes validation mIoU move around, so "best" is a real choice.
    cfg = tiny_config(
        experiments, **{"train.epochs": 6, "train.optimizer.lr": 1.0, "train.schedule.gamma": 0.9}
    )
    calls: list[tuple[str, bool]] = []
    real = luseg.training.trainer.count_split

    def spy(model, dataset, **kw):
        calls.append((dataset.split, (tmp_path / "run" / "DONE").exists()))
        return real(model, dataset, **kw)

    monkeypatch.setattr(luseg.training.trainer, "count_split", spy)
    run = Run(train(cfg, tmp_path / "run", experiments=experiments))
    # Validation after every epoch; the test split exactly once, after training, before DONE.
    assert [c[0] for c in calls] == ["validation"] * 6 + ["test"] and not any(done for _, done in calls)
    records = run.read_metrics()
    scores = [r["val"]["mIoU"] if r["val"]["mIoU"] is not None else -1.0 for r in records]
    best_epoch = 1 + scores.index(max(scores))  # first epoch with the highest validation mIoU
    assert load(run.best)["epoch"] == best_epoch
    assert [r["best"] for r in records].count(True) >= 1 and records[best_epoch - 1]["best"]
    assert json.loads(run.eval_json("test").read_text())["checkpoint_epoch"] == best_epoch


# --- resume ----------------------------------------------------------------------------------------


def test_resume_is_bitwise_equal_to_an_uninterrupted_run(setup, tmp_path):
    experiments, _ = setup
    cfg = tiny_config(experiments)
    straight = Run(train(cfg, tmp_path / "straight", experiments=experiments))

    # 1) Ctrl-C in the middle of epoch 2: last.pt keeps the end of epoch 1, the rerun finishes.
    def interrupt(info):
        if info["iteration"] == 6:
            raise KeyboardInterrupt

    with pytest.raises(
        TrainingInterrupted, match=r"interrupted: .*last.pt holds the end of epoch 1/3; rerun"
    ):
        train(cfg, tmp_path / "ctrl_c", experiments=experiments, callback=interrupt)
    ctrl_c = Run(tmp_path / "ctrl_c")
    assert not ctrl_c.is_done() and load(ctrl_c.last)["epoch"] == 1 and len(ctrl_c.read_metrics()) == 1
    train(cfg, ctrl_c.path, experiments=experiments)

    # 2) A clean stop after epoch 2 (train.stop_after_epochs, non-semantic), then the same command.
    stop = Run(train({**cfg, "train": {**cfg["train"], "stop_after_epochs": 2}}, tmp_path / "stop",
                     experiments=experiments))  # fmt: skip
    assert not stop.is_done() and load(stop.last)["epoch"] == 2
    train(cfg, stop.path, experiments=experiments)

    ref = load(straight.last)
    for resumed in (ctrl_c, stop):
        assert resumed.is_done()
        got = load(resumed.last)
        assert state_dicts_equal(got["model"], ref["model"])
        assert state_dicts_equal(load(resumed.best)["model"], load(straight.best)["model"])
        assert got["optimizer"]["state"].keys() == ref["optimizer"]["state"].keys()
        for k in ref["optimizer"]["state"]:
            assert torch.equal(
                got["optimizer"]["state"][k]["momentum_buffer"],
                ref["optimizer"]["state"][k]["momentum_buffer"],
            )
        assert [r["loss"] for r in resumed.read_metrics()] == [r["loss"] for r in straight.read_metrics()]
        assert [r["val"] for r in resumed.read_metrics()] == [r["val"] for r in straight.read_metrics()]
        assert len(json.loads(resumed.env.read_text())["resumed"]) == 1


def test_a_signal_while_saving_waits_until_the_checkpoint_is_written(setup, tmp_path, monkeypatch):
    experiments, _ = setup
    real = luseg.training.checkpoint.atomic_torch_save

    def save_with_signal(obj, path):
        if Path(path).name == "last.pt" and obj["epoch"] == 2:
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C arrives while epoch 2 is being saved
        real(obj, path)

    monkeypatch.setattr(luseg.training.checkpoint, "atomic_torch_save", save_with_signal)
    with pytest.raises(TrainingInterrupted, match="holds the end of epoch 2/3"):
        train(tiny_config(experiments), tmp_path / "run", experiments=experiments)
    run = Run(tmp_path / "run")
    assert load(run.last)["epoch"] == 2 and len(run.read_metrics()) == 2 and not run.is_done()


def test_done_runs_are_skipped_unless_forced(setup, tmp_path, capsys):
    experiments, _ = setup
    cfg = tiny_config(experiments, **{"train.epochs": 1})
    run = Run(train(cfg, tmp_path / "run", experiments=experiments))
    stamp = run.last.stat().st_mtime_ns
    capsys.readouterr()
    train(cfg, run.path, experiments=experiments)
    assert "already done" in capsys.readouterr().out and run.last.stat().st_mtime_ns == stamp
    train(cfg, run.path, experiments=experiments, force=True)
    assert run.is_done() and run.last.stat().st_mtime_ns != stamp and len(run.read_metrics()) == 1


def test_a_different_config_in_the_same_folder_is_refused(setup, tmp_path):
    experiments, data = setup
    cfg = tiny_config(experiments, **{"train.epochs": 1})
    run = Run(train({**cfg, "train": {**cfg["train"], "stop_after_epochs": 0}}, tmp_path / "run",
                    experiments=experiments))  # fmt: skip
    assert run.config.is_file() and not run.last.exists()
    with pytest.raises(LusegError, match=r"different config \(train.optimizer.lr\)"):
        train(tiny_config(experiments, **{"train.epochs": 1, "train.optimizer.lr": 0.2}), run.path,
              experiments=experiments)  # fmt: skip
    # Where the data lives and how many workers read it do not change the run: accepted.
    moved = tiny_config(
        experiments, **{"train.epochs": 1, "data.root": str(data) + "/.", "data.num_workers": 0}
    )
    assert run_id(moved) == run_id(cfg)
    train(moved, run.path, experiments=experiments)
    assert run.is_done()
    with pytest.raises(LusegError, match="different config"):  # also once DONE
        train(tiny_config(experiments, **{"train.epochs": 2}), run.path, experiments=experiments)


def test_cli_train_and_ctrl_c_exit_code(setup, tmp_path, monkeypatch, capsys):
    from luseg.cli import main

    experiments, data = setup
    args = ["train", "--model", "tiny", "--profile", "tiny", "--data", str(data), "--out", str(tmp_path / "run"),
            "--experiments", str(experiments), "--set", "train.epochs=1", "eval.test_after_train=false"]  # fmt: skip
    real_epoch = luseg.training.trainer.train_epoch

    def ctrl_c(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(luseg.training.trainer, "train_epoch", ctrl_c)
    assert main(args) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("interrupted: ") and "rerun the same command" in err[-1]
    monkeypatch.setattr(luseg.training.trainer, "train_epoch", real_epoch)
    assert main(args) == 0
    run = Run(tmp_path / "run")
    assert run.is_done() and not run.eval_json("test").exists()  # the switch turned the test evaluation off
    assert run.read_config()["data"]["root"] == str(data)


def test_bf16_autocast_and_channels_last_train_on_cpu(setup, tmp_path):
    experiments, _ = setup
    cfg = tiny_config(experiments, **{"train.epochs": 1, "train.precision": "bf16", "train.channels_last": True,
                                      "eval.test_after_train": False})  # fmt: skip
    run = Run(train(cfg, tmp_path / "run", experiments=experiments))
    assert run.is_done() and math.isfinite(run.read_metrics()[0]["loss"]["total"])
    with pytest.raises(LusegError, match="amp needs a CUDA device"):
        train(
            tiny_config(experiments, **{"train.precision": "amp"}), tmp_path / "amp", experiments=experiments
        )


# --- optimizers and schedules ----------------------------------------------------------------------


def test_param_groups_exempt_norms_and_biases_and_skip_frozen():
    model = TinySeg()
    model.head.requires_grad_(False)  # like a frozen teacher: never optimised
    groups = param_groups(model, 5e-4, no_decay_norm_bias=True)
    decay, no_decay = groups
    assert decay["weight_decay"] == 5e-4 and no_decay["weight_decay"] == 0.0
    assert {id(p) for p in decay["params"]} == {id(model.stem.weight)}
    assert {id(p) for p in no_decay["params"]} == {
        id(model.stem.bias),
        id(model.bn.weight),
        id(model.bn.bias),
    }
    (only,) = param_groups(model, 5e-4, no_decay_norm_bias=False)
    assert len(only["params"]) == 4
    opt = build_optimizer(
        model, {"name": "adamw", "lr": 1e-3, "weight_decay": 0.01, "no_decay_norm_bias": True}
    )
    assert isinstance(opt, torch.optim.AdamW) and [g["weight_decay"] for g in opt.param_groups] == [0.01, 0.0]
    with pytest.raises(LusegError, match="expected sgd, adamw or adam"):
        build_optimizer(model, {"name": "lamb"})


def test_schedules():
    f = lr_factor({"name": "exponential", "gamma": 0.95}, iters_per_epoch=10, epochs=200)
    assert [f(i) for i in (0, 9, 10, 19, 20)] == pytest.approx([1, 1, 0.95, 0.95, 0.95**2])
    assert f(196 * 10) * 0.01 == pytest.approx(4.3e-7, rel=0.02)  # the reference's lr at epoch 196
    p = lr_factor({"name": "poly", "power": 1.0, "warmup_iters": 10, "warmup_ratio": 0.1}, 10, 10)
    assert p(0) == pytest.approx(0.1) and p(5) == pytest.approx((0.1 + 0.9 * 0.5) * 0.95)
    assert p(10) == pytest.approx(0.9) and p(99) == pytest.approx(0.01) and p(100) == 0.0
    pe = lr_factor({"name": "poly", "power": 0.9, "warmup_epochs": 2}, 5, 10)
    assert pe(9) < pe(10) and pe(10) == pytest.approx((1 - 10 / 50) ** 0.9)
    model = TinySeg()
    opt = build_optimizer(model, {"name": "sgd", "lr": 0.01, "momentum": 0.9})
    sched = build_scheduler(opt, {"name": "exponential", "gamma": 0.5}, iters_per_epoch=2, epochs=3)
    lrs = []
    for _ in range(6):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs == pytest.approx([0.01, 0.01, 0.005, 0.005, 0.0025, 0.0025])
    state = sched.state_dict()
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    assert torch.load(buf, weights_only=True)["last_epoch"] == 6


# --- Stage I -> Stage II with the real LuSeg networks ----------------------------------------------


def test_luseg_trains_its_stage1_teacher_first_then_reuses_it(tmp_path, capsys):
    from luseg.evaluation.evaluate import inference_config
    from luseg.models.registry import build_model
    from luseg.training.teacher import stage1_config, teacher_from_run

    data = write_toy_dataset(tmp_path / "toy", n_train=4, n_val=2, n_test=2, size=(32, 32))
    small = {"data.root": str(data), "data.size": [32, 32], "train.batch_size": 2, "eval.batch_size": 2}
    small["threads"] = 1  # see restore_threads
    cfg = resolve("luseg", "smoke", "reference", small)
    assert cfg["model"]["encoder_depth"] == 18 and cfg["model"]["teacher_checkpoint"] is None
    runs = tmp_path / "runs" / "chain"
    run = Run(train(cfg, runs / run_id(cfg)))

    stage1 = Run(runs / run_id(stage1_config(cfg)))
    assert stage1.path.name.startswith("luseg_rgb-") and stage1.is_done() and run.is_done()
    s1_cfg = stage1.read_config()
    assert s1_cfg["model"]["name"] == "luseg_rgb" and s1_cfg["model"]["encoder_depth"] == 18
    assert s1_cfg["data"] == run.read_config()["data"] and s1_cfg["seed"] == cfg["seed"]
    assert run.read_config()["model"]["teacher_checkpoint"] == str(stage1.best.resolve())
    (record,) = run.read_metrics()
    assert set(record["loss"]) == {"total", "lovasz", "contrastive"} and record["loss"]["contrastive"] > 0
    assert json.loads(run.eval_json("test").read_text())["n_images"] == 2
    # The saved weights are the inference network only: no teacher tensors.
    weights = load(run.best)["model"]
    assert weights.keys() == build_model(inference_config(run.read_config())).state_dict().keys()
    assert not any("teacher" in k for k in weights)

    # Another Stage II run (the reference code's contrast source) reuses the finished Stage I run;
    # stop_after_epochs 0 stops it right after set-up, which is all this check needs.
    stamp = stage1.last.stat().st_mtime_ns
    rgb = resolve("luseg", "smoke", "reference", {**small, "model.contrast_source": "rgb"})
    capsys.readouterr()
    other = Run(train({**rgb, "train": {**rgb["train"], "stop_after_epochs": 0}}, runs / run_id(rgb)))
    assert "already done" in capsys.readouterr().out and stage1.last.stat().st_mtime_ns == stamp
    assert other.read_config()["model"]["teacher_checkpoint"] == str(stage1.best.resolve())
    # An explicit --teacher RUN becomes part of the config (and so of the run id); it must be DONE.
    explicit = teacher_from_run(cfg, stage1.path)
    assert explicit["teacher_run"] == stage1.path.name and run_id(explicit) != run_id(cfg)
    with pytest.raises(LusegError, match="not a finished run"):
        teacher_from_run(cfg, other.path)
