"""What a simulate run makes: frames per scene family and split, terrains, frame names.

Default split is terrain-disjoint: whole terrains (trajectories) are assigned to train/validation/test, in the
paper's 3085 : 1028 : 1030 proportions *within every family*, so every split has every family and no terrain
contributes near-duplicate frames to two splits. `random` keeps the paper's frame-level random split for
comparison. Counts are apportioned exactly (largest remainder), so the totals always add up.

`extra_test_terrains` adds whole test terrains *after* that plan (families in turn, each a full trajectory).
A model's test score varies with the terrains it is scored on as well as with its training seed; more test
terrains shrink the first part at the cost of simulation seconds and evaluation only. Because they come after
the proportional plan, every other terrain keeps its index, and so its seed and its frames: train and validation
are byte-identical to the same arguments without them, and training does not change.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from data_tools.sim.pipeline import frame_name

SPLITS = ("train", "validation", "test")


def apportion(total: int, weights: Sequence[float]) -> list[int]:
    """Integers proportional to `weights` summing to `total` (largest remainder; ties to the earlier entry)."""
    w = np.asarray(weights, np.float64)
    if total <= 0 or w.sum() <= 0:
        return [0] * len(w)
    ideal = total * w / w.sum()
    out = np.floor(ideal).astype(np.int64)
    rest = ideal - out
    order = sorted(range(len(w)), key=lambda i: (-rest[i], i))
    for i in order[: total - int(out.sum())]:
        out[i] += 1
    return [int(x) for x in out]


def apportion_matrix(row_totals: Sequence[int], col_weights: Sequence[float]) -> np.ndarray:
    """Matrix with the given row sums whose column sums are also the proportional apportionment of the total."""
    rows = np.asarray(row_totals, np.int64)
    col_totals = np.asarray(apportion(int(rows.sum()), col_weights), np.int64)
    w = np.asarray(col_weights, np.float64) / max(float(np.sum(col_weights)), 1e-12)
    ideal = rows[:, None] * w[None, :]
    out = np.floor(ideal).astype(np.int64)
    rest = ideal - out
    row_need = rows - out.sum(1)
    col_need = col_totals - out.sum(0)
    cells = sorted(np.ndindex(out.shape), key=lambda rc: (-rest[rc], rc))
    for strict in (True, False):  # first at most one extra unit per cell, then wherever both still need one
        for r, c in cells:
            while row_need[r] > 0 and col_need[c] > 0:
                out[r, c] += 1
                row_need[r] -= 1
                col_need[c] -= 1
                if strict:
                    break
    return out


@dataclass(frozen=True)
class TerrainPlan:
    index: int
    family: str
    split: str | None  # None for --split random (assigned per frame afterwards)
    names: tuple[str, ...]


def chunk(n: int, size: int) -> list[int]:
    """Split n frames into ceil(n / size) trajectories of near-equal length."""
    if n <= 0:
        return []
    k = -(-n // max(size, 1))
    return apportion(n, [1.0] * k)


def build_plan(
    frames: int,
    families: Sequence[str],
    mix: Mapping[str, float],
    split_weights: Mapping[str, float],
    frames_per_terrain: int,
    split: str = "terrain",
    extra_test_terrains: int = 0,
) -> list[TerrainPlan]:
    """Terrains in capture order (family, then split, then trajectory), then the extra test terrains;
    names sort in capture order within a family."""
    if extra_test_terrains < 0:
        raise ValueError(f"extra test terrains must be >= 0, got {extra_test_terrains}")
    if extra_test_terrains and split != "terrain":
        raise ValueError("extra test terrains need the terrain split (a random split has no test terrains)")
    weights = [float(mix.get(f, 0.0)) for f in families]
    if sum(weights) <= 0:
        weights = [1.0] * len(families)
    per_family = apportion(frames, weights)
    sw = [float(split_weights[s]) for s in SPLITS]
    plans: list[TerrainPlan] = []
    index = 0
    if split == "terrain":
        matrix = apportion_matrix(per_family, sw)
        for fi, fam in enumerate(families):
            for si, sp in enumerate(SPLITS):
                for n in chunk(int(matrix[fi, si]), frames_per_terrain):
                    plans.append(_plan(index, fam, sp, n))
                    index += 1
    elif split == "random":
        for fi, fam in enumerate(families):
            for n in chunk(per_family[fi], frames_per_terrain):
                plans.append(_plan(index, fam, None, n))
                index += 1
    else:
        raise ValueError(f"unknown split mode {split!r} (terrain | random)")
    for k in range(extra_test_terrains):
        plans.append(_plan(index, families[k % len(families)], "test", frames_per_terrain))
        index += 1
    return plans


def _plan(index: int, family: str, split: str | None, n: int) -> TerrainPlan:
    return TerrainPlan(index, family, split, tuple(frame_name(family, index, k) for k in range(n)))


def assign_splits(
    plans: Sequence[TerrainPlan], split_weights: Mapping[str, float], seed: int
) -> dict[str, list[str]]:
    """Names per split: the plan's own split, or (random mode) a seeded frame-level shuffle in proportion."""
    out: dict[str, list[str]] = {s: [] for s in SPLITS}
    if all(p.split is not None for p in plans):
        for p in plans:
            out[p.split].extend(p.names)
        return out
    names = [n for p in plans for n in p.names]
    counts = apportion(len(names), [float(split_weights[s]) for s in SPLITS])
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7_000_001]))
    perm = rng.permutation(len(names))
    start = 0
    for sp, c in zip(SPLITS, counts):
        out[sp] = sorted(names[i] for i in perm[start : start + c])
        start += c
    return out
