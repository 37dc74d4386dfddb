"""Dataset descriptions: `experiments/datasets/*.yaml`, and how a missing simulated dataset is made.

A description names a dataset (`name`, `release: simulated | real`, `layout: lunarseg | npo`, scene
tags) and gives per profile its folder, extra `data.*` settings and, for a simulated dataset, the
simulator's arguments (`simulate:`, the flags of `luseg simulate`; schema at the top of
`experiments/datasets/lunarseg_sim.yaml`). The sweep never generates data: a missing folder is an
error that prints the `luseg simulate` line (`simulate_hint`); `luseg reproduce` generates it first
(`generate`), calling the simulator of `data_tools` as a plug-in (`luseg` never imports `data_tools`
directly: docs/architecture.md).

A simulated dataset is complete or it is not there: the simulator lists its files in a manifest
before the first frame and writes simulate.json after the last one (`dataset_state`). A folder with the
manifest and no simulate.json is being written or was cut short: no sweep trains on it, and
`ensure_dataset` (what `luseg reproduce` calls) makes it again, under the folder's lock
(`luseg.sweep.locks.dataset_lock`), so a second caller waits and then finds it ready.

Run ids hash the config, not the data, so a sweep manifest records the dataset (`dataset_record`) with
the description the generator left in its folder (`dataset_meta`). For the same reason `luseg reproduce`
refuses a finished folder whose recorded arguments differ from those the YAML now asks for
(`check_made_as_asked`): a dataset made by an older YAML is never trained on as if it were the current one.
"""

from __future__ import annotations

import inspect
import shlex
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from luseg.config import EXPERIMENTS, load_yaml
from luseg.data.files import SIM_DONE, SIM_MANIFEST, simulation_incomplete  # noqa: F401 (re-exported)
from luseg.data.size import parse_size
from luseg.errors import LusegError
from luseg.plugins import import_optional
from luseg.runs import read_json
from luseg.sweep.locks import dataset_lock, lock_or_wait
from luseg.sweep.spec import check_keys, fail

DATASET_KEYS = {"name", "release", "layout", "description", "scenes", "profiles"}
# Files in a dataset root that may hold the generator's dataset-level description (first found wins).
# `luseg simulate` writes simulate.json (data_tools/sim/simulate.py): deterministic, no timestamps.
META_FILES = ("simulate.json", "meta/dataset.json", "dataset.json")
SIMULATOR = "data_tools.sim.simulate"
# `simulate:` keys are `luseg simulate` flags; these are spelled differently as simulate() parameters.
SIMULATE_PARAMETERS = {"scenes": "scene_list", "clearance_m": "clearance"}


def load_dataset(name: str, experiments: Path = EXPERIMENTS) -> dict[str, Any]:
    """`experiments/datasets/<name>.yaml`, checked (schema at the top of those files)."""
    path = experiments / "datasets" / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in (experiments / "datasets").glob("*.yaml"))
        raise LusegError(f"no dataset description {path} (known: {', '.join(known) or 'none'})")
    data = load_yaml(path)
    check_keys(data, DATASET_KEYS, path)
    if data.get("layout") not in ("lunarseg", "npo"):
        raise fail(path, "layout: expected lunarseg or npo")
    if data.get("release") not in ("simulated", "real"):
        raise fail(path, "release: expected simulated or real")
    data["key"] = name
    data["file"] = path
    return data


def dataset_profile(dataset: Mapping[str, Any], profile: str) -> dict[str, Any]:
    """The description's entry for `profile`: root, data settings, simulate arguments."""
    profiles = dataset.get("profiles") or {}
    if profile not in profiles:
        raise fail(dataset["file"], f"profiles: no entry for profile {profile!r}")
    return dict(profiles[profile] or {})


def simulate_args(dataset: Mapping[str, Any], profile: str) -> dict[str, Any] | None:
    """The `simulate:` block of a simulated dataset under `profile` (None: nothing can generate it)."""
    if dataset["release"] != "simulated":
        return None
    return dataset_profile(dataset, profile).get("simulate") or None


def simulate_hint(dataset: Mapping[str, Any], profile: str, root: str | None = None) -> str | None:
    """The `luseg simulate` shell line that generates `dataset` for `profile` into `root` (None: not
    a simulated dataset), for the user to read or run."""
    args = simulate_args(dataset, profile)
    if args is None:
        return None
    argv = ["luseg", "simulate", "--out", str(root or dataset_profile(dataset, profile).get("root"))]
    for key, value in args.items():
        argv += [f"--{str(key).replace('_', '-')}", str(value)]
    return shlex.join(argv)


def missing_hint(dataset: Mapping[str, Any], profile: str, root: str) -> str:
    """What to do about a missing dataset folder: the command that makes it, or the flag that names it."""
    hint = simulate_hint(dataset, profile, root)
    if hint is not None:
        return f"run `{hint}` first"
    return f"pass {'--npo-root' if dataset['layout'] == 'npo' else '--data'} ROOT"


def generate(dataset: Mapping[str, Any], profile: str, root: str | Path) -> dict[str, Any]:
    """Generate simulated `dataset` for `profile` into `root` (`data_tools.sim.simulate.simulate`, holding
    the folder's `dataset_lock`: the simulator sits below this layer and takes the lock it is given);
    returns the simulator's summary."""
    args = simulate_args(dataset, profile)
    if args is None:
        raise LusegError(
            f"{dataset.get('name')}: not a simulated dataset; {missing_hint(dataset, profile, root)}"
        )
    sim = import_optional(SIMULATOR)
    if sim is None:
        raise LusegError(
            f"{root} is missing and the simulator ({SIMULATOR}) is not installed: "
            f"install data_tools, then {missing_hint(dataset, profile, str(root))}"
        )
    # Values go in as written (a size stays "HEIGHTxWIDTH" text): the simulator reads its flags' values.
    kwargs = {SIMULATE_PARAMETERS.get(str(k), str(k)): v for k, v in args.items()}
    try:
        inspect.signature(sim.simulate).bind(root, **kwargs, lock=dataset_lock)
    except TypeError as err:
        raise fail(dataset["file"], f"profiles.{profile}.simulate: {err}") from None
    return sim.simulate(root, **kwargs, lock=dataset_lock)


def dataset_state(root: str | Path) -> str:
    """absent (no folder, or an empty one) | incomplete (a simulation is writing it or was cut short:
    its manifest is there, its simulate.json not yet) | ready."""
    root = Path(root)
    if not root.is_dir() or not any(root.iterdir()):
        return "absent"
    if simulation_incomplete(root):
        return "incomplete"
    return "ready"


def made_arguments(record: Mapping[str, Any]) -> dict[str, Any]:
    """The `luseg simulate` arguments a simulate.json says made the folder; a record from before the
    simulator wrote them gives what its other fields tell (its `frames` counts the extra test terrains
    it names; a record without them could not add any)."""
    if isinstance(record.get("arguments"), dict):
        return dict(record["arguments"])
    made = {k: record[k] for k in ("frames", "seed", "split", "frames_per_terrain") if k in record}
    if isinstance(record.get("size"), list) and len(record["size"]) == 2:
        made["size"] = f"{record['size'][1]}x{record['size'][0]}"  # the record is [W, H]
    made["extra_test_terrains"] = int(record.get("extra_test_terrains", 0))
    if "frames" in made:
        made["frames"] -= made["extra_test_terrains"] * int(record.get("frames_per_terrain", 0))
    return made


def stale_arguments(dataset: Mapping[str, Any], profile: str, root: str | Path) -> list[str]:
    """`key: made A, asked B` for each `simulate:` argument of the YAML that the finished folder's
    record contradicts (arguments the record does not hold, like workers, are not compared)."""
    asked = simulate_args(dataset, profile)
    path = Path(root) / SIM_DONE
    if asked is None or not path.is_file():
        return []
    made = made_arguments(read_json(path))
    return [
        f"{key}: made {made[key]}, asked {value}"
        for key, value in asked.items()
        if key in made and _argument(key, made[key]) != _argument(key, value)
    ]


def check_made_as_asked(dataset: Mapping[str, Any], profile: str, root: str | Path) -> None:
    """One-line error when a finished folder was made with other arguments than the YAML asks for: a
    dataset from an older version of the YAML is never trained on as if it were the current one."""
    stale = stale_arguments(dataset, profile, root)
    if stale:
        raise LusegError(
            f"{root} holds {dataset.get('name')} made with other arguments than {_yaml_name(dataset)} "
            f"asks for the {profile} profile ({'; '.join(stale)}): move the folder aside and rerun to "
            "make it again, or pass --data to train on it as it is"
        )


def _argument(key: str, value: Any) -> Any:
    if value is None:
        return None
    if key == "size":
        return parse_size(str(value))
    return str(value).replace(" ", "")


def ensure_dataset(
    dataset: Mapping[str, Any], profile: str, root: str | Path, say: Callable[[str], None]
) -> dict[str, Any] | None:
    """Generate simulated `dataset` into `root` unless it is ready there; returns the simulator's
    summary (None: it was ready). Holds the folder's lock: a second caller says one line naming the
    PID it waits for, then finds the dataset ready."""
    with lock_or_wait(lambda wait: dataset_lock(root, wait), say):
        state = dataset_state(root)
        if state == "ready":
            check_made_as_asked(dataset, profile, root)
            return None
        cut = (
            " (an earlier simulation into it was cut short: it is finished now)"
            if state == "incomplete"
            else ""
        )
        say(f"{simulate_hint(dataset, profile, str(root))}{cut}")
        return generate(dataset, profile, root)


def _yaml_name(dataset: Mapping[str, Any]) -> str:
    path = Path(str(dataset.get("file", "")))
    return f"experiments/datasets/{path.name}" if path.name else "the dataset YAML"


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


def dataset_record(dataset: Mapping[str, Any], profile: str, root: str | None) -> dict[str, Any]:
    """The manifest's `dataset` entry: the description, its folder and the generator's meta."""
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
