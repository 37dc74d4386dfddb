"""Reproducible DataLoaders over the dataset readers (no global state).

Training order is a permutation drawn from (seed, epoch) only, and augmentation draws from
(seed, epoch, index) only, so epoch e of a resumed run sees exactly the batches of epoch e of an
uninterrupted run, whatever the number of workers. A trainer does either

    loader = make_loader(train_set, batch_size, train=True, seed=cfg["seed"], epoch=epoch)   # per epoch
or
    loader = make_loader(train_set, batch_size, train=True, seed=cfg["seed"])                # once
    for epoch in range(start_epoch, epochs):
        set_epoch(loader, epoch)
        for batch in loader: ...

For DDP pass `sampler=DistributedSampler(train_set, seed=seed, drop_last=True)`; `set_epoch` forwards
the epoch to it. Workers are not persistent, so the dataset's epoch reaches them at each `iter()`.
"""

from __future__ import annotations

import random
import re
from collections.abc import Iterator, Sequence
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler, Subset

from luseg.data.sample import STRING_KEYS
from luseg.errors import DatasetError, LusegError


def mix_seed(*values: int) -> int:
    """A 63-bit seed from several integers (order matters; no Python hash randomisation)."""
    return int(np.random.SeedSequence([int(v) for v in values]).generate_state(1, np.uint64)[0] >> 1)


class EpochSampler(Sampler[int]):
    """A shuffled order of range(n) that depends only on (seed, epoch)."""

    def __init__(self, n: int, seed: int, epoch: int = 0) -> None:
        self.n, self.seed, self.epoch = int(n), int(seed), int(epoch)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __iter__(self) -> Iterator[int]:
        generator = torch.Generator().manual_seed(mix_seed(self.seed, self.epoch))
        return iter(torch.randperm(self.n, generator=generator).tolist())

    def __len__(self) -> int:
        return self.n


def collate(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Stack the tensors; keep name/scene/dataset (and any other non-tensor key) as lists."""
    batch: dict[str, Any] = {}
    for key in items[0]:
        values = [item[key] for item in items]
        if key not in STRING_KEYS and isinstance(values[0], torch.Tensor):
            batch[key] = torch.stack(values)
        else:
            batch[key] = values
    return batch


def worker_init(worker_id: int) -> None:
    """Per-worker seeding of the global RNGs some libraries use, and one OpenCV thread per worker."""
    seed = torch.initial_seed() % 2**32  # torch already gives each worker base_seed + worker_id
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002 - legacy global RNG, seeded only for third-party code
    cv2.setNumThreads(1)


class Loader(DataLoader):
    """A DataLoader whose worker-side DatasetError reaches the caller as the original one-line message."""

    def __iter__(self) -> Iterator[Any]:  # type: ignore[override]
        iterator = super().__iter__()
        while True:
            try:
                batch = next(iterator)
            except StopIteration:
                return
            except DatasetError as err:
                raise DatasetError(_worker_message(str(err))) from None
            yield batch


_WORKER_LAST_LINE = re.compile(r"^(?:[\w.]+\.)?DatasetError: (.*)$")


def _worker_message(text: str) -> str:
    # torch re-raises worker exceptions as "Caught DatasetError in DataLoader worker ...\nOriginal
    # Traceback ...\nluseg.errors.DatasetError: <message>"; the CLI must print only <message>.
    if not text.startswith("Caught "):
        return text
    for line in reversed(text.strip().splitlines()):
        match = _WORKER_LAST_LINE.match(line)
        if match:
            return match.group(1)
    return text.strip().splitlines()[-1]


def make_loader(
    dataset: Dataset,
    batch_size: int,
    train: bool,
    seed: int,
    num_workers: int = 0,
    epoch: int = 0,
    sampler: Sampler | None = None,
    pin_memory: bool = False,
) -> Loader:
    """A DataLoader: for training shuffled by (seed, epoch) and drop_last; for evaluation in order.

    Raises LusegError when a training set is smaller than one batch (drop_last would give no batch).
    """
    if batch_size < 1:
        raise LusegError(f"batch_size: must be >= 1, got {batch_size}")
    if train and sampler is None:
        sampler = EpochSampler(len(dataset), seed, epoch)  # type: ignore[arg-type]
    n = len(sampler) if sampler is not None else len(dataset)  # type: ignore[arg-type]
    if train and n < batch_size:
        raise LusegError(
            f"training split has {n} samples, fewer than batch_size {batch_size} (no full batch to train on)"
        )
    loader = Loader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        shuffle=False,
        drop_last=train,
        num_workers=num_workers,
        collate_fn=collate,
        worker_init_fn=worker_init if num_workers > 0 else None,
        generator=torch.Generator(),
        pin_memory=pin_memory,
        persistent_workers=False,
    )
    set_epoch(loader, epoch, seed=seed)
    return loader


def set_epoch(loader: DataLoader, epoch: int, seed: int | None = None) -> None:
    """Point the sampler, the augmentation streams and the worker seeds at `epoch`."""
    if seed is not None:
        loader._luseg_seed = int(seed)  # type: ignore[attr-defined]
    seed = getattr(loader, "_luseg_seed", 0)
    for obj in (loader.sampler, loader.dataset):
        if hasattr(obj, "set_epoch"):
            obj.set_epoch(epoch)
    if loader.generator is not None:
        loader.generator.manual_seed(mix_seed(seed, epoch, 1))


def evenly_spaced_batches(dataset: Dataset, n: int, batch_size: int = 1) -> list[dict[str, Any]]:
    """Batches of `n` frames spread evenly over `dataset` (first and last included; all when it has fewer),
    in order: what calibration and export checks read instead of the first `n` frames of one trajectory."""
    k = min(n, len(dataset))
    picks = sorted({round(i * (len(dataset) - 1) / max(k - 1, 1)) for i in range(k)})
    return list(make_loader(Subset(dataset, picks), batch_size, train=False, seed=0))
