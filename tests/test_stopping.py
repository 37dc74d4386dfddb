"""The plateau rule (luseg.training.stopping): when it stops a run, what the run records, and that a
resumed run takes the same decision as an uninterrupted one."""

from __future__ import annotations

import json

import pytest
from test_train import load, state_dicts_equal, tiny_config
from test_train import setup as setup  # a fixture, used by name below

from luseg.config import resolve
from luseg.config_schema import check_config
from luseg.errors import LusegError
from luseg.runs import Run
from luseg.training.optim import lr_factor
from luseg.training.stopping import CAP, FIXED, PLATEAU, PlateauRule, plateau_gain, stop_record
from luseg.training.trainer import train


def test_plateau_gain_compares_the_last_window_with_the_best_before_it():
    curve = [0.10, 0.20, 0.30, 0.30, 0.30, 0.30, 0.30, 0.30]
    assert plateau_gain(curve, 5) == pytest.approx(0.0)
    assert plateau_gain([0.1, 0.2, 0.25, 0.3], 2) == pytest.approx(10.0)  # 30 - 20 points
    assert plateau_gain(curve[:5], 5) is None  # nothing before the window yet
    assert plateau_gain([0.3, float("nan"), 0.2], 1) == pytest.approx(-10.0)  # the best so far counts


def test_the_rule_waits_for_min_epochs_and_a_full_window():
    rule = PlateauRule(window=3, min_gain=0.5, min_epochs=6)
    flat = [0.2, 0.3, 0.3, 0.3, 0.3]
    assert not rule.reached(flat)  # flat, but only 5 epochs of the 6 the rule waits for
    assert rule.reached([*flat, 0.302])  # +0.2 points over the last 3 epochs: below 0.5
    assert not rule.reached([*flat, 0.31])  # +1.0 point: still learning
    assert not PlateauRule(window=3).reached([0.1, 0.1, 0.1])  # window + 1 epochs at least


def test_stop_record_names_the_reason():
    records = [{"epoch": e + 1, "val": {"mIoU": v}} for e, v in enumerate([0.1, 0.2, 0.2, 0.2])]
    fixed = stop_record({"epochs": 4}, records)
    assert fixed == {"epochs": 4, "cap": 4, "reason": FIXED}
    rule = {"epochs": 4, "plateau": {"window": 2, "min_gain": 0.5}}
    assert stop_record(rule, records)["reason"] == PLATEAU
    assert stop_record(rule, records[:3])["reason"] == CAP  # the last 2 gained 10 points: still learning


def test_plateau_config_is_checked():
    cfg = {"train": {"epochs": 4, "batch_size": 1, "plateau": {"window": 0}}, "data": {}, "model": {}}
    with pytest.raises(LusegError, match=r"train\.plateau\.window"):
        check_config(cfg)


def test_a_run_stops_on_its_plateau_records_why_and_resumes_to_the_same_decision(setup, tmp_path):
    experiments, _ = setup
    # min_gain 100 points: every epoch after the first window counts as flat, so the rule fires at epoch 2.
    plateau = {"window": 1, "min_gain": 100.0, "min_epochs": 0}
    cfg = tiny_config(experiments, train={"epochs": 5, "plateau": plateau})
    straight = Run(train(cfg, tmp_path / "straight", experiments=experiments))
    timing = json.loads(straight.timing.read_text())
    assert straight.is_done() and [r["epoch"] for r in straight.read_metrics()] == [1, 2]
    assert timing["epochs"] == 2 and timing["stopped"]["reason"] == PLATEAU
    assert timing["stopped"]["rule"] == plateau and timing["stopped"]["cap"] == 5

    # Stopped after epoch 1 (a time slice), then resumed: the same two epochs, the same weights.
    sliced = {**cfg, "train": {**cfg["train"], "stop_after_epochs": 1}}
    part = Run(train(sliced, tmp_path / "sliced", experiments=experiments))
    assert not part.is_done() and len(part.read_metrics()) == 1
    train(cfg, part.path, experiments=experiments)
    assert part.is_done() and [r["val"] for r in part.read_metrics()] == [
        r["val"] for r in straight.read_metrics()
    ]
    assert state_dicts_equal(load(part.last)["model"], load(straight.last)["model"])


def test_a_metrics_line_without_its_checkpoint_is_dropped_on_resume(setup, tmp_path):
    """A kill between an epoch's metrics line and its last.pt: the rerun writes each epoch once."""
    experiments, _ = setup
    cfg = tiny_config(experiments, train={"epochs": 2})
    once = {**cfg, "train": {**cfg["train"], "stop_after_epochs": 1}}
    run = Run(train(once, tmp_path / "run", experiments=experiments))
    run.last.unlink()  # as if killed right after the epoch-1 line was written, before last.pt
    train(cfg, run.path, experiments=experiments)
    assert [r["epoch"] for r in run.read_metrics()] == [1, 2]
    assert json.loads(run.timing.read_text())["epochs"] == 2


def test_cpu_recipes_stop_on_the_plateau_and_the_paper_profile_keeps_fixed_epochs():
    for model in ("luseg", "luseg_rgb", "inconseg", "potcrackseg", "clft"):
        cpu = resolve(model, "cpu")["train"]
        assert PlateauRule.from_config(cpu) == PlateauRule(window=5, min_gain=0.5, min_epochs=10)
        assert cpu["schedule"]["name"] == "exponential"  # the lr does not depend on the cap
        assert resolve(model, "gpu")["train"]["plateau"] == cpu["plateau"]
        assert PlateauRule.from_config(resolve(model, "paper")["train"]) is None


def test_exponential_schedule_warms_up_then_decays_per_epoch():
    f = lr_factor({"name": "exponential", "gamma": 0.5, "warmup_iters": 4, "warmup_ratio": 0.0}, 4, 10)
    assert [f(i) for i in range(4)] == [0.0, 0.25, 0.5, 0.75]  # warm-up inside epoch 0
    assert [f(4), f(8), f(12)] == [0.5, 0.25, 0.125]
    assert lr_factor({"name": "exponential", "gamma": 0.5}, 4, 10)(0) == 1.0  # the reference: no warm-up
