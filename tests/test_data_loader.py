"""make_loader: seeded shuffling per (seed, epoch), drop_last for training, collate, worker determinism."""

from __future__ import annotations

import pytest
import torch
from dataset_files import file_of, make_dataset

from luseg.data import EpochSampler, LunarSeg, collate, make_loader, set_epoch
from luseg.errors import DatasetError, LusegError

AUG = {"hflip": 0.5, "scale": [0.8, 1.2], "crop": True, "brightness": 0.2}
NAMES = [f"s{i:02d}" for i in range(10)]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return make_dataset(
        tmp_path_factory.mktemp("ds"), splits={"train": NAMES, "validation": [], "test": NAMES[:5]}
    )


def batches(loader):
    return [(b["name"], b["rgb"].clone(), b["label"].clone()) for b in loader]


def same(a, b):
    return len(a) == len(b) and all(
        x[0] == y[0] and torch.equal(x[1], y[1]) and torch.equal(x[2], y[2]) for x, y in zip(a, b)
    )


def test_epoch_sampler_is_a_reproducible_permutation():
    a, b = list(EpochSampler(50, seed=3, epoch=2)), list(EpochSampler(50, seed=3, epoch=2))
    assert a == b and sorted(a) == list(range(50))
    assert a != list(EpochSampler(50, seed=3, epoch=3)) and a != list(EpochSampler(50, seed=4, epoch=2))
    s = EpochSampler(50, seed=3)
    s.set_epoch(2)
    assert list(s) == a


def test_train_loader_shuffles_drops_last_and_collates(root):
    ds = LunarSeg(root, "train", augment=AUG)
    loader = make_loader(ds, batch_size=4, train=True, seed=0)
    got = list(loader)
    assert len(got) == 2 == len(loader)  # 10 samples, batch 4: the partial batch is dropped
    names = [n for b in got for n in b["name"]]
    assert len(set(names)) == 8 and names != NAMES[:8]
    b = got[0]
    assert (
        b["rgb"].shape == (4, 3, 12, 16)
        and b["depth"].shape == (4, 1, 12, 16)
        and b["label"].dtype == torch.int64
    )
    assert isinstance(b["scene"], list) and b["dataset"] == ["lunarseg"] * 4


def test_eval_loader_keeps_order_and_every_sample(root):
    loader = make_loader(LunarSeg(root, "test"), batch_size=2, train=False, seed=0)
    assert [b["name"] for b in loader] == [["s00", "s01"], ["s02", "s03"], ["s04"]]


def test_same_seed_and_epoch_replay_the_same_batches(root):
    ds = LunarSeg(root, "train", augment=AUG, seed=5)
    first = batches(make_loader(ds, 3, train=True, seed=5, epoch=2))
    again = batches(make_loader(LunarSeg(root, "train", augment=AUG, seed=5), 3, train=True, seed=5, epoch=2))
    assert same(first, again)
    # A resumed trainer that builds the loader at epoch 0 and moves it to epoch 2 sees the same data.
    resumed = make_loader(LunarSeg(root, "train", augment=AUG, seed=5), 3, train=True, seed=5)
    epoch0 = batches(resumed)
    set_epoch(resumed, 2)
    assert same(batches(resumed), first) and not same(epoch0, first)


def test_workers_give_the_same_batches_as_the_main_process(root):
    ds = LunarSeg(root, "train", augment=AUG, seed=1)
    serial = batches(make_loader(ds, 4, train=True, seed=1, epoch=1))
    parallel = batches(make_loader(ds, 4, train=True, seed=1, epoch=1, num_workers=2))
    assert same(serial, parallel)


def test_custom_sampler_receives_the_epoch(root):
    sampler = EpochSampler(10, seed=9)
    loader = make_loader(LunarSeg(root, "train"), 5, train=True, seed=9, epoch=4, sampler=sampler)
    assert sampler.epoch == 4 and [n for b in loader for n in b["name"]] == [
        NAMES[i] for i in EpochSampler(10, 9, 4)
    ]


def test_training_set_smaller_than_a_batch_is_an_error(root):
    with pytest.raises(LusegError, match="fewer than batch_size 16"):
        make_loader(LunarSeg(root, "train"), 16, train=True, seed=0)


def test_worker_dataset_error_keeps_its_one_line_message(tmp_path):
    root = make_dataset(tmp_path)
    bad = file_of(root, "lunarseg", "rgb", "b")
    bad.write_bytes(bad.read_bytes()[:40])
    loader = make_loader(LunarSeg(root, "train"), 1, train=False, seed=0, num_workers=1)
    with pytest.raises(DatasetError) as err:
        list(loader)
    assert str(err.value) == f"{bad}: truncated PNG (no IEND chunk)"
    assert "\n" not in str(err.value)


def test_collate_stacks_tensors_and_lists_strings():
    items = [{"rgb": torch.zeros(3, 2, 2), "name": "a", "scene": "HF", "dataset": "x"}] * 2
    out = collate(items)
    assert out["rgb"].shape == (2, 3, 2, 2) and out["name"] == ["a", "a"] and out["scene"] == ["HF", "HF"]
