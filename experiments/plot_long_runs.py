"""Validation curves of the cpu recipes run 4x longer, beside the 6-epoch runs of the earlier tables.

    python experiments/plot_long_runs.py reports/figures/cpu_long_curves.png \
        "LuSeg, 24 epochs=reports/train/long-luseg-24ep.jsonl" "LuSeg, 6 epochs=reports/train/short-luseg-6ep.jsonl" ...

Each argument after the output is `label=metrics.jsonl` (a run's metrics file, one record per epoch).
The long runs are `luseg train --profile cpu --set train.epochs=24` (same recipe, the schedule stretched
over 24 epochs), so the curves show how far each method is from saturating at the tables' budget.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def curve(path: Path) -> tuple[list[int], list[float]]:
    epochs, miou = [], []
    for line in path.read_text().splitlines():
        record = json.loads(line)
        epochs.append(int(record["epoch"]))
        miou.append(100 * float(record["val"]["mIoU"]))
    return epochs, miou


def main(argv: list[str]) -> int:
    out, specs = Path(argv[0]), [a.rsplit("=", 1) for a in argv[1:]]  # labels may hold "="
    fig, ax = plt.subplots(figsize=(7, 4))
    methods = list(dict.fromkeys(label.split(",")[0] for label, _ in specs))  # one colour per method
    for label, path in specs:
        x, y = curve(Path(path))
        ax.plot(x, y, marker="o", markersize=3, label=label, color=f"C{methods.index(label.split(',')[0])}",
                linestyle="--" if "6 epochs" in label else "-")  # fmt: skip
    ax.set_xlabel("epoch")
    ax.set_ylabel("validation mIoU, percent")
    ax.set_title("cpu recipes: 6-epoch runs of the tables vs 24 epochs (seed 0)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
