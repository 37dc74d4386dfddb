"""How much of a row's seed-to-seed spread is training noise, and how much the choice of test terrains.

    python experiments/seed_spread.py LABEL=RUN,RUN,RUN [LABEL=RUN,...] [--halves 500] [--seed 0]

A table row's mIoU std over seeds mixes two things: seeds train different networks (training noise),
and each network does better on some terrains than on others (a model × terrain interaction), which a
test split of few terrains does not average out. Write a seed's test mIoU on a set of n terrains as
`mu + a_s + e_s(n)`, with var(a_s) the training noise and var(e_s(n)) = i / n the interaction. Scoring
the seeds on random halves of the terrains doubles the second part only, so

    V(all) = var(a) + i / n        mean V(half) = var(a) + 2 i / n

give both from the same finished runs, with no retraining (each mIoU is recomputed from the per-terrain
confusion counts of `eval/test_counts.npz`, obstacle classes only, as the tables do). Printed per row:
the sample std over seeds on all terrains, the share of its variance that is interaction, the training
std left when the test split is made very large, and the std expected with twice the terrains.

With three seeds each variance is itself uncertain (a sample std of 2 is consistent with a true one of
~1 to ~13), so read the shares as rough; they say whether more test terrains or more seeds would help.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from luseg.bootstrap import group_sums
from luseg.errors import LusegError
from luseg.metrics import class_mean, per_class_scores
from luseg.report.collect import load_run

OBSTACLES = [1, 2]


def terrain_counts(folders: list[Path]) -> np.ndarray:
    """[seed, terrain, C, C] test counts of the runs, which must be scored on the same test images."""
    out, names = [], None
    for folder in folders:
        run = load_run(folder)
        if run is None:
            raise LusegError(f"{folder}: not a finished run with test counts")
        counts = run.counts
        if not counts.keep_images:
            raise LusegError(f"{folder}: its test counts keep no per-image matrices")
        if names is not None and list(counts.image_names) != names:
            raise LusegError(f"{folder}: scored on other test images than {folders[0]}")
        names = list(counts.image_names)
        groups, _ = group_sums(counts.images, names)
        out.append(groups)
    return np.stack(out)


def miou(matrices: np.ndarray) -> np.ndarray:
    """Obstacle mIoU in points of each [..., C, C] matrix."""
    return 100.0 * class_mean(per_class_scores(matrices)["iou"][..., OBSTACLES], "nanmean")


def spread(counts: np.ndarray, halves: int = 500, seed: int = 0) -> dict[str, float]:
    """Variance parts of the seed spread of `counts` [seed, terrain, C, C] (module docstring)."""
    n_seeds, n_terrains = counts.shape[:2]
    if n_seeds < 2 or n_terrains < 2:
        raise LusegError(f"need at least 2 seeds and 2 terrains, got {n_seeds} and {n_terrains}")
    full = float(np.var(miou(counts.sum(1)), ddof=1))
    rng = np.random.default_rng(seed)
    half_vars = []
    for _ in range(halves):
        pick = rng.permutation(n_terrains)[: n_terrains // 2]
        half_vars.append(np.var(miou(counts[:, pick].sum(1)), ddof=1))
    # A half holds n // 2 terrains, not exactly n / 2: scale the interaction by the true ratio.
    ratio = n_terrains / (n_terrains // 2)
    interaction = max(0.0, (float(np.mean(half_vars)) - full) / (ratio - 1.0))  # i / n
    training = max(0.0, full - interaction)
    return {
        "seeds": n_seeds,
        "terrains": n_terrains,
        "std": math.sqrt(full),
        "interaction_share": interaction / full if full > 0 else math.nan,
        "training_std": math.sqrt(training),
        "std_twice_the_terrains": math.sqrt(training + interaction / 2),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rows", nargs="+", help="LABEL=RUN,RUN,...: one row's runs, one per seed")
    p.add_argument("--halves", type=int, default=500, help="random halves of the terrains (default 500)")
    p.add_argument("--seed", type=int, default=0, help="seed of the halves (default 0)")
    args = p.parse_args(argv)
    lines = []
    for spec in args.rows:
        label, _, paths = spec.rpartition("=")
        folders = [Path(x) for x in paths.split(",")]
        try:
            s = spread(terrain_counts(folders), args.halves, args.seed)
        except LusegError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        lines.append(
            f"| {label or folders[0].name} | {s['seeds']} | {s['terrains']} | {s['std']:.2f} | "
            f"{100 * s['interaction_share']:.0f} % | {s['training_std']:.2f} | {s['std_twice_the_terrains']:.2f} |"
        )
    print("| Row | Seeds | Test terrains | mIoU std | Interaction share | Training std | Std, 2× terrains |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
