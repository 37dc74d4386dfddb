"""`luseg import-weights`: a published reference checkpoint → a normal run folder.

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

Mapping: each model's table (`luseg.nn.weights.ReferenceCheckpoint`) sits beside its builder and is
registered with it (`@register_model(..., reference=...)`); this module finds it through the registry
and loads with `luseg.nn.weights.load_state`, the loader of every weight file here. Every one of our
tensors must be in the file with its shape; reference keys without a counterpart are skipped only where
the table names them as modules the reference builds and never calls, and they are listed in
provenance.json; any other key is an error. No tensor needs a reshape, split or concat: where names
differ, the layers are the same layers. The key lists in `shared/fixtures/reference_keys/` are the
facts: tests check that the tables cover them exactly at ResNet-152 / MiT-B2.

CLFT: the public code runs its ViT on the LiDAR tensor only and both decoder branches read those
tokens; our `clft` follows the paper (both modalities), so an import sets `model.as_coded: true`.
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
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from luseg.atomic import atomic_torch_save
from luseg.config import EXPERIMENTS, merge, parse_overrides, resolve
from luseg.errors import LusegError
from luseg.models.registry import build_model, known_model, with_reference
from luseg.nn.weights import ReferenceCheckpoint, load_state, read_state_dict
from luseg.runs import Run, environment, run_id, write_json

SCHEMA = "luseg.import/1"


def reference_of(model: str) -> ReferenceCheckpoint:
    """The registered mapping of the authors' checkpoint for `model`."""
    info = known_model(model)
    if info is None or info.reference is None:
        raise LusegError(
            f"import-weights: no reference mapping for model {model!r} (have: {', '.join(with_reference())})"
        )
    return info.reference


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
    overrides: Mapping[str, Any] | None = None,
    experiments: Path = EXPERIMENTS,
) -> dict[str, Any]:
    """The run's config: the model's reference recipe under `profile`, the mapping's defaults, then
    `overrides`; no pretrained file (every weight comes from the checkpoint) and the `imported` record."""
    wanted = merge(reference_of(model).defaults or {}, overrides or {})
    cfg = resolve(model, profile, "reference", wanted, experiments=experiments)
    cfg["model"]["pretrained"] = None
    cfg["imported"] = {"file": Path(checkpoint).name, "sha256": digest}
    return cfg


def _built_as(cfg: Mapping[str, Any], model: str) -> str:
    """The config that decides the shapes, e.g. ` (backbone b2, embed_dim 512; …)`, for error lines."""
    m = cfg["model"]
    parts = [f"{k} {m[k]}" for k in reference_of(model).shape_keys if m.get(k) is not None]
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
    overrides: Mapping[str, Any] | None = None,
    force: bool = False,
    experiments: Path = EXPERIMENTS,
) -> dict[str, Any]:
    """Map the reference checkpoint `checkpoint` onto `model` and write the run folder `out`.
    Returns the provenance record (also written to `out/provenance.json`)."""
    from luseg.evaluation.evaluate import inference_config

    path, run, reference = Path(checkpoint), Run(out), reference_of(model)
    _check_folder(run, force)
    state = read_state_dict(path, f"{model} checkpoint")  # before hashing: a missing file is one line
    cfg = import_config(model, path, sha256(path), profile, overrides, experiments)
    net = build_model(inference_config(cfg))
    load_state(net, state, path, f"{model}{_built_as(cfg, model)}", reference.filter)
    own = list(net.state_dict())
    skipped = reference.skipped(state, own)

    _wipe(run)
    renamed = {ours: ref for ours, ref in reference.reference_names(own).items() if ours != ref}
    record = {
        "schema": SCHEMA,
        "source": str(path.resolve()),
        "file": path.name,
        "sha256": cfg["imported"]["sha256"],
        "bytes": path.stat().st_size,
        "model": model,
        "reference": reference.source,
        "run_id": run_id(cfg),
        "tensors": {"in_file": len(state), "loaded": len(own), "skipped": len(skipped)},
        "renames": [{"ours": r.ours, "reference": r.reference, "why": r.why} for r in reference.renames],
        "renamed_keys": renamed,
        "skipped_unused": skipped,
        "skipped_why": reference.unused_why if skipped else "",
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
    prefix = reference_of("clft").renames[0].reference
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
    p.add_argument("--model", required=True, choices=with_reference(), help="our model the weights are for")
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
