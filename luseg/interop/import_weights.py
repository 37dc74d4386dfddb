"""`luseg import-weights`: a published reference checkpoint → a normal run folder (issue 12).

The authors of LuSeg, InconSeg and PotCrackSeg release state_dicts of their own classes (LuSeg's
`LunarSeg_final.pth` is a `LuSeg_S`). This module maps such a file onto our model one key to one key,
refuses anything that does not match, and writes a run folder that `luseg evaluate`, `luseg predict`,
`luseg view` and the reports treat like a trained run:

```
RUN/config.yaml           resolved with the model's *reference* recipe (RGB / 255, depth / per-image max)
                          under `--profile` (default paper: 480x640, the reference backbones), plus
                          `imported: {file, sha256}` (so the run id names the weights; tables label the
                          row "imported: <file>", `luseg.runs.imported_label`)
RUN/checkpoints/best.pt   our key names, the format training writes ({"model": state_dict, ...})
RUN/env.json              luseg.runs.environment
RUN/provenance.json       source path, sha256, size, the mapping used, the skipped unused keys
RUN/DONE
```

Mapping (`MAPPINGS`): each of our keys gets its reference name by its longest matching `Rename` prefix
(no match: the same name). Every one of our tensors must be in the file with its shape; reference keys
without a counterpart are skipped only where the table names them as modules the reference builds and
never calls (`Mapping.unused`), and they are listed in provenance.json; any other key is an error. No
tensor needs a reshape, split or concat: where names differ, the layers are the same layers (MiT's fused
`kv` Linear is fused in ours too). Facts: the key lists in `shared/fixtures/reference_keys/` (tests check
that the tables cover them exactly at ResNet-152 / MiT-B2) and specs luseg.md §1.8, baselines.md §1–3.

CLFT (baselines.md §3): the public code runs its ViT on the LiDAR tensor only and both decoder branches read
those tokens; our `clft` follows the paper (both modalities), so an import sets `model.as_coded: true`.
What maps one to one: the timm ViT (`transformer_encoders.*` → `vit.*`; its final `norm` and 1000-class
`head` are run by the reference but their output is discarded, so they are skipped), and the whole
decoder, whose module names are CLFT's own (`reassembles_RGB/XYZ.*`, `fusions.*`,
`head_segmentation.head.{0,2,4}.*`). The released checkpoints are 4-class Waymo models (and the Hybrid
ViT-R50 variant is not built here), so their class conv `head_segmentation.head.4` does not fit K = 3 and
the full import refuses them, naming the key; their ViT is still usable as the `model.pretrained` of a
`clft` training run: `luseg import-weights CKPT --model clft --vit-out vit.pth` writes it in timm naming.
The CLFT input pipeline (LiDAR XYZ projection divided by its mean, RGB with std = mean) is not reproduced,
so CLFT logits are not the reference code's even where every weight maps.
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import time
from collections.abc import Mapping as MappingABC
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from luseg.atomic import atomic_torch_save
from luseg.config import EXPERIMENTS, merge, parse_overrides, resolve
from luseg.errors import LusegError
from luseg.models.luseg import UNUSED_REFERENCE_MODULES
from luseg.models.registry import build_model
from luseg.nn.weights import read_state_dict
from luseg.runs import Run, environment, run_id, write_json

SCHEMA = "luseg.import/1"


@dataclass(frozen=True)
class Rename:
    """Our key prefix `ours` is the reference's `reference`; `why` says what the layer is."""

    ours: str
    reference: str
    why: str


@dataclass(frozen=True)
class Mapping:
    """How one reference class's state_dict maps onto one of our models."""

    source: str  # reference repository, file and class
    renames: tuple[Rename, ...] = ()
    unused: tuple[str, ...] = ()  # reference key prefixes of modules built but never called: skipped
    unused_why: str = ""
    shape_keys: tuple[str, ...] = ()  # model config keys that decide the tensor shapes (for error lines)
    defaults: MappingABC[str, Any] | None = None  # config the imported weights imply (before --set)


def _inconseg_renames() -> tuple[Rename, ...]:
    """RGF (reference FusionV10, baselines.md §1.4): our descriptive conv names vs the reference's."""
    out = []
    for n in (3, 2):  # C ≠ K: the two C→K convs exist only here (identities in fusion1)
        out += [
            Rename(f"fusion{n}.pre_conv.", f"fusion{n}.rgbsegconv.", "RGB pre-segmentation, conv1×1 C→K of r"),
            Rename(f"fusion{n}.comp_conv.", f"fusion{n}.depthsegconv.", "conv1×1 C→K of the difference d − r"),
        ]  # fmt: skip
    for n in (3, 2, 1):
        out += [
            Rename(f"fusion{n}.res_conv.", f"fusion{n}.feature_conv1.", "residual conv3×3 K→K (res = s + conv(s))"),
            Rename(f"fusion{n}.fuse.", f"fusion{n}.fusion_conv.", "conv1×1 3C→C over [r, r⊙fb, fb]"),
        ]  # fmt: skip
    return tuple(out)


def _potcrackseg_renames() -> tuple[Rename, ...]:
    """PotCrackSeg (baselines.md §2): one dual encoder + flat head names there, nested modules here."""
    out = [
        Rename("encoder_rgb.", "backbone.", "RGB MiT stream = the dual encoder's un-prefixed layers"),
        Rename("encoder_depth.patch_embed", "backbone.extra_patch_embed", "depth MiT stream = its extra_ copies"),
        Rename("encoder_depth.block", "backbone.extra_block", "depth MiT stream = its extra_ copies"),
        Rename("encoder_depth.norm", "backbone.extra_norm", "depth MiT stream = its extra_ copies"),
    ]  # fmt: skip
    for x in ("rgb", "depth"):
        head, drc = f"decode_head.head_{x}.", f"decode_head.drc.{x}."
        out += [
            Rename(f"{head}linear_c.{i}.", f"decode_head.linear_c{i + 1}_{x}.proj.", f"stage-{i + 1} Linear C→E")
            for i in range(4)
        ]  # fmt: skip
        out += [
            Rename(f"{head}linear_fuse.", f"decode_head.linear_fuse_{x}.", "conv1×1 4E→E + BN of the MLP head"),
            Rename(f"{head}linear_pred.", f"decode_head.linear_pred_{x}.", "conv1×1 E→K = P_X"),
            Rename(f"{drc}missing.", f"decode_head.DRC.{x}_segconv.", "DRC: M_X = conv1×1 E→K of the trunk"),
            Rename(f"{drc}refine.0.", f"decode_head.DRC.{x}_comple_conv1.", "DRC: conv3×3 K→K of M_X"),
            Rename(f"{drc}refine.1.", f"decode_head.DRC.{x}_comple_bn1.", "DRC: its BN"),
            Rename(f"{drc}fuse.", f"decode_head.DRC.{x}_comple_fusion_conv1.", "DRC: conv1×1 2K→K [P_X, Comp_X]"),
        ]  # fmt: skip
    out += [
        Rename("decode_head.trunk.", "decode_head.linear_fusion.", "fusion trunk conv1×1 4E→E + BN"),
        Rename("vote.", "voting.", "voting conv3×3 2K→K = the final logits"),
    ]
    return tuple(out)


_LUSEG_WHY = "built by the reference class, never called (spec luseg.md §1.8)"
MAPPINGS: dict[str, Mapping] = {
    "luseg": Mapping(
        "nubot-nudt/LuSeg model/LuSeg.py LuSeg_S (LunarSeg_final.pth)",
        unused=UNUSED_REFERENCE_MODULES,  # the same table as luseg.models.luseg.load_reference_checkpoint
        unused_why=f"depth decoder and RGF fusion modules: {_LUSEG_WHY}",
        shape_keys=("encoder_depth", "logits_bn_relu"),
    ),
    "luseg_rgb": Mapping(
        "nubot-nudt/LuSeg model/LuSeg.py LuSeg_RGB",
        unused=("encoder_depth_", "skip_tranform_depth.", *UNUSED_REFERENCE_MODULES),
        unused_why=f"depth encoder, its stem-skip conv, depth decoder and fusion modules: {_LUSEG_WHY}",
        shape_keys=("encoder_depth", "logits_bn_relu"),
    ),
    "inconseg": Mapping(
        "lab-sun/InconSeg model/InconSeg.py InconSeg",
        renames=_inconseg_renames(),
        shape_keys=("encoder_depth", "logits_bn_relu"),
    ),
    "potcrackseg": Mapping(
        "lab-sun/PotCrackSeg model/mysegformer/PotCrackSeg.py EncoderDecoder (dual_segformer MiT)",
        renames=_potcrackseg_renames(),
        shape_keys=("backbone", "embed_dim"),
    ),
    "clft": Mapping(
        "Claud1234/CLFT clft/clft.py CLFT (model_state_dict)",
        renames=(Rename("vit.", "transformer_encoders.", "the timm ViT backbone (timm key names below it)"),),
        unused=("transformer_encoders.norm.", "transformer_encoders.head."),
        unused_why="timm's final LayerNorm and 1000-class head: run by the reference, output discarded",
        shape_keys=("variant", "vit_depth", "resample_dim", "img_size"),
        defaults={"model": {"as_coded": True}},  # its ViT saw only the LiDAR tensor (spec §3.1)
    ),
}


# --- the key mapping ---------------------------------------------------------------------------------


def _mapping(model: str) -> Mapping:
    if model not in MAPPINGS:
        raise LusegError(
            f"import-weights: no reference mapping for model {model!r} (have: {', '.join(MAPPINGS)})"
        )
    return MAPPINGS[model]


def reference_name(key: str, mapping: Mapping) -> str:
    """The reference's name of our state_dict key `key` (longest matching rename prefix, else the same)."""
    best = max(
        (r for r in mapping.renames if key.startswith(r.ours)), key=lambda r: len(r.ours), default=None
    )
    return key if best is None else best.reference + key[len(best.ours) :]


def reference_names(model: str, keys: list[str]) -> dict[str, str]:
    """{our key: reference key} for every key of our model; one to one by construction (checked)."""
    mapping = _mapping(model)
    table = {k: reference_name(k, mapping) for k in keys}
    if len(set(table.values())) != len(table):  # a table bug, not a user error
        raise AssertionError(f"{model}: two of our keys map to one reference key")
    return table


def _first(keys: list[str], n: int = 3) -> str:
    return f"{keys[:n]}" + (f" (+{len(keys) - n} more)" if len(keys) > n else "")


def map_state(
    state: MappingABC[str, Tensor],
    own: MappingABC[str, Tensor],
    model: str,
    path: str | Path,
    built_as: str = "",
) -> tuple[dict[str, Tensor], list[str]]:
    """(state_dict in our names, skipped unused reference keys) of a reference-named `state`.

    `own` is our model's state_dict (only names and shapes are read). Any missing, unexpected or
    mis-shaped key is a one-line LusegError naming the file and the first keys, in reference names.
    """
    mapping = _mapping(model)
    table = reference_names(model, list(own))
    ours_of = {ref: ours for ours, ref in table.items()}
    missing = [ref for ref in table.values() if ref not in state]
    leftover = [k for k in state if k not in ours_of]
    skipped = [k for k in leftover if k.startswith(mapping.unused)] if mapping.unused else []
    unexpected = [k for k in leftover if k not in set(skipped)]
    bad = [
        f"{ref} {list(state[ref].shape)} (here {list(own[ours].shape)})"
        for ours, ref in table.items()
        if ref in state and state[ref].shape != own[ours].shape
    ]
    if missing or unexpected or bad:
        detail = (
            (missing and f"missing {_first(missing)}")
            or (unexpected and f"unexpected {_first(unexpected)}")
            or f"shape {_first(bad, 2)}"
        )
        raise LusegError(f"{path}: does not match {model}{built_as}: {detail}")
    return {ours: state[ref] for ours, ref in table.items()}, skipped


# --- the run folder ----------------------------------------------------------------------------------


def sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def import_config(
    model: str,
    checkpoint: str | Path,
    digest: str,
    profile: str = "paper",
    overrides: MappingABC[str, Any] | None = None,
    experiments: Path = EXPERIMENTS,
) -> dict[str, Any]:
    """The run's config: the model's reference recipe under `profile`, the mapping's defaults, then
    `overrides`; no pretrained file (every weight comes from the checkpoint) and the `imported` record."""
    wanted = merge(_mapping(model).defaults or {}, overrides or {})
    cfg = resolve(model, profile, "reference", wanted, experiments=experiments)
    cfg["model"]["pretrained"] = None
    cfg["imported"] = {"file": Path(checkpoint).name, "sha256": digest}
    return cfg


def _built_as(cfg: MappingABC[str, Any], model: str) -> str:
    """The config that decides the shapes, e.g. ` (backbone b2, embed_dim 512; …)`, for error lines."""
    m = cfg["model"]
    parts = [f"{k} {m[k]}" for k in _mapping(model).shape_keys if m.get(k) is not None]
    return f" ({', '.join(parts)}; change with --set model.KEY=VALUE)" if parts else ""


ARTEFACTS = ("DONE", "config.yaml", "env.json", "provenance.json", "metrics.jsonl", "timing.json", "viz.rrd")


def _check_folder(run: Run, force: bool) -> None:
    """Before any work: `out` is new or empty, or (with --force) a run folder whose artefacts may go."""
    if not run.path.exists() or not any(run.path.iterdir()):
        return
    if not force:
        raise LusegError(
            f"{run.path}: exists and is not empty (use another --out, or --force to replace the run)"
        )
    if not run.config.is_file():
        raise LusegError(f"{run.path}: not a run folder (no config.yaml); refusing to replace it")


def _wipe(run: Run) -> None:
    """Remove only the files the run store writes (as `luseg train --force`), DONE first."""
    for name in ARTEFACTS:
        (run.path / name).unlink(missing_ok=True)
    for folder in ("checkpoints", "eval"):
        shutil.rmtree(run.path / folder, ignore_errors=True)


def import_weights(
    checkpoint: str | Path,
    model: str,
    out: str | Path,
    *,
    profile: str = "paper",
    overrides: MappingABC[str, Any] | None = None,
    force: bool = False,
    experiments: Path = EXPERIMENTS,
) -> dict[str, Any]:
    """Map the reference checkpoint `checkpoint` onto `model` and write the run folder `out`.
    Returns the provenance record (also written to `out/provenance.json`)."""
    from luseg.evaluation.evaluate import inference_config

    path, run = Path(checkpoint), Run(out)
    _check_folder(run, force)
    state = read_state_dict(path, f"{model} checkpoint")
    cfg = import_config(model, path, sha256(path), profile, overrides, experiments)
    net = build_model(inference_config(cfg))
    mapped, skipped = map_state(state, net.state_dict(), model, path, _built_as(cfg, model))
    net.load_state_dict(mapped, strict=True)

    _wipe(run)
    mapping = _mapping(model)
    renamed = {ours: ref for ours, ref in reference_names(model, list(mapped)).items() if ours != ref}
    record = {
        "schema": SCHEMA,
        "source": str(path.resolve()),
        "file": path.name,
        "sha256": cfg["imported"]["sha256"],
        "bytes": path.stat().st_size,
        "model": model,
        "reference": mapping.source,
        "run_id": run_id(cfg),
        "tensors": {"in_file": len(state), "loaded": len(mapped), "skipped": len(skipped)},
        "renames": [{"ours": r.ours, "reference": r.reference, "why": r.why} for r in mapping.renames],
        "renamed_keys": renamed,
        "skipped_unused": skipped,
        "skipped_why": mapping.unused_why if skipped else "",
        "imported_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    run.write_config(cfg)
    write_json(run.env, environment(torch.device("cpu")))
    best = {"model": net.state_dict(), "selected_on": f"imported ({path.name})", "run_id": record["run_id"]}
    atomic_torch_save(best, run.best)  # no "epoch": evaluate records -1, there was no training here
    write_json(run.path / "provenance.json", record)
    run.mark_done()
    return record


def export_vit(checkpoint: str | Path, out: str | Path) -> int:
    """The timm-format ViT of a CLFT checkpoint (`transformer_encoders.*`) as a state_dict file that
    `clft`'s `model.pretrained` loads; returns the number of tensors written."""
    prefix = MAPPINGS["clft"].renames[0].reference
    state = read_state_dict(checkpoint, "CLFT checkpoint")
    vit = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
    if "patch_embed.proj.weight" not in vit:
        raise LusegError(f"{checkpoint}: no CLFT ViT in it (no {prefix}patch_embed.proj.weight)")
    atomic_torch_save(vit, out)
    return len(vit)


# --- command line ------------------------------------------------------------------------------------


def _cmd_import(args: argparse.Namespace) -> int:
    if args.vit_out is not None:
        if args.model != "clft":
            raise LusegError("--vit-out is for --model clft (the ViT of a CLFT checkpoint)")
        n = export_vit(args.checkpoint, args.vit_out)
        print(f"wrote {args.vit_out} ({n} ViT tensors in timm naming; use it as clft model.pretrained)")
        return 0
    if args.out is None:
        raise LusegError("import-weights: --out RUN is required")
    record = import_weights(
        args.checkpoint, args.model, args.out, profile=args.profile, overrides=parse_overrides(args.overrides),
        force=args.force, experiments=args.experiments,
    )  # fmt: skip
    t = record["tensors"]
    note = f"; skipped {t['skipped']} unused ({record['skipped_why']})" if t["skipped"] else ""
    print(f"imported {t['loaded']} tensors from {record['file']}{note}")
    print(f"run: {args.out}")
    return 0


def register(commands) -> None:
    p = commands.add(
        "import-weights",
        _cmd_import,
        "turn a published reference checkpoint (LuSeg, InconSeg, PotCrackSeg, CLFT) into a run folder",
    )
    p.add_argument(
        "checkpoint",
        type=Path,
        help="the reference code's .pth (state_dict, module. prefix, or a dict holding one)",
    )
    p.add_argument("--model", required=True, choices=sorted(MAPPINGS), help="our model the weights are for")
    p.add_argument("--out", type=Path, default=None, help="run folder to write")
    p.add_argument("--profile", default="paper", help="smoke | cpu | paper (default: paper, 480x640)")
    p.add_argument("--set", dest="overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="config overrides, e.g. model.backbone=b4 for a PotCrackSeg-4B file")  # fmt: skip
    p.add_argument("--force", action="store_true", help="replace an existing run folder")
    p.add_argument(
        "--vit-out", type=Path, default=None, help="clft only: write the ViT (timm names) here instead"
    )
    p.add_argument(
        "--experiments", type=Path, default=EXPERIMENTS, help="config folder (default: experiments/)"
    )
