"""The Stage I teacher of a Stage II run.

A Stage II model (LuSeg: `model.teacher_checkpoint` present and empty) distils from a trained Stage I
network. Either the user names a finished run (`--teacher RUN`: `teacher_from_run`, its run id becomes
part of the config), or the trainer trains the matching Stage I run first: model
`model_info(name).teacher` from the registry (or the config's `teacher_model`), the same profile,
recipe name, seed, data section and shared model keys (`stage1_config`), in the sibling folder named by
its run id (`stage1_run`), reused when it is DONE.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from luseg.config import EXPERIMENTS, merge, resolve
from luseg.errors import LusegError
from luseg.models.registry import model_info
from luseg.runs import Run, model_label, run_id

# Model keys the teacher must share with the Stage II network (structure and initialisation).
STAGE1_SHARED = ("encoder_depth", "num_classes", "pretrained")


def needs_teacher(cfg: Mapping[str, Any]) -> bool:
    """A Stage II config whose teacher is not chosen yet."""
    model = cfg.get("model") or {}
    return "teacher_checkpoint" in model and not model["teacher_checkpoint"]


def stage1_config(
    cfg: Mapping[str, Any], overrides: Mapping[str, Any] | None = None, experiments: Path = EXPERIMENTS
) -> dict[str, Any]:
    """The resolved config of the Stage I run that a Stage II config `cfg` needs as its teacher."""
    name = cfg.get("teacher_model") or model_info(cfg["model"]["name"]).teacher
    if not name:
        raise LusegError(
            f"model {model_label(cfg)!r} needs a teacher: pass --teacher RUN or set teacher_model"
        )
    shared: dict[str, Any] = {"seed": cfg.get("seed", 0), "data": cfg["data"]}
    shared["model"] = {k: cfg["model"][k] for k in STAGE1_SHARED if k in cfg["model"]}
    return resolve(name, cfg["profile"], cfg["recipe"], merge(shared, overrides or {}), experiments)


def stage1_run(
    cfg: Mapping[str, Any], run: Run, overrides: Mapping[str, Any] | None, experiments: Path
) -> tuple[dict[str, Any], Run]:
    """(config, folder) of the Stage I run that Stage II run `run` trains first: a sibling of `run`."""
    stage1 = stage1_config(cfg, overrides, experiments)
    return stage1, Run(run.path.parent / run_id(stage1))


def with_teacher(cfg: Mapping[str, Any], checkpoint: Path) -> dict[str, Any]:
    """`cfg` with `checkpoint` (a Stage I best.pt) as its teacher."""
    return merge(cfg, {"model": {"teacher_checkpoint": str(checkpoint.resolve())}})


def teacher_from_run(cfg: Mapping[str, Any], teacher_run: str | Path) -> dict[str, Any]:
    """`cfg` with a finished Stage I run's best.pt as teacher; its run id becomes part of the config."""
    run = Run(teacher_run)
    if not run.is_done():
        raise LusegError(f"--teacher {run.path}: not a finished run (no DONE file)")
    if not run.best.is_file():
        raise LusegError(f"--teacher {run.path}: no checkpoints/best.pt")
    cfg = with_teacher(cfg, run.best)
    cfg["teacher_run"] = run_id(run.read_config())
    return cfg
