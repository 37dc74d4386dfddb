"""The layer picture of docs/architecture.md, checked: every module of `luseg` imports only from its own
layer or the layers below it, and no package module grows past the size one reader can hold."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import luseg

PACKAGE = Path(luseg.__file__).parent
# Bottom-up. A unit is a top-level module (`luseg/metrics.py`) or a sub-package (`luseg/training/`).
LAYERS = (
    "errors", "__init__", "atomic", "plugins", "hardware",   # foundation: no project imports but these
    "losses", "metrics", "bootstrap", "data", "nn",                                 # the contracts of DESIGN §3.1-3.4
    "models",                                                 # networks + registry (DESIGN §3.5)
    "config_schema", "config",                                # experiment configs (DESIGN §3.7)
    "runs",                                                   # the run folder (DESIGN §3.6)
    "distributed", "inference", "evaluation", "training",     # using a model
    "benchmark", "interop",                                   # measuring and moving models
    "experiment", "report", "viz", "reproduce",               # many runs: sweeps, tables, viewer, main job
    "cli",
)  # fmt: skip
MAX_LINES = 450


def unit_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "experiments" not in p.relative_to(PACKAGE).parts)


def project_imports(path: Path) -> list[str]:
    """Modules of `luseg` that `path` imports, at any depth except `if TYPE_CHECKING:` blocks."""
    tree = ast.parse(path.read_text())
    skipped = {
        id(n)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
        for child in node.body
        for n in ast.walk(child)
    }
    out = []
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "luseg":
            if node.module == "luseg":  # `from luseg import IGNORE_INDEX` or `from luseg import distributed`
                out += [
                    f"luseg.{a.name}" if (PACKAGE / f"{a.name}.py").exists() else "luseg" for a in node.names
                ]
            else:
                out.append(node.module)
        elif isinstance(node, ast.Import):
            out += [a.name for a in node.names if a.name.split(".")[0] == "luseg"]
    return out


def test_every_unit_has_a_layer():
    units = {p.stem if p.parent == PACKAGE else p.relative_to(PACKAGE).parts[0] for p in modules()}
    assert units <= set(LAYERS), f"add {sorted(units - set(LAYERS))} to LAYERS and docs/architecture.md"


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_down(path):
    here = "__init__" if path.parent == PACKAGE else path.relative_to(PACKAGE).parts[0]
    if path.parent == PACKAGE:
        here = path.stem
    upward = [m for m in project_imports(path) if LAYERS.index(unit_of(m)) > LAYERS.index(here)]
    assert not upward, f"{path.relative_to(PACKAGE)} ({here}) imports the layer(s) above it: {upward}"


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_modules_stay_readable(path):
    assert len(path.read_text().splitlines()) <= MAX_LINES
