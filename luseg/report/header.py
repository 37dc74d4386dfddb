"""The header lines of a results table: what was run, on what data and hardware, when, and how it was summarised.

Each table states its profile, dataset (the simulator's LunarSeg-sim with its generator record, or the
real release), inputs (depth encoding, size, label clearance), seeds, training hardware, date, averaging
and model selection. Everything is read from the runs' config.yaml, env.json and
eval/test.json and the sweep manifest; the date comes from env.json (or `--timestamp`), never the clock.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from luseg.data.depth import DEFAULT_DEPTH_MODE, DEFAULT_MAX_RANGE_M, DEFAULT_NEAR_M
from luseg.data.size import size_text
from luseg.hardware import RELEVANT_FLAGS
from luseg.report.collect import Row, RunInfo
from luseg.runs import run_threads

AVERAGING = (
    "dataset-level confusion matrix summed over the test images; mAcc / mIoU / mF1 = nanmean over the "
    "two obstacle classes (negative, positive), a class absent from ground truth and prediction left out"
)
SELECTION = "best validation mIoU (checkpoints/best.pt); the test split is never used to pick a checkpoint"


def header_block(
    profile: str,
    rows: Sequence[Row],
    manifest: Mapping[str, Any] | None,
    timestamp: str | None,
    extra: Sequence[str] = (),
) -> list[str]:
    """The header lines of a table of `rows`, with `extra` lines before the closing "Numbers" line."""
    runs = [r for row in rows for r in row.runs]
    lines = [
        f"- Profile: {profile}",
        f"- Dataset: {dataset_line(manifest, runs)}",
        f"- Test images: {_image_counts(runs)}",
        f"- Inputs: {inputs_line(runs)}",
        f"- Seeds: {_seeds_line(rows)}",
        f"- Hardware (training): {hardware_line(r.env for r in runs)}",
        f"- Threads: {threads_line(rows)}",
        f"- Date: {date_line(runs, timestamp)}",
        f"- Averaging: {AVERAGING}",
        f"- Model selection: {selection_line(runs)}",
        f"- Runs: {_runs_line(profile, rows, manifest)}",
        *extra,
        "- Numbers: percent, two decimals.",
    ]
    return lines


def dataset_name(manifest: Mapping[str, Any] | None, rows: Sequence[Row]) -> str:
    """The dataset's short name for a table title."""
    if manifest and manifest.get("dataset"):
        return str(manifest["dataset"].get("name"))
    kinds = sorted({str((r.config.get("data") or {}).get("dataset")) for row in rows for r in row.runs})
    return ", ".join(kinds) or "unknown dataset"


# --- runs and seeds ----------------------------------------------------------------------------------


def _seeds_line(rows: Sequence[Row]) -> str:
    seeds = sorted({s for row in rows for s in row.seeds})
    n_seeds = sorted({len(row.runs) for row in rows if row.runs})
    text = ", ".join(map(str, seeds)) or "none"
    if n_seeds and max(n_seeds) > 1:
        text += " (mean ± sample std over the seeds of each row, n − 1)"
    return text


def _runs_line(profile: str, rows: Sequence[Row], manifest: Mapping[str, Any] | None) -> str:
    planned = sum(row.planned for row in rows)
    missing = [m for row in rows for m in row.missing]
    text = f"{sum(len(row.runs) for row in rows)} finished runs"
    if manifest is not None:
        text += f" of the {planned} the sweep manifest {manifest.get('sweep')}/sweep-{profile}.json lists"
    else:
        text += " found in the runs folder (no sweep manifest: rows grouped by config)"
    unusable = [u for row in rows for u in row.unusable]
    text += f"; without DONE or test counts: {', '.join(missing)}" if missing else ""
    return text + (f"; finished but not used: {'; '.join(unusable)}" if unusable else "")


def threads_line(rows: Sequence[Row]) -> str:
    """The CPU thread count the runs trained with (`run_threads`; 0: not recorded): one count, or
    which row used which. Rows trained with different counts differ in rounding and in seconds per epoch."""
    counts = {row.label: sorted({run_threads(r.path) or 0 for r in row.runs}) for row in rows if row.runs}
    found = sorted({c for cs in counts.values() for c in cs})
    if not found:
        return "n/a (no runs)"
    if found == [0]:
        return "unknown (neither timing.json nor env.json records it)"
    if len(found) == 1:
        return f"{found[0]} per run"
    per_row = "; ".join(f"{label} {_counts_text(cs)}" for label, cs in counts.items())
    return f"mixed ({_counts_text(found)}) — the rows were trained with different thread counts: {per_row}"


def _counts_text(counts: Sequence[int]) -> str:
    return " and ".join(str(c) if c else "unknown" for c in counts)


def _image_counts(runs: Sequence[RunInfo]) -> str:
    counts = sorted(
        {len(r.counts.image_names) if r.counts.keep_images else r.eval.get("n_images") for r in runs}, key=str
    )
    if not counts:
        return "n/a"
    return ", ".join(map(str, counts)) + " per run (split `test`)"


def selection_line(runs: Sequence[RunInfo]) -> str:
    picked = sorted({f"{r.eval.get('checkpoint', '?')} on {r.eval.get('selected_on', '?')}" for r in runs})
    line = (
        SELECTION
        if picked == ["best on validation"] or not picked
        else f"{SELECTION}; the runs record: {', '.join(picked)}"
    )
    return line + _averaging(runs)


def _averaging(runs: Sequence[RunInfo]) -> str:
    """Which weights were validated and kept: the live ones, or the `train.ema` average (by decay)."""
    decays = {((r.config.get("train") or {}).get("ema") or {}).get("decay") for r in runs}
    if decays <= {None}:
        return ""
    kinds = ", ".join(sorted(f"decay {d}" for d in decays - {None}))
    plain = " (some runs: the live weights)" if None in decays else ""
    return f"; validated and kept: an exponential moving average of the weights (train.ema, {kinds}){plain}"


# --- hardware and date -------------------------------------------------------------------------------


def hardware_line(envs: Iterable[Mapping[str, Any]]) -> str:
    """The distinct training machines of the runs' env.json records."""
    kinds = set()
    for env in envs:
        if not env:
            continue
        arch = (env.get("hardware") or {}).get("cpu_microarch") if env.get("device") == "cpu" else None
        text = (
            f"{env.get('device_name') or 'unknown'}{f' ({arch})' if arch else ''} ({env.get('device') or '?'}"
        )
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


def date_line(runs: Sequence[RunInfo], timestamp: str | None) -> str:
    if timestamp:
        return timestamp
    dates = sorted({str(r.env["start_time"])[:10] for r in runs if r.env.get("start_time")})
    if not dates:
        return "unknown (no start_time in env.json)"
    span = dates[0] if len(dates) == 1 else f"{dates[0]} to {dates[-1]}"
    return f"{span} (training start dates from env.json)"


# --- dataset and inputs ------------------------------------------------------------------------------


def dataset_line(manifest: Mapping[str, Any] | None, runs: Sequence[RunInfo]) -> str:
    """The dataset named in full: LunarSeg-sim with its generator seed and size, or the release."""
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


def _meta_at(root: str) -> tuple[dict[str, Any] | None, str | None]:
    # Imported here: the sweep module is the orchestration layer's, needed only without a manifest.
    from luseg.sweep.datasets import dataset_meta

    return dataset_meta(root) if Path(root).is_dir() else (None, None)


# data_tools' simulate.json keys that `_meta_text` words itself or leaves out.
_META_SHOWN = ("seed", "frames", "size", "split", "split_frames", "terrains", "clearance_m")
_META_HIDDEN = ("dataset", "config", "presets_hash", "family_frames", "scenes", "frames_per_terrain",
                "frames_with_negative", "frames_with_positive")  # fmt: skip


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
            f"{size[1]}x{size[0]} (HxW)" if isinstance(size, list) and len(size) == 2 else f"size {size}"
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
    parts += [f"{k} {_value(v)}" for k, v in meta.items() if k not in _META_SHOWN + _META_HIDDEN]
    return ", ".join(parts)


def _value(v: Any) -> str:
    if isinstance(v, list):
        return "×".join(str(x) for x in v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {x}" for k, x in v.items()) + "}"
    return str(v)


def inputs_line(runs: Sequence[RunInfo]) -> str:
    """Depth encoding, input size and (simulated data) label clearance actually used by the runs."""
    datas = [r.config.get("data") or {} for r in runs]
    depth = sorted({_depth_text(d) for d in datas})
    sizes = sorted({size_text(d["size"]) for d in datas if d.get("size")})
    clearances = sorted(
        {c for d in datas if d.get("root") and (c := label_clearance(str(d["root"]))) is not None}
    )
    text = f"depth encoding {', '.join(depth) or 'n/a'}; input size {', '.join(sizes) or 'stored'} (HxW)"
    if clearances:
        text += f"; label clearance {', '.join(f'{c:.2f}' for c in clearances)} m (obstacles at least this high/deep)"
    return text


def _depth_text(data: Mapping[str, Any]) -> str:
    mode = data.get("depth_mode") or DEFAULT_DEPTH_MODE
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
