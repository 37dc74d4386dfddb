"""The sweep plan: sweep files expanded into ordered, de-duplicated items, and shards of it.

Every row × recipe × seed of the chosen profile is one run, resolved by `luseg.config.resolve` and stored
at `<runs-root>/<sweep>/<run_id>/` (`luseg.runs.run_id`, the hash of the resolved config). Over all the
given files:

- **One training per run id.** A run listed by several sweeps (the ablation's LuSeg row is the main
  table's LuSeg) is one item, in the folder of its first listing; the other folders are its `links`.
- **Stage I before Stage II.** A run whose model needs a teacher (`luseg.training.teacher.needs_teacher`)
  depends on the Stage I run `stage1_config` derives from it; that run is planned right before its first
  user, in the same folder (where the trainer looks for it), and shared by every Stage II run with the
  same teacher config (λ = 0, contrast source, … of one seed share one teacher). The file's `set:` and
  the command line's `--set` also reach the teacher; a row's `set:` (a Stage II variant) does not.
- **Shards.** `--shard k/n` owns the items with index % n == k, plus the Stage I teachers they need
  that another shard owns (trained by every shard that needs them, so shards never wait for each
  other; the copies have one run id, and merging the runs folders keeps one). The union of the shards
  is the whole plan, and no item is owned twice.
- `runs_from:` files train nothing: their manifest names another sweep's runs. `bench:` files are one
  bench item per profile, written to `<runs-root>/<sweep>/bench-<profile>.json`.

Each sweep folder gets a manifest (`luseg.sweep.manifest`: rows, labels, seeds, run ids, the
dataset): the report reads it to label rows. It holds no timestamps or host names, so every shard writes
the same bytes.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from luseg.config import EXPERIMENTS, merge, resolve
from luseg.config_schema import check_config
from luseg.errors import LusegError
from luseg.runs import run_id
from luseg.sweep.datasets import (
    dataset_profile,
    dataset_record,
    dataset_state,
    load_dataset,
    simulate_args,
)
from luseg.sweep.manifest import Manifest, ManifestRow
from luseg.sweep.spec import SweepSpec, check_keys, fail, load_sweep, mapping
from luseg.training.teacher import needs_teacher, stage1_config

BENCH_KEYS = {"size", "batch", "runs", "warmup", "precision", "device", "threads", "seed", "recipe", "note"}


@dataclass(frozen=True)
class BenchJob:
    """One `luseg bench` measurement: a runtime sweep's `bench:` settings of one profile (None: bench's default)."""

    models: tuple[str, ...]
    profile: str
    size: tuple[int, int] | None = None  # [H, W]
    batch: int | None = None
    runs: int | None = None
    warmup: int | None = None
    precisions: tuple[str, ...] | None = None
    device: str | None = None  # cpu | cuda; None: the sweep's --device, else bench's default
    threads: int | None = None  # torch CPU threads while it runs
    seed: int | None = None
    recipe: str | None = None
    note: str | None = None


@dataclass
class Item:
    """One unit of work: a run to train (kind "train") or a bench file to write (kind "bench")."""

    index: int
    kind: str
    run_id: str
    folder: str
    seed: int | None = None
    config: dict[str, Any] | None = None
    deps: tuple[str, ...] = ()  # run ids that must be DONE first (a Stage I teacher)
    links: list[str] = field(default_factory=list)  # other sweep folders that list this run
    rows: list[str] = field(default_factory=list)  # "<sweep>: <label>" of each table row it is
    users: list[str] = field(default_factory=list)  # run ids of the Stage II runs it is the teacher of
    teacher_overrides: dict[str, Any] | None = None  # what luseg.training.teacher.stage1_config is given
    bench: BenchJob | None = None

    @property
    def name(self) -> str:
        return f"{self.folder}/{self.run_id}"

    @property
    def label(self) -> str:
        if self.kind == "bench":
            return "luseg bench"
        return "; ".join(self.rows) if self.rows else "Stage I teacher"


@dataclass
class Plan:
    profile: str
    items: list[Item]
    manifests: dict[str, Manifest]  # sweep folder -> manifest
    roots: dict[str, dict[str, Any]]  # sweep folder -> {"root", "dataset"} (for the missing-data check)
    notes: list[str]

    def item(self, rid: str) -> Item:
        return next(i for i in self.items if i.run_id == rid)

    def missing_data(
        self, todo: Sequence[Item] | None = None
    ) -> list[tuple[str, Mapping[str, Any], str, str]]:
        """(sweep folder, dataset description, root, state) of each dataset folder that `todo` (all
        items) needs and that is not ready: state absent or incomplete (`dataset_state`)."""
        todo = self.items if todo is None else todo
        needed = {item.folder for item in todo if item.kind == "train"}
        for item in todo:
            needed.update(item.links)
        out = []
        for folder in sorted(needed & set(self.roots)):
            root, ds = self.roots[folder]["root"], self.roots[folder]["dataset"]
            state = dataset_state(root)
            if state != "ready":
                out.append((folder, ds, root, state))
        return out

    def missing_simulated(self) -> list[tuple[Mapping[str, Any], str]]:
        """(dataset description, root) of each simulated dataset folder the plan needs that is not
        ready (absent, or a simulation cut short), once."""
        out: dict[str, tuple[Mapping[str, Any], str]] = {}
        for _folder, ds, root, _state in self.missing_data():
            if simulate_args(ds, self.profile) is not None:
                out.setdefault(str(root), (ds, root))
        return list(out.values())

    def default_simulated(self) -> list[tuple[Mapping[str, Any], str]]:
        """(dataset description, root) of each simulated dataset the plan reads from the folder its YAML
        names (not one given with --data), once: the folders whose arguments reproduce checks."""
        out: dict[str, tuple[Mapping[str, Any], str]] = {}
        for entry in self.roots.values():
            ds, root = entry["dataset"], entry["root"]
            if simulate_args(ds, self.profile) is not None and root == dataset_profile(ds, self.profile).get(
                "root"
            ):
                out.setdefault(str(root), (ds, root))
        return list(out.values())


@dataclass(frozen=True)
class _Sources:
    """Where the plan's data comes from and what every run overrides (the sweep command's options)."""

    profile: str
    experiments: Path
    data: str | None
    npo_root: str | None
    dataset: str | None
    overrides: Mapping[str, Any]


class _Planner:
    """Builds one plan: items by run id, in first-listed order."""

    def __init__(self, src: _Sources) -> None:
        self.src = src
        self.items: dict[str, Item] = {}
        self.roots: dict[str, dict[str, Any]] = {}
        self.notes: list[str] = []

    def add(self, kind: str, rid: str, folder: str, **kw: Any) -> Item:
        item = self.items.get(rid)
        if item is None:
            item = Item(len(self.items), kind, rid, folder, **kw)
            self.items[rid] = item
        elif folder != item.folder and folder not in item.links:
            item.links.append(folder)
        return item

    def manifest(self, spec: SweepSpec) -> Manifest | None:
        """Plan `spec`'s items; returns its manifest (None: skipped, with a note)."""
        if spec.bench:
            return self.bench(spec)
        if spec.runs_from:
            return self.reuse(spec)
        return self.train(spec)

    def data(self, spec: SweepSpec) -> tuple[dict[str, Any], dict[str, Any], str | None]:
        """(dataset description, data overrides, root) of a sweep under the profile and the CLI roots."""
        src = self.src
        key = spec.dataset_for(src.profile)
        if key is None:
            raise fail(spec.path, "dataset: missing (a file stem in experiments/datasets/)")
        dataset = load_dataset(key, src.experiments)
        if dataset["layout"] == "lunarseg" and src.dataset:
            dataset = load_dataset(src.dataset, src.experiments)
        entry = dataset_profile(dataset, src.profile)
        root = entry.get("root")
        if dataset["layout"] == "npo" and src.npo_root:
            root = str(src.npo_root)
        if dataset["layout"] == "lunarseg" and src.data:
            root = str(src.data)
        data = merge({"dataset": dataset["layout"]}, entry.get("data") or {})
        if root is not None:
            data["root"] = str(root)
        return dataset, data, root

    def entries(self, spec: SweepSpec) -> tuple[list[dict[str, Any]], dict[str, Any], str | None]:
        """(manifest rows with configs, dataset description, root) of a training sweep: seed × row × recipe."""
        profile = self.src.profile
        dataset, data, root = self.data(spec)
        out = []
        seeds = dict.fromkeys(
            [*spec.seeds_for(profile), *(s for r in spec.rows for s in r.seeds.get(profile, []))]
        )
        for seed in seeds:
            for row in spec.rows:
                if seed not in row.seeds.get(profile, spec.seeds_for(profile)):
                    continue
                recipes = [row.recipe] if row.recipe else spec.recipes
                for recipe in recipes:
                    overrides = merge({"data": data}, spec.set)
                    overrides = merge(overrides, row.set)
                    overrides = merge(overrides, {"seed": seed})
                    overrides = merge(overrides, self.src.overrides)
                    try:
                        cfg = resolve(row.model, profile, recipe, overrides, self.src.experiments)
                        check_config(cfg)  # every value checked before the sweep writes anything
                    except LusegError as err:
                        raise LusegError(f"{spec.path}: row {row.label!r}: {err}") from None
                    label = row.label if len(recipes) == 1 else f"{row.label} [{cfg['recipe']}]"
                    out.append(
                        {
                            "label": label,
                            "model": row.model,
                            "recipe": cfg["recipe"],
                            "seed": seed,
                            "config": cfg,
                        }
                    )
        return out, dataset, root

    def train(self, spec: SweepSpec) -> Manifest | None:
        entries, ds, root = self.entries(spec)
        if root is None:
            hint = "--npo-root ROOT" if ds["layout"] == "npo" else "--data ROOT"
            self.notes.append(f"{spec.name}: skipped: dataset {ds.get('name')} has no folder (pass {hint})")
            return None
        # The file's `set:` and the command line's --set reach the teacher too (not a row's `set:`, which
        # names a Stage II variant); the trainer is given the same, so it finds this teacher.
        teacher_overrides = merge(spec.set, self.src.overrides)
        rows = []
        for entry in entries:
            cfg = entry.pop("config")
            rid = run_id(cfg)
            deps: tuple[str, ...] = ()
            if needs_teacher(cfg):
                teacher = stage1_config(cfg, teacher_overrides, self.src.experiments)
                tid = run_id(teacher)
                t = self.add("train", tid, spec.name, seed=entry["seed"], config=teacher)
                if rid not in t.users:
                    t.users.append(rid)
                deps = (tid,)
                entry["teacher"] = tid
            item = self.add("train", rid, spec.name, seed=entry["seed"], config=cfg, deps=deps,
                            teacher_overrides=teacher_overrides if deps else None)  # fmt: skip
            item.rows.append(f"{spec.name}: {entry['label']}")
            rows.append(ManifestRow(**entry, run_id=rid, path=f"{spec.name}/{rid}"))
        self.roots[spec.name] = {"root": root, "dataset": ds}
        return Manifest(
            **_head(spec, self.src.profile), dataset=dataset_record(ds, self.src.profile, root),
            seeds=spec.seeds_for(self.src.profile), rows=rows,
        )  # fmt: skip

    def reuse(self, spec: SweepSpec) -> Manifest:
        """A `runs_from:` sweep: the other sweep's rows, by path, plus this file's table settings."""
        source = Path(spec.runs_from)
        if not source.suffix:
            source = spec.path.parent / f"{source}.yaml"
        other = load_sweep(source)
        if not other.rows:
            raise fail(spec.path, f"runs_from {spec.runs_from!r}: that sweep trains no runs")
        entries, ds, root = self.entries(other)
        rows = []
        for entry in entries:
            rid = run_id(entry.pop("config"))
            rows.append(ManifestRow(**entry, run_id=rid, path=f"{other.name}/{rid}"))
        return Manifest(
            **_head(spec, self.src.profile), runs_from=other.name,
            dataset=dataset_record(ds, self.src.profile, root), seeds=other.seeds_for(self.src.profile),
            scenes=spec.scenes or list(ds.get("scenes") or []), rows=rows,
        )  # fmt: skip

    def bench(self, spec: SweepSpec) -> Manifest:
        profile = self.src.profile
        settings = spec.bench.get(profile)
        if settings is None:
            raise fail(spec.path, f"bench: no settings for profile {profile!r}")
        if not spec.models:
            raise fail(spec.path, "models: missing (the models to benchmark)")
        out = f"bench-{profile}.json"
        self.add("bench", out, spec.name, bench=bench_job(spec, profile, settings))
        return Manifest(
            **_head(spec, profile), models=list(spec.models), bench=dict(settings), bench_file=out,
        )  # fmt: skip


def bench_job(spec: SweepSpec, profile: str, settings: Any) -> BenchJob:
    """`settings` (the `bench:` entry of `profile`: size, batch, runs, precision, …) as a typed job."""
    settings = mapping(settings, spec.path, f"bench.{profile}")
    check_keys(settings, BENCH_KEYS, spec.path, f"bench.{profile}: ")
    s = {k: v for k, v in settings.items() if v is not None}
    precision = s.get("precision")
    if isinstance(precision, str):
        precision = precision.split(",")
    try:
        return BenchJob(
            models=tuple(spec.models), profile=profile,
            size=(int(s["size"][0]), int(s["size"][1])) if "size" in s else None,
            precisions=tuple(str(p).strip() for p in precision) if precision else None,
            **{k: int(s[k]) for k in ("batch", "runs", "warmup", "threads", "seed") if k in s},
            **{k: str(s[k]) for k in ("device", "recipe", "note") if k in s},
        )  # fmt: skip
    except (TypeError, ValueError, IndexError) as err:
        raise fail(spec.path, f"bench.{profile}: {err}") from None


def _head(spec: SweepSpec, profile: str) -> dict[str, Any]:
    """The manifest entries every sweep has (the schema is the manifest's own)."""
    return {"sweep": spec.name, "table": spec.table, "profile": profile, "file": _display_path(spec.path)}


def _display_path(path: Path) -> str:
    """A path as stable text: relative to the working folder when inside it."""
    try:
        return Path(os.path.relpath(path.resolve(), Path.cwd())).as_posix()
    except ValueError:
        return path.as_posix()


def build_plan(
    paths: Sequence[str | Path],
    profile: str = "cpu",
    *,
    data: str | None = None,
    npo_root: str | None = None,
    dataset: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    experiments: Path = EXPERIMENTS,
) -> Plan:
    """Expand sweep files into one ordered, de-duplicated plan (module docstring)."""
    planner = _Planner(_Sources(profile, experiments, data, npo_root, dataset, overrides or {}))
    manifests: dict[str, Manifest] = {}
    for path in paths:
        spec = load_sweep(path)
        if spec.name in manifests:
            raise LusegError(f"{spec.path}: sweep name {spec.name!r} given twice")
        manifest = planner.manifest(spec)
        if manifest is not None:
            manifests[spec.name] = manifest
    return Plan(profile, list(planner.items.values()), manifests, planner.roots, planner.notes)


def parse_shard(text: str | None) -> tuple[int, int]:
    """'k/n' -> (k, n) with 0 <= k < n; None -> (0, 1)."""
    if text is None:
        return 0, 1
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise LusegError(f"--shard {text!r}: expected k/n, e.g. 0/4") from None
    if n < 1 or not 0 <= k < n:
        raise LusegError(f"--shard {text!r}: need 0 <= k < n")
    return k, n


def select_shard(plan: Plan, k: int, n: int) -> list[tuple[Item, bool]]:
    """(item, owned) in plan order: items with index % n == k, plus the dependencies they need."""
    owned = {i.run_id for i in plan.items if i.index % n == k}
    needed = set(owned)
    stack = list(owned)
    while stack:
        for dep in plan.item(stack.pop()).deps:
            if dep not in needed:
                needed.add(dep)
                stack.append(dep)
    return [(i, i.run_id in owned) for i in plan.items if i.run_id in needed]
