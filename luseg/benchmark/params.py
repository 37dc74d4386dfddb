"""`luseg params MODEL`: trainable parameters of a model's inference network.

Builds the model from its YAML (`luseg.config.resolve`: model file, recipe, profile, `--set`) on the
meta device — no memory, no weights read — and prints one line per top-level module, a subtotal per
flat ResNet encoder (`<prefix>_conv1`, `_bn1`, `_layer1`…`_layer4`, the RTFNet-lineage layout), and
last the total, as a plain integer at the end of the line. Frozen teachers (LuSeg Stage I inside
Stage II) are outside the module tree and never counted.
"""

from __future__ import annotations

import argparse
import re
import warnings
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from luseg.config import parse_overrides, resolve
from luseg.config_schema import check_config
from luseg.errors import LusegError
from luseg.models.registry import build_model

_ENCODER_PART = re.compile(r"^(?P<prefix>.+)_(conv1|bn1|relu|maxpool|layer[1-4])$")


def trainable(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def breakdown(model: nn.Module) -> tuple[list[tuple[str, int]], dict[str, int]]:
    """(per top-level module counts, per flat-encoder subtotals)."""
    rows = [(name, trainable(child)) for name, child in model.named_children()]
    names = {name for name, _ in rows}
    encoders: dict[str, int] = {}
    for name, count in rows:
        match = _ENCODER_PART.match(name)
        if match and f"{match['prefix']}_layer1" in names:  # not e.g. `decoder_bn1`
            encoders[match["prefix"]] = encoders.get(match["prefix"], 0) + count
    return rows, encoders


def build_meta(model_cfg: Mapping[str, Any]) -> nn.Module:
    """Build on the meta device: shapes only. Weight files named in the config are still opened (so a
    wrong path is still an error) but copying into meta tensors is a no-op."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*meta parameter.*no-op.*")
        with torch.device("meta"):
            return build_model(model_cfg)


def report(name: str, profile: str, recipe: str, model: nn.Module) -> str:
    rows, encoders = breakdown(model)
    direct = sum(p.numel() for p in model.parameters(recurse=False) if p.requires_grad)
    total = trainable(model)
    width = max([len(n) for n, _ in rows] + [len(n) + 2 for n in encoders] + [20])
    lines = [f"{name} (profile {profile}, recipe {recipe}): trainable parameters of the inference network"]
    lines += [f"  {n:<{width}}  {c:>14,}" for n, c in rows if c]
    if direct:
        lines.append(f"  {'(own parameters)':<{width}}  {direct:>14,}")
    if encoders:
        lines.append("  encoders (sum of their parts):")
        lines += [f"    {n:<{width - 2}}  {c:>14,}" for n, c in encoders.items()]
    lines.append(f"total trainable parameters of {name} (profile {profile}, recipe {recipe}): {total}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    cfg = resolve(args.model, args.profile, args.recipe, parse_overrides(args.set or []))
    check_config(cfg)
    model_cfg = cfg.get("model")
    if not isinstance(model_cfg, Mapping) or "name" not in model_cfg:
        raise LusegError(f"experiments/models/{args.model}.yaml: no model: {{name: ...}} section")
    print(report(args.model, args.profile, cfg["recipe"], build_meta(model_cfg)))
    return 0


def register(commands: Any) -> None:
    p = commands.add("params", run, "print the trainable parameters of a model's inference network")
    p.add_argument("model", help="model config name (experiments/models/<MODEL>.yaml)")
    p.add_argument("--profile", default="paper", help="profile (default: paper = the reference settings)")
    p.add_argument(
        "--recipe",
        default=None,
        help="recipe name from the model YAML (default: the profile's, else reference)",
    )
    p.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="config overrides (several per flag, and the flag repeatable, as for train)")  # fmt: skip
