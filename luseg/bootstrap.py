"""How sure a table's mIoU is: percentile bootstrap intervals over test terrains (DESIGN §3.8).

Frames of one simulated trajectory (one terrain) are strongly correlated, so images are not independent
samples: `group_sums` first sums the per-image confusion matrices of each terrain (`terrain_of` reads the
terrain from a frame name), then `bootstrap_miou` resamples terrains and `paired_bootstrap_difference`
resamples them jointly for two methods evaluated on the same frames (the CDFM effect of the ablation).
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
    a = np.stack([np.asarray(x, np.int64) for x, _ in pairs])  # [S, G, C, C]
    b = np.stack([np.asarray(y, np.int64) for _, y in pairs])
    s, g, c = a.shape[0], a.shape[1], a.shape[2]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, g, size=(n_boot, g))
    counts = np.stack([np.bincount(row, minlength=g) for row in idx])  # [n_boot, G]
    diffs = np.zeros(n_boot)
    per_seed = []
    for k in range(s):
        ma = (counts @ a[k].reshape(g, c * c)).reshape(n_boot, c, c)
        mb = (counts @ b[k].reshape(g, c * c)).reshape(n_boot, c, c)
        diffs += (_miou_of(ma, classes, "nanmean") - _miou_of(mb, classes, "nanmean")) / s
        per_seed.append(
            float(_miou_of(a[k].sum(0), classes, "nanmean") - _miou_of(b[k].sum(0), classes, "nanmean"))
        )
    finite = diffs[~np.isnan(diffs)]
    alpha = (1.0 - ci) / 2.0
    low, high = np.quantile(finite, [alpha, 1.0 - alpha]) if finite.size else (np.nan, np.nan)
    return {"point": float(np.mean(per_seed)), "low": float(low), "high": float(high),
            "per_seed": per_seed, "n_groups": int(g), "n_boot": int(n_boot)}  # fmt: skip
