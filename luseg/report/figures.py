"""Figures beside the tables: per-method IoU bars and training curves (reports/figures/*.png).

Bars are the mean ± std over each row's seeds of the test IoUs; curves are the per-epoch mean over
seeds of the training loss and validation mIoU from metrics.jsonl. PNGs carry no version stamp, so
the bytes depend only on the runs and the matplotlib version.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from luseg.atomic import atomic_write
from luseg.report.collect import Row
from luseg.report.stats import mean_std

IOU_KEYS = (("iou_negative", "IoU negative"), ("iou_positive", "IoU positive"), ("mIoU", "mIoU"))


def _pyplot():
    # Imported on first use: matplotlib is slow to import and needs the non-interactive backend.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def iou_figure(rows: Sequence[Row], title: str, path: Path) -> Path | None:
    """Grouped bars of the test IoUs per row (None when no row has a finished run)."""
    rows = [r for r in rows if r.runs]
    if not rows:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(6.0, 1.4 * len(rows) + 2), 3.6), dpi=120)
    width = 0.8 / len(IOU_KEYS)
    x = np.arange(len(rows))
    for j, (key, name) in enumerate(IOU_KEYS):
        stats = [mean_std([r.metrics().get(key, math.nan) for r in row.runs]) for row in rows]
        means = [100 * m if math.isfinite(m) else 0.0 for m, _, _ in stats]
        errs = [100 * s if math.isfinite(s) else 0.0 for _, s, _ in stats]
        ax.bar(x + (j - 1) * width, means, width, yerr=errs, capsize=3, label=name)
    ax.set_xticks(x, [r.label for r in rows], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("percent (mean ± std over seeds)")
    ax.set_ylim(0, 100)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def curves_figure(rows: Sequence[Row], title: str, path: Path) -> Path | None:
    """Training loss and validation mIoU per epoch, one line per row (None when no row has a finished run)."""
    rows = [r for r in rows if r.runs]
    if not rows:
        return None
    plt = _pyplot()
    from matplotlib.ticker import MaxNLocator

    fig, (loss_ax, miou_ax) = plt.subplots(1, 2, figsize=(10, 3.6), dpi=120)
    for row in rows:
        by_epoch: dict[int, list[tuple[float, float]]] = {}
        for run in row.runs:
            for rec in run.curves():
                loss = (rec.get("loss") or {}).get("total", math.nan)
                miou = (rec.get("val") or {}).get("mIoU", math.nan)
                by_epoch.setdefault(int(rec["epoch"]), []).append((loss, miou))
        epochs = sorted(by_epoch)
        if not epochs:
            continue
        loss = [mean_std(v[0] for v in by_epoch[e])[0] for e in epochs]
        miou = [100 * mean_std(v[1] for v in by_epoch[e])[0] for e in epochs]
        loss_ax.plot(epochs, loss, marker="o", ms=3, label=row.label)
        miou_ax.plot(epochs, miou, marker="o", ms=3, label=row.label)
    for ax in (loss_ax, miou_ax):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    loss_ax.set(xlabel="epoch", ylabel="training loss (total; per model)")
    miou_ax.set(xlabel="epoch", ylabel="validation mIoU, percent")
    miou_ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    plt = _pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})  # no version stamp: stable bytes
    plt.close(fig)
    atomic_write(path, buf.getvalue())
    return path
