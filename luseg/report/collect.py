"""Finding the finished runs of a runs folder and grouping them into table rows.

Rows and labels come from the sweep manifests `<runs>/<sweep>/sweep-<profile>.json` (their schema:
`luseg.sweep.manifest`, read with its `Manifest.read`); without a manifest, every finished run of the folder named like the table is
used, grouped by config (seed aside) and labelled by model. A run a manifest names but that is not at
its path is looked up as a finished copy anywhere in the folder (`luseg.runs.finished_copy`: merged
shards, unlinked aliases). Metrics, overall and per scene, are recomputed from each run's confusion
counts `eval/test_counts.npz` with `luseg.metrics.compute_metrics`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from luseg.config import config_hash, profile_recipe
from luseg.errors import LusegError
from luseg.metrics import SplitCounts, compute_metrics
from luseg.models.registry import display_label, display_rank, options_of
from luseg.runs import Run, finished_copy, imported_label, read_json, semantic_config
from luseg.sweep.manifest import Manifest


@dataclass
class RunInfo:
    """One finished run folder and what the report reads from it (lazily for the counts)."""

    path: Path
    run_id: str
    config: dict[str, Any]
    env: dict[str, Any]
    eval: dict[str, Any]
    _counts: SplitCounts | None = None
    _curves: list[dict[str, Any]] | None = None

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
        """Test metrics of the whole split, or of one scene's own confusion matrix ({} if absent)."""
        counts = self.counts
        if scene is None:
            return compute_metrics(counts.total.matrix)
        return compute_metrics(counts.scenes[scene].matrix) if scene in counts.scenes else {}

    def curves(self) -> list[dict[str, Any]]:
        if self._curves is None:
            self._curves = Run(self.path).read_metrics()
        return self._curves


def load_run(path: Path) -> RunInfo | None:
    """The finished run at `path` (None without DONE or without test counts). A finished run whose
    files cannot be read (a cut config.yaml, a torn env.json) raises LusegError naming the file."""
    run = Run(path)
    if not run.is_done() or not run.eval_counts("test").is_file():
        return None
    env = read_json(run.env) if run.env.is_file() else {}
    ev = read_json(run.eval_json("test")) if run.eval_json("test").is_file() else {}
    return RunInfo(path, path.name, run.read_config(), env, ev)


def short_reason(path: Path, err: LusegError) -> str:
    """`err` without the run folder's own path in front of its file names (the table names the run)."""
    return str(err).replace(f"{path}{os.sep}", "")


@dataclass
class Row:
    """One table row: a label and the finished runs (one per seed) behind it."""

    label: str
    runs: list[RunInfo]
    planned: int
    model: str | None = None
    config: dict[str, Any] | None = None  # a representative config (runtime matching)
    missing: list[str] = field(default_factory=list)  # planned runs without DONE or test counts
    unusable: list[str] = field(default_factory=list)  # "path (why)": finished runs the table cannot use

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
        self.problems: dict[Path, str] = {}  # run folder -> why its files could not be read
        self.profile = profile or self._only_profile()
        self.manifests: dict[str, Manifest] = {}
        for path in sorted(self.root.glob(f"*/sweep-{self.profile}.json")):
            manifest = Manifest.read(path)
            self.manifests.setdefault(manifest.table or path.parent.name, manifest)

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
            try:
                self._cache[key] = load_run(path)
            except LusegError as err:  # the table names it instead of losing it without a word
                self._cache[key], self.problems[key] = None, short_reason(path, err)
        return self._cache[key]

    def problem(self, path: Path) -> str | None:
        return self.problems.get(path.absolute())

    def find(self, rel: str, rid: str) -> RunInfo | None:
        """The run at `<runs>/<rel>`, else a finished copy `<runs>/*/<rid>` (merged shards, unlinked aliases)."""
        found = self.run(self.root / rel)
        if found is None and (
            copy := finished_copy(self.root, rid, accept=lambda p: self.run(p) is not None)
        ):
            found = self.run(copy)
        return found

    def rows(self, table: str) -> tuple[list[Row], dict[str, Any] | None]:
        """The rows of a table (manifest order), and its manifest as the file's JSON object (None:
        folder fallback)."""
        manifest = self.manifests.get(table)
        if table == "per_scene" and manifest is None:
            manifest = self.manifests.get("main")
        folder = "main" if table == "per_scene" else table
        if manifest is not None:  # imported checkpoints in the folder join the sweep's rows
            imported = [r for r in self._folder_rows(self.root / folder) if imported_label(r.config or {})]
            return self._manifest_rows(manifest) + imported, manifest.to_json()
        return self._folder_rows(self.root / folder), None

    def _manifest_rows(self, manifest: Manifest) -> list[Row]:
        rows: dict[str, Row] = {}
        for entry in manifest.entries:
            row = rows.setdefault(entry.label, Row(entry.label, [], 0, entry.model))
            row.planned += 1
            run = self.find(entry.path, entry.run_id)
            if run is None and (why := self.problem(self.root / entry.path)):
                row.unusable.append(f"{entry.path} ({why})")
            elif run is None:
                row.missing.append(entry.path)
            elif run.config.get("profile") != self.profile:
                row.unusable.append(f"{entry.path} (profile {run.config.get('profile')}, not {self.profile})")
            else:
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
        rows = [Row(fallback_label(g[0].config), g, len(g), g[0].model, g[0].config) for g in groups.values()]
        rows.sort(key=lambda r: (display_rank(r.model), r.label))
        broken = [f"{p.name} ({why})" for p in sorted(folder.glob("*")) if (why := self.problem(p))]
        if rows and broken:  # no manifest to say which row they belong to: the header names them once
            rows[0].unusable += broken
        return rows


def fallback_label(cfg: Mapping[str, Any]) -> str:
    """A row label from the config alone (no manifest): the model's label and what sets it apart."""
    if imported := imported_label(cfg):  # a published checkpoint (luseg import-weights)
        return imported
    name = str(cfg.get("model_config") or (cfg.get("model") or {}).get("name"))
    label = display_label(name)
    if name == "luseg":  # the ablation's LuSeg variants, read through the builder's own defaults
        o = options_of({**(cfg.get("model") or {}), "name": name})
        label += " (λ = 0)" if o.contrastive_weight == 0 else ""
        label += " (contrast source rgb)" if o.contrast_source == "rgb" else ""
    if cfg.get("recipe") not in (None, "reference", profile_recipe(str(cfg.get("profile") or "cpu"))):
        label += f" [{cfg['recipe']}]"
    return label
