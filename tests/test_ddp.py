"""Data-parallel training and evaluation with 2 CPU processes (gloo, file:// rendezvous).

`torch.multiprocessing.spawn` starts the ranks in-process (no port, no torchrun); each worker joins
the group itself, so `luseg.distributed.setup()` picks up the existing group. The real torchrun path,
`torchrun --standalone --nproc-per-node 2 -m luseg.cli train ...` then `... -m luseg.cli evaluate RUN`,
is `nox -s ddp_smoke` (tools/ddp_check.py).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from test_train import (
    TinySeg,
    restore_threads,  # noqa: F401 - autouse fixture: threads restored per test
    tiny_config,
    write_experiments,
)

from luseg.data import build_dataset
from luseg.data.toy import write_toy_dataset
from luseg.distributed import Dist, eval_indices
from luseg.evaluation.evaluate import count_split, load_run_model
from luseg.metrics import SplitCounts
from luseg.runs import Run
from luseg.training.trainer import train

WORLD = 2


def _join(rank: int, rendezvous: str) -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{rendezvous}", rank=rank, world_size=WORLD)


def _eval_worker(rank: int, rendezvous: str, data_cfg: dict, weights: str, out: str) -> None:
    _join(rank, rendezvous)
    try:
        model = TinySeg()
        model.load_state_dict(torch.load(weights, weights_only=True))
        test = build_dataset(data_cfg, "test", train=False)
        counts = count_split(model, test, batch_size=2, dist=Dist(rank, WORLD))
        if rank == 0:
            counts.save_npz(out)
    finally:
        dist.destroy_process_group()


def _train_worker(rank: int, rendezvous: str, cfg: dict, out_dir: str, experiments: str) -> None:
    _join(rank, rendezvous)
    try:
        train(cfg, out_dir, experiments=Path(experiments))
    finally:
        dist.destroy_process_group()


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    base = tmp_path_factory.mktemp("ddp")
    data = write_toy_dataset(base / "toy", size=(32, 32))  # 5 test images: shards of 3 and 2
    return write_experiments(base / "experiments", data), data


def test_eval_shards_have_no_padding_or_duplicates():
    shards = [eval_indices(5, Dist(r, WORLD)) for r in range(WORLD)]
    assert shards == [[0, 2, 4], [1, 3]]


def test_two_process_evaluation_equals_single_process_exactly(toy, tmp_path):
    experiments, _ = toy
    cfg = tiny_config(experiments)
    torch.manual_seed(3)
    model = TinySeg()
    with torch.no_grad():  # non-trivial BN statistics, so predictions vary across classes
        model.bn.running_mean.uniform_(-0.2, 0.2)
        model.head.bias.copy_(torch.tensor([0.0, 0.05, -0.05]))
    torch.save(model.state_dict(), tmp_path / "w.pt")
    mp.spawn(
        _eval_worker,
        args=(str(tmp_path / "rdzv"), cfg["data"], str(tmp_path / "w.pt"), str(tmp_path / "ddp.npz")),
        nprocs=WORLD,
    )
    ddp = SplitCounts.load_npz(tmp_path / "ddp.npz")
    single = count_split(model, build_dataset(cfg["data"], "test", train=False), batch_size=2)
    assert ddp.image_names == single.image_names and len(ddp.image_names) == 5
    assert np.array_equal(ddp.total.matrix, single.total.matrix)
    assert np.array_equal(ddp.images, single.images) and ddp.image_scenes == single.image_scenes
    assert set(ddp.scenes) == set(single.scenes)
    for key in single.scenes:
        assert np.array_equal(ddp.scenes[key].matrix, single.scenes[key].matrix)
    assert (
        len(np.unique(single.images.reshape(5, -1).argmax(1))) >= 1 and single.total.matrix[:, 1:].sum() > 0
    )


def test_two_process_training_run(toy, tmp_path):
    experiments, _ = toy
    cfg = tiny_config(experiments, **{"train.epochs": 4})
    run = Run(tmp_path / "run")
    mp.spawn(_train_worker, args=(str(tmp_path / "rdzv"), cfg, str(run.path), str(experiments)), nprocs=WORLD)
    assert run.is_done()
    records = run.read_metrics()
    assert [r["epoch"] for r in records] == [1, 2, 3, 4]
    assert [r["iteration"] for r in records] == [2, 4, 6, 8]  # 8 images / (2 ranks x batch 2)
    assert all(r["images"] == 8 for r in records)
    assert records[-1]["loss"]["total"] < records[0]["loss"]["total"]
    assert json.loads(run.env.read_text())["world_size"] == 2
    last = torch.load(run.last, weights_only=True)
    assert last["world_size"] == 2 and len(last["rng"]) == 2 and last["epoch"] == 4
    assert not torch.equal(last["rng"][0]["torch"], last["rng"][1]["torch"])  # per-rank streams
    # The 2-process test evaluation equals a single-process evaluation of the same best.pt.
    test = json.loads(run.eval_json("test").read_text())
    assert test["n_images"] == 5 and test["world_size"] == 2
    model, _, _ = load_run_model(run, "best")
    single = count_split(model, build_dataset(cfg["data"], "test", train=False), batch_size=1)
    assert np.array_equal(SplitCounts.load_npz(run.eval_counts("test")).images, single.images)
    assert not list(run.path.rglob("*.tmp"))
