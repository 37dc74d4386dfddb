"""Weight averaging (luseg.training.averaging): the EMA arithmetic, and that a run with `train.ema`
validates and saves the average, keeps the live weights training, and resumes to the same average."""

from __future__ import annotations

import pytest
import torch
from test_train import load, state_dicts_equal, tiny_config
from test_train import setup as setup  # a fixture, used by name below
from torch import nn

from luseg.config_schema import check_config
from luseg.errors import LusegError
from luseg.runs import Run
from luseg.training.averaging import WeightAverage
from luseg.training.trainer import train


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv2d(2, 3, 1), nn.BatchNorm2d(3))


def test_the_average_follows_the_formula_with_its_warm_up_ramp():
    live = _net()
    ema = WeightAverage(live, decay=0.9)
    start = {k: v.clone() for k, v in live.state_dict().items()}
    with torch.no_grad():
        live[0].weight.add_(1.0)
        live[1].running_mean.fill_(2.0)
        live[1].num_batches_tracked.fill_(7)
    ema.update(live)  # t = 0: d = min(0.9, 1 / 10) = 0.1, so the average moves 90 % of the way
    got = ema.model.state_dict()
    assert torch.allclose(got["0.weight"], start["0.weight"] + 0.9)
    assert torch.allclose(got["1.running_mean"], torch.full((3,), 1.8))  # buffers are averaged too
    assert int(got["1.num_batches_tracked"]) == 7  # integers are copied
    for _ in range(200):
        ema.update(live)
    assert ema.current_decay() == 0.9  # the ramp (1 + t) / (10 + t) has passed the decay
    assert torch.allclose(ema.model.state_dict()["0.weight"], live.state_dict()["0.weight"], atol=1e-6)


def test_the_average_is_a_frozen_copy_and_its_state_round_trips():
    live = _net()
    ema = WeightAverage(live, decay=0.99)
    assert all(not p.requires_grad for p in ema.model.parameters())
    assert all(p.requires_grad for p in live.parameters())  # the live network still trains
    with torch.no_grad():
        live[0].bias.add_(3.0)
    ema.update(live)
    other = WeightAverage(_net(), decay=0.99)
    other.load_state_dict(ema.state_dict())
    assert other.updates == 1 and state_dicts_equal(other.model.state_dict(), ema.model.state_dict())


def test_the_decay_is_checked_by_the_config_schema():
    for bad in (0.0, 1.0, -0.5):
        cfg = {"train": {"epochs": 1, "batch_size": 1, "ema": {"decay": bad}}, "data": {}, "model": {}}
        with pytest.raises(LusegError, match=r"train\.ema\.decay"):
            check_config(cfg)


def test_a_run_with_ema_saves_the_average_and_resumes_to_the_same_one(setup, tmp_path):
    experiments, _ = setup
    cfg = tiny_config(experiments, train={"epochs": 2, "ema": {"decay": 0.9}})
    straight = Run(train(cfg, tmp_path / "straight", experiments=experiments))
    last, best = load(straight.last), load(straight.best)
    assert last["ema"]["updates"] == last["iteration"] > 0
    assert not state_dicts_equal(last["ema"]["model"], last["model"])

    sliced = {**cfg, "train": {**cfg["train"], "stop_after_epochs": 1}}
    part = Run(train(sliced, tmp_path / "sliced", experiments=experiments))
    epoch1 = load(part.last)
    # best.pt holds the average at its epoch, not that epoch's live weights
    at_best = epoch1 if best["epoch"] == 1 else last
    assert state_dicts_equal(best["model"], at_best["ema"]["model"])
    train(cfg, part.path, experiments=experiments)
    resumed = load(part.last)
    assert state_dicts_equal(resumed["ema"]["model"], last["ema"]["model"])
    assert state_dicts_equal(resumed["model"], last["model"])
    assert [r["val"] for r in part.read_metrics()] == [r["val"] for r in straight.read_metrics()]


def test_without_ema_a_run_is_unchanged(setup, tmp_path):
    experiments, _ = setup
    run = Run(
        train(tiny_config(experiments, train={"epochs": 1}), tmp_path / "plain", experiments=experiments)
    )
    assert "ema" not in load(run.last)
    assert state_dicts_equal(load(run.best)["model"], load(run.last)["model"])
