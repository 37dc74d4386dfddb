"""How sure a table's mIoU is: percentile bootstrap intervals over test terrains.

Frames of one simulated trajectory (one terrain) are strongly correlated, so images are not independent
samples: `group_sums` first sums the per-image confusion matrices of each terrain (`terrain_of` reads the
terrain from a frame name), then `bootstrap_miou` resamples terrains and `paired_bootstrap_difference`
resamples them jointly for two methods evaluated on the same frames (the CDFM effect of the ablation).
`two_level_paired_bootstrap` resamples the seeds as well, so its interval also covers training noise.
Every number is recomputed from integer counts with `luseg.metrics`, never from per-image averages.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from luseg.metrics import AVERAGES, class_mean, per_class_scores


def _miou_of(matrices: np.ndarray, classes: Sequence[int], average: str) -> np.ndarray:
    """mIoU over ``classes`` of each [..., C, C] matrix."""
    return class_mean(per_class_scores(matrices)["iou"][..., list(classes)], average)


def bootstrap_miou(
    per_image_matrices: Any,
    n_boot: int = 1000,
    seed: int = 0,
    ci: float = 0.95,
    *,
    classes: Iterable[int] = (1, 2),
    average: str = "nanmean",
) -> dict[str, float]:
    """Percentile-bootstrap interval of the dataset-level mIoU, resampling images with replacement.

    Each resample draws N image indices uniformly with replacement (``numpy.random.default_rng(seed)``),
    sums their matrices and computes the mIoU over ``classes`` (default: the two obstacle classes). The sums
    are vectorised: per-resample index counts [n_boot, N] (one bincount) times the flattened matrices
    [N, C*C]. Returns ``point`` (mIoU of the full sum), ``mean`` and ``std`` of the resampled mIoUs, ``low``
    and ``high`` (the (1-ci)/2 and (1+ci)/2 percentiles; NaN resamples ignored), ``n_boot``, ``n_images``.
    """
    m = np.asarray(per_image_matrices, dtype=np.int64)
    if m.ndim != 3 or m.shape[1] != m.shape[2] or m.shape[0] == 0:
        raise ValueError(f"per_image_matrices must be [N, C, C] with N >= 1, got shape {m.shape}")
    if n_boot < 1 or not 0.0 < ci < 1.0:
        raise ValueError(f"need n_boot >= 1 and 0 < ci < 1, got n_boot={n_boot}, ci={ci}")
    if average not in AVERAGES:
        raise ValueError(f"average must be one of {AVERAGES}, got {average!r}")
    classes = list(classes)
    n, c = m.shape[0], m.shape[1]
    flat = m.reshape(n, c * c)
    rng = np.random.default_rng(seed)
    # Chunk the resamples so the [chunk, N] count matrix stays around 32 MB whatever N is.
    chunk = max(1, min(n_boot, 4_000_000 // n))
    mious = []
    for start in range(0, n_boot, chunk):
        b = min(chunk, n_boot - start)
        idx = rng.integers(0, n, size=(b, n))
        offsets = (np.arange(b) * n)[:, None]
        counts = np.bincount((idx + offsets).ravel(), minlength=b * n).reshape(b, n)
        sums = (counts @ flat).reshape(b, c, c)
        mious.append(_miou_of(sums, classes, average))
    boot = np.concatenate(mious)
    finite = boot[~np.isnan(boot)]
    alpha = (1.0 - ci) / 2.0
    low, high = np.quantile(finite, [alpha, 1.0 - alpha]) if finite.size else (np.nan, np.nan)
    return {
        "point": float(_miou_of(m.sum(axis=0), classes, average)),
        "mean": float(finite.mean()) if finite.size else float("nan"),
        "std": float(finite.std()) if finite.size else float("nan"),
        "low": float(low),
        "high": float(high),
        "n_boot": int(n_boot),
        "n_images": int(n),
    }


def terrain_of(name: str) -> str:
    """The terrain (trajectory) an image belongs to: LunarSeg-sim names are `<SCENE>_t<terrain>_f<frame>`;
    any other name is its own group, so real datasets fall back to resampling images."""
    stem, sep, frame = name.rpartition("_f")
    return stem if sep and frame.isdigit() and "_t" in stem else name


def group_sums(per_image_matrices: Any, names: Sequence[str]) -> tuple[np.ndarray, list[str]]:
    """Per-terrain matrices [G, C, C] (sums of each terrain's images) and the terrain keys, in first-seen order."""
    m = np.asarray(per_image_matrices, dtype=np.int64)
    keys = [terrain_of(n) for n in names]
    order = list(dict.fromkeys(keys))
    index = {k: i for i, k in enumerate(order)}
    out = np.zeros((len(order), *m.shape[1:]), np.int64)
    np.add.at(out, [index[k] for k in keys], m)
    return out, order


def paired_bootstrap_difference(
    pairs: Sequence[tuple[Any, Any]],
    n_boot: int = 1000,
    seed: int = 0,
    ci: float = 0.95,
    *,
    classes: Iterable[int] = (1, 2),
) -> dict[str, float]:
    """Mean over pairs of mIoU(a) − mIoU(b), with a percentile bootstrap that resamples the shared groups.

    `pairs` holds (a, b) per seed, each [G, C, C] over the same G groups (terrains) in the same order; a
    resample draws G groups with replacement once and applies it to every pair, so the interval
    reflects which terrains the test split happens to hold, paired across the two rows (seed-to-seed
    variation is in the per-seed differences, reported beside it)."""
    classes = list(classes)
    a, b = _stack_pairs(pairs)
    rng = np.random.default_rng(seed)
    diffs = _resampled_differences(a, b, _draw_counts(rng, n_boot, a.shape[1]), classes).mean(axis=1)
    per_seed = _full_differences(a, b, classes)
    low, high = _percentiles(diffs, ci)
    return {"point": float(np.mean(per_seed)), "low": low, "high": high, "per_seed": per_seed,
            "n_groups": int(a.shape[1]), "n_boot": int(n_boot)}  # fmt: skip


def _stack_pairs(pairs: Sequence[tuple[Any, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """The (a, b) pairs as two [S, G, C, C] stacks (S seeds, G groups)."""
    a = np.stack([np.asarray(x, np.int64) for x, _ in pairs])
    b = np.stack([np.asarray(y, np.int64) for _, y in pairs])
    if a.shape != b.shape or a.ndim != 4 or a.shape[1] == 0:
        raise ValueError(
            f"pairs must be (a, b) of equal [G, C, C] shapes with G >= 1, got {a.shape}, {b.shape}"
        )
    return a, b


def _draw_counts(rng: np.random.Generator, n_boot: int, n: int) -> np.ndarray:
    """[n_boot, n]: how often each of n items is drawn in each resample of n draws with replacement."""
    idx = rng.integers(0, n, size=(n_boot, n))
    return np.stack([np.bincount(row, minlength=n) for row in idx])


def _full_differences(a: np.ndarray, b: np.ndarray, classes: Sequence[int]) -> list[float]:
    """Per seed, mIoU(a) − mIoU(b) of the whole test split (every group once)."""
    return [float(_miou_of(x.sum(0), classes, "nanmean") - _miou_of(y.sum(0), classes, "nanmean"))
            for x, y in zip(a, b, strict=True)]  # fmt: skip


def _percentiles(values: np.ndarray, ci: float) -> tuple[float, float]:
    """The (1-ci)/2 and (1+ci)/2 percentiles of the defined (non-NaN) values; NaN when none is."""
    finite = values[~np.isnan(values)]
    if not finite.size:
        return float("nan"), float("nan")
    alpha = (1.0 - ci) / 2.0
    low, high = np.quantile(finite, [alpha, 1.0 - alpha])
    return float(low), float(high)


def _resampled_differences(
    a: np.ndarray, b: np.ndarray, group_counts: np.ndarray, classes: Sequence[int]
) -> np.ndarray:
    """[n_boot, S]: per seed, mIoU(a) − mIoU(b) of the counts pooled over each resample's groups."""
    n_boot, (s, g, c) = group_counts.shape[0], a.shape[:3]
    out = np.empty((n_boot, s))
    for k in range(s):
        ma = (group_counts @ a[k].reshape(g, c * c)).reshape(n_boot, c, c)
        mb = (group_counts @ b[k].reshape(g, c * c)).reshape(n_boot, c, c)
        out[:, k] = _miou_of(ma, classes, "nanmean") - _miou_of(mb, classes, "nanmean")
    return out


def two_level_paired_bootstrap(
    pairs: Sequence[tuple[Any, Any]],
    n_boot: int = 1000,
    seed: int = 0,
    ci: float = 0.95,
    *,
    classes: Iterable[int] = (1, 2),
) -> dict[str, Any]:
    """Mean over seeds of mIoU(a) − mIoU(b), with an interval over both seeds and test terrains.

    `pairs` holds (a, b) per seed, each [G, C, C] over the same G groups (terrains) in the same order.
    A resample first draws S seeds with replacement, then G terrains with replacement (one draw, used
    for both rows and every drawn seed, since all of them are scored on the same test split); each drawn
    seed's difference is computed from its counts pooled over the drawn terrains, and the resample's
    value is their mean. So the interval widens when seeds disagree, which the terrain-only
    `paired_bootstrap_difference` cannot show. Percentiles (1-ci)/2 and (1+ci)/2; resamples whose
    difference is undefined (no obstacle pixel at all) are left out."""
    classes = list(classes)
    a, b = _stack_pairs(pairs)
    s, g = a.shape[0], a.shape[1]
    rng = np.random.default_rng(seed)
    seed_counts = _draw_counts(rng, n_boot, s)  # drawn first: the outer level
    terrain_counts = _draw_counts(rng, n_boot, g)
    per_seed_boot = _resampled_differences(a, b, terrain_counts, classes)
    # A seed drawn zero times contributes nothing, even where its resampled difference is undefined.
    weighted = np.where(seed_counts > 0, seed_counts * per_seed_boot, 0.0)
    diffs = weighted.sum(axis=1) / s
    per_seed = _full_differences(a, b, classes)
    low, high = _percentiles(diffs, ci)
    return {"point": float(np.mean(per_seed)), "low": low, "high": high, "per_seed": per_seed,
            "n_groups": int(g), "n_seeds": int(s), "n_boot": int(n_boot)}  # fmt: skip
