"""Statistics over a table row's runs: mean ± std over seeds and terrain-bootstrap intervals.

- several seeds: mean ± sample standard deviation (n − 1) over the seeds' values, NaN seeds left out;
- mIoU 95 % interval: percentile bootstrap over test terrains (frames of one trajectory resampled
  together; `luseg.bootstrap.bootstrap_miou` on per-terrain sums), each image's counts summed over the
  row's seeds (pooled), so the interval is that of the seed-pooled mIoU;
- a row's mIoU difference from a reference row, paired by seed (same Stage I teacher): a terrain-only
  paired bootstrap (seeds held fixed), the two-level bootstrap over seeds and terrains, and a Student t
  interval over the per-seed differences.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from luseg.bootstrap import (
    bootstrap_miou,
    group_sums,
    paired_bootstrap_difference,
    terrain_of,
    two_level_paired_bootstrap,
)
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


Pairs = list[tuple[np.ndarray, np.ndarray]]  # per common seed: per-terrain counts of (row, reference)


def paired_counts(runs: Sequence[RunInfo], reference: Sequence[RunInfo]) -> tuple[Pairs, list[int]]:
    """Per-terrain counts [G, C, C] of each seed both rows ran, scored on the same test images, in seed
    order (so a bootstrap's draws, and the table, do not depend on the order the runs were found in)."""
    by_seed = {r.seed: r for r in reference}
    pairs, seeds = [], []
    for run in sorted((r for r in runs if r.seed is not None), key=lambda r: r.seed):
        other = by_seed.get(run.seed)
        if other is None or not run.counts.keep_images or not other.counts.keep_images:
            continue
        names = list(run.counts.image_names)
        if list(other.counts.image_names) != names:
            continue  # not the same test images: no paired comparison
        a, _ = group_sums(run.counts.images, names)
        b, _ = group_sums(other.counts.images, names)
        pairs.append((a, b))
        seeds.append(run.seed)
    return pairs, seeds


def paired_miou_difference(with_cdfm: Sequence[RunInfo], without: Sequence[RunInfo]) -> dict[str, Any] | None:
    """mIoU(with) − mIoU(without) over the seeds both rows have, paired by seed (same Stage I teacher),
    with a terrain bootstrap interval that holds the seeds fixed (paired_bootstrap_difference)."""
    pairs, seeds = paired_counts(with_cdfm, without)
    if not pairs:
        return None
    return {**paired_bootstrap_difference(pairs, n_boot=N_BOOT, seed=BOOT_SEED), "seeds": seeds}


def two_level_difference(runs: Sequence[RunInfo], reference: Sequence[RunInfo]) -> dict[str, Any] | None:
    """mIoU(row) − mIoU(reference) over the common seeds: the two-level bootstrap interval (seeds, then
    terrains; `low`, `high`) and the Student t interval over the per-seed differences (`t_low`, `t_high`).
    None when the rows share no seed scored on the same test images."""
    pairs, seeds = paired_counts(runs, reference)
    if not pairs:
        return None
    boot = two_level_paired_bootstrap(pairs, n_boot=N_BOOT, seed=BOOT_SEED)
    t_low, t_high = t_interval(boot["per_seed"])
    return {**boot, "seeds": seeds, "t_low": t_low, "t_high": t_high}


def t_interval(values: Sequence[float], ci: float = 0.95) -> tuple[float, float]:
    """mean ± t(n − 1) · s / √n over the values (NaN, NaN with fewer than two)."""
    n = len(values)
    if n < 2:
        return math.nan, math.nan
    mean, std = float(np.mean(values)), float(np.std(values, ddof=1))
    half = student_t_quantile((1.0 + ci) / 2.0, n - 1) * std / math.sqrt(n)
    return mean - half, mean + half


def student_t_quantile(p: float, dof: int) -> float:
    """The p-quantile (p > 0.5) of Student's t with `dof` degrees of freedom, to about 1e-8.

    Bisection on the CDF, which is 1/2 plus the density integrated from 0 (Simpson's rule); written out
    here so that the report needs no statistics package for one number per table."""
    if not 0.5 < p < 1.0 or dof < 1:
        raise ValueError(f"need 0.5 < p < 1 and dof >= 1, got p={p}, dof={dof}")
    low, high = 0.0, 1.0
    while _t_cdf(high, dof) < p:  # bracket the quantile (one degree of freedom: 12.7 at p = 0.975)
        high *= 2.0
    for _ in range(60):
        mid = (low + high) / 2.0
        low, high = (mid, high) if _t_cdf(mid, dof) < p else (low, mid)
    return (low + high) / 2.0


def _t_cdf(t: float, dof: int, steps: int = 4096) -> float:
    """P(T <= t) for t >= 0: 1/2 plus Simpson's rule on the density over [0, t]."""
    log_norm = math.lgamma((dof + 1) / 2) - math.lgamma(dof / 2) - 0.5 * math.log(dof * math.pi)
    x = np.linspace(0.0, t, steps + 1)
    density = np.exp(log_norm - (dof + 1) / 2 * np.log1p(x * x / dof))
    weights = np.ones(steps + 1)
    weights[1:-1:2], weights[2:-1:2] = 4.0, 2.0
    return 0.5 + float(density @ weights) * (t / steps) / 3.0
