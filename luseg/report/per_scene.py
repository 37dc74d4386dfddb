"""Table II: the main sweep's methods per scene (HF / HR / LF / LR), no retraining.

Per-scene metrics come from each run's per-scene confusion matrices, `eval/test_counts.npz` keyed by
scene (they sum to the split's matrix), recomputed by `RunInfo.metrics(scene)`. Scenes are
listed in the order the sweep manifest declares, then any other scene the counts hold. `epochs` is the
method's mean number of trained epochs (`luseg.report.training_length`), the same in every scene.
"""

from __future__ import annotations

from luseg.report.collect import Collection
from luseg.report.contents import METRICS, TITLES
from luseg.report.header import dataset_name, header_block
from luseg.report.metric_table import METHOD, SEEDS, metric_names, metric_values, row_values
from luseg.report.table import Column, Table, mean_std_column, text_column
from luseg.report.training_length import CSV_FORMATS, EPOCHS, training_values

NO_SCENES = "The test images carry no scene tags (no scenes.csv or per-scene split files)."


def per_scene_table(collection: Collection, timestamp: str | None) -> Table | None:
    """A row per scene and method (None when no row has a finished run)."""
    rows, manifest = collection.rows("per_scene")
    runs = [r for row in rows for r in row.runs]
    if not runs:
        return None
    present = sorted({s for r in runs for s in r.counts.scenes if s})
    declared = list(
        (manifest or {}).get("scenes") or ((manifest or {}).get("dataset") or {}).get("scenes") or []
    )
    scenes = [s for s in declared if s in present] + [s for s in present if s not in declared]
    names = [
        "scene",
        "method",
        "model",
        "n_runs",
        "seeds",
        "n_images",
        *metric_names(METRICS),
        "epochs",
        "runs",
    ]
    epochs = [training_values(row)["epochs"] for row in rows]  # per method, the same in every scene
    records = []
    for scene in scenes:
        for row, row_epochs in zip(rows, epochs, strict=True):
            images = sorted({sum(1 for s in r.counts.image_scenes if s == scene) for r in row.runs})
            records.append({"scene": scene, **row_values(row), "n_images": ", ".join(map(str, images)) or "n/a",
                            **metric_values(row, METRICS, scene), "epochs": row_epochs,
                            "runs": [r.run_id for r in row.runs]})  # fmt: skip
    columns = [text_column("Scene", "scene"), METHOD, SEEDS, Column("Images", lambda r: r["n_images"])]
    columns += [mean_std_column(title, key) for key, title in METRICS] + [EPOCHS]
    source = manifest.get("runs_from") if manifest else None
    scenes_line = f"- Scenes: {', '.join(scenes) or 'none'}" + (
        f" (the runs of sweep {source}, no retraining)" if source else ""
    )
    epochs_line = "- Epochs: epoch records in each run's metrics.jsonl, mean over the method's seeds."
    return Table.of(
        "per_scene",
        f"{TITLES['per_scene']}: {dataset_name(manifest, rows)} test split",
        header_block(collection.profile, rows, manifest, timestamp, [scenes_line, epochs_line]),
        names,
        records,
        columns=columns,
        csv_formats={"epochs": CSV_FORMATS["epochs"]},
        empty_text=None if scenes else NO_SCENES,
    )
