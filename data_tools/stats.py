"""`luseg data stats ROOT`: frames per scene and split, frames containing each obstacle class, class pixel
ratios per scene (a table and a bar chart PNG, the paper's pixel-ratio figure) for a LunarSeg-layout dataset,
read through `luseg.data` (split files, scene tags and label checks of the training reader).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from luseg import CLASS_COLORS, CLASS_NAMES
from luseg.data.files import read_label
from luseg.data.lunarseg import SPLITS, splits_of
from luseg.errors import DatasetError


def collect(root: Path) -> dict:
    """Counts from the label PNGs: per scene, pixels per class, frames with each class, frames per split."""
    per_scene: dict[str, dict] = {}
    for split, ds in splits_of(root).items():
        for scene, files in zip(ds.scenes, ds.files):
            label = read_label(files.label)  # as stored, values checked against {0, 1, 2, 255}
            counts = np.bincount(label.reshape(-1), minlength=256)
            s = per_scene.setdefault(
                scene or "all",
                {"frames": 0, "pixels": np.zeros(3, np.int64), "with": np.zeros(3, np.int64), "splits": {}},
            )
            s["frames"] += 1
            s["pixels"] += counts[:3]
            s["with"] += counts[:3] > 0
            s["splits"][split] = s["splits"].get(split, 0) + 1
    return per_scene


def format_table(per_scene: dict) -> str:
    split_cols = [*SPLITS, *sorted({k for s in per_scene.values() for k in s["splits"]} - set(SPLITS))]
    head = ["scene", "frames", *split_cols, "w/ negative", "w/ positive"] + [f"{c} %" for c in CLASS_NAMES]
    rows = []
    total = {"frames": 0, "pixels": np.zeros(3, np.int64), "with": np.zeros(3, np.int64), "splits": {}}
    for scene in sorted(per_scene):
        s = per_scene[scene]
        rows.append(_row(scene, s, split_cols))
        total["frames"] += s["frames"]
        total["pixels"] += s["pixels"]
        total["with"] += s["with"]
        for k, v in s["splits"].items():
            total["splits"][k] = total["splits"].get(k, 0) + v
    rows.append(_row("total", total, split_cols))
    widths = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    line = lambda r: "  ".join(str(v).rjust(w) for v, w in zip(r, widths))  # noqa: E731
    return "\n".join([line(head), line(["-" * w for w in widths]), *[line(r) for r in rows]])


def _row(scene: str, s: dict, split_cols: list[str]) -> list:
    px = s["pixels"] / max(int(s["pixels"].sum()), 1)
    return [
        scene,
        s["frames"],
        *[s["splits"].get(k, 0) for k in split_cols],
        int(s["with"][1]),
        int(s["with"][2]),
        *[f"{100 * v:.2f}" for v in px],
    ]


def bar_chart(per_scene: dict, path: Path) -> None:
    """Grouped bars: class pixel ratio (percent, log axis) per scene, paper palette (background drawn grey)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = sorted(per_scene)
    x = np.arange(len(scenes))
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(scenes), 3.6), dpi=120)
    width = 0.26
    colours = [(0.6, 0.6, 0.6), *[tuple(c / 255 for c in col) for col in CLASS_COLORS[1:]]]
    for k, (name, col) in enumerate(zip(CLASS_NAMES, colours)):
        vals = [100 * per_scene[s]["pixels"][k] / max(int(per_scene[s]["pixels"].sum()), 1) for s in scenes]
        bars = ax.bar(x + (k - 1) * width, vals, width, label=name, color=col)
        for b, v in zip(bars, vals):
            ax.annotate(f"{v:.2f}", (b.get_x() + b.get_width() / 2, max(v, 1e-3)), ha="center", va="bottom",
                        fontsize=7)  # fmt: skip
    ax.set_yscale("log")
    ax.set_ylim(1e-2, 2e3)
    ax.set_xticks(x, scenes)
    ax.set_ylabel("pixel ratio (%)")
    ax.set_title("class pixel ratio per scene")
    ax.legend(fontsize=8, loc="upper center", ncol=3, frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _handler(args: argparse.Namespace) -> int:
    root = Path(args.root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    per_scene = collect(root)
    print(format_table(per_scene))
    out = Path(args.out) if args.out else root / "stats.png"
    bar_chart(per_scene, out)
    print(f"bar chart: {out}")
    return 0


def register(commands) -> None:
    p = commands.add("data stats", _handler, "frames per scene/split and class pixel ratios of a dataset")
    p.add_argument("root", help="dataset root (LunarSeg layout)")
    p.add_argument("--out", default=None, help="bar-chart PNG (default ROOT/stats.png)")
