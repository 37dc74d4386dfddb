"""Whole-dataset validation behind `luseg data check`.

Reads every sample of every split with the training readers themselves (`RGBDDataset.read`), so a
dataset that passes here cannot fail on a file fault during training. Stops at the first fault with
the reader's DatasetError ("<path>: <fault>").
"""

from __future__ import annotations

import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from luseg.data.base import RGBDDataset
from luseg.data.build import DATASETS
from luseg.data.files import split_path
from luseg.data.lunarseg import SCENES
from luseg.errors import DatasetError, LusegError

STANDARD_SPLITS = ("train", "validation", "test")
# Below this many samples a progress bar is noise.
_PROGRESS_MIN = 200


@dataclass
class CheckReport:
    """What a passing check saw: samples per split and scene tags over all splits."""

    splits: dict[str, int] = field(default_factory=dict)
    scenes: Counter = field(default_factory=Counter)

    @property
    def total(self) -> int:
        return sum(self.splits.values())

    def summary(self) -> str:
        per_split = ", ".join(f"{s} {n}" for s, n in self.splits.items())
        order = [*SCENES, *sorted(set(self.scenes) - {*SCENES, ""})]
        tagged = [f"{s} {self.scenes[s]}" for s in order if self.scenes[s]]
        if self.scenes[""] and tagged:
            tagged.append(f"untagged {self.scenes['']}")
        return f"ok: {self.total} samples ({per_split}); scenes: {', '.join(tagged) or 'none'}"


def check_dataset(
    root: str | Path, layout: str, splits: tuple[str, ...] = STANDARD_SPLITS, progress: bool | None = None
) -> CheckReport:
    """Validate every sample of `splits` (each split file must exist); DatasetError on the first fault.

    progress: True/False forces the bar on/off; None shows it for large datasets on a terminal.
    """
    root = Path(root)
    if layout not in DATASETS:
        raise LusegError(f"--layout: {layout!r} is not one of {', '.join(DATASETS)}")
    if not root.is_dir():
        raise DatasetError(f"{root}: missing dataset folder")
    datasets: list[RGBDDataset] = [DATASETS[layout](root, split) for split in splits]
    for dataset in datasets:  # a split with nothing in it cannot train or evaluate anything
        if len(dataset) == 0:
            raise DatasetError(f"{split_path(root, dataset.split)}: empty split (no sample names)")
    report = CheckReport()
    total = sum(len(d) for d in datasets)
    if progress is None:
        disable = None if total >= _PROGRESS_MIN else True  # None: tqdm shows it only on a terminal
    else:
        disable = not progress
    bar = tqdm(total=total, desc="check", unit="sample", file=sys.stderr, disable=disable, leave=False)
    with bar:
        for dataset in datasets:
            for index in range(len(dataset)):
                dataset.read(index)
                bar.update(1)
            report.splits[dataset.split] = len(dataset)
            report.scenes.update(dataset.scenes)
    return report
