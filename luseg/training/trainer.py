"""The generic trainer: `luseg train` / `python -m luseg.training.trainer` (issue 4 items 5-6, 8; DESIGN §3.5-3.6).

One loop for every registered model. A model gives `forward(batch) -> dict` (with "logits") and
`loss(outputs, batch) -> dict` (with "total" and one entry per term); the trainer needs nothing else,
so the baselines train here unchanged. Per epoch: train (progress bar with the loss terms, lr, ETA),
validate on the *validation* split (obstacle mIoU), keep `best.pt` by that mIoU (never the test split,
luseg.md §11.4), append a line to metrics.jsonl, save `last.pt`. At the end: timing.json, the test
evaluation from `best.pt` (`eval.test_after_train`, default on), then DONE.

Resume is per epoch: rerunning the same command on the same run folder continues from `last.pt`,
which always holds the state at the end of the last completed epoch (model, optimizer, scheduler,
GradScaler, every rank's RNG streams, epoch and iteration; the data order and augmentation are
functions of (seed, epoch), luseg.data.loader). Ctrl-C or SIGTERM mid-epoch discards the partial
epoch and exits with code 130 and one line; a signal that arrives while an epoch is being saved waits
until its files are on disk. On CPU with deterministic settings a resumed run ends bitwise equal to an
uninterrupted one (at the same thread count: docs/reproducibility.md). `train.stop_after_epochs: k`
stops cleanly after k epochs (for time-sliced jobs). The config is checked (luseg.config_schema) and the
run folder locked (luseg.runs.run_lock: a second trainer or evaluator is refused) before anything is
written; a first attempt that fails before its first checkpoint leaves no files behind.

Under torchrun (RANK set) the same code runs data-parallel (luseg.distributed): DDP, a
DistributedSampler for training, sharded evaluation with summed counts, artefacts on rank 0 only.

Stage II LuSeg (`--model luseg`) needs a Stage I teacher. Without `--teacher RUN`, the matching
Stage I run (model `luseg_rgb`, same profile, recipe name, seed, data section and backbone) is trained
first in the same runs folder, in the sibling folder named by its run id, or reused if it is DONE.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import random
import resource
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from luseg import distributed
from luseg.atomic import atomic_torch_save
from luseg.config import EXPERIMENTS, merge, parse_overrides, resolve
from luseg.config_schema import check_config
from luseg.data import build_dataset, make_loader, set_epoch
from luseg.distributed import Dist
from luseg.errors import LusegError
from luseg.evaluation.evaluate import autocast, count_split, to_device, write_eval
from luseg.models.registry import build_model, model_info
from luseg.runs import (
    Run,
    environment,
    load_checkpoint,
    model_label,
    read_json,
    run_id,
    write_json,
)
from luseg.training.optim import build_optimizer, build_scheduler

# Model keys the teacher must share with the Stage II network (structure and initialisation).
STAGE1_SHARED = ("encoder_depth", "num_classes", "pretrained")
PRECISIONS = ("fp32", "bf16", "amp")
EVAL_PRECISION = {"fp32": "fp32", "bf16": "bf16", "amp": "fp16"}

Callback = Callable[[dict[str, Any]], None]


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training; the message says what last.pt holds."""


# --- seeds, RNG state, determinism -----------------------------------------------------------------


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - the legacy global stream some libraries use
    torch.manual_seed(seed)


def rng_state() -> dict[str, Any]:
    """This process's RNG streams as tensors and numbers (loads with weights_only=True)."""
    np_kind, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()  # noqa: NPY002
    py_version, py_state, py_gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": {"keys": torch.from_numpy(np_keys.astype(np.int64)), "pos": int(np_pos)}
        | {"has_gauss": int(np_has_gauss), "gauss": float(np_gauss), "kind": str(np_kind)},
        "python": {"version": int(py_version), "state": torch.tensor(py_state, dtype=torch.int64)}
        | {"gauss": py_gauss},
    }


def set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"].cpu())
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])
    n = state["numpy"]
    keys = n["keys"].numpy().astype(np.uint32)
    np.random.set_state((n["kind"], keys, n["pos"], n["has_gauss"], n["gauss"]))  # noqa: NPY002
    p = state["python"]
    random.setstate((p["version"], tuple(int(v) for v in p["state"].tolist()), p["gauss"]))


def configure_determinism(deterministic: bool, device: torch.device) -> None:
    """torch.use_deterministic_algorithms + cuDNN flags (tooling spec §5.3).

    On CUDA a few kernels (e.g. bilinear upsampling backward) have no deterministic version, so there
    the flag warns instead of failing; on CPU it is strict. Everything is recorded in env.json.
    """
    if deterministic and device.type == "cuda":
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(deterministic, warn_only=deterministic and device.type == "cuda")
    torch.backends.cudnn.benchmark = not deterministic
    torch.backends.cudnn.deterministic = deterministic


# --- the Stage I teacher of a Stage II run ---------------------------------------------------------


def needs_teacher(cfg: Mapping[str, Any]) -> bool:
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


def teacher_from_run(cfg: dict[str, Any], teacher_run: str | Path) -> dict[str, Any]:
    """`cfg` with a finished Stage I run's best.pt as teacher; its run id becomes part of the config."""
    run = Run(teacher_run)
    if not run.is_done():
        raise LusegError(f"--teacher {run.path}: not a finished run (no DONE file)")
    if not run.best.is_file():
        raise LusegError(f"--teacher {run.path}: no checkpoints/best.pt")
    cfg = merge(cfg, {"model": {"teacher_checkpoint": str(run.best.resolve())}})
    cfg["teacher_run"] = run_id(run.read_config())
    return cfg


# --- one epoch -------------------------------------------------------------------------------------


def train_epoch(
    net: torch.nn.Module,
    model: torch.nn.Module,
    loader: Any,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    scaler: torch.amp.GradScaler,
    tcfg: Mapping[str, Any],
    d: Dist,
    state: dict[str, Any],
    bar: tqdm,
    callback: Callback | None,
) -> dict[str, Any]:
    """One pass over the training loader; returns the epoch's mean loss terms, images and seconds."""
    precision, grad_clip = tcfg.get("precision", "fp32"), tcfg.get("grad_clip")
    channels_last = bool(tcfg.get("channels_last"))
    net.train()
    sums: dict[str, float] = {}
    steps = images = 0
    start = time.perf_counter()
    for batch in loader:
        batch = to_device(batch, d.device, channels_last)
        with autocast(d.device, precision):
            outputs = net(batch)
            losses = model.loss(outputs, batch)
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(losses["total"]).backward()
        if grad_clip:
            scaler.unscale_(optimizer)
            torch.nn.utils.clip_grad_norm_(model.parameters(), float(grad_clip))
        scaler.step(optimizer)
        scaler.update()
        lr = optimizer.param_groups[0]["lr"]  # the lr this step used
        scheduler.step()
        values = {k: float(v.detach()) for k, v in losses.items()}
        if not math.isfinite(values["total"]):
            raise LusegError(
                f"non-finite loss at epoch {state['epoch'] + 1}, iteration {state['iteration']}: {values}"
            )
        for key, value in values.items():
            sums[key] = sums.get(key, 0.0) + value
        steps += 1
        images += batch["label"].shape[0]
        state["iteration"] += 1
        bar.update(1)
        bar.set_postfix_str(
            f"ep {state['epoch'] + 1} "
            + " ".join(f"{k} {v:.4f}" for k, v in values.items())
            + f" lr {lr:.2e}",
            refresh=False,
        )
        if callback is not None:
            callback({"epoch": state["epoch"], "iteration": state["iteration"], "losses": values, "lr": lr})
    seconds = time.perf_counter() - start
    loss = distributed.all_mean(d, {k: v / max(steps, 1) for k, v in sums.items()})
    return {"loss": loss, "lr": lr, "images": images * d.world, "seconds": seconds}


# --- checkpoints -----------------------------------------------------------------------------------


def save_last(run: Run, d: Dist, model, optimizer, scheduler, scaler, state: Mapping[str, Any]) -> None:
    rngs = distributed.all_gather(d, rng_state())  # every rank's streams, so each resumes its own
    if d.main:
        atomic_torch_save(
            {
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "scaler": scaler.state_dict(),
                "rng": rngs,
                "epoch": state["epoch"],  # completed epochs
                "iteration": state["iteration"],
                "best_mIoU": state["best_mIoU"],
                "best_epoch": state["best_epoch"],
                "world_size": d.world,
                "run_id": state["run_id"],
            },
            run.last,
        )


def resume(run: Run, d: Dist, model, optimizer, scheduler, scaler, state: dict[str, Any]) -> None:
    ckpt = load_checkpoint(run.last, map_location=d.device)
    model.load_state_dict(ckpt["model"])
    optimizer.load_state_dict(ckpt["optimizer"])
    scheduler.load_state_dict(ckpt["scheduler"])
    scaler.load_state_dict(ckpt["scaler"])
    for key in ("epoch", "iteration", "best_mIoU", "best_epoch"):
        state[key] = ckpt[key]
    if d.rank < len(ckpt["rng"]) and ckpt["world_size"] == d.world:
        set_rng_state(ckpt["rng"][d.rank])
    else:  # a different world size: fresh per-rank streams (data order is still seeded by epoch)
        seed_everything(1_000_003 * state["epoch"] + d.rank)


# --- one run ---------------------------------------------------------------------------------------


def _fit(cfg: dict[str, Any], run: Run, d: Dist, callback: Callback | None) -> Path:
    tcfg, ecfg = cfg["train"], cfg.get("eval") or {}
    seed, epochs = int(cfg.get("seed", 0)), int(tcfg["epochs"])
    precision = tcfg.get("precision", "fp32")
    if precision not in PRECISIONS:
        raise LusegError(f"train.precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    if precision == "amp" and d.device.type != "cuda":
        raise LusegError("train.precision amp needs a CUDA device; use bf16 on CPU")
    torch.set_num_threads(_threads(cfg, run, d))
    configure_determinism(bool(tcfg.get("deterministic", False)), d.device)

    seed_everything(seed)  # identical initial weights on every rank
    train_set = build_dataset(cfg["data"], "train", train=True, seed=seed)
    val_set = build_dataset(cfg["data"], "validation", train=False, seed=seed)
    model = build_model(cfg["model"]).to(d.device)
    if tcfg.get("channels_last"):
        model.to(memory_format=torch.channels_last)
    optimizer = build_optimizer(model, tcfg.get("optimizer") or {})
    sampler = None
    if d.world > 1:
        sampler = torch.utils.data.DistributedSampler(
            train_set, num_replicas=d.world, rank=d.rank, shuffle=True, seed=seed, drop_last=True
        )
    num_workers = int(cfg["data"].get("num_workers") or 0)
    loader = make_loader(
        train_set, int(tcfg["batch_size"]), train=True, seed=seed, num_workers=num_workers, sampler=sampler,
        pin_memory=d.device.type == "cuda",
    )  # fmt: skip
    scheduler = build_scheduler(optimizer, tcfg.get("schedule"), len(loader), epochs)
    scaler = torch.amp.GradScaler(d.device.type, enabled=precision == "amp")
    state: dict[str, Any] = {
        "epoch": 0,
        "iteration": 0,
        "best_mIoU": None,
        "best_epoch": None,
        "run_id": run_id(cfg),
    }
    _write_start(run, d, cfg)  # only once data, model and optimizer are built: a bad set-up writes nothing
    seed_everything(seed + d.rank)  # per-rank streams for anything random inside the model
    if run.last.is_file():
        resume(run, d, model, optimizer, scheduler, scaler, state)
        if d.main:
            run.write_metrics([r for r in run.read_metrics() if r["epoch"] <= state["epoch"]])
            print(f"resuming {run.path} after epoch {state['epoch']}/{epochs}", file=sys.stderr)
    net = model
    if d.world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model,
            device_ids=[d.device.index] if d.device.type == "cuda" else None,
            find_unused_parameters=bool(tcfg.get("ddp_find_unused", False)),
        )

    eval_precision = ecfg.get("precision") or "fp32"
    eval_bs = int(ecfg.get("batch_size") or tcfg["batch_size"])
    stop_after = tcfg.get("stop_after_epochs")
    bar = tqdm(
        total=epochs * len(loader), initial=state["iteration"], desc=run.path.name, file=sys.stderr,
        disable=not d.main, dynamic_ncols=True, mininterval=0.5, unit="it",
    )  # fmt: skip
    try:
        while state["epoch"] < epochs:
            if stop_after is not None and state["epoch"] >= int(stop_after):
                bar.close()
                if d.main:
                    print(
                        f"stopped after epoch {state['epoch']} (train.stop_after_epochs); rerun to continue"
                    )
                return run.path
            set_epoch(loader, state["epoch"])
            result = train_epoch(
                net, model, loader, optimizer, scheduler, scaler, tcfg, d, state, bar, callback
            )
            start = time.perf_counter()
            distributed.sync_buffers(d, model)
            counts = count_split(
                model, val_set, batch_size=eval_bs, precision=eval_precision, keep_images=False,
                channels_last=bool(tcfg.get("channels_last")), num_workers=num_workers, dist=d,
            )  # fmt: skip
            result.update(val=counts.total.compute(), val_seconds=time.perf_counter() - start)
            with _deferred_interrupts():  # a signal while saving waits until the epoch is on disk
                record = end_epoch(run, d, model, optimizer, scheduler, scaler, state, result)
            if d.main:
                bar.write(_epoch_line(record, epochs), file=sys.stderr)
        bar.close()
        _finish(cfg, run, d, model, ecfg, eval_precision, eval_bs, num_workers)
    except KeyboardInterrupt:
        bar.close()
        if not run.last.is_file():  # a first attempt stopped in epoch 1 keeps nothing (_train)
            raise TrainingInterrupted(
                f"interrupted: in epoch 1/{epochs}, before the first checkpoint; "
                "rerun the same command to start again"
            ) from None
        raise TrainingInterrupted(
            f"interrupted: {run.last} holds the end of epoch {state['epoch']}/{epochs}; "
            "rerun the same command to resume"
        ) from None
    except BaseException:
        bar.close()  # so the error line that follows stands on its own line
        raise
    return run.path


def end_epoch(run: Run, d: Dist, model, optimizer, scheduler, scaler, state, result) -> dict[str, Any]:
    """Model selection on validation mIoU, then best.pt (if better), metrics.jsonl, last.pt."""
    val = result["val"]
    state["epoch"] += 1
    score = val["mIoU"] if math.isfinite(val["mIoU"]) else -1.0  # no obstacle anywhere: still keep one
    improved = state["best_mIoU"] is None or score > state["best_mIoU"]
    if improved:
        state["best_mIoU"], state["best_epoch"] = score, state["epoch"]
    record = {
        "epoch": state["epoch"],
        "iteration": state["iteration"],
        "lr": result["lr"],
        "loss": result["loss"],
        "val": val,
        "best": improved,
        "images": result["images"],
        "seconds": {"train": result["seconds"], "val": result["val_seconds"]},
        "images_per_s": result["images"] / max(result["seconds"], 1e-9),
    }
    if d.main:
        if improved:
            best = {"model": model.state_dict(), "epoch": state["epoch"], "val_mIoU": val["mIoU"]}
            atomic_torch_save({**best, "selected_on": "validation", "run_id": state["run_id"]}, run.best)
        run.write_metrics([*run.read_metrics(), record])
    save_last(run, d, model, optimizer, scheduler, scaler, state)
    distributed.barrier(d)
    return record


@contextlib.contextmanager
def _deferred_interrupts():
    """Hold SIGINT/SIGTERM until the block ends, then raise KeyboardInterrupt (checkpoints stay whole)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: caught.append(signum)) for sig in _SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if caught:
        raise KeyboardInterrupt


_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _epoch_line(record: Mapping[str, Any], epochs: int) -> str:
    loss = " ".join(f"{k} {v:.4f}" for k, v in record["loss"].items())
    miou = record["val"]["mIoU"]
    shown = f"{100 * miou:.2f}%" if math.isfinite(miou) else "n/a"
    return (
        f"epoch {record['epoch']}/{epochs}  {loss}  lr {record['lr']:.2e}  val mIoU {shown}"
        f"{' (best)' if record['best'] else ''}  {record['seconds']['train']:.1f}s "
        f"{record['images_per_s']:.1f} img/s"
    )


def _threads(cfg: Mapping[str, Any], run: Run, d: Dist) -> int:
    """The intra-op thread count of this run, always set explicitly (docs/reproducibility.md).

    `torch.set_num_threads` is also what turns MKL's dynamic thread count off: without it, MKL may
    run a GEMM on fewer threads when the machine is busy, which changes the summation order. A
    resumed run keeps the count its env.json recorded unless the config sets `threads`; a different
    count is warned about, since results are bit-exact only at the same count.
    """
    recorded = None
    if d.main and run.env.is_file():
        with contextlib.suppress(LusegError):
            recorded = read_json(run.env).get("threads")
    threads = int(cfg.get("threads") or recorded or torch.get_num_threads())
    if recorded and recorded != threads:
        print(
            f"warning: {run.path} was started with {recorded} threads and continues with {threads} "
            "(config threads): the result will not be bit-identical to an uninterrupted run",
            file=sys.stderr,
        )
    return int(distributed.broadcast_object(d, threads))


def _write_start(run: Run, d: Dist, cfg: Mapping[str, Any]) -> None:
    if not d.main:
        return
    if not run.config.is_file():
        run.write_config(cfg)
    env = environment(d.device, d.world)
    if run.env.is_file():  # a resumed run keeps its first record and lists the restarts
        first = read_json(run.env)
        first.setdefault("resumed", []).append(
            {k: env[k] for k in ("start_time", "argv", "git_commit", "host")}
        )
        env = first
    write_json(run.env, env)


def _peak_memory_mb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def _finish(cfg, run: Run, d: Dist, model, ecfg, eval_precision: str, eval_bs: int, num_workers: int) -> None:
    """timing.json, the test evaluation of best.pt, then DONE (rank 0 writes)."""
    records = run.read_metrics() if d.main else []
    if d.main:
        train_s = sum(r["seconds"]["train"] for r in records)
        write_json(
            run.timing,
            {
                "train_seconds_per_epoch": train_s / max(len(records), 1),
                "val_seconds_per_epoch": sum(r["seconds"]["val"] for r in records) / max(len(records), 1),
                "train_images_per_s": sum(r["images"] for r in records) / max(train_s, 1e-9),
                "epochs": len(records),
                "batch_size": cfg["train"]["batch_size"],
                "size": cfg["data"].get("size"),
                "precision": cfg["train"].get("precision", "fp32"),
                "channels_last": bool(cfg["train"].get("channels_last")),
                "device": str(d.device),
                "world_size": d.world,
                "threads": torch.get_num_threads(),
                "peak_memory_mb": _peak_memory_mb(d.device),
            },
        )
    if ecfg.get("test_after_train", True):
        distributed.barrier(d)
        ckpt = load_checkpoint(run.best, map_location=d.device)
        model.load_state_dict(ckpt["model"])
        test_set = build_dataset(cfg["data"], "test", train=False, seed=int(cfg.get("seed", 0)))
        counts = count_split(
            model, test_set, batch_size=eval_bs, precision=eval_precision, num_workers=num_workers, dist=d,
            channels_last=bool(cfg["train"].get("channels_last")), progress="test",
        )  # fmt: skip
        if d.main:
            record = write_eval(
                run,
                "test",
                counts,
                {"run_id": run_id(cfg), "model": model_label(cfg), "dataset": cfg["data"].get("dataset"),
                 "profile": cfg.get("profile"), "recipe": cfg.get("recipe"), "seed": cfg.get("seed"),
                 "checkpoint": "best", "checkpoint_epoch": int(ckpt["epoch"]), "selected_on": "validation",
                 "precision": eval_precision, "device": str(d.device), "world_size": d.world},
            )  # fmt: skip
            m = record["metrics"]
            print(f"test mIoU {100 * m['mIoU']:.2f}% (best.pt, epoch {ckpt['epoch']})", file=sys.stderr)
    if d.main:
        run.mark_done()
    distributed.barrier(d)


# --- the public entry point ------------------------------------------------------------------------


ARTEFACTS = ("DONE", "config.yaml", "env.json", "metrics.jsonl", "timing.json", "viz.rrd")


def _wipe(run: Run) -> None:
    """--force: remove this run's artefacts (only the files the run store writes)."""
    import shutil

    for name in ARTEFACTS:
        (run.path / name).unlink(missing_ok=True)
    for folder in ("checkpoints", "eval"):
        shutil.rmtree(run.path / folder, ignore_errors=True)


def train(
    cfg: Mapping[str, Any],
    out_dir: str | Path,
    *,
    force: bool = False,
    teacher: str | Path | None = None,
    teacher_overrides: Mapping[str, Any] | None = None,
    device: str | None = None,
    callback: Callback | None = None,
    experiments: Path = EXPERIMENTS,
) -> Path:
    """Train the run `cfg` (a resolved config) in `out_dir`; resume it if it was interrupted.

    A folder with DONE is skipped unless `force`; a folder holding a different config is refused.
    `teacher`: a finished Stage I run folder for a Stage II model; without it the matching Stage I run
    is trained (or reused) beside `out_dir`, configured by `stage1_config(cfg, teacher_overrides)`.
    `callback(info)` runs after every iteration (tests use it to interrupt). Returns the run folder.
    Every config value is checked (luseg.config_schema) before anything is written.
    """
    check_config(cfg)
    if teacher is None and needs_teacher(cfg):
        check_config(stage1_config(cfg, teacher_overrides, experiments))
    d = distributed.setup(device)
    try:
        with _sigterm_as_interrupt():
            return _train(
                dict(cfg), Run(out_dir), d, force, teacher, teacher_overrides, callback, experiments
            )
    finally:
        distributed.teardown(d)


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM (a scheduler's pre-emption, `kill`) ends training like Ctrl-C: last.pt stays valid."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _train(cfg, run: Run, d: Dist, force, teacher, teacher_overrides, callback, experiments) -> Path:
    if teacher is not None:
        cfg = teacher_from_run(cfg, teacher)
    with distributed.own_run(d, run):
        return _train_owned(cfg, run, d, force, teacher_overrides, callback, experiments)


def _train_owned(cfg, run: Run, d: Dist, force, teacher_overrides, callback, experiments) -> Path:
    if force:
        if d.main:
            _wipe(run)
        distributed.barrier(d)
    elif run.config.is_file():
        run.check_config(cfg)  # before any work, so a mismatch costs nothing
    if run.is_done():
        if d.main:
            print(f"{run.path}: already done (DONE exists; --force to train again)")
        return run.path
    if needs_teacher(cfg):
        stage1 = stage1_config(cfg, teacher_overrides, experiments)
        stage1_run = Run(run.path.parent / run_id(stage1))
        if d.main:
            print(f"Stage I teacher: {stage1_run.path}", file=sys.stderr)
        _train(stage1, stage1_run, d, False, None, None, callback, experiments)
        if not stage1_run.is_done():  # stopped early (stop_after_epochs): Stage II cannot start yet
            return run.path
        cfg = merge(cfg, {"model": {"teacher_checkpoint": str(stage1_run.best.resolve())}})
    fresh = not run.config.is_file()
    try:
        return _fit(cfg, run, d, callback)
    except BaseException:
        # A first attempt that failed (or was stopped) before its first checkpoint leaves nothing, so
        # a corrected rerun is not refused as "a different config".
        if fresh and d.main and not run.last.is_file():
            _wipe(run)
        raise


# --- command line ----------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="model config name (experiments/models/<model>.yaml)")
    p.add_argument("--data", default=None, help="dataset root (default: the profile's data.root)")
    p.add_argument("--out", required=True, type=Path, help="run folder (created; resumed if it exists)")
    p.add_argument("--profile", default="cpu", help="smoke | cpu | paper (default: cpu)")
    p.add_argument(
        "--recipe",
        default=None,
        help="recipe name in the model YAML (default: the profile's, else reference)",
    )
    p.add_argument("--teacher", default=None, type=Path, help="finished Stage I run folder (Stage II models)")
    p.add_argument("--set", dest="overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE")
    p.add_argument(
        "--teacher-set", dest="teacher_overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
        help="extra overrides for the automatically trained Stage I run",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="train again even if the run is DONE")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: a GPU if there is one)")
    p.add_argument(
        "--experiments", type=Path, default=EXPERIMENTS, help="config folder (default: experiments/)"
    )


def config_from_args(args: argparse.Namespace) -> dict[str, Any]:
    overrides = parse_overrides(args.overrides)
    if args.data is not None:
        overrides = merge(overrides, {"data": {"root": str(args.data)}})
    return resolve(args.model, args.profile, args.recipe, overrides, experiments=args.experiments)


def _cmd_train(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    try:
        path = train(
            cfg, args.out, force=args.force, teacher=args.teacher,
            teacher_overrides=parse_overrides(args.teacher_overrides), device=args.device,
            experiments=args.experiments,
        )  # fmt: skip
    except KeyboardInterrupt as err:
        print(str(err) or "interrupted", file=sys.stderr)
        return 130
    if Run(path).is_done() and int(os.environ.get("RANK", 0)) == 0:
        print(f"run: {path}")
    return 0


def register(commands) -> None:
    add_arguments(commands.add("train", _cmd_train, "train a model (resumes an interrupted run)"))


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m luseg.training.trainer …` (the torchrun entry point) = `luseg train …`."""
    from luseg.cli import module_main

    return module_main("train", argv)


if __name__ == "__main__":
    sys.exit(main())
