"""The layer picture of docs/architecture.md, checked: every module of `luseg`, `baselines` and `data_tools`
imports only from its own layer or the layers below it, and no module grows past the size one reader can hold."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import luseg

PACKAGE = Path(luseg.__file__).parent
ROOT = PACKAGE.parent
TREES = ("luseg", "baselines", "data_tools")  # the project's import roots, all checked
# Trees a tree never imports, whatever their layers: `luseg` loads the two plug-ins by name (`import_optional`)
# or not at all, as they are optional; a network has no use for the dataset tools.
NEVER = {"luseg": {"baselines", "data_tools"}, "baselines": {"data_tools"}}
# Bottom-up. A unit of `luseg` is a top-level module (`luseg/metrics.py`) or a sub-package (`luseg/training/`);
# `baselines` is one unit; `data_tools` is two: the simulator (`data_tools.sim`) and the tools around it.
LAYERS = (
    "errors", "__init__", "atomic", "yamlfile", "plugins", "hardware",  # foundation: imports only these
    "data",                                                   # the dataset item, layout (needs no losses, metrics)
    "data_tools.sim",                                         # the simulator: foundation + luseg.data only
    "losses", "metrics", "bootstrap", "nn",                   # losses, metric keys, backbones
    "models",                                                 # networks + registry
    "baselines",                                              # registered networks beside models/ (a plug-in)
    "config_schema", "config",                                # experiment configs
    "runs",                                                   # the run folder
    "track",                                                  # run folders -> MLflow / TensorBoard (live too)
    "distributed", "inference", "evaluation", "training",     # using a model
    "benchmark", "interop",                                   # measuring and moving models
    "sweep",                                                  # sweeps, and the dataset and bench locks
    "data_tools",                                             # `luseg simulate`, data stats / preview / NPO import
    "report", "viz", "reproduce",                             # many runs: tables, viewer, main job
    "cli",
)  # fmt: skip
# Scripts inside the simulator's folder that drive it the way the command does, so they sit with the tools:
# bench_sim runs the simulator into a folder under the dataset lock of `luseg.sweep.locks`.
TOOLS_IN_SIM = {"data_tools.sim.bench_sim"}
MAX_LINES = 450


def unit_of(module: str) -> str:
    """The LAYERS unit of a project module name (`luseg.data.size` -> `data`)."""
    parts = module.split(".")
    if parts[0] == "luseg":
        return parts[1] if len(parts) > 1 else "__init__"
    if parts[0] == "data_tools" and parts[1:2] == ["sim"] and module not in TOOLS_IN_SIM:
        return "data_tools.sim"
    return parts[0]


def module_name(path: Path) -> str:
    """`data_tools/sim/render.py` -> `data_tools.sim.render`; a package's `__init__.py` is the package."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> list[Path]:
    """Every module of the three trees (`luseg/experiments` is a link to the YAML folder, not code)."""
    found = (p for tree in TREES for p in (ROOT / tree).rglob("*.py"))
    return sorted(p for p in found if "experiments" not in p.relative_to(ROOT).parts)


def _submodule(package: str, name: str) -> str:
    """`from package import name`: the module package.name when it is one, else the package itself."""
    folder = ROOT.joinpath(*package.split("."))
    return f"{package}.{name}" if (folder / f"{name}.py").exists() or (folder / name).is_dir() else package


def imports_of(tree: ast.Module) -> list[str]:
    """Project modules that `tree` imports, at any depth except `if TYPE_CHECKING:` blocks (those only
    name types, they never run), so an import inside a function counts as much as one at the top."""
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
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in TREES:
            out += sorted({_submodule(node.module, a.name) for a in node.names})
        elif isinstance(node, ast.Import):
            out += [a.name for a in node.names if a.name.split(".")[0] in TREES]
    return out


def bad_imports(module: str, imported: list[str]) -> list[str]:
    """The imports of `module` that reach a layer above it or a tree it never imports (NEVER)."""
    here, never = LAYERS.index(unit_of(module)), NEVER.get(module.split(".")[0], set())
    return [m for m in imported if LAYERS.index(unit_of(m)) > here or m.split(".")[0] in never]


def test_every_unit_has_a_layer():
    units = {unit_of(module_name(p)) for p in modules()}
    assert units <= set(LAYERS), f"add {sorted(units - set(LAYERS))} to LAYERS and docs/architecture.md"


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_point_down(path):
    name = module_name(path)
    bad = bad_imports(name, imports_of(ast.parse(path.read_text())))
    assert not bad, f"{path.relative_to(ROOT)} ({unit_of(name)}) imports the layer(s) above it: {bad}"


@pytest.mark.parametrize("path", modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_modules_stay_readable(path):
    assert len(path.read_text().splitlines()) <= MAX_LINES


# --- the checker itself, on made-up imports -----------------------------------------------------------


def test_every_tree_is_checked():
    names = {module_name(p) for p in modules()}
    for expected in ("luseg.cli", "baselines.clft", "data_tools.sim.render", "data_tools.stats"):
        assert expected in names


def test_a_lazy_import_counts_and_a_type_only_one_does_not():
    source = (
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from luseg.training import trainer\n"
        "def f():\n    from luseg.config import load_yaml\n    import luseg.runs\n"
        "from data_tools.sim import scenes, writer\nfrom luseg import distributed, IGNORE_INDEX\n"
    )
    assert sorted(imports_of(ast.parse(source))) == [
        "data_tools.sim.scenes", "data_tools.sim.writer", "luseg", "luseg.config", "luseg.distributed",
        "luseg.runs",
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("module", "imported"),
    [
        ("data_tools.sim.render", "luseg.config"),  # the simulator stays below the configs
        ("data_tools.sim.scenes", "luseg.nn.resnet"),  # ... and reads nothing of the networks
        ("data_tools.sim.simulate", "luseg.sweep.locks"),  # its lock is passed in instead
        ("data_tools.sim.writer", "data_tools.stats"),
        ("baselines.clft", "luseg.config_schema"),  # a network knows no config file
        ("baselines.inconseg", "luseg.training.trainer"),
        ("luseg.models.registry", "baselines.clft"),  # luseg reaches baselines by name only
        ("luseg.sweep.datasets", "data_tools.sim.simulate"),  # ... and data_tools by name only
        ("data_tools.preview", "luseg.report.table"),
        ("baselines.clft", "data_tools.sim.camera"),  # below baselines, yet no network's business
    ],
)
def test_upward_imports_are_caught(module, imported):
    assert bad_imports(module, [imported]) == [imported]


@pytest.mark.parametrize(
    ("module", "imported"),
    [
        ("data_tools.sim.writer", "luseg.data.size"),
        ("data_tools.sim.pool", "luseg.errors"),
        ("data_tools.sim.bench_sim", "luseg.sweep.locks"),  # a tool in the simulator's folder
        ("data_tools.simulate_cli", "data_tools.sim.simulate"),
        ("baselines.potcrackseg", "luseg.nn.mit"),
        ("baselines.clft", "luseg.models.registry"),
    ],
)
def test_downward_imports_pass(module, imported):
    assert bad_imports(module, [imported]) == []
