"""One run folder read as a tracker sees it: params, per-epoch metric points, tags, artifacts, status.

The run folder stays the source of truth (`luseg.runs`); a tracker is a view of it. Everything here is
derived from the folder's files alone, deterministically, so exporting the same folder twice gives the
same record and a tracker can tell "already logged" from "changed":
- params: the resolved config.yaml flattened to dotted keys (`train.optimizer.lr`), values as JSON text;
- metrics: one point per metrics.jsonl line, step = epoch (`loss/<term>`, `val/<metric>`, `lr`,
  `images_per_s`, `seconds/train`, `seconds/val`), and the final numbers of each `eval/<split>.json`
  as `eval/<split>/<metric>` at the epoch of the evaluated checkpoint. Timestamps are env.json's start
  time plus the epochs' own seconds, not the export's clock, so they never change between exports;
- tags: model, table label (the sweep manifest's row label), seed, profile, recipe, sweep, dataset,
  hardware, git commit, and `luseg.run` = `<sweep>/<run_id>`, the key a tracker finds its run by;
- artifacts: config.yaml, eval/*.json and any PNG in the folder (overlays), checkpoints excepted;
- status: FINISHED (DONE), RUNNING (a process holds the folder's lock), else KILLED (stopped; rerun to
  resume).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from luseg.errors import LusegError
from luseg.models.registry import display_label
from luseg.runs import LOCK_FILE, Run, model_label, read_json

TIME_FORMAT = "%Y-%m-%dT%H:%M:%S%z"  # env.json's start_time and the DONE marker's text


@dataclass(frozen=True)
class Point:
    """One metric value: `step` is the epoch, `timestamp` milliseconds since the epoch (1970)."""

    step: int
    value: float
    timestamp: int


@dataclass
class RunRecord:
    """What a tracker shows of one run folder (module docstring)."""

    path: Path
    run_id: str
    sweep: str
    status: str  # FINISHED | RUNNING | KILLED
    start_ms: int
    end_ms: int  # DONE's time, else the last epoch's (a running run's end so far)
    params: dict[str, str]
    metrics: dict[str, list[Point]]
    tags: dict[str, str]
    artifacts: list[tuple[Path, str]] = field(default_factory=list)  # (file, folder inside the run)

    @property
    def key(self) -> str:
        """`<sweep>/<run_id>`: one tracker run per run folder (the same run id can sit in two sweeps)."""
        return f"{self.sweep}/{self.run_id}"

    @property
    def name(self) -> str:
        """The run's display name: its table label and seed."""
        seed = self.tags.get("seed")
        return f"{self.tags['label']} s{seed}" if seed not in (None, "") else self.tags["label"]


# --- finding runs ----------------------------------------------------------------------------------


def find_runs(path: str | Path) -> list[Run]:
    """Every run folder (finished or not) that `path` names: a run folder, a sweep folder, a runs root
    of sweeps, or a sweep manifest `<sweep>/sweep-<profile>.json` (the runs its rows list)."""
    path = Path(path)
    if path.is_file() and path.suffix == ".json":
        return _manifest_runs(path)
    if (path / "config.yaml").is_file():
        return [Run(path)]
    if not path.is_dir():
        raise LusegError(f"{path}: no such run folder, sweep folder or sweep manifest")
    found = sorted({p.parent for p in [*path.glob("*/config.yaml"), *path.glob("*/*/config.yaml")]})
    if not found:
        raise LusegError(f"{path}: no run folders in it (no */config.yaml or */*/config.yaml)")
    return [Run(p) for p in found]


def _manifest_runs(manifest: Path) -> list[Run]:
    rows = _json_or_empty(manifest).get("rows")
    if not isinstance(rows, list):
        raise LusegError(f"{manifest}: not a sweep manifest (no 'rows' list)")
    root = manifest.resolve().parent.parent  # row paths are relative to the runs root
    runs = [Run(root / str(row["path"])) for row in rows if isinstance(row, Mapping) and row.get("path")]
    present = [run for run in runs if run.config.is_file()]
    if not present:
        raise LusegError(f"{manifest}: none of the {len(runs)} runs it lists has a run folder yet")
    return sorted(present, key=lambda run: run.path)


def runs_root(path: str | Path) -> Path:
    """The runs root above `path` (a run folder, a sweep folder, a runs root or a manifest)."""
    path = Path(path).resolve()
    if path.is_file():
        return path.parent.parent
    if (path / "config.yaml").is_file():
        return path.parent.parent
    return path.parent if any(path.glob("*/config.yaml")) else path


# --- reading one run -------------------------------------------------------------------------------


def read_record(run: Run) -> RunRecord:
    """The tracker view of `run` (module docstring); a run folder without config.yaml is a LusegError."""
    cfg = run.read_config()
    env = _json_or_empty(run.env)
    start_ms = _start_ms(run, env)
    records = run.read_metrics()
    metrics = epoch_metrics(records, start_ms)
    last = max((p.timestamp for points in metrics.values() for p in points), default=start_ms)
    metrics.update(eval_metrics(run, int(records[-1]["epoch"]) if records else 0, last))
    status = run_status(run)
    return RunRecord(
        path=run.path,
        run_id=run.path.name,
        sweep=run.path.parent.name,
        status=status,
        start_ms=start_ms,
        end_ms=_end_ms(run, metrics, start_ms),
        params=flatten(cfg),
        metrics=metrics,
        tags=run_tags(run, cfg, env),
        artifacts=artifacts(run),
    )


def flatten(cfg: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Dotted keys -> values as text: strings as they are, everything else as JSON (`[64, 96]`, `null`)."""
    out: dict[str, str] = {}
    for key, value in cfg.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, f"{dotted}."))
        else:
            out[dotted] = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    return out


def epoch_metrics(records: list[Mapping[str, Any]], start_ms: int) -> dict[str, list[Point]]:
    """The curves of metrics.jsonl, one point per epoch, keyed as in the module docstring."""
    curves: dict[str, list[Point]] = {}
    elapsed = 0.0
    for record in records:
        seconds = record.get("seconds") or {}
        elapsed += sum(v for v in seconds.values() if _finite(v))
        stamp = start_ms + round(1000 * elapsed)
        values = {
            **_numbers(record.get("loss") or {}, "loss/"),
            **_numbers(record.get("val") or {}, "val/"),
            **_numbers({k: record.get(k) for k in ("lr", "images_per_s")}, ""),
            **_numbers(seconds, "seconds/"),
        }
        for key, value in values.items():
            curves.setdefault(key, []).append(Point(int(record["epoch"]), value, stamp))
    return curves


def eval_metrics(run: Run, last_epoch: int, stamp: int) -> dict[str, list[Point]]:
    """`eval/<split>/<metric>`: each eval file's numbers, at the epoch of the checkpoint it evaluated
    (else the last epoch), stamped with the last epoch's time."""
    out: dict[str, list[Point]] = {}
    for path in sorted((run.path / "eval").glob("*.json")):
        data = _json_or_empty(path)
        step = data.get("checkpoint_epoch")
        step = step if isinstance(step, int) and not isinstance(step, bool) else last_epoch
        for key, value in _numbers(data.get("metrics") or {}, f"eval/{path.stem}/").items():
            out[key] = [Point(step, value, stamp)]
    return out


def run_tags(run: Run, cfg: Mapping[str, Any], env: Mapping[str, Any]) -> dict[str, str]:
    """Model, label, seed, profile, recipe, sweep, dataset, hardware, git commit (module docstring)."""
    row, manifest = manifest_row(run, cfg)
    dataset = (manifest.get("dataset") or {}).get("name") or (cfg.get("data") or {}).get("dataset")
    hardware = env.get("device_name")
    if hardware and env.get("threads"):
        hardware = f"{hardware}, {env.get('device', 'cpu')}, {env['threads']} threads"
    tags = {
        "luseg.run": f"{run.path.parent.name}/{run.path.name}",
        "run_id": run.path.name,
        "model": model_label(cfg),
        "label": str(row.get("label") or display_label(model_label(cfg))),
        "seed": cfg.get("seed"),
        "profile": cfg.get("profile"),
        "recipe": cfg.get("recipe"),
        "sweep": run.path.parent.name,
        "dataset": dataset,
        "hardware": hardware,
        "git_commit": env.get("git_commit"),
        "git_dirty": env.get("git_dirty"),
        "teacher": row.get("teacher"),
    }
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in tags.items() if v is not None}


def manifest_row(run: Run, cfg: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The row of `run` in its sweep's manifest `<sweep>/sweep-<profile>.json`, and the manifest
    ({} for either when there is none)."""
    path = run.path.parent / f"sweep-{cfg.get('profile')}.json"
    manifest = _json_or_empty(path)
    for row in manifest.get("rows") or []:
        if isinstance(row, Mapping) and run.path.name in (row.get("run_id"), Path(str(row.get("path"))).name):
            return dict(row), manifest
    return {}, manifest


def artifacts(run: Run) -> list[tuple[Path, str]]:
    """(file, folder inside the run) of config.yaml, eval/*.json and every PNG outside checkpoints/."""
    files = [run.config, *sorted((run.path / "eval").glob("*.json")), *_pngs(run.path)]
    return [(f, str(f.parent.relative_to(run.path)).replace(os.sep, "/")) for f in files if f.is_file()]


def _pngs(folder: Path) -> Iterator[Path]:
    for path in sorted(folder.rglob("*.png")):
        if "checkpoints" not in path.relative_to(folder).parts:
            yield path


# --- status and times ------------------------------------------------------------------------------


def run_status(run: Run) -> str:
    """FINISHED, RUNNING (its lock is held now) or KILLED (stopped before DONE)."""
    if run.is_done():
        return "FINISHED"
    return "RUNNING" if lock_held(run.path / LOCK_FILE) else "KILLED"


def lock_held(lock_file: Path) -> bool:
    """Whether some process holds the flock on `lock_file`, read from /proc/locks. Taking the lock to
    find out would, for that instant, refuse a trainer starting on the run, so it is only looked at.
    Where /proc/locks does not exist, the PID the holder wrote into the file is checked for life."""
    try:
        st = lock_file.stat()
    except OSError:
        return False
    ident = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino} "
    try:
        with open("/proc/locks") as f:
            return any("FLOCK" in line and ident in line for line in f)
    except OSError:
        pass
    text = lock_file.read_text(errors="replace").strip()
    if not text.isdigit():
        return False
    try:
        os.kill(int(text), 0)
    except OSError:
        return False
    return True


def _start_ms(run: Run, env: Mapping[str, Any]) -> int:
    """env.json's start time (the first attempt's), else config.yaml's modification time."""
    parsed = _parse_time(env.get("start_time"))
    return parsed if parsed is not None else int(run.config.stat().st_mtime * 1000)


def _end_ms(run: Run, metrics: Mapping[str, list[Point]], start_ms: int) -> int:
    """DONE's time, else the last metric point's."""
    if run.is_done():
        parsed = _parse_time(run.done.read_text(errors="replace").strip())
        return parsed if parsed is not None else int(run.done.stat().st_mtime * 1000)
    return max((p.timestamp for points in metrics.values() for p in points), default=start_ms)


def _parse_time(text: Any) -> int | None:
    try:
        return int(datetime.strptime(str(text), TIME_FORMAT).timestamp() * 1000)
    except ValueError:
        return None


# --- small readers ---------------------------------------------------------------------------------


def _json_or_empty(path: Path) -> dict[str, Any]:
    """A JSON object file, or {} when it is absent (env.json of a run from before it existed)."""
    if not path.is_file():
        return {}
    data = read_json(path)
    if not isinstance(data, dict):
        raise LusegError(f"{path}: expected a JSON object")
    return data


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _numbers(values: Mapping[str, Any], prefix: str) -> dict[str, float]:
    """The finite numbers of `values` (nested mappings joined with '/'), keys prefixed; null (NaN
    in the file: a class absent from both sides) is left out, as the trackers have no gap value."""
    out: dict[str, float] = {}
    for key, value in values.items():
        if isinstance(value, Mapping):
            out.update(_numbers(value, f"{prefix}{key}/"))
        elif _finite(value):
            out[f"{prefix}{key}"] = float(value)
    return out
