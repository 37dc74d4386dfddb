"""The sweep manifest `<runs>/<sweep>/sweep-<profile>.json`: its schema (`luseg.sweep/1`) in one place.

The planner (`luseg.sweep.plan`) builds one `Manifest` per sweep folder, the sweep writes it
(`luseg.sweep.execute.write_manifests`), and the report (`luseg.report.collect`) and
`luseg sweep --status` read it back. It names the sweep's table rows and the runs behind them; it holds
no timestamps or host names, so every shard and every launcher writes the same bytes.

```
schema    "luseg.sweep/1"
sweep     the sweep's name (its folder)          table    the report table it feeds, or null
profile   smoke | cpu | gpu | paper              file     the sweep file, relative to the working folder
dataset   (training and runs_from sweeps) the dataset record: key, name, release, layout, root,
          scenes, simulate, meta, meta_file (`luseg.sweep.datasets.dataset_record`)
seeds     (training and runs_from sweeps) the sweep's seeds for the profile
rows      (training and runs_from sweeps) one per table row × seed × recipe:
          label, model, recipe, seed, run_id, path (<sweep>/<run_id>), teacher (a Stage II row: its
          Stage I run id)
runs_from (a runs_from sweep) the sweep whose runs it reads;  scenes  the scene order of its table
models, bench, bench_file   (a bench sweep) the models, the `bench:` settings, the bench file's name
```

A key a kind of sweep does not have is absent from the file (not null). The on-disk text is
`luseg.runs.write_json`'s: sorted keys, two-space indent, one newline at the end.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from luseg.errors import LusegError
from luseg.runs import read_json, write_json

SCHEMA = "luseg.sweep/1"
_HEAD = ("schema", "sweep", "table", "profile", "file")  # every manifest has these (table may be null)
_OPTIONAL = ("runs_from", "dataset", "seeds", "scenes", "rows", "models", "bench", "bench_file")


def manifest_path(runs_root: str | Path, sweep: str, profile: str) -> Path:
    """`<runs_root>/<sweep>/sweep-<profile>.json`."""
    return Path(runs_root) / sweep / f"sweep-{profile}.json"


@dataclass(frozen=True)
class ManifestRow:
    """One run of a table row: which row (label), which run (run_id, path) and, for Stage II, its teacher."""

    label: str
    model: str | None
    recipe: str | None
    seed: int | None
    run_id: str
    path: str  # <sweep>/<run_id>, relative to the runs folder
    teacher: str | None = None  # the Stage I run id of a Stage II row

    def to_json(self) -> dict[str, Any]:
        out = {"label": self.label, "model": self.model, "recipe": self.recipe, "seed": self.seed,
               "run_id": self.run_id, "path": self.path}  # fmt: skip
        if self.teacher is not None:
            out["teacher"] = self.teacher
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any], where: str) -> ManifestRow:
        try:
            return cls(
                label=str(data["label"]), model=data.get("model"), recipe=data.get("recipe"),
                seed=data.get("seed"), run_id=str(data["run_id"]), path=str(data["path"]),
                teacher=data.get("teacher"),
            )  # fmt: skip
        except (KeyError, TypeError) as err:
            raise LusegError(f"{where}: a row without {err} (expected label, run_id and path)") from None


@dataclass
class Manifest:
    """One sweep folder's manifest (module docstring); None fields are absent from the file."""

    sweep: str
    profile: str
    table: str | None = None
    file: str | None = None
    dataset: dict[str, Any] | None = None
    seeds: list[int] | None = None
    rows: list[ManifestRow] | None = None
    runs_from: str | None = None
    scenes: list[str] | None = None
    models: list[str] | None = None
    bench: dict[str, Any] | None = None
    bench_file: str | None = None
    schema: str = SCHEMA
    extra: dict[str, Any] = field(default_factory=dict)  # keys of a newer writer, kept as they were

    @property
    def entries(self) -> list[ManifestRow]:
        """The rows (none for a bench sweep)."""
        return list(self.rows or [])

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {key: getattr(self, key) for key in _HEAD}
        for key in _OPTIONAL:
            value = getattr(self, key)
            if value is not None:
                out[key] = [r.to_json() for r in value] if key == "rows" else value
        return {**self.extra, **out}

    @classmethod
    def from_json(cls, data: Any, where: str = "manifest") -> Manifest:
        """A manifest from its parsed JSON; a foreign schema or a malformed entry is one LusegError."""
        if not isinstance(data, Mapping):
            raise LusegError(f"{where}: expected a JSON object (a sweep manifest)")
        schema = data.get("schema", SCHEMA)
        if schema != SCHEMA:
            raise LusegError(f"{where}: schema {schema!r}, this luseg reads {SCHEMA!r}")
        known = {*_HEAD, *_OPTIONAL}
        fields = {k: data[k] for k in known if k in data and k not in ("rows", "schema")}
        rows = data.get("rows")
        if rows is not None and not isinstance(rows, list):
            raise LusegError(f"{where}: rows: expected a list")
        return cls(
            **{"sweep": str(data.get("sweep") or Path(where).parent.name), "profile": data.get("profile"),
               **fields},
            rows=None if rows is None else [ManifestRow.from_json(r, f"{where}: rows[{i}]") for i, r in enumerate(rows)],
            extra={k: v for k, v in data.items() if k not in known},
        )  # fmt: skip

    def write(self, path: str | Path) -> None:
        write_json(path, self.to_json())

    @classmethod
    def read(cls, path: str | Path) -> Manifest:
        return cls.from_json(read_json(path), str(path))
