"""The `luseg bench` rows the runtime numbers come from (Table V, the latency columns of Table IV).

Bench JSON files are found at `<runs>/**/bench-<profile>.json` (written by `luseg sweep
experiments/sweeps/runtime.yaml`), `<out>/bench/*.json` (rows measured elsewhere, e.g. on a GPU) and
any file given with `--bench`. A file holds a list of rows or {"rows": [...]}; identical rows are kept once.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from luseg.data.size import parse_size, size_text
from luseg.errors import LusegError
from luseg.models.registry import display_label, display_rank


def config_size(value: Any) -> tuple[int, int] | None:
    """(H, W) from a recorded size: [H, W] (configs, bench rows) or 'HxW' text; None when not recorded."""
    if value is None:
        return None
    return parse_size(size_text(value) if isinstance(value, list | tuple) else value)


@dataclass
class BenchRow:
    """One row of a bench file and the file (its label in the report) it came from."""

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
    def size(self) -> tuple[int, int] | None:
        return config_size(self.row.get("size"))

    @property
    def batch(self) -> int:
        return int(self.row.get("batch") or 1)

    @property
    def device(self) -> str:
        return str(self.row.get("device") or "?")

    def hardware(self) -> str:
        """The machine in a few words: its device name, CPU (with the flags bench recorded), or the record."""
        hw = self.row.get("hardware")
        if isinstance(hw, Mapping):
            for key in ("device_name", "name", "gpu", "cpu", "processor"):
                if hw.get(key):
                    flags = hw.get("cpu_flags") if key == "cpu" else None
                    arch = f" ({hw['cpu_microarch']})" if key == "cpu" and hw.get("cpu_microarch") else ""
                    tags = f" [{' '.join(flags) or 'no AVX2'}]" if flags is not None else ""
                    return str(hw[key]) + arch + tags
            return ", ".join(f"{k} {v}" for k, v in sorted(hw.items()) if isinstance(v, str | int | float))
        return str(hw or self.row.get("device_name") or "not recorded")


def bench_files(runs: Path, out: Path, profile: str, extra: Sequence[Path] = ()) -> list[tuple[str, Path]]:
    """(label, path) of the bench files: `<runs>/**/bench-<profile>.json`, `<out>/bench/*.json`, `extra`."""
    mine = [p for p in sorted(runs.glob("**/bench*.json")) if p.stem in ("bench", f"bench-{profile}")]
    found = [(f"{runs.name}/{p.relative_to(runs).as_posix()}", p) for p in mine]
    found += [(f"{out.name}/bench/{p.name}", p) for p in sorted((out / "bench").glob("*.json"))]
    found += [(p.name, p) for p in extra]
    return found


def load_bench(files: Sequence[tuple[str, Path]]) -> list[BenchRow]:
    """The rows of the files, in method order (a file that is not a list of bench rows is an error)."""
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
    return (display_rank(b.base_model), b.model, b.device, b.size or (), b.batch, precision != "fp32", precision,
            b.source)  # fmt: skip
