"""Sweeps: expand `experiments/sweeps/*.yaml` into runs and train them (DESIGN §3.6-3.7, tooling spec §5.2, §6.2).

`luseg sweep SWEEP.yaml [SWEEP.yaml …] [--profile P] [--shard k/n] [--dry-run] [--runs-root runs]
[--data ROOT] [--npo-root ROOT] [--dataset NAME] [--set KEY=VALUE …] [--device D] [--data-commands]`

A sweep file (schema at the top of each file in `experiments/sweeps/`) lists rows (`label`, `model`,
optional `recipe` and `set:` overrides); every row × recipe × seed of the chosen profile is one run,
resolved by `luseg.config.resolve` and stored at `<runs-root>/<sweep>/<run_id>/` (`luseg.runs.run_id`,
the hash of the resolved config). The plan over all given files:

- **One training per run id.** A run listed by several sweeps (the ablation's LuSeg row is the main
  table's LuSeg) is trained once, in the folder of its first listing; the other folders get a relative
  symbolic link to it. A finished run with the same id anywhere under the runs root (same data root in
  its config.yaml) is linked instead of retrained, so sweeps may run in any order.
- **Stage I before Stage II.** A run whose model needs a teacher (`luseg.training.trainer.needs_teacher`) depends
  on the Stage I run `luseg.training.trainer.stage1_config` derives from it; that run is planned right before its
  first user, in the same folder (where `luseg.training.trainer.train` looks for it), and shared by every Stage II
  run with the same teacher config (λ = 0, contrast source, … of one seed share one teacher).
- **Skip, resume, continue.** A run with DONE is skipped; a started one is resumed by the trainer (from
  checkpoints/last.pt); a failing run is reported and the sweep goes on; runs whose teacher failed are
  skipped; all failures are listed at the end and the exit code is 1.
- **One process per run.** A run whose folder another process holds (another shard, or the same
  shard launched twice: `luseg.runs.run_lock`) is skipped with a line naming that process, and the
  sweep comes back to it at the end, waits until it is free, then finds it DONE or resumes it; so
  two launches of the same sweep train every run once.
- **Shards.** `--shard k/n` owns the plan items with index % n == k. A missing dependency (a Stage I
  teacher owned by another shard) is trained by every shard that needs it, so shards never wait for each
  other; the copies have one config and one run id, and merging the runs folders (`cp -r`, `rsync`)
  keeps one of them. The union of the shards is the whole plan, and no item is owned twice.
- `per_scene`-style files (`runs_from:`) train nothing: they name another sweep's runs for a table.
  `runtime`-style files (`bench:`) run `luseg bench` once per profile into `<runs-root>/runtime/`.

Each sweep folder gets a manifest `sweep-<profile>.json` (rows, labels, seeds, run ids, the dataset and
its generator meta): the report reads it to label rows. It holds no timestamps or host names, so every
shard writes the same bytes. Run ids hash the config, not the data, so a runs folder holds one dataset:
a manifest naming another dataset (name, layout, generator meta or folder) is refused.

The data must exist: a missing dataset folder is an error that prints the `luseg simulate` command; the
sweep never generates data. `--data-commands` prints those commands, one per line, for `nox -s
reproduce_tables` to run first. The file's `set:` and the command line's `--set` also reach the Stage I
teachers; a row's `set:` (a Stage II variant such as λ = 0) does not.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from luseg.config import EXPERIMENTS, load_yaml, merge, parse_overrides, resolve
from luseg.config_schema import check_config
from luseg.errors import LusegError
from luseg.runs import Run, RunBusy, finished_copy, read_json, run_id, wait_for_run, write_json

SCHEMA = "luseg.experiment.sweep/1"
TABLES = ("main", "per_scene", "npo", "ablation", "runtime")
SWEEP_KEYS = {
    "name", "table", "description", "dataset", "seeds", "recipes", "set", "runs", "runs_from",
    "scenes", "models", "bench",
}  # fmt: skip
ROW_KEYS = {"label", "model", "recipe", "set", "seeds"}
DATASET_KEYS = {"name", "release", "layout", "description", "scenes", "profiles"}
# Files in a dataset root that may hold the generator's dataset-level description (first found wins).
# `luseg simulate` writes simulate.json (data_tools/sim/simulate.py): deterministic, no timestamps.
META_FILES = ("simulate.json", "meta/dataset.json", "dataset.json")

BenchRunner = Callable[[list[str]], int]


# --- specs -------------------------------------------------------------------------------------------


@dataclass
class Row:
    label: str
    model: str
    recipe: str | None
    set: dict[str, Any]
    seeds: dict[str, list[int]] = field(default_factory=dict)  # per-profile seeds of this row only


@dataclass
class SweepSpec:
    """One parsed sweep file (see the schema at the top of experiments/sweeps/main.yaml)."""

    path: Path
    name: str
    table: str | None
    dataset: str | dict[str, str] | None
    seeds: dict[str, list[int]]
    recipes: list[str]
    set: dict[str, Any]
    rows: list[Row]
    runs_from: str | None = None
    scenes: list[str] = field(default_factory=list)
    models: list[str] = field(default_factory=list)
    bench: dict[str, dict[str, Any]] = field(default_factory=dict)

    def seeds_for(self, profile: str) -> list[int]:
        if profile not in self.seeds:
            raise LusegError(f"{self.path}: no seeds for profile {profile!r} (has: {', '.join(self.seeds)})")
        return self.seeds[profile]

    def dataset_for(self, profile: str) -> str | None:
        if isinstance(self.dataset, dict):
            if profile not in self.dataset:
                raise LusegError(f"{self.path}: dataset: no entry for profile {profile!r}")
            return self.dataset[profile]
        return self.dataset


def _fail(path: Path, msg: str) -> LusegError:
    return LusegError(f"{path}: {msg}")


def _mapping(value: Any, path: Path, what: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _fail(path, f"{what}: expected a mapping")
    return value


def load_sweep(path: str | Path) -> SweepSpec:
    """Parse and check a sweep file; every fault is one LusegError naming the file and the key."""
    path = Path(path)
    data = load_yaml(path)
    unknown = sorted(set(data) - SWEEP_KEYS)
    if unknown:
        raise _fail(path, f"unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(SWEEP_KEYS))})")
    name = str(data.get("name") or path.stem)
    if not name.replace("_", "").replace("-", "").isalnum():
        raise _fail(path, f"name {name!r}: use letters, digits, '_' and '-' (it is a folder name)")
    table = data.get("table") or (name if name in TABLES else None)  # None: a sweep no table reads
    if table is not None and table not in TABLES:
        raise _fail(path, f"table {table!r}: expected one of {', '.join(TABLES)}")
    seeds = _mapping(data.get("seeds"), path, "seeds")
    for profile, values in seeds.items():
        if not isinstance(values, list) or not values or not all(isinstance(s, int) for s in values):
            raise _fail(path, f"seeds.{profile}: expected a non-empty list of integers")
        if len(set(values)) != len(values):
            raise _fail(path, f"seeds.{profile}: repeated seed")
    # No `recipes:` = each profile's own recipe (cpu: the `cpu` recipes, else `reference`).
    recipes = data.get("recipes") or [None]
    if not isinstance(recipes, list) or not all(isinstance(r, str | None) for r in recipes):
        raise _fail(path, "recipes: expected a list of recipe names")
    rows = []
    for i, raw in enumerate(data.get("runs") or []):
        if not isinstance(raw, dict) or "model" not in raw:
            raise _fail(path, f"runs[{i}]: expected a mapping with at least `model`")
        bad = sorted(set(raw) - ROW_KEYS)
        if bad:
            raise _fail(
                path, f"runs[{i}]: unknown key(s) {', '.join(bad)} (known: {', '.join(sorted(ROW_KEYS))})"
            )
        label = str(raw.get("label") or raw["model"])
        row_seeds = _mapping(raw.get("seeds"), path, f"runs[{i}].seeds")
        for profile, values in row_seeds.items():
            if not isinstance(values, list) or not values or not all(isinstance(s, int) for s in values):
                raise _fail(path, f"runs[{i}].seeds.{profile}: expected a non-empty list of integers")
        set_ = _mapping(raw.get("set"), path, f"runs[{i}].set")
        rows.append(Row(label, str(raw["model"]), raw.get("recipe"), set_, row_seeds))
    labels = [r.label for r in rows]
    if len(set(labels)) != len(labels):
        raise _fail(path, "runs: two rows share a label (labels name table rows)")
    bench = _mapping(data.get("bench"), path, "bench")
    runs_from = data.get("runs_from")
    kinds = sum(bool(x) for x in (rows, runs_from, bench))
    if kinds != 1:
        raise _fail(
            path, "expected exactly one of `runs:` (train), `runs_from:` (reuse) or `bench:` (runtime)"
        )
    if rows and not seeds:
        raise _fail(path, "seeds: missing (a list of seeds per profile)")
    return SweepSpec(
        path=path, name=name, table=table, dataset=data.get("dataset"), seeds=seeds, recipes=recipes,
        set=_mapping(data.get("set"), path, "set"), rows=rows, runs_from=runs_from,
        scenes=list(data.get("scenes") or []), models=list(data.get("models") or []), bench=bench,
    )  # fmt: skip


def load_dataset(name: str, experiments: Path = EXPERIMENTS) -> dict[str, Any]:
    """`experiments/datasets/<name>.yaml`, checked (schema at the top of those files)."""
    path = experiments / "datasets" / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in (experiments / "datasets").glob("*.yaml"))
        raise LusegError(f"no dataset description {path} (known: {', '.join(known) or 'none'})")
    data = load_yaml(path)
    unknown = sorted(set(data) - DATASET_KEYS)
    if unknown:
        raise _fail(path, f"unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(DATASET_KEYS))})")
    if data.get("layout") not in ("lunarseg", "npo"):
        raise _fail(path, "layout: expected lunarseg or npo")
    if data.get("release") not in ("simulated", "real"):
        raise _fail(path, "release: expected simulated or real")
    data["key"] = name
    data["file"] = path
    return data


def dataset_profile(dataset: Mapping[str, Any], profile: str) -> dict[str, Any]:
    profiles = dataset.get("profiles") or {}
    if profile not in profiles:
        raise _fail(dataset["file"], f"profiles: no entry for profile {profile!r}")
    return dict(profiles[profile] or {})


def simulate_command(dataset: Mapping[str, Any], profile: str, root: str | None = None) -> list[str]:
    """The `luseg simulate` argv that generates `dataset` for `profile` (nox reproduce_tables uses it)."""
    entry = dataset_profile(dataset, profile)
    args = entry.get("simulate")
    if not args:
        raise _fail(dataset["file"], f"profiles.{profile}: no `simulate:` block (not a simulated dataset)")
    argv = ["luseg", "simulate", "--out", str(root or entry.get("root"))]
    for key, value in args.items():
        argv += [f"--{str(key).replace('_', '-')}", str(value)]
    return argv


def dataset_meta(root: str | Path) -> tuple[dict[str, Any] | None, str | None]:
    """The dataset-level description a generator left in `root` (scalar entries only), and its file."""
    for rel in META_FILES:
        path = Path(root) / rel
        if path.is_file():
            try:
                data = read_json(path)
            except LusegError:
                continue
            if isinstance(data, dict):
                small = {k: v for k, v in data.items() if _small(v)}
                return dict(sorted(small.items())), rel
    return None, None


def _small(value: Any) -> bool:
    if isinstance(value, str | int | float | bool) or value is None:
        return True
    if isinstance(value, list):
        return len(value) <= 8 and all(isinstance(v, str | int | float) for v in value)
    if isinstance(value, dict):
        return len(value) <= 8 and all(isinstance(v, str | int | float | bool) for v in value.values())
    return False


# --- the plan ----------------------------------------------------------------------------------------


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
    teacher_overrides: dict[str, Any] | None = None  # what luseg.training.trainer.stage1_config is given
    bench_args: list[str] | None = None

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
    manifests: dict[str, dict[str, Any]]  # sweep folder -> manifest
    roots: dict[str, dict[str, Any]]  # sweep folder -> {"root", "dataset"} (for the missing-data check)
    notes: list[str]

    def item(self, rid: str) -> Item:
        return next(i for i in self.items if i.run_id == rid)


class _Builder:
    def __init__(self, profile: str) -> None:
        self.profile = profile
        self.items: dict[str, Item] = {}

    def add(self, kind: str, rid: str, folder: str, **kw: Any) -> Item:
        item = self.items.get(rid)
        if item is None:
            item = Item(len(self.items), kind, rid, folder, **kw)
            self.items[rid] = item
        elif folder != item.folder and folder not in item.links:
            item.links.append(folder)
        return item


def _data_overrides(spec: SweepSpec, profile: str, args: Mapping[str, Any], experiments: Path):
    """(dataset description, data overrides, root) of a sweep under `profile` and the CLI roots."""
    key = spec.dataset_for(profile)
    if key is None:
        raise _fail(spec.path, "dataset: missing (a file stem in experiments/datasets/)")
    dataset = load_dataset(key, experiments)
    if dataset["layout"] == "lunarseg" and args.get("dataset"):
        dataset = load_dataset(args["dataset"], experiments)
    entry = dataset_profile(dataset, profile)
    root = entry.get("root")
    if dataset["layout"] == "npo" and args.get("npo_root"):
        root = str(args["npo_root"])
    if dataset["layout"] == "lunarseg" and args.get("data"):
        root = str(args["data"])
    data = merge({"dataset": dataset["layout"]}, entry.get("data") or {})
    if root is not None:
        data["root"] = str(root)
    return dataset, data, root


def _dataset_record(dataset: Mapping[str, Any], profile: str, root: str | None) -> dict[str, Any]:
    entry = dataset_profile(dataset, profile)
    meta, meta_file = dataset_meta(root) if root else (None, None)
    return {
        "key": dataset["key"],
        "name": dataset.get("name") or dataset["key"],
        "release": dataset["release"],
        "layout": dataset["layout"],
        "root": root,
        "scenes": list(dataset.get("scenes") or []),
        "simulate": dict(entry.get("simulate") or {}) or None,
        "meta": meta,
        "meta_file": meta_file,
    }


def _entries(spec: SweepSpec, profile: str, args: Mapping[str, Any], experiments: Path):
    """(manifest rows with configs, dataset description, root) of a training sweep: seed × row × recipe."""
    dataset, data, root = _data_overrides(spec, profile, args, experiments)
    out = []
    seeds = list(
        dict.fromkeys([*spec.seeds_for(profile), *(s for r in spec.rows for s in r.seeds.get(profile, []))])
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
                overrides = merge(overrides, args.get("overrides") or {})
                try:
                    cfg = resolve(row.model, profile, recipe, overrides, experiments)
                    check_config(cfg)  # every value checked before the sweep writes anything
                except LusegError as err:
                    raise LusegError(f"{spec.path}: row {row.label!r}: {err}") from None
                label = row.label if len(recipes) == 1 else f"{row.label} [{cfg['recipe']}]"
                out.append(
                    {"label": label, "model": row.model, "recipe": cfg["recipe"], "seed": seed, "config": cfg}
                )
    return out, dataset, root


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
    from luseg.training.trainer import needs_teacher, stage1_config

    args = {"data": data, "npo_root": npo_root, "dataset": dataset, "overrides": overrides}
    b = _Builder(profile)
    manifests: dict[str, dict[str, Any]] = {}
    roots: dict[str, dict[str, Any]] = {}
    notes: list[str] = []
    for path in paths:
        spec = load_sweep(path)
        if spec.name in manifests:
            raise LusegError(f"{spec.path}: sweep name {spec.name!r} given twice")
        if spec.bench:
            manifests[spec.name] = _bench_manifest(spec, profile, b, args)
            continue
        if spec.runs_from:
            manifests[spec.name] = _reuse_manifest(spec, profile, args, experiments)
            continue
        entries, ds, root = _entries(spec, profile, args, experiments)
        if root is None:
            hint = "--npo-root ROOT" if ds["layout"] == "npo" else "--data ROOT"
            notes.append(f"{spec.name}: skipped: dataset {ds.get('name')} has no folder (pass {hint})")
            continue
        rows = []
        for entry in entries:
            cfg = entry.pop("config")
            rid = run_id(cfg)
            deps: tuple[str, ...] = ()
            # The file's `set:` and the command line's --set reach the teacher too (not a row's `set:`,
            # which names a Stage II variant); the trainer is given the same, so it finds this teacher.
            teacher_overrides = merge(spec.set, overrides or {})
            if needs_teacher(cfg):
                teacher = stage1_config(cfg, teacher_overrides, experiments)
                tid = run_id(teacher)
                t = b.add("train", tid, spec.name, seed=entry["seed"], config=teacher)
                if rid not in t.users:
                    t.users.append(rid)
                deps = (tid,)
                entry["teacher"] = tid
            item = b.add("train", rid, spec.name, seed=entry["seed"], config=cfg, deps=deps,
                          teacher_overrides=teacher_overrides if deps else None)  # fmt: skip
            item.rows.append(f"{spec.name}: {entry['label']}")
            rows.append({**entry, "run_id": rid, "path": f"{spec.name}/{rid}"})
        roots[spec.name] = {"root": root, "dataset": ds}
        manifests[spec.name] = {
            "schema": SCHEMA, "sweep": spec.name, "table": spec.table, "profile": profile,
            "file": _display_path(spec.path), "dataset": _dataset_record(ds, profile, root),
            "seeds": spec.seeds_for(profile), "rows": rows,
        }  # fmt: skip
    return Plan(profile, list(b.items.values()), manifests, roots, notes)


def _reuse_manifest(
    spec: SweepSpec, profile: str, args: Mapping[str, Any], experiments: Path
) -> dict[str, Any]:
    """A `runs_from:` sweep: the other sweep's rows, by path, plus this file's table settings."""
    source = Path(spec.runs_from)
    if not source.suffix:
        source = spec.path.parent / f"{source}.yaml"
    other = load_sweep(source)
    if not other.rows:
        raise _fail(spec.path, f"runs_from {spec.runs_from!r}: that sweep trains no runs")
    entries, ds, root = _entries(other, profile, args, experiments)
    rows = []
    for entry in entries:
        rid = run_id(entry.pop("config"))
        rows.append({**entry, "run_id": rid, "path": f"{other.name}/{rid}"})
    return {
        "schema": SCHEMA, "sweep": spec.name, "table": spec.table, "profile": profile,
        "file": _display_path(spec.path), "runs_from": other.name,
        "dataset": _dataset_record(ds, profile, root), "seeds": other.seeds_for(profile),
        "scenes": spec.scenes or list(ds.get("scenes") or []), "rows": rows,
    }  # fmt: skip


def _bench_manifest(spec: SweepSpec, profile: str, b: _Builder, args: Mapping[str, Any]) -> dict[str, Any]:
    settings = spec.bench.get(profile)
    if settings is None:
        raise _fail(spec.path, f"bench: no settings for profile {profile!r}")
    models = spec.models
    if not models:
        raise _fail(spec.path, "models: missing (the models to benchmark)")
    out = f"bench-{profile}.json"
    size = settings.get("size")
    bench_args = ["--model", ",".join(models), "--profile", profile]
    if size:
        bench_args += ["--size", f"{int(size[0])}x{int(size[1])}"]
    for (
        key,
        value,
    ) in settings.items():  # batch, runs, precision, device, warmup, threads: as luseg bench takes them
        if key != "size" and value is not None:
            text = ",".join(map(str, value)) if isinstance(value, list) else str(value)
            bench_args += [f"--{str(key).replace('_', '-')}", text]
    b.add("bench", out, spec.name, bench_args=bench_args)
    return {
        "schema": SCHEMA, "sweep": spec.name, "table": spec.table, "profile": profile,
        "file": _display_path(spec.path), "models": models, "bench": dict(settings), "bench_file": out,
    }  # fmt: skip


def _display_path(path: Path) -> str:
    """A path as stable text: relative to the working folder when inside it."""
    try:
        return Path(os.path.relpath(path.resolve(), Path.cwd())).as_posix()
    except ValueError:
        return path.as_posix()


# --- status, shards ----------------------------------------------------------------------------------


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


def _same_data(path: Path, root: str | None) -> bool:
    """Whether the run at `path` was trained on the data folder `root` (its config.yaml data.root)."""
    try:
        stored = (Run(path).read_config().get("data") or {}).get("root")
    except LusegError:
        return False
    if root is None or stored is None:
        return stored == root
    return Path(stored).resolve() == Path(root).resolve()


def find_done(item: Item, runs_root: Path) -> Path | None:
    """A finished copy of `item`: its own folder, a linked one, or any `<runs-root>/*/<run_id>` on the same data."""
    if item.kind == "bench":
        path = runs_root / item.folder / item.run_id
        return path if path.is_file() else None
    root = ((item.config or {}).get("data") or {}).get("root")
    return finished_copy(runs_root, item.run_id, [item.folder, *item.links], lambda p: _same_data(p, root))


def status(item: Item, runs_root: Path) -> str:
    """done | partial (started, no DONE: the trainer resumes it) | new."""
    if find_done(item, runs_root) is not None:
        return "done"
    home = runs_root / item.folder / item.run_id
    if item.kind == "train" and (Run(home).config.is_file() or Run(home).last.is_file()):
        return "partial"
    return "new"


def _link(target: Path, link: Path) -> None:
    """A relative symbolic link `link` -> `target` (nothing to do when `link` exists)."""
    if link.exists() or link.is_symlink() or target.absolute() == link.absolute():
        return
    link.parent.mkdir(parents=True, exist_ok=True)
    os.symlink(os.path.relpath(target.resolve(), link.parent.resolve()), link, target_is_directory=True)


def _materialise(item: Item, runs_root: Path, folders: Sequence[str]) -> Path | None:
    """Link a finished copy of `item` into each of `folders`; returns the finished copy (or None)."""
    done = find_done(item, runs_root)
    if done is not None and item.kind == "train":
        for folder in folders:
            _link(done, runs_root / folder / item.run_id)
    return done


# --- executing ---------------------------------------------------------------------------------------


@dataclass
class Outcome:
    done: list[str] = field(default_factory=list)
    trained: list[str] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    incomplete: list[str] = field(default_factory=list)


def _duration(seconds: float) -> str:
    seconds = round(seconds)
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def _default_bench(argv: list[str]) -> int:
    from luseg.cli import main

    return main(["bench", *argv])


def missing_data(plan: Plan, todo: Sequence[Item] | None = None) -> list[tuple[str, Mapping[str, Any], str]]:
    """(sweep folder, dataset description, root) of each missing dataset folder that `todo` (all items) needs."""
    todo = plan.items if todo is None else todo
    needed = {item.folder for item in todo if item.kind == "train"}
    for item in todo:
        needed.update(item.links)
    out = []
    for folder in sorted(needed & set(plan.roots)):
        root, ds = plan.roots[folder]["root"], plan.roots[folder]["dataset"]
        if not Path(root).is_dir():
            out.append((folder, ds, root))
    return out


def data_commands(plan: Plan) -> list[list[str]]:
    """The `luseg simulate` argv of every missing simulated dataset the plan needs (each folder once)."""
    commands: dict[str, list[str]] = {}
    for _folder, ds, root in missing_data(plan):
        if ds["release"] == "simulated" and dataset_profile(ds, plan.profile).get("simulate"):
            commands.setdefault(str(root), simulate_command(ds, plan.profile, root))
    return list(commands.values())


def check_data(plan: Plan, todo: Sequence[Item]) -> None:
    """Raise one clear error when a dataset folder that a run to train needs is missing."""
    for folder, ds, root in missing_data(plan, todo):
        what = f"dataset folder {root} ({ds.get('name')}, sweep {folder}) is missing"
        if ds["release"] == "simulated" and dataset_profile(ds, plan.profile).get("simulate"):
            cmd = " ".join(shlex.quote(a) for a in simulate_command(ds, plan.profile, root))
            raise LusegError(f"{what}: run `{cmd}` first")
        flag = "--npo-root" if ds["layout"] == "npo" else "--data"
        raise LusegError(f"{what}: pass {flag} ROOT")


def write_manifests(plan: Plan, runs_root: Path) -> None:
    """Write `<runs-root>/<sweep>/sweep-<profile>.json`; refuse to mix two datasets in one folder."""
    for folder, manifest in plan.manifests.items():
        path = runs_root / folder / f"sweep-{plan.profile}.json"
        if path.is_file() and "dataset" in manifest:
            old = read_json(path).get("dataset") or {}
            new = manifest["dataset"]
            if new.get("meta") is None and old.get("root") == new.get("root"):
                new.update(meta=old.get("meta"), meta_file=old.get("meta_file"))  # data folder gone since
            # The generator's meta identifies a simulated dataset wherever it lies; else its folder does.
            same = ("meta",) if old.get("meta") and new.get("meta") else ("root",)
            if any(old.get(k) != new.get(k) for k in ("name", "layout", *same)):
                raise LusegError(
                    f"{path}: these runs were made on {old.get('name')} ({old.get('root')}, meta {old.get('meta')}); "
                    f"now {new.get('name')} ({new.get('root')}, meta {new.get('meta')}). Run ids do not hash the "
                    "data, so use another --runs-root for another dataset"
                )
        write_json(path, manifest)


def execute(
    plan: Plan,
    runs_root: str | Path,
    shard: tuple[int, int] = (0, 1),
    *,
    device: str | None = None,
    experiments: Path = EXPERIMENTS,
    bench: BenchRunner | None = None,
    out=None,
    skip_bench: bool = False,
) -> Outcome:
    """Run the shard's items in plan order (module docstring). Returns what happened to each."""
    from luseg.training.trainer import train

    out = out or sys.stdout
    runs_root = Path(runs_root)
    bench = bench or _default_bench
    selection = [(i, o) for i, o in select_shard(plan, *shard) if not (skip_bench and i.kind == "bench")]
    todo = [item for item, _ in selection if status(item, runs_root) != "done"]
    left = {item.run_id for item in todo}  # for the ETA: items still to train or bench
    check_data(plan, todo)
    write_manifests(plan, runs_root)
    result = Outcome()
    failed: set[str] = set()
    start = time.perf_counter()
    spent: list[float] = []
    total = len(selection)
    queue = [(k, item, owned) for k, (item, owned) in enumerate(selection, 1)]
    busy: list[tuple[int, Item, bool, Path]] = []  # held by another process: come back at the end
    while queue or busy:
        if not queue:
            k, item, owned, held = busy.pop(0)
            print(f"[{k}/{total}] {item.name}: waiting for {held} (in use by another process)",
                  file=out, flush=True)  # fmt: skip
            wait_for_run(held)
            queue.append((k, item, owned))
        k, item, owned = queue.pop(0)
        head = f"[{k}/{total}] {item.name} ({item.label}{'' if item.seed is None else f', seed {item.seed}'})"
        if not owned:
            head += " [dependency of this shard]"
        if _materialise(item, runs_root, [item.folder, *item.links]) is not None:
            left.discard(item.run_id)
            result.done.append(item.name)
            print(f"{head}: done, skipped", file=out, flush=True)
            continue
        bad = [d for d in item.deps if d in failed]
        if bad:
            left.discard(item.run_id)
            failed.add(item.run_id)
            result.failed.append((item.name, f"skipped: its teacher {bad[0]} failed"))
            print(f"{head}: skipped (teacher {bad[0]} failed)", file=out, flush=True)
            continue
        eta = _duration(sum(spent) / len(spent) * len(left)) if spent else "n/a"
        left.discard(item.run_id)
        what = (
            "benchmarking" if item.kind == "bench" else status(item, runs_root).replace("partial", "resuming")
        )
        print(
            f"{head}: {what.replace('new', 'training')} (elapsed {_duration(time.perf_counter() - start)}, ETA {eta})",
            file=out,
            flush=True,
        )
        t0 = time.perf_counter()
        try:
            if item.kind == "bench":
                _run_bench(item, runs_root, bench, device)
            else:
                for dep in item.deps:  # the teacher must sit beside its Stage II run (luseg.training.trainer)
                    _materialise(plan.item(dep), runs_root, [item.folder])
                train(
                    item.config, runs_root / item.folder / item.run_id, device=device, experiments=experiments,
                    teacher_overrides=item.teacher_overrides,
                )  # fmt: skip
        except KeyboardInterrupt:
            print(f"{head}: interrupted", file=out, flush=True)
            raise
        except RunBusy as err:  # another shard (or a second launch of this one) is on it
            busy.append((k, item, owned, err.path))
            print(f"{head}: skipped for now: {err}; coming back to it", file=out, flush=True)
            continue
        except Exception as err:  # one run's failure must not stop the sweep
            failed.add(item.run_id)
            message = f"{type(err).__name__}: {err}" if not isinstance(err, LusegError) else str(err)
            result.failed.append((item.name, message))
            traceback.print_exc(file=sys.stderr)
            print(
                f"{head}: FAILED ({message.splitlines()[0] if message else type(err).__name__})",
                file=out,
                flush=True,
            )
            spent.append(time.perf_counter() - t0)
            continue
        spent.append(time.perf_counter() - t0)
        if _materialise(item, runs_root, [item.folder, *item.links]) is None:
            result.incomplete.append(item.name)
            print(f"{head}: stopped before DONE (rerun to continue)", file=out, flush=True)
        else:
            result.trained.append(item.name)
            print(f"{head}: done in {_duration(spent[-1])}", file=out, flush=True)
    return result


def _run_bench(item: Item, runs_root: Path, bench: BenchRunner, device: str | None = None) -> None:
    path = runs_root / item.folder / item.run_id
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial")
    tmp.unlink(missing_ok=True)
    args = list(item.bench_args or [])
    if device and "--device" not in args:
        args += ["--device", device.split(":")[0]]  # luseg bench takes cpu or cuda
    try:
        rc = bench([*args, "--json", str(tmp)])
    except SystemExit as err:  # argparse inside `luseg bench`
        rc = err.code if isinstance(err.code, int) else 2
    if rc not in (0, None) or not tmp.is_file():
        tmp.unlink(missing_ok=True)
        raise LusegError(f"luseg bench {' '.join(args)} exited with code {rc} and wrote no JSON")
    os.replace(tmp, path)


# --- printing ----------------------------------------------------------------------------------------


def format_plan(plan: Plan, runs_root: Path, shard: tuple[int, int] = (0, 1)) -> str:
    """The dry-run listing: one line per item (index, status, folder/run id, label, seed, notes)."""
    selection = select_shard(plan, *shard)
    states = {item.run_id: status(item, runs_root) for item, _ in selection}
    counts = {s: sum(1 for v in states.values() if v == s) for s in ("done", "partial", "new")}
    k, n = shard
    head = f"plan: profile {plan.profile}, {len(plan.items)} items"
    if n > 1:
        head += f", shard {k}/{n}: {len(selection)} items ({sum(o for _, o in selection)} owned)"
    head += f" — {counts['done']} done, {counts['partial']} partial, {counts['new']} new"
    lines = [head]
    width = max((len(i.name) for i, _ in selection), default=0)
    for item, owned in selection:
        notes = []
        if item.deps:
            notes.append("after " + ", ".join(item.deps))
        if item.users:
            notes.append(f"teacher of {len(item.users)} run{'s' if len(item.users) > 1 else ''}")
        if item.links:
            notes.append("also in " + ", ".join(item.links))
        if not owned:
            notes.append("dependency")
        seed = "" if item.seed is None else f"seed {item.seed}"
        lines.append(
            f"  {item.index:3d}  {states[item.run_id]:7s}  {item.name:{width}s}  {item.label}"
            f"{'  ' + seed if seed else ''}{'  (' + '; '.join(notes) + ')' if notes else ''}"
        )
    for folder, manifest in plan.manifests.items():
        if manifest.get("runs_from"):
            done = sum(1 for r in manifest["rows"] if (runs_root / r["path"] / "DONE").is_file())
            lines.append(
                f"  {folder}: reuses {len(manifest['rows'])} runs of {manifest['runs_from']} ({done} done)"
            )
    lines += [f"  {note}" for note in plan.notes]
    return "\n".join(lines)


def _summary(result: Outcome, out) -> int:
    print(
        f"sweep: {len(result.trained)} run now, {len(result.done)} already done, "
        f"{len(result.incomplete)} incomplete, {len(result.failed)} failed",
        file=out,
    )
    for name in result.incomplete:
        print(f"  incomplete: {name} (rerun the same command to continue)", file=out)
    if result.failed:
        print(f"{len(result.failed)} run(s) failed:", file=out)
        for name, message in result.failed:
            print(f"  {name}: {message.splitlines()[0] if message else ''}", file=out)
        return 1
    return 0


# --- command line ------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sweeps", nargs="+", type=Path, metavar="SWEEP.yaml", help="sweep files, in order")
    p.add_argument("--profile", default="cpu", help="smoke | cpu | paper (default: cpu)")
    p.add_argument("--shard", default=None, metavar="k/n", help="run the items with index %% n == k")
    p.add_argument(
        "--dry-run", action="store_true", help="print the plan (run ids, done/partial/new), train nothing"
    )
    p.add_argument(
        "--data-commands", action="store_true",
        help="print the `luseg simulate` command of each missing simulated dataset, one per line, and exit",
    )  # fmt: skip
    p.add_argument("--runs-root", type=Path, default=Path("runs"), help="runs folder (default: runs)")
    p.add_argument(
        "--data", default=None, help="root of the LunarSeg-layout dataset (default: the dataset YAML's)"
    )
    p.add_argument(
        "--npo-root", default=None, help="root of the NPO dataset (the npo sweep runs only with it)"
    )
    p.add_argument(
        "--dataset", default=None, help="dataset description for LunarSeg-layout sweeps, e.g. lunarseg"
    )
    p.add_argument("--set", dest="overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="overrides for every run (they change the run ids)")  # fmt: skip
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: a GPU if there is one)")
    p.add_argument(
        "--experiments", type=Path, default=EXPERIMENTS, help="config folder (default: experiments/)"
    )
    p.add_argument("--no-bench", action="store_true", help="train only: leave the benchmark items for later")


def run_sweep(args: argparse.Namespace, out=None, bench: BenchRunner | None = None) -> int:
    out = out or sys.stdout
    plan = build_plan(
        args.sweeps, args.profile, data=args.data, npo_root=args.npo_root, dataset=args.dataset,
        overrides=parse_overrides(args.overrides), experiments=args.experiments,
    )  # fmt: skip
    shard = parse_shard(args.shard)
    if getattr(args, "data_commands", False):
        for argv in data_commands(plan):
            print(" ".join(shlex.quote(a) for a in argv), file=out)
        return 0
    if args.dry_run:
        print(format_plan(plan, args.runs_root, shard), file=out)
        return 0
    for note in plan.notes:
        print(note, file=out)
    result = execute(
        plan, args.runs_root, shard, device=args.device, experiments=args.experiments, bench=bench, out=out,
        skip_bench=getattr(args, "no_bench", False),
    )  # fmt: skip
    return _summary(result, out)


def _cmd_sweep(args: argparse.Namespace) -> int:
    return run_sweep(args)


def register(commands) -> None:
    add_arguments(
        commands.add("sweep", _cmd_sweep, "train the runs of sweep files (skips finished, resumes started)")
    )


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m luseg.experiment.sweep …` = `luseg sweep …`."""
    from luseg.cli import module_main

    return module_main("sweep", argv)


if __name__ == "__main__":
    sys.exit(main())
