"""The sweep file: `experiments/sweeps/*.yaml` parsed into a checked `SweepSpec`.

The schema is written at the top of `experiments/sweeps/main.yaml`. A file does exactly one of three
things: `runs:` (rows to train: model × recipe × seed), `runs_from:` (another sweep's runs, read by a
table such as per-scene) or `bench:` (`luseg bench` settings per profile, for the runtime table).
Every fault is one LusegError naming the file and the key, raised before anything is planned. Model,
recipe, dataset and bench model entries are names (`luseg.runs.check_name`), never paths: a name picks a
file inside the config folder and becomes part of a run folder's name, so a path would reach outside both.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from luseg.config import load_yaml
from luseg.errors import LusegError
from luseg.runs import check_name

TABLES = ("main", "per_scene", "npo", "ablation", "runtime", "variants")
SWEEP_KEYS = {
    "name", "table", "description", "dataset", "seeds", "recipes", "set", "runs", "runs_from",
    "scenes", "models", "bench",
}  # fmt: skip
ROW_KEYS = {"label", "model", "recipe", "set", "seeds"}


@dataclass
class Row:
    """One table row of a training sweep: a model config, optionally one recipe and a named variant."""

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
    recipes: list[str | None]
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


def fail(path: Path, msg: str) -> LusegError:
    """The error of a fault in the YAML file `path`: "<path>: <msg>"."""
    return LusegError(f"{path}: {msg}")


def mapping(value: Any, path: Path, what: str) -> dict[str, Any]:
    """`value` as a mapping (None: empty), or the error naming `what` in `path`."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise fail(path, f"{what}: expected a mapping")
    return value


def check_keys(data: dict[str, Any], known: set[str], path: Path, where: str = "") -> None:
    """Refuse keys outside `known`; `where` ("runs[2]: ") says which part of the file."""
    unknown = sorted(set(data) - known)
    if unknown:
        raise fail(path, f"{where}unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")


def _name(value: Any, path: Path, what: str) -> str:
    """`value` as a config name, or the error naming `what` in `path` (a path there is refused)."""
    try:
        return check_name(value, what)
    except LusegError as err:
        raise fail(path, str(err)) from None


def _check_names(data: dict[str, Any], path: Path) -> None:
    """The file's dataset, recipe and bench model entries are names (a row's are checked in `_row`)."""
    dataset = data.get("dataset")
    for key, value in dataset.items() if isinstance(dataset, dict) else [("", dataset)]:
        if value is not None:
            _name(value, path, f"dataset{'.' + key if key else ''}")
    for key in ("recipes", "models"):  # (their other faults are told further on)
        values = data.get(key)
        for i, value in enumerate(values if isinstance(values, list) else []):
            if value is not None:
                _name(value, path, f"{key}[{i}]")


def _check_seeds(seeds: dict[str, Any], path: Path, what: str) -> None:
    for profile, values in seeds.items():
        if not isinstance(values, list) or not values or not all(isinstance(s, int) for s in values):
            raise fail(path, f"{what}.{profile}: expected a non-empty list of integers")


def _row(raw: Any, i: int, path: Path) -> Row:
    if not isinstance(raw, dict) or "model" not in raw:
        raise fail(path, f"runs[{i}]: expected a mapping with at least `model`")
    check_keys(raw, ROW_KEYS, path, f"runs[{i}]: ")
    seeds = mapping(raw.get("seeds"), path, f"runs[{i}].seeds")
    _check_seeds(seeds, path, f"runs[{i}].seeds")
    model = _name(raw["model"], path, f"runs[{i}].model")
    recipe = raw.get("recipe")
    return Row(
        label=str(raw.get("label") or model),
        model=model,
        recipe=None if recipe is None else _name(recipe, path, f"runs[{i}].recipe"),
        set=mapping(raw.get("set"), path, f"runs[{i}].set"),
        seeds=seeds,
    )


def load_sweep(path: str | Path) -> SweepSpec:
    """Parse and check a sweep file; every fault is one LusegError naming the file and the key."""
    path = Path(path)
    data = load_yaml(path)
    check_keys(data, SWEEP_KEYS, path)
    name = str(data.get("name") or path.stem)
    if not name.replace("_", "").replace("-", "").isalnum():
        raise fail(path, f"name {name!r}: use letters, digits, '_' and '-' (it is a folder name)")
    table = data.get("table") or (name if name in TABLES else None)  # None: a sweep no table reads
    if table is not None and table not in TABLES:
        raise fail(path, f"table {table!r}: expected one of {', '.join(TABLES)}")
    seeds = mapping(data.get("seeds"), path, "seeds")
    _check_seeds(seeds, path, "seeds")
    for profile, values in seeds.items():
        if len(set(values)) != len(values):
            raise fail(path, f"seeds.{profile}: repeated seed")
    # No `recipes:` = each profile's own recipe (cpu: the `cpu` recipes, else `reference`).
    recipes = data.get("recipes") or [None]
    if not isinstance(recipes, list) or not all(isinstance(r, str | None) for r in recipes):
        raise fail(path, "recipes: expected a list of recipe names")
    _check_names(data, path)
    rows = [_row(raw, i, path) for i, raw in enumerate(data.get("runs") or [])]
    labels = [r.label for r in rows]
    if len(set(labels)) != len(labels):
        raise fail(path, "runs: two rows share a label (labels name table rows)")
    bench = mapping(data.get("bench"), path, "bench")
    runs_from = data.get("runs_from")
    if sum(bool(x) for x in (rows, runs_from, bench)) != 1:
        raise fail(
            path, "expected exactly one of `runs:` (train), `runs_from:` (reuse) or `bench:` (runtime)"
        )
    if rows and not seeds:
        raise fail(path, "seeds: missing (a list of seeds per profile)")
    return SweepSpec(
        path=path, name=name, table=table, dataset=data.get("dataset"), seeds=seeds, recipes=recipes,
        set=mapping(data.get("set"), path, "set"), rows=rows, runs_from=runs_from,
        scenes=list(data.get("scenes") or []), models=list(data.get("models") or []), bench=bench,
    )  # fmt: skip
