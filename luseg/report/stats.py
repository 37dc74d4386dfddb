"""Statistics over a table row's runs: mean ± std over seeds and terrain-bootstrap intervals.

- several seeds: mean ± sample standard deviation (n − 1) over the seeds' values, NaN seeds left out;
- mIoU 95 % interval: percentile bootstrap over test terrains (frames of one trajectory resampled
  together; `luseg.bootstrap.bootstrap_miou` on per-terrain sums), each image's counts summed over the
  row's seeds (pooled), so the interval is that of the seed-pooled mIoU;
- the CDFM effect mIoU(λ = 1) − mIoU(λ = 0), paired by seed, with a paired terrain bootstrap.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from luseg.bootstrap import bootstrap_miou, group_sums, paired_bootstrap_difference, terrain_of
from luseg.report.collect import RunInfo

N_BOOT, BOOT_SEED = 1000, 0


def mean_std(values: Iterable[float]) -> tuple[float, float, int]:
    """(mean, sample std (n-1; NaN for one value), n) over the finite values."""
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not vals:
        return math.nan, math.nan, 0
    std = float(np.std(vals, ddof=1)) if len(vals) > 1 else math.nan
    return float(np.mean(vals)), std, len(vals)


def pooled_images(runs: Sequence[RunInfo]) -> tuple[list[str], np.ndarray] | None:
    """(image names, per-image matrices [N, C, C]), each image's counts summed over the runs (None
    without per-image counts)."""
    mats: dict[str, np.ndarray] = {}
    for run in runs:
        counts = run.counts
        if not counts.keep_images or counts.images.shape[0] == 0:
            return None
        for name, matrix in zip(counts.image_names, counts.images, strict=True):
            mats[name] = mats[name] + matrix if name in mats else matrix.astype(np.int64).copy()
    return (list(mats), np.stack(list(mats.values()))) if mats else None


def miou_ci(runs: Sequence[RunInfo]) -> tuple[float, float]:
    """The seed-pooled mIoU's interval, resampling terrains (a test split is a few correlated
    trajectories; resampling single frames would treat neighbours 0.1 m apart as independent)."""
    pooled = pooled_images(runs)
    if pooled is None:
        return math.nan, math.nan
    groups, _ = group_sums(pooled[1], pooled[0])
    boot = bootstrap_miou(groups, n_boot=N_BOOT, seed=BOOT_SEED)
    return boot["low"], boot["high"]


def n_terrains(runs: Sequence[RunInfo]) -> tuple[int, bool]:
    """(number of resampling groups, whether the names carry terrain tags)."""
    pooled = pooled_images(runs)
    if pooled is None:
        return 0, False
    names = pooled[0]
    return len({terrain_of(n) for n in names}), any(terrain_of(n) != n for n in names)


def paired_miou_difference(with_cdfm: Sequence[RunInfo], without: Sequence[RunInfo]) -> dict[str, Any] | None:
    """mIoU(with) − mIoU(without) over the seeds both rows have, paired by seed (same Stage I teacher),
    with a terrain bootstrap interval (luseg.bootstrap.paired_bootstrap_difference)."""
    by_seed = {r.seed: r for r in without}
    pairs, seeds = [], []
    for run in with_cdfm:
        other = by_seed.get(run.seed)
        if other is None or not run.counts.keep_images or not other.counts.keep_images:
            continue
        names = list(run.counts.image_names)
        if list(other.counts.image_names) != names:
            continue
        a, _ = group_sums(run.counts.images, names)
        b, _ = group_sums(other.counts.images, names)
        pairs.append((a, b))
        seeds.append(run.seed)
    if not pairs:
        return None
    return {**paired_bootstrap_difference(pairs, n_boot=N_BOOT, seed=BOOT_SEED), "seeds": seeds}
