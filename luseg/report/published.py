"""The paper's own numbers, shown under each table in a block of their own, never mixed with ours.

The numbers are the LuSeg paper's Tables I–V, transcribed in `paper_tables.yaml` beside this module
(package data). They come from ImageNet-pretrained models at 480×640 on the real LunarSeg and NPO test
splits, so they are for comparison of orderings only; they are not produced by the runs.
"""

from __future__ import annotations

import functools
from importlib import resources
from typing import Any

import yaml

from luseg.errors import LusegError
from luseg.report.contents import METRICS
from luseg.report.table import markdown_table

PAPER_FILE = "paper_tables.yaml"
HEADING = "## The paper's numbers (LuSeg, Jiao et al., IROS 2025; not produced by these runs)"
SETTING = (
    "percent; every method ImageNet-pretrained, 480×640 inputs, scored on {data}. Our "
    "rows above come from another setup (their own data, input size and training budget), so compare "
    "orderings, not values"
)
SOURCES = {
    "main": ("Table I", "the real LunarSeg test split (LESS renders)"),
    "per_scene": ("Table II", "the real LunarSeg test split (LESS renders), per scene"),
    "npo": ("Table III", "the real NPO test split"),
    "ablation": ("Table IV", "the real LunarSeg and NPO test splits"),
    "runtime": ("Table V", "LunarSeg"),
}
RUNTIME_SETTING = (
    "ms per frame on the paper's GPU (the table names none; the paper's text names an RTX 4090); the table "
    "states no input size; Hz = 1000 / ms"
)
# The paper's ablation rows and our rows that answer the same question (the sweep's labels).
ABLATION_ROWS = {
    "Depth only": "Depth only",
    "RGB only": "RGB only",
    "RGB+depth": "RGB+depth, no CDFM (λ = 0)",
    "RGB+depth+CDFM": "RGB+depth+CDFM (LuSeg)",
}
TITLES = {**dict(METRICS), "runtime_ms": "Runtime ms"}


@functools.cache
def paper_tables() -> dict[str, Any]:
    """The whole data file (read once)."""
    path = resources.files("luseg.report").joinpath(PAPER_FILE)
    if not path.is_file():  # an install whose package data left the file out
        raise LusegError(f"luseg/report/{PAPER_FILE} is missing from this installation of luseg")
    return yaml.safe_load(path.read_text(encoding="utf-8"))


def paper_values(table: str, block: str | None = None) -> dict[str, dict[str, float]]:
    """Row label -> {column key: value} of one paper table (`block`: "LunarSeg" or "NPO" of Table IV)."""
    spec = paper_tables()[table]
    rows = spec["rows"] if block is None else spec["rows"][block]
    return {label: dict(zip(spec["columns"], values, strict=True)) for label, values in rows.items()}


def published_block(table: str) -> list[str]:
    """The block's lines: heading, where the numbers come from and under what setting, the paper's table(s)."""
    number, data = SOURCES[table]
    setting = RUNTIME_SETTING if table == "runtime" else SETTING.format(data=data)
    lines = [HEADING, "", f"The paper's {number} ({PAPER_FILE} in luseg/report): {setting}.", ""]
    if table == "ablation":
        return lines + _ablation_tables()
    draw = {"per_scene": _per_scene_table, "runtime": _runtime_table}.get(table)
    return [*lines, draw() if draw else _metric_table(paper_values(table))]


def _metric_table(values: dict[str, dict[str, float]], first: str = "Method") -> str:
    keys = list(next(iter(values.values())))
    rows = [[label, *(f"{v[k]:.2f}" for k in keys)] for label, v in values.items()]
    return markdown_table([first, *(TITLES[k] for k in keys)], rows).rstrip("\n")


def _per_scene_table() -> str:
    values = paper_values("per_scene")
    scenes = list(dict.fromkeys(k.split("_", 1)[0] for k in paper_tables()["per_scene"]["columns"]))
    rows = [[scene, label, *(f"{v[f'{scene}_{m}']:.2f}" for m in ("mAcc", "mIoU", "mF1"))]
            for scene in scenes for label, v in values.items()]  # fmt: skip
    return markdown_table(["Scene", "Method", "mAcc", "mIoU", "mF1"], rows, left=(0, 1)).rstrip("\n")


def _runtime_table() -> str:
    rows = [[label, f"{v['runtime_ms']:.2f}", f"{1000 / v['runtime_ms']:.1f}"]
            for label, v in paper_values("runtime").items()]  # fmt: skip
    return markdown_table(["Method", "ms / frame", "Hz"], rows).rstrip("\n")


def _ablation_tables() -> list[str]:
    lines = []
    for block in paper_tables()["ablation"]["rows"]:
        lines += [f"{block} (runtime: ms per frame on the paper's GPU):", "",
                  _metric_table(paper_values("ablation", block), "Row"), ""]  # fmt: skip
    pairs = "; ".join(f"{paper} ↔ `{ours}`" for paper, ours in ABLATION_ROWS.items())
    return [*lines, f"The paper's rows and ours: {pairs}."]
