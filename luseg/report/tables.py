"""Reports: the paper's Tables I–V rebuilt from run artefacts (DESIGN §3.8, tooling spec §5.3).

`luseg report --runs runs/ --out reports/ [--profile P]` (also `python -m luseg.report.tables …`) writes
`reports/tables/{main,per_scene,npo,ablation,runtime}.{md,csv}` and `reports/figures/*.png`.

Every number comes from files under the runs folder: the confusion counts `eval/test_counts.npz`
(per-class and mean metrics are recomputed from them with `luseg.metrics.compute_metrics`),
`config.yaml` (profile, model, seed, input size), `env.json` (hardware, date), `metrics.jsonl`
(training curves) and `luseg bench` JSON files (`<runs>/**/bench*.json`, `<out>/bench/*.json`).
Rows and labels come from the sweep manifests `<runs>/<sweep>/sweep-<profile>.json` (luseg.experiment.sweep);
without a manifest, every finished run of the folder named like the table is used, labelled by model.

Conventions (stated in every table's header):
- metrics are dataset-level: one confusion matrix summed over the test images; mAcc / mIoU / mF1 are the
  nanmean over the two obstacle classes (negative, positive; luseg.md §5.3, §11.5);
- several seeds: mean ± sample standard deviation (n − 1) over the seeds' values;
- mIoU 95 % interval: percentile bootstrap over test terrains (frames of one trajectory resampled
  together; `luseg.metrics.bootstrap_miou` on per-terrain sums, 1000 resamples, seed 0), each image's
  counts summed over the row's seeds (pooled), so the interval is that of the seed-pooled mIoU;
- ablation: the CDFM effect mIoU(λ = 1) − mIoU(λ = 0), paired by seed, with a paired terrain bootstrap;
- model selection: best validation mIoU (`checkpoints/best.pt`), as each eval/test.json records.

Output is byte-stable: a project-owned Markdown writer with fixed float formats, rows in manifest
order, and the date taken from the runs' env.json (or `--timestamp`), never the clock. The paper's
published numbers are in a separate block under each table, taken only from the specs (PUBLISHED).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from luseg.atomic import atomic_write
from luseg.config import config_hash, profile_recipe
from luseg.data.depth import DEFAULT_MAX_RANGE_M, DEFAULT_NEAR_M
from luseg.errors import LusegError
from luseg.hardware import RELEVANT_FLAGS
from luseg.metrics import (
    SplitCounts,
    bootstrap_miou,
    compute_metrics,
    group_sums,
    paired_bootstrap_difference,
    terrain_of,
)
from luseg.models.registry import display_label, display_rank
from luseg.runs import Run, finished_copy, imported_label, read_json, semantic_config

TABLES = ("main", "per_scene", "npo", "ablation", "runtime")
TITLES = {
    "main": "Table I — Main results",
    "per_scene": "Table II — Results per scene",
    "npo": "Table III — Results on NPO",
    "ablation": "Table IV — Ablation (modalities, CDFM, contrast source) with runtime",
    "runtime": "Table V — Inference runtime",
}
METRICS = (
    ("acc_negative", "Acc neg"),
    ("iou_negative", "IoU neg"),
    ("f1_negative", "F1 neg"),
    ("acc_positive", "Acc pos"),
    ("iou_positive", "IoU pos"),
    ("f1_positive", "F1 pos"),
    ("mAcc", "mAcc"),
    ("mIoU", "mIoU"),
    ("mF1", "mF1"),
)
ABLATION_METRICS = (("iou_negative", "IoU neg"), ("iou_positive", "IoU pos"), ("mAcc", "mAcc"),
                    ("mIoU", "mIoU"), ("mF1", "mF1"))  # fmt: skip
N_BOOT, BOOT_SEED = 1000, 0
NOT_GIVEN = "not given in spec"
GPU_ROWS = "rows measured on CUDA are marked by their device"
NO_GPU = "no GPU numbers exist yet: every row here was measured on a CPU"
AVERAGING = (
    "dataset-level confusion matrix summed over the test images; mAcc / mIoU / mF1 = nanmean over the "
    "two obstacle classes (negative, positive), a class absent from ground truth and prediction left out"
)
SELECTION = "best validation mIoU (checkpoints/best.pt); the test split is never used to pick a checkpoint"

# The paper's numbers, only as the specs give them (luseg.md §0, §5.3, §6; baselines.md §1.8).
# Values in percent; a missing entry is printed as "not given in spec".
PUBLISHED: dict[str, dict[str, Any]] = {
    "main": {
        "title": "LuSeg paper (Jiao et al., IROS 2025), Table I: the real LunarSeg test split (LESS renders), "
        "not LunarSeg-sim, so the numbers are not comparable one to one",
        "source": "specs/luseg.md §0, §5.3, §11.5 (mIoU = mean of the two obstacle IoUs: (88.35 + 97.23) / 2)",
        "rows": {"LuSeg": {"iou_negative": 88.35, "iou_positive": 97.23, "mIoU": 92.79}},
    },
    "per_scene": {
        "title": "LuSeg paper, Table II (per scene)",
        "source": "specs/luseg.md, specs/baselines.md: no per-scene number is given",
        "rows": {},
    },
    "npo": {
        "title": "Published numbers on NPO",
        "source": "specs/baselines.md §1.8: PapersWithCode lists InconSeg mIoU 83.88 on NPO (averaging "
        "not stated there, so it may include background)",
        "rows": {"InconSeg": {"mIoU": 83.88}},
    },
    "ablation": {
        "title": "LuSeg paper, Table IV (ablation)",
        "source": "specs/luseg.md: no ablation number is given",
        "rows": {},
    },
    "runtime": {
        "title": "LuSeg paper, Table V (runtime)",
        "source": "specs/luseg.md §0, §6: LuSeg ≈ 57 Hz ≈ 17.5 ms per frame, batch 1, forward pass only; the GPU "
        "and the input size (640×480 or 512×288) are not recorded",
        "rows": {"LuSeg": {"fps": "≈ 57", "ms": "≈ 17.5", "device": NOT_GIVEN, "size": NOT_GIVEN}},
    },
}


# --- run artefacts -----------------------------------------------------------------------------------


@dataclass
class RunInfo:
    """One finished run folder and what the report reads from it (lazily for the counts)."""

    path: Path
    run_id: str
    config: dict[str, Any]
    env: dict[str, Any]
    eval: dict[str, Any]
    _counts: SplitCounts | None = None

    @property
    def counts(self) -> SplitCounts:
        if self._counts is None:
            self._counts = SplitCounts.load_npz(Run(self.path).eval_counts("test"))
        return self._counts

    @property
    def seed(self) -> int | None:
        return self.config.get("seed")

    @property
    def model(self) -> str:
        return str(self.config.get("model_config") or (self.config.get("model") or {}).get("name"))

    def metrics(self, scene: str | None = None) -> dict[str, float]:
        counts = self.counts
        if scene is None:
            return compute_metrics(counts.total.matrix)
        return compute_metrics(counts.scenes[scene].matrix) if scene in counts.scenes else {}

    def curves(self) -> list[dict[str, Any]]:
        return Run(self.path).read_metrics()


def load_run(path: Path) -> RunInfo | None:
    """The finished run at `path` (None without DONE or without test counts)."""
    run = Run(path)
    if not run.is_done() or not run.eval_counts("test").is_file():
        return None
    env = read_json(run.env) if run.env.is_file() else {}
    ev = read_json(run.eval_json("test")) if run.eval_json("test").is_file() else {}
    return RunInfo(path, path.name, run.read_config(), env, ev)


@dataclass
class Row:
    """One table row: a label and the finished runs (one per seed) behind it."""

    label: str
    runs: list[RunInfo]
    planned: int
    model: str | None = None
    config: dict[str, Any] | None = None  # a representative config (runtime matching)
    missing: list[str] = field(default_factory=list)

    @property
    def seeds(self) -> list[int]:
        return sorted(r.seed for r in self.runs if r.seed is not None)


class Collection:
    """The runs folder seen by the report: manifests of one profile and the runs they name."""

    def __init__(self, root: Path, profile: str | None = None) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise LusegError(f"--runs {self.root}: not a folder")
        self._cache: dict[Path, RunInfo | None] = {}
        self.profile = profile or self._only_profile()
        self.manifests: dict[str, dict[str, Any]] = {}
        for path in sorted(self.root.glob(f"*/sweep-{self.profile}.json")):
            manifest = read_json(path)
            self.manifests.setdefault(manifest.get("table", path.parent.name), manifest)

    def _profiles(self) -> set[str]:
        found = {p.name[len("sweep-") : -len(".json")] for p in self.root.glob("*/sweep-*.json")}
        for done in self.root.glob("*/*/DONE"):
            try:
                found.add(str(Run(done.parent).read_config().get("profile")))
            except LusegError:
                continue
        return found

    def _only_profile(self) -> str:
        found = sorted(self._profiles())
        if not found:
            raise LusegError(f"{self.root}: no sweep manifests and no finished runs")
        if len(found) > 1:
            raise LusegError(f"{self.root} holds runs of profiles {', '.join(found)}: pass --profile")
        return found[0]

    def run(self, path: Path) -> RunInfo | None:
        key = path.absolute()
        if key not in self._cache:
            self._cache[key] = load_run(path)
        return self._cache[key]

    def find(self, rel: str, rid: str) -> RunInfo | None:
        """The run at `<runs>/<rel>`, else a finished copy `<runs>/*/<rid>` (merged shards, unlinked aliases)."""
        found = self.run(self.root / rel)
        if found is None and (
            copy := finished_copy(self.root, rid, accept=lambda p: self.run(p) is not None)
        ):
            found = self.run(copy)
        return found

    def rows(self, table: str) -> tuple[list[Row], dict[str, Any] | None]:
        """The rows of a table (manifest order), and its manifest (None: folder fallback)."""
        manifest = self.manifests.get(table)
        if table == "per_scene" and manifest is None:
            manifest = self.manifests.get("main")
        folder = "main" if table == "per_scene" else table
        if manifest is not None:  # imported checkpoints in the folder join the sweep's rows
            imported = [r for r in self._folder_rows(self.root / folder) if imported_label(r.config or {})]
            return self._manifest_rows(manifest) + imported, manifest
        return self._folder_rows(self.root / folder), None

    def _manifest_rows(self, manifest: Mapping[str, Any]) -> list[Row]:
        rows: dict[str, Row] = {}
        for entry in manifest.get("rows", []):
            row = rows.setdefault(entry["label"], Row(entry["label"], [], 0, entry.get("model")))
            row.planned += 1
            run = self.find(entry["path"], entry["run_id"])
            if run is None:
                row.missing.append(entry["path"])
            elif run.config.get("profile") == self.profile:
                row.runs.append(run)
                row.config = row.config or run.config
        return list(rows.values())

    def _folder_rows(self, folder: Path) -> list[Row]:
        runs = [r for p in sorted(folder.glob("*")) if p.is_dir() and (r := self.run(p)) is not None]
        runs = [r for r in runs if r.config.get("profile") == self.profile]
        teachers = {
            Path(str((r.config.get("model") or {}).get("teacher_checkpoint"))).parent.parent.name
            for r in runs
        }
        groups: dict[str, list[RunInfo]] = {}
        for run in runs:
            if run.run_id in teachers:
                continue  # a Stage I teacher, not a table row
            key = semantic_config(run.config)
            key.pop("seed", None)
            groups.setdefault(config_hash(key), []).append(run)
        rows = [
            Row(_fallback_label(g[0].config), g, len(g), g[0].model, g[0].config) for g in groups.values()
        ]
        rows.sort(key=lambda r: (display_rank(r.model), r.label))
        return rows


def _fallback_label(cfg: Mapping[str, Any]) -> str:
    if imported := imported_label(cfg):  # a published checkpoint (luseg import-weights)
        return imported
    name = str(cfg.get("model_config") or (cfg.get("model") or {}).get("name"))
    label = display_label(name)
    model = cfg.get("model") or {}
    if name == "luseg" and model.get("contrastive_weight") == 0:
        label += " (λ = 0)"
    if name == "luseg" and model.get("contrast_source") == "rgb":
        label += " (contrast source rgb)"
    if cfg.get("recipe") not in (None, "reference", profile_recipe(str(cfg.get("profile") or "cpu"))):
        label += f" [{cfg['recipe']}]"
    return label


# --- numbers and formats -----------------------------------------------------------------------------


def _finite(values: Iterable[float]) -> list[float]:
    return [float(v) for v in values if v is not None and math.isfinite(float(v))]


def mean_std(values: Iterable[float]) -> tuple[float, float, int]:
    """(mean, sample std (n-1; NaN for one value), n) over the finite values."""
    vals = _finite(values)
    if not vals:
        return math.nan, math.nan, 0
    std = float(np.std(vals, ddof=1)) if len(vals) > 1 else math.nan
    return float(np.mean(vals)), std, len(vals)


def pct(value: float) -> str:
    """A fraction as percent with two decimals; NaN -> n/a."""
    return "n/a" if value is None or not math.isfinite(value) else f"{100 * value:.2f}"


def cell(values: Sequence[float]) -> str:
    """'88.35' for one seed, '88.35 ± 0.12' for several (percent)."""
    m, s, n = mean_std(values)
    if n == 0:
        return "n/a"
    return pct(m) if n == 1 else f"{pct(m)} ± {pct(s)}"


def csv_num(value: float, scale: float = 100.0) -> str:
    return "" if value is None or not math.isfinite(value) else f"{scale * value:.4f}"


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


def _cdfm_rows(rows: Sequence[Row]) -> tuple[Row | None, Row | None]:
    """The ablation's LuSeg row (λ > 0, contrast source depth) and its λ = 0 row."""

    def model_cfg(row: Row) -> dict[str, Any]:
        return (row.config or {}).get("model") or {}

    lusegs = [r for r in rows if r.model == "luseg" and r.runs]
    on = next((r for r in lusegs if model_cfg(r).get("contrastive_weight", 1.0) > 0
               and model_cfg(r).get("contrast_source", "depth") == "depth"), None)  # fmt: skip
    off = next((r for r in lusegs if model_cfg(r).get("contrastive_weight") == 0), None)
    return on, off


def cdfm_note(rows: Sequence[Row]) -> list[str]:
    """The header line answering "does CDFM help here?": paired difference with its interval."""
    on, off = _cdfm_rows(rows)
    diff = cdfm_difference(on.runs, off.runs) if on and off else None
    if diff is None:
        return []
    per_seed = ", ".join(f"{100 * d:+.2f}" for d in diff["per_seed"])
    return [
        f"- **CDFM effect** (mIoU of `{on.label}` − `{off.label}`, paired by seed and Stage I teacher, seeds "
        f"{' '.join(map(str, diff['seeds']))}): **{100 * diff['point']:+.2f}** points, 95% CI "
        f"{100 * diff['low']:+.2f} to {100 * diff['high']:+.2f} (paired bootstrap over {diff['n_groups']} test "
        f"terrains or untagged images, {diff['n_boot']} resamples; per seed {per_seed}). The interval covers which terrains the "
        "test split holds; the per-seed values show the training noise."
    ]


def cdfm_difference(with_cdfm: Sequence[RunInfo], without: Sequence[RunInfo]) -> dict[str, Any] | None:
    """mIoU(λ = 1) − mIoU(λ = 0) over the seeds both rows have, paired by seed (same Stage I teacher),
    with a terrain bootstrap interval (luseg.metrics.paired_bootstrap_difference)."""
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


def markdown_table(
    header: Sequence[str], rows: Sequence[Sequence[str]], numeric_from: int = 1, text: Iterable[int] = ()
) -> str:
    """A padded GitHub Markdown table: columns from `numeric_from` on are right-aligned, except `text` ones."""
    left = set(range(numeric_from)) | set(text)
    widths = [max([len(str(h)), 3, *(len(str(r[i])) for r in rows)]) for i, h in enumerate(header)]

    def line(cells: Sequence[str]) -> str:
        out = [
            str(c).ljust(w) if i in left else str(c).rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ]
        return "| " + " | ".join(out) + " |"

    rule = ["-" * w if i in left else "-" * (w - 1) + ":" for i, w in enumerate(widths)]
    return "\n".join([line(header), "| " + " | ".join(rule) + " |", *(line(r) for r in rows)]) + "\n"


def csv_text(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue()


# --- header block ------------------------------------------------------------------------------------


def _dates(runs: Iterable[RunInfo]) -> list[str]:
    return sorted({str(r.env["start_time"])[:10] for r in runs if r.env.get("start_time")})


def date_line(runs: Sequence[RunInfo], timestamp: str | None) -> str:
    if timestamp:
        return timestamp
    dates = _dates(runs)
    if not dates:
        return "unknown (no start_time in env.json)"
    span = dates[0] if len(dates) == 1 else f"{dates[0]} to {dates[-1]}"
    return f"{span} (training start dates from env.json)"


def hardware_line(envs: Iterable[Mapping[str, Any]]) -> str:
    kinds = set()
    for env in envs:
        if not env:
            continue
        text = f"{env.get('device_name') or 'unknown'} ({env.get('device') or '?'}"
        if env.get("threads") is not None:
            text += f", {env['threads']} threads"
        if env.get("cpu_count") is not None:
            text += f", {env['cpu_count']} CPUs"
        if env.get("cpu_flags") is not None and env.get("device") == "cpu":
            text += f", flags {' '.join(env['cpu_flags']) or 'none of ' + '/'.join(RELEVANT_FLAGS[:3])}"
        if env.get("world_size", 1) not in (1, None):
            text += f", {env['world_size']} processes"
        text += f"; torch {env.get('torch') or '?'})"
        kinds.add(text)
    return "; ".join(sorted(kinds)) or "unknown (no env.json)"


def _meta_text(meta: Mapping[str, Any]) -> str:
    """The generator's record as text: seed, frames, size, split first (data_tools' simulate.json keys)."""
    parts = []
    if "seed" in meta:
        parts.append(f"generator seed {meta['seed']}")
    if "frames" in meta:
        parts.append(f"{meta['frames']} frames")
    if "size" in meta:
        size = meta["size"]
        parts.append(
            f"{size[0]}×{size[1]} (W×H)" if isinstance(size, list) and len(size) == 2 else f"size {size}"
        )
    if meta.get("split"):
        parts.append(f"{meta['split']} split")
    if isinstance(meta.get("split_frames"), dict):
        order = {"train": 0, "validation": 1, "test": 2}
        splits = sorted(meta["split_frames"].items(), key=lambda kv: (order.get(kv[0], 3), kv[0]))
        parts.append(" / ".join(f"{k} {v}" for k, v in splits) + " frames")
    if meta.get("terrains") is not None:
        parts.append(f"{meta['terrains']} terrains")
    if meta.get("clearance_m") is not None:
        parts.append(f"clearance {meta['clearance_m']} m")
    known = {"seed", "frames", "size", "split", "split_frames", "terrains", "clearance_m", "dataset", "config",
             "presets_hash", "family_frames", "scenes", "frames_per_terrain", "frames_with_negative",
             "frames_with_positive"}  # fmt: skip
    parts += [f"{k} {_value(v)}" for k, v in meta.items() if k not in known]
    return ", ".join(parts)


def _value(v: Any) -> str:
    if isinstance(v, list):
        return "×".join(str(x) for x in v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {x}" for k, x in v.items()) + "}"
    return str(v)


def dataset_line(manifest: Mapping[str, Any] | None, runs: Sequence[RunInfo]) -> str:
    """The dataset named as the issue asks: LunarSeg-sim with its generator seed and size, or the release."""
    ds = dict((manifest or {}).get("dataset") or {})
    if not ds:
        roots = sorted({str((r.config.get("data") or {}).get("root")) for r in runs})
        kinds = sorted({str((r.config.get("data") or {}).get("dataset")) for r in runs})
        if not roots:
            return "unknown (no runs)"
        meta, meta_file = _meta_at(roots[0])
        text = f"{', '.join(kinds)} layout at {', '.join(roots)} (no sweep manifest)"
        return text + (f"; {meta_file}: {_meta_text(meta)}" if meta else "")
    name, root = ds.get("name"), ds.get("root")
    if ds.get("release") == "real":
        return f"{name} (real release, {ds.get('layout')} layout, folder {root})"
    if ds.get("meta"):
        return f"{name} (simulated by data_tools, folder {root}; {ds.get('meta_file')}: {_meta_text(ds['meta'])})"
    asked = _meta_text(ds.get("simulate") or {}) or "none recorded"
    return (
        f"{name} (simulated by data_tools, folder {root}; the folder held no dataset meta file, so these are "
        f"the generator arguments requested by experiments/datasets/{ds.get('key')}.yaml: {asked})"
    )


def _depth_text(data: Mapping[str, Any]) -> str:
    mode = data.get("depth_mode") or "max"
    if mode == "inverse":
        return f"inverse (min(1, {data.get('near_m') or DEFAULT_NEAR_M:g} m / z), no depth = 0)"
    if mode == "metric":
        return f"metric (z / {data.get('max_range_m') or DEFAULT_MAX_RANGE_M:g} m, clipped)"
    return "max (z / the image's maximum)"


def label_clearance(root: str) -> float | None:
    """The clearance (m) the simulator labelled a dataset with: simulate.json, else a frame's own record."""
    folder = Path(root)
    record = folder / "simulate.json"
    try:
        value = json.loads(record.read_text()).get("clearance_m") if record.is_file() else None
        if value is None and (folder / "meta").is_dir():
            first = next(iter(sorted((folder / "meta").glob("*.json"))), None)
            value = json.loads(first.read_text())["labels"]["clearance_m"] if first else None
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return None if value is None else float(value)


def inputs_line(runs: Sequence[RunInfo]) -> str:
    """Depth encoding, input size and (simulated data) label clearance actually used by the runs."""
    datas = [r.config.get("data") or {} for r in runs]
    depth = sorted({_depth_text(d) for d in datas})
    sizes = sorted({"x".join(map(str, d["size"])) for d in datas if d.get("size")})
    clearances = sorted(
        {c for d in datas if d.get("root") and (c := label_clearance(str(d["root"]))) is not None}
    )
    text = f"depth encoding {', '.join(depth) or 'n/a'}; input size {', '.join(sizes) or 'stored'} (HxW)"
    if clearances:
        text += f"; label clearance {', '.join(f'{c:.2f}' for c in clearances)} m (obstacles at least this high/deep)"
    return text


def _meta_at(root: str) -> tuple[dict[str, Any] | None, str | None]:
    from luseg.experiment.sweep import dataset_meta

    return dataset_meta(root) if Path(root).is_dir() else (None, None)


def selection_line(runs: Sequence[RunInfo]) -> str:
    picked = sorted({f"{r.eval.get('checkpoint', '?')} on {r.eval.get('selected_on', '?')}" for r in runs})
    if picked == ["best on validation"] or not picked:
        return SELECTION
    return f"{SELECTION}; the runs record: {', '.join(picked)}"


def header_block(
    table: str,
    collection: Collection,
    rows: Sequence[Row],
    manifest: Mapping[str, Any] | None,
    timestamp: str | None,
    extra: Sequence[str] = (),
) -> list[str]:
    runs = [r for row in rows for r in row.runs]
    seeds = sorted({s for row in rows for s in row.seeds})
    n_seeds = sorted({len(row.runs) for row in rows if row.runs})
    seed_text = ", ".join(map(str, seeds)) or "none"
    if n_seeds and max(n_seeds) > 1:
        seed_text += " (mean ± sample std over the seeds of each row, n − 1)"
    planned = sum(row.planned for row in rows)
    missing = [m for row in rows for m in row.missing]
    source = f"{len(runs)} finished runs"
    if manifest is not None:
        source += f" of the {planned} the sweep manifest {manifest.get('sweep')}/sweep-{collection.profile}.json lists"
    else:
        source += " found in the runs folder (no sweep manifest: rows grouped by config)"
    lines = [
        f"- Profile: {collection.profile}",
        f"- Dataset: {dataset_line(manifest, runs)}",
        f"- Test images: {_image_counts(runs)}",
        f"- Inputs: {inputs_line(runs)}",
        f"- Seeds: {seed_text}",
        f"- Hardware (training): {hardware_line(r.env for r in runs)}",
        f"- Date: {date_line(runs, timestamp)}",
        f"- Averaging: {AVERAGING}",
        f"- Model selection: {selection_line(runs)}",
        f"- Runs: {source}" + (f"; without DONE or test counts: {', '.join(missing)}" if missing else ""),
        *extra,
        "- Numbers: percent, two decimals.",
    ]
    return lines


def _image_counts(runs: Sequence[RunInfo]) -> str:
    counts = sorted(
        {len(r.counts.image_names) if r.counts.keep_images else r.eval.get("n_images") for r in runs}, key=str
    )
    if not counts:
        return "n/a"
    return ", ".join(map(str, counts)) + " per run (split `test`)"


# --- tables ------------------------------------------------------------------------------------------


@dataclass
class Table:
    name: str
    title: str
    header: list[str]
    columns: list[str]
    rows: list[list[str]]
    csv_columns: list[str]
    csv_rows: list[list[Any]]
    notes: list[str] = field(default_factory=list)
    published: list[str] = field(default_factory=list)
    empty_text: str | None = None
    numeric_from: int = 1  # first right-aligned column
    text_columns: tuple[int, ...] = ()  # left-aligned columns after it

    def markdown(self) -> str:
        parts = [f"# {self.title}\n", "\n".join(self.header) + "\n"]
        if self.empty_text:
            parts.append(self.empty_text + "\n")
        else:
            parts.append(markdown_table(self.columns, self.rows, self.numeric_from, self.text_columns))
        if self.notes:
            parts.append("\n".join(self.notes) + "\n")
        if self.published:
            parts.append("\n".join(self.published) + "\n")
        return "\n".join(parts)

    def csv(self) -> str:
        return csv_text(self.csv_columns, self.csv_rows)


def _metric_csv_columns(metrics: Sequence[tuple[str, str]]) -> list[str]:
    return [f"{key}_{part}" for key, _ in metrics for part in ("mean", "std")]


def _metric_cells(row: Row, metrics: Sequence[tuple[str, str]], scene: str | None = None):
    values = {key: [r.metrics(scene).get(key, math.nan) for r in row.runs] for key, _ in metrics}
    md = [cell(values[key]) for key, _ in metrics]
    out: list[str] = []
    for key, _ in metrics:
        m, s, _n = mean_std(values[key])
        out += [csv_num(m), csv_num(s)]
    return md, out


def _seed_cell(row: Row) -> str:
    if not row.runs:
        return "not run"
    return ",".join(map(str, row.seeds)) if len(row.runs) == len(row.seeds) else str(len(row.runs))


def _no_extra_columns(rows: Sequence[Row]) -> tuple[list, list, list, list]:
    return [], [], [], []


def metric_table(
    table: str, collection: Collection, timestamp: str | None, metrics=METRICS, extra_columns=None
) -> Table | None:
    """Tables I, III and IV: one row per label, metrics as mean ± std over seeds, mIoU bootstrap CI."""
    rows, manifest = collection.rows(table)
    if not any(row.runs for row in rows):
        return None
    columns = ["Method", "Seeds", *(label for _, label in metrics)]
    columns.insert(columns.index("mIoU") + 1, "mIoU 95% CI")
    csv_columns = ["method", "model", "n_runs", "seeds", *_metric_csv_columns(metrics), "miou_ci_low",
                   "miou_ci_high", "runs"]  # fmt: skip
    md_rows, csv_rows = [], []
    extra_md, extra_csv, extra_header, extra_csv_header = (extra_columns or _no_extra_columns)(rows)
    for i, row in enumerate(rows):
        md, cs = _metric_cells(row, metrics)
        low, high = miou_ci(row.runs) if row.runs else (math.nan, math.nan)
        ci = f"{pct(low)}–{pct(high)}" if math.isfinite(low) else "n/a"
        md.insert([k for k, _ in metrics].index("mIoU") + 1, ci)
        md_rows.append([row.label, _seed_cell(row), *md, *(extra_md[i] if extra_md else [])])
        csv_rows.append([row.label, row.model or "", len(row.runs), " ".join(map(str, row.seeds)), *cs,
                         csv_num(low), csv_num(high), " ".join(r.run_id for r in row.runs),
                         *(extra_csv[i] if extra_csv else [])])  # fmt: skip
    groups, tagged = max((n_terrains(row.runs) for row in rows if row.runs), default=(0, False))
    unit = (
        f"the test split's terrains ({groups} terrains; frames of one trajectory are resampled together, "
        "since neighbouring frames are not independent"
        if tagged
        else f"test images ({groups} images; the names carry no terrain tag to group them by"
    )
    ci_note = (
        f"- mIoU 95% CI: percentile bootstrap over {unit}; {N_BOOT} resamples, seed {BOOT_SEED}); each image's "
        "counts are summed over the row's seeds (pooled), so it is the interval of the seed-pooled mIoU."
    )
    return Table(
        name=table,
        title=f"{TITLES[table]}: {_dataset_name(manifest, rows)} test split",
        header=header_block(table, collection, rows, manifest, timestamp, [ci_note]),
        columns=columns + extra_header,
        rows=md_rows,
        csv_columns=csv_columns + extra_csv_header,
        csv_rows=csv_rows,
    )


def _dataset_name(manifest: Mapping[str, Any] | None, rows: Sequence[Row]) -> str:
    if manifest and manifest.get("dataset"):
        return str(manifest["dataset"].get("name"))
    kinds = sorted({str((r.config.get("data") or {}).get("dataset")) for row in rows for r in row.runs})
    return ", ".join(kinds) or "unknown dataset"


def per_scene_table(collection: Collection, timestamp: str | None) -> Table | None:
    rows, manifest = collection.rows("per_scene")
    runs = [r for row in rows for r in row.runs]
    if not runs:
        return None
    present = sorted({s for r in runs for s in r.counts.scenes if s})
    declared = list(
        (manifest or {}).get("scenes") or ((manifest or {}).get("dataset") or {}).get("scenes") or []
    )
    scenes = [s for s in declared if s in present] + [s for s in present if s not in declared]
    columns = ["Scene", "Method", "Seeds", "Images", *(label for _, label in METRICS)]
    csv_columns = [
        "scene",
        "method",
        "model",
        "n_runs",
        "seeds",
        "n_images",
        *_metric_csv_columns(METRICS),
        "runs",
    ]
    md_rows, csv_rows = [], []
    for scene in scenes:
        for row in rows:
            md, cs = _metric_cells(row, METRICS, scene)
            images = sorted({sum(1 for s in r.counts.image_scenes if s == scene) for r in row.runs})
            n_img = ", ".join(map(str, images)) if images else "n/a"
            md_rows.append([scene, row.label, _seed_cell(row), n_img, *md])
            csv_rows.append([scene, row.label, row.model or "", len(row.runs), " ".join(map(str, row.seeds)),
                             n_img, *cs, " ".join(r.run_id for r in row.runs)])  # fmt: skip
    source = manifest.get("runs_from") if manifest else None
    extra = [
        f"- Scenes: {', '.join(scenes) or 'none'}"
        + (f" (the runs of sweep {source}, no retraining)" if source else "")
    ]
    table = Table(
        name="per_scene",
        title=f"{TITLES['per_scene']}: {_dataset_name(manifest, rows)} test split",
        header=header_block("per_scene", collection, rows, manifest, timestamp, extra),
        columns=columns,
        rows=md_rows,
        csv_columns=csv_columns,
        csv_rows=csv_rows,
    )
    if not scenes:
        table.empty_text = "The test images carry no scene tags (no scenes.csv or per-scene split files)."
    table.numeric_from = 2
    return table


# --- runtime -----------------------------------------------------------------------------------------


@dataclass
class BenchRow:
    source: str
    row: dict[str, Any]

    @property
    def model(self) -> str:
        return str(self.row.get("model"))

    @property
    def base_model(self) -> str:
        """The registered name: `luseg` for the bench spec `luseg[model.contrastive_weight=0.0]`."""
        return self.model.split("[", 1)[0]

    def label(self) -> str:
        """The method's table label, with the spec's overrides (paths shortened to file names)."""
        name = display_label(self.base_model)
        if "[" not in self.model:
            return name
        overrides = self.model.split("[", 1)[1].rstrip("]").split(";")
        short = [
            f"{k.removeprefix('model.')}={Path(v).name}" for k, _, v in (o.partition("=") for o in overrides)
        ]
        return f"{name} ({', '.join(short)})"

    @property
    def size(self) -> list[int] | None:
        return parse_size(self.row.get("size"))

    @property
    def device(self) -> str:
        return str(self.row.get("device") or "?")

    def hardware(self) -> str:
        hw = self.row.get("hardware")
        if isinstance(hw, Mapping):
            for key in ("device_name", "name", "gpu", "cpu", "processor"):
                if hw.get(key):
                    flags = hw.get("cpu_flags") if key == "cpu" else None
                    return str(hw[key]) + (f" [{' '.join(flags) or 'no AVX2'}]" if flags is not None else "")
            return ", ".join(f"{k} {v}" for k, v in sorted(hw.items()) if isinstance(v, str | int | float))
        return str(hw or self.row.get("device_name") or "not recorded")


def parse_size(value: Any) -> list[int] | None:
    """[H, W] from [H, W], (H, W) or 'HxW'."""
    if isinstance(value, list | tuple) and len(value) == 2:
        return [int(value[0]), int(value[1])]
    if isinstance(value, str) and "x" in value.lower():
        a, b = value.lower().split("x", 1)
        return [int(a), int(b)]
    return None


def bench_files(runs: Path, out: Path, profile: str, extra: Sequence[Path] = ()) -> list[tuple[str, Path]]:
    """Bench JSON files: `<runs>/**/bench-<profile>.json` (luseg sweep runtime.yaml), `<out>/bench/*.json`, `extra`."""
    mine = [p for p in sorted(runs.glob("**/bench*.json")) if p.stem in ("bench", f"bench-{profile}")]
    found = [(f"{runs.name}/{p.relative_to(runs).as_posix()}", p) for p in mine]
    found += [(f"{out.name}/bench/{p.name}", p) for p in sorted((out / "bench").glob("*.json"))]
    found += [(p.name, p) for p in extra]
    return found


def load_bench(files: Sequence[tuple[str, Path]]) -> list[BenchRow]:
    """Rows of `luseg bench --json` files (a list of rows, or {"rows": [...]}); identical rows kept once."""
    seen, out = set(), []
    for label, path in files:
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise LusegError(f"{path}: not a readable bench JSON file ({err})") from None
        rows = data.get("rows") if isinstance(data, dict) else data
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise LusegError(f"{path}: expected a list of bench rows (luseg bench --json)")
        for row in rows:
            if "model" not in row or "median_ms" not in row:
                raise LusegError(f"{path}: a bench row without model or median_ms: {sorted(row)}")
            key = json.dumps(row, sort_keys=True)
            if key not in seen:
                seen.add(key)
                out.append(BenchRow(label, row))
    out.sort(key=_bench_key)
    return out


def _bench_key(b: BenchRow) -> tuple:
    """Method order, then device, size, batch; fp32 first among precisions (the paper's protocol)."""
    precision = str(b.row.get("precision"))
    batch = int(b.row.get("batch") or 1)
    return (
        display_rank(b.base_model),
        b.model,
        b.device,
        b.size or [],
        batch,
        precision != "fp32",
        precision,
        b.source,
    )


def _num(value: Any, fmt: str) -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "n/a"
    return format(v, fmt) if math.isfinite(v) else "n/a"


def runtime_table(collection: Collection, bench: Sequence[BenchRow], files: Sequence[tuple[str, Path]],
                  timestamp: str | None) -> Table:  # fmt: skip
    rows = list(
        bench
    )  # runs/: this profile's bench file; reports/bench/: every row (e.g. GPU, paper settings)
    columns = ["Method", "Model", "Profile", "Input H×W", "Batch", "Precision", "channels_last", "Device", "Hardware",
               "Median ms", "p90 ms", "Speed-up vs fp32", "Images/s", "Params (M)", "GMACs", "Source"]  # fmt: skip
    csv_columns = ["method", "model", "profile", "height", "width", "batch", "precision", "channels_last", "device",
                   "hardware", "median_ms", "p90_ms", "speedup_vs_fp32", "images_per_s", "params", "gmacs",
                   "source"]  # fmt: skip
    md_rows, csv_rows = [], []

    def setting(b: BenchRow) -> tuple:  # rows of one `luseg bench` setting, whose fp32 row is the reference
        return b.source, b.model, b.device, tuple(b.size or ()), int(b.row.get("batch") or 1)

    fp32 = {setting(b): float(b.row["median_ms"]) for b in rows if b.row.get("precision") == "fp32"}
    for b in rows:
        r = b.row
        size = b.size
        batch = int(r.get("batch") or 1)
        median = float(r["median_ms"])
        ips = batch * 1000.0 / median if median > 0 else math.nan
        params = r.get("params")
        speedup = fp32[setting(b)] / median if setting(b) in fp32 and median > 0 else None
        md_rows.append([
            b.label(), b.model, str(r.get("profile") or "n/a"),
            f"{size[0]}×{size[1]}" if size else "n/a", str(batch),
            str(r.get("precision", "n/a")), str(bool(r.get("channels_last"))), b.device, b.hardware(),
            _num(median, ".2f"), _num(r.get("p90_ms"), ".2f"), _num(speedup, ".2f") + "×" * (speedup is not None),
            _num(ips, ".1f"),
            _num(float(params) / 1e6 if params is not None else None, ".2f"), _num(r.get("gmacs"), ".2f"), b.source,
        ])  # fmt: skip
        csv_rows.append([
            b.label(), b.model, r.get("profile") or "", size[0] if size else "",
            size[1] if size else "", batch,
            r.get("precision", ""), bool(r.get("channels_last")), b.device, b.hardware(), _num(median, ".4f"),
            _num(r.get("p90_ms"), ".4f"), _num(speedup, ".4f") if speedup is not None else "", _num(ips, ".4f"), params if params is not None else "",
            _num(r.get("gmacs"), ".4f"), b.source,
        ])  # fmt: skip
    gpu = any(b.device.startswith("cuda") for b in rows)
    devices = sorted({f"{b.device}: {b.hardware()}" for b in rows})
    header = [
        f"- Profile: {collection.profile}",
        f"- Source: `luseg bench` JSON files: {', '.join(label for label, _ in files) or 'none found'}",
        f"- Devices: {'; '.join(devices) or 'none'}",
        "- GPU: " + (GPU_ROWS if gpu else NO_GPU),
        f"- Date: {timestamp or _bench_date(rows)}",
        "- Protocol: as `luseg bench` records it (median and p90 over timed runs after warm-up; images/s = "
        "batch × 1000 / median ms); compare rows of one device only, and CPU numbers taken while other work "
        "runs on the machine are noisy.",
    ]
    table = Table("runtime", TITLES["runtime"], header, columns, md_rows, csv_columns, csv_rows)
    table.numeric_from, table.text_columns = 3, (5, 6, 7, 8, 15)
    if not rows:
        table.empty_text = (
            "No bench rows yet: run `luseg sweep experiments/sweeps/runtime.yaml --profile "
            f"{collection.profile}` (it calls `luseg bench ... --json`), or put `luseg bench --json` files "
            "under reports/bench/."
        )
    return table


def _bench_date(rows: Sequence[BenchRow]) -> str:
    dates = sorted({str(b.row.get("date") or b.row.get("timestamp") or "")[:10] for b in rows} - {""})
    return (
        (dates[0] if len(dates) == 1 else f"{dates[0]} to {dates[-1]}")
        if dates
        else "not recorded in the bench rows"
    )


def ablation_runtime(bench: Sequence[BenchRow], profile: str):
    """The runtime columns of Table IV: fp32, batch-1 median ms of the bench row of each row's model and size."""

    def columns(rows: Sequence[Row]):
        rows_fp32 = [b for b in bench if str(b.row.get("precision")) == "fp32" and int(b.row.get("batch") or 1) == 1
                     and b.row.get("profile") in (None, profile)]  # fmt: skip
        devices = sorted({b.device for b in rows_fp32}) or [None]
        md, cs = [], []
        for row in rows:
            size = parse_size(((row.config or {}).get("data") or {}).get("size"))
            cells = []
            for device in devices:
                match = [b for b in rows_fp32 if b.device == device and b.model == row.model
                         and (b.size is None or size is None or b.size == size)]  # fmt: skip
                cells.append(_num(match[0].row["median_ms"], ".2f") if match else "not measured")
            md.append(cells)
            cs.append(["" if c == "not measured" else c for c in cells])
        header = [f"Latency ms ({d}, fp32, batch 1)" if d else "Latency ms" for d in devices]
        csv_header = [f"latency_ms_{d}" if d else "latency_ms" for d in devices]
        return md, cs, header, csv_header

    return columns


# --- published numbers -------------------------------------------------------------------------------


def published_block(table: str, labels: Sequence[str], metrics: Sequence[tuple[str, str]]) -> list[str]:
    spec = PUBLISHED[table]
    lines = ["## Published numbers (for comparison; not produced by these runs)", "",
             f"{spec['title']}. Source: {spec['source']}.", ""]  # fmt: skip
    if table == "runtime":
        rows = [[label, v.get("size", NOT_GIVEN), v.get("device", NOT_GIVEN), v.get("ms", NOT_GIVEN),
                 v.get("fps", NOT_GIVEN)] for label, v in spec["rows"].items()]  # fmt: skip
        rows += [[m, NOT_GIVEN, NOT_GIVEN, NOT_GIVEN, NOT_GIVEN] for m in ("PotCrackSeg", "CLFT", "InconSeg")]
        lines.append(markdown_table(["Method", "Input", "Device", "ms / frame", "Hz"], rows).rstrip("\n"))
        return lines
    if not spec["rows"]:
        lines.append(f"Every number of this table: {NOT_GIVEN}.")
        return lines
    given = [(k, label) for k, label in metrics if any(k in v for v in spec["rows"].values())]
    absent = [label for k, label in metrics if (k, label) not in given]
    names = list(dict.fromkeys([*spec["rows"], *labels]))
    rows = [[n, *(_paper(spec["rows"].get(n, {}), k) for k, _ in given)] for n in names]
    lines.append(markdown_table(["Method", *(label for _, label in given)], rows).rstrip("\n"))
    if absent:
        lines += ["", f"{', '.join(absent)}: {NOT_GIVEN} for any method."]
    return lines


def _paper(values: Mapping[str, Any], key: str) -> str:
    return f"{values[key]:.2f}" if key in values else NOT_GIVEN


# --- figures -----------------------------------------------------------------------------------------


def iou_figure(rows: Sequence[Row], title: str, path: Path) -> Path | None:
    rows = [r for r in rows if r.runs]
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = (("iou_negative", "IoU negative"), ("iou_positive", "IoU positive"), ("mIoU", "mIoU"))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.4 * len(rows) + 2), 3.6), dpi=120)
    width = 0.8 / len(keys)
    x = np.arange(len(rows))
    for j, (key, name) in enumerate(keys):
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
    rows = [r for r in rows if r.runs]
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    from matplotlib.ticker import MaxNLocator

    for ax in (loss_ax, miou_ax):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    loss_ax.set(xlabel="epoch", ylabel="training loss (total; per model)")
    miou_ax.set(xlabel="epoch", ylabel="validation mIoU, percent")
    miou_ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})  # no version stamp: stable bytes
    plt.close(fig)
    atomic_write(path, buf.getvalue())
    return path


# --- the report --------------------------------------------------------------------------------------


def npo_missing_table(collection: Collection) -> Table:
    header = [f"- Profile: {collection.profile}"]
    text = (
        "No NPO runs exist yet. NPO cannot be downloaded from the project's machines; with a copy of the release "
        "(layout: left/, depth/, labels/, train.txt, validation.txt, test.txt; DESIGN §3.1) run\n\n"
        f"    luseg sweep experiments/sweeps/npo.yaml --profile {collection.profile} --npo-root /path/to/NPO\n\n"
        "and rebuild this report (`luseg report`)."
    )
    table = Table("npo", f"{TITLES['npo']}", header, [], [], ["method"], [], empty_text=text)
    table.published = published_block("npo", [], METRICS)
    return table


def build_tables(
    runs: str | Path, out: str | Path, profile: str | None = None, timestamp: str | None = None,
    bench: Sequence[Path] = (),
) -> tuple[dict[str, Table], Collection]:  # fmt: skip
    """Tables I–V (name -> Table) from the runs folder."""
    runs, out = Path(runs), Path(out)
    collection = Collection(runs, profile)
    files = bench_files(runs, out, collection.profile, bench)
    bench_rows = load_bench(files)
    tables: dict[str, Table] = {}
    for name in ("main", "npo", "ablation"):
        kwargs = {}
        if name == "ablation":
            kwargs = {
                "metrics": ABLATION_METRICS,
                "extra_columns": ablation_runtime(bench_rows, collection.profile),
            }
        table = metric_table(name, collection, timestamp, **kwargs)
        if table is None and name == "npo":
            tables[name] = npo_missing_table(collection)
            continue
        if table is None:
            table = _no_runs(name, collection)
        labels = [r[0] for r in table.rows]
        table.published = published_block(name, labels, kwargs.get("metrics", METRICS))
        if name == "ablation" and table.rows:
            table.notes.append(
                "- Runtime: median latency of the `luseg bench` row with the row's model config and input size "
                "(fp32, batch 1); the λ = 0 and contrast-source rows share LuSeg's inference network, hence its row."
            )
            table.notes.extend(cdfm_note(collection.rows("ablation")[0]))
        tables[name] = table
    table = per_scene_table(collection, timestamp) or _no_runs("per_scene", collection)
    table.published = published_block("per_scene", [], METRICS)
    tables["per_scene"] = table
    table = runtime_table(collection, bench_rows, files, timestamp)
    table.published = published_block("runtime", [], METRICS)
    tables["runtime"] = table
    return {name: tables[name] for name in TABLES}, collection


def _no_runs(name: str, collection: Collection) -> Table:
    sweep = "main" if name == "per_scene" else name
    text = (
        f"No finished runs for this table yet: run `luseg sweep experiments/sweeps/{sweep}.yaml --profile "
        f"{collection.profile}` and rebuild the report."
    )
    return Table(
        name, TITLES[name], [f"- Profile: {collection.profile}"], [], [], ["method"], [], empty_text=text
    )


def write_report(
    runs: str | Path,
    out: str | Path,
    profile: str | None = None,
    timestamp: str | None = None,
    figures: bool = True,
    bench: Sequence[Path] = (),
) -> list[Path]:
    """Write reports/tables/*.md|csv (and figures); returns the written paths."""
    out = Path(out)
    tables, collection = build_tables(runs, out, profile, timestamp, bench)
    written = []
    for name, table in tables.items():
        for suffix, text in ((".md", table.markdown()), (".csv", table.csv())):
            path = out / "tables" / f"{name}{suffix}"
            atomic_write(path, text)
            written.append(path)
    if figures:
        for name in ("main", "ablation", "npo"):
            rows, _ = collection.rows(name)
            title = f"{TITLES[name]} — profile {collection.profile}"
            for fn, suffix in ((iou_figure, "iou"), (curves_figure, "curves")):
                path = fn(rows, title, out / "figures" / f"{name}_{suffix}.png")
                if path is not None:
                    written.append(path)
    return written


# --- command line ------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=Path, default=Path("runs"), help="runs folder (default: runs)")
    p.add_argument("--out", type=Path, default=Path("reports"), help="output folder (default: reports)")
    p.add_argument("--profile", default=None, help="profile whose runs to report (default: the only one)")
    p.add_argument("--timestamp", default=None, help="date text for the headers (default: from env.json)")
    p.add_argument("--bench", type=Path, nargs="+", default=[], help="extra luseg bench JSON files")
    p.add_argument("--no-figures", dest="figures", action="store_false", help="tables only")


def _cmd_report(args: argparse.Namespace) -> int:
    written = write_report(args.runs, args.out, args.profile, args.timestamp, args.figures, args.bench)
    for path in written:
        print(f"wrote {path}")
    return 0


def register(commands) -> None:
    add_arguments(commands.add("report", _cmd_report, "rebuild Tables I-V and figures from run artefacts"))


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m luseg.report.tables …` = `luseg report …`."""
    from luseg.cli import module_main

    return module_main("report", argv)


if __name__ == "__main__":
    sys.exit(main())
