"""The run store (luseg.runs): atomic writes, run ids, config checks, strict JSON."""

from __future__ import annotations

import json
import os

import pytest
import torch

from luseg.atomic import atomic_torch_save
from luseg.errors import LusegError
from luseg.runs import (
    Run,
    load_checkpoint,
    run_id,
    semantic_config,
    write_json,
)


def test_a_torn_checkpoint_is_a_clear_error(tmp_path):
    path = tmp_path / "last.pt"
    atomic_torch_save({"w": torch.ones(100)}, path)
    path.write_bytes(path.read_bytes()[:50])  # what a non-atomic writer could leave behind
    with pytest.raises(LusegError, match=r"last.pt: not a readable checkpoint"):
        load_checkpoint(path)
    with pytest.raises(LusegError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "missing.pt")


def test_run_id_ignores_paths_and_workers_only():
    cfg = {
        "model_config": "luseg",
        "model": {"name": "luseg", "encoder_depth": 18, "teacher_checkpoint": "/a/best.pt"},
        "data": {"root": "/data/a", "num_workers": 0, "size": [64, 96]},
        "train": {"epochs": 3, "optimizer": {"lr": 0.01}},
        "seed": 0,
    }
    moved = json.loads(json.dumps(cfg))
    moved["data"].update(root="/elsewhere", num_workers=8)
    moved["model"]["teacher_checkpoint"] = "/b/best.pt"
    moved["train"]["stop_after_epochs"] = 2
    assert run_id(moved) == run_id(cfg)
    assert run_id(cfg).startswith("luseg-") and len(run_id(cfg)) == len("luseg-") + 10
    for key, value in (("seed", 1), ("train", {"epochs": 3, "optimizer": {"lr": 0.02}})):
        assert run_id({**cfg, key: value}) != run_id(cfg)
    assert "root" not in semantic_config(cfg)["data"] and cfg["data"]["root"] == "/data/a"  # input untouched


def test_check_config_refuses_a_different_config(tmp_path):
    run = Run(tmp_path / "run")
    names = {"model_config": "m", "profile": "p", "recipe": "r", "seed": 0}  # what every run config holds
    cfg = {"model": {"name": "m"}, "data": {"root": "/a"}, "train": {"epochs": 3}, **names}
    run.write_config(cfg)
    run.check_config({**cfg, "data": {"root": "/b"}})  # where the data lives does not matter
    with pytest.raises(LusegError, match=r"different config \(train.epochs\)"):
        run.check_config({**cfg, "train": {"epochs": 4}})
    with pytest.raises(LusegError, match="not a run folder"):
        Run(tmp_path / "nothing").read_config()


def test_json_files_are_strict_and_metrics_rewrite_atomically(tmp_path):
    path = tmp_path / "eval" / "test.json"
    write_json(path, {"mIoU": float("nan"), "iou": [1.0, float("inf")], "n": torch.tensor(3)})
    assert json.loads(path.read_text()) == {"mIoU": None, "iou": [1.0, None], "n": 3}
    run = Run(tmp_path)
    run.write_metrics([{"epoch": 1, "val": {"mIoU": float("nan")}}, {"epoch": 2, "val": {"mIoU": 0.5}}])
    assert run.read_metrics() == [{"epoch": 1, "val": {"mIoU": None}}, {"epoch": 2, "val": {"mIoU": 0.5}}]
    assert not run.is_done()
    run.mark_done()
    assert run.is_done() and not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]
