"""The generic trainer: `luseg train`.

One loop for every registered model. A model gives `forward(batch) -> dict` (with "logits") and
`loss(outputs, batch) -> dict` (with "total" and one entry per term); the trainer needs nothing else,
so the baselines train here unchanged. Per epoch: train (progress bar with the loss terms, lr, ETA),
validate on the *validation* split (obstacle mIoU), keep `best.pt` by that mIoU (never the test split;
with `train.ema` both use the weight average, luseg.training.averaging),
append a line to metrics.jsonl, save `last.pt`. At the end: timing.json, the test
evaluation from `best.pt` (`eval.test_after_train`, default on), then DONE.

Resume is per epoch: rerunning the same command on the same run folder continues from `last.pt`
(luseg.training.checkpoint), which always holds the state at the end of the last completed epoch. On
CPU with deterministic settings a resumed run ends bitwise equal to an uninterrupted one
(luseg.training.reproducibility). Ctrl-C or SIGTERM mid-epoch discards the partial epoch and exits with
code 130 and one line (luseg.training.interrupts). `train.stop_after_epochs: k` stops cleanly after k
epochs (for time-sliced jobs). The config is checked (luseg.config_schema) and the run folder locked
(luseg.runs.run_lock: a second trainer or evaluator is refused) before anything is written; a first
attempt that fails before its first checkpoint leaves no files behind.

Under torchrun (`torchrun --standalone --nproc-per-node 2 -m luseg.cli train ...`) the same code runs
data-parallel (luseg.distributed): DDP, a DistributedSampler for training, sharded evaluation with
summed counts, artefacts on rank 0 only.

Stage II LuSeg (`--model luseg`) needs a Stage I teacher (luseg.training.teacher). Without
`--teacher RUN`, the matching Stage I run is trained first in the same runs folder, in the sibling
folder named by its run id, or reused if it is DONE.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from luseg import distributed
from luseg.config import EXPERIMENTS
from luseg.config_schema import check_config
from luseg.data import build_dataset, make_loader, set_epoch
from luseg.distributed import Dist
from luseg.errors import LusegError
from luseg.evaluation.evaluate import count_split, to_device, write_eval
from luseg.inference.precision import autocast, lookup
from luseg.models.registry import build_model
from luseg.runs import Run, load_checkpoint, model_label, run_id
from luseg.track.live import LiveTracking
from luseg.training.averaging import WeightAverage
from luseg.training.checkpoint import Stateful, TrainState, load_last, save_best, save_last
from luseg.training.interrupts import TrainingInterrupted, deferred_interrupts, sigterm_as_interrupt
from luseg.training.optim import build_optimizer, build_scheduler
from luseg.training.reproducibility import configure_determinism, seed_everything, thread_count
from luseg.training.run_files import wipe, write_start, write_timing
from luseg.training.stopping import PlateauRule, plateau_gain, val_curve
from luseg.training.teacher import needs_teacher, stage1_config, stage1_run, teacher_from_run, with_teacher

Callback = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class TrainJob:
    """One run to train: its resolved config and folder, and what to do with an existing folder."""

    cfg: dict[str, Any]
    run: Run
    dist: Dist
    force: bool = False  # train again even if DONE
    teacher_overrides: Mapping[str, Any] | None = None  # for the automatically trained Stage I run
    callback: Callback | None = None  # after every iteration (tests use it to interrupt)
    experiments: Path = EXPERIMENTS


@dataclass
class TrainSetup:
    """What one process trains with, built from the config by `_build`."""

    dist: Dist
    model: nn.Module  # the bare network: checkpoints hold its state_dict
    net: nn.Module  # what the forward goes through: `model`, or its DDP wrapper
    loader: DataLoader
    val_set: Dataset
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    scaler: torch.amp.GradScaler
    # settings the loop reads (the `train:` / `eval:` / `data:` sections)
    precision: str
    grad_clip: float | None
    channels_last: bool
    eval_precision: str
    eval_batch_size: int
    num_workers: int
    ema: WeightAverage | None = None  # `train.ema`: validation and best.pt use the averaged weights

    def stateful(self) -> dict[str, Stateful]:
        """The parts whose state last.pt holds, by their key in it."""
        parts = {"model": self.model, "optimizer": self.optimizer, "scheduler": self.scheduler}
        return parts | {"scaler": self.scaler} | ({"ema": self.ema} if self.ema else {})

    def selected(self) -> nn.Module:
        """The network that is validated and saved as best.pt: the weight average, if there is one."""
        return self.ema.model if self.ema else self.model


# --- the public entry point ------------------------------------------------------------------------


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
        with sigterm_as_interrupt():
            cfg = dict(cfg) if teacher is None else teacher_from_run(cfg, teacher)
            job = TrainJob(cfg, Run(out_dir), d, force, teacher_overrides, callback, experiments)
            return _train(job)
    finally:
        distributed.teardown(d)


def _train(job: TrainJob) -> Path:
    """Own the run folder, train the Stage I teacher first where needed, then fit."""
    run, d = job.run, job.dist
    with distributed.own_run(d, run):
        if job.force:
            if d.main:
                wipe(run)
            distributed.barrier(d)
        elif run.config.is_file():
            run.check_config(job.cfg)  # before any work, so a mismatch costs nothing
        if run.is_done():
            if d.main:
                print(f"{run.path}: already done (DONE exists; --force to train again)")
            return run.path
        cfg = job.cfg
        if needs_teacher(cfg):
            stage1, teacher_run = stage1_run(cfg, run, job.teacher_overrides, job.experiments)
            if d.main:
                print(f"Stage I teacher: {teacher_run.path}", file=sys.stderr)
            _train(replace(job, cfg=stage1, run=teacher_run, force=False, teacher_overrides=None))
            if not teacher_run.is_done():  # stopped early (stop_after_epochs): Stage II cannot start yet
                return run.path
            cfg = with_teacher(cfg, teacher_run.best)
        fresh = not run.config.is_file()
        try:
            return _fit(cfg, run, d, job.callback)
        except BaseException:
            # A first attempt that failed (or was stopped) before its first checkpoint leaves nothing, so
            # a corrected rerun is not refused as "a different config".
            if fresh and d.main and not run.last.is_file():
                wipe(run)
            raise


# --- one run ---------------------------------------------------------------------------------------


def _fit(cfg: dict[str, Any], run: Run, d: Dist, callback: Callback | None) -> Path:
    tcfg = cfg["train"]
    seed, epochs = int(cfg.get("seed", 0)), int(tcfg["epochs"])
    lookup(tcfg.get("precision", "fp32"), "train", device=d.device, key="train.precision")
    torch.set_num_threads(thread_count(cfg, run, d))
    configure_determinism(bool(tcfg.get("deterministic", False)), d.device)

    seed_everything(seed)  # identical initial weights on every rank
    s = _build(cfg, d)
    state = TrainState(run_id(cfg))
    write_start(run, d, cfg)  # only once data, model and optimizer are built: a bad set-up writes nothing
    seed_everything(seed + d.rank)  # per-rank streams for anything random inside the model
    if run.last.is_file():
        load_last(run, d, s.stateful(), state)
        if d.main:
            print(f"resuming {run.path} after epoch {state.epoch}/{epochs}", file=sys.stderr)
    history = _kept_history(run, d, state.epoch)
    rule = PlateauRule.from_config(tcfg)
    live = LiveTracking.start(cfg, run, enabled=d.main)  # MLflow / TensorBoard, when asked for
    if d.world > 1:
        s.net = torch.nn.parallel.DistributedDataParallel(
            s.model,
            device_ids=[d.device.index] if d.device.type == "cuda" else None,
            find_unused_parameters=bool(tcfg.get("ddp_find_unused", False)),
        )

    stop_after = tcfg.get("stop_after_epochs")
    bar = tqdm(
        total=epochs * len(s.loader), initial=state.iteration, desc=run.path.name, file=sys.stderr,
        disable=not d.main, dynamic_ncols=True, mininterval=0.5, unit="it",
    )  # fmt: skip
    try:
        while state.epoch < epochs and not (rule and rule.reached(history)):
            if stop_after is not None and state.epoch >= int(stop_after):
                bar.close()
                if d.main:
                    print(f"stopped after epoch {state.epoch} (train.stop_after_epochs); rerun to continue")
                live.update("KILLED")
                return run.path
            set_epoch(s.loader, state.epoch)
            result = train_epoch(s, state, bar, callback)
            start = time.perf_counter()
            distributed.sync_buffers(d, s.selected())
            counts = count_split(
                s.selected(), s.val_set, batch_size=s.eval_batch_size, precision=s.eval_precision,
                keep_images=False, channels_last=s.channels_last, num_workers=s.num_workers, dist=d,
            )  # fmt: skip
            result.update(val=counts.total.compute(), val_seconds=time.perf_counter() - start)
            with deferred_interrupts():  # a signal while saving waits until the epoch is on disk
                record = end_epoch(run, s, state, result)
            history.append(float(record["val"]["mIoU"]))
            if d.main:
                bar.write(_epoch_line(record, epochs), file=sys.stderr)
                live.update()
        bar.close()
        if d.main and rule and state.epoch < epochs:
            print(_plateau_line(rule, history), file=sys.stderr)
        _finish(cfg, run, s)
        live.update()
    except KeyboardInterrupt:
        bar.close()
        live.update("KILLED")
        if not run.last.is_file():  # a first attempt stopped in epoch 1 keeps nothing (_train)
            raise TrainingInterrupted(
                f"interrupted: in epoch 1/{epochs}, before the first checkpoint; "
                "rerun the same command to start again"
            ) from None
        raise TrainingInterrupted(
            f"interrupted: {run.last} holds the end of epoch {state.epoch}/{epochs}; "
            "rerun the same command to resume"
        ) from None
    except BaseException:
        bar.close()  # so the error line that follows stands on its own line
        live.update("FAILED")
        raise
    return run.path


def _kept_history(run: Run, d: Dist, epochs_done: int) -> list[float]:
    """Validation mIoU of the epochs the checkpoint holds; metrics.jsonl is cut back to them.

    A kill between an epoch's metrics line and its last.pt leaves a line that the resumed run will
    write again, so the file is cut (atomically) to the epochs last.pt holds before training goes on.
    """
    records = run.read_metrics()
    kept = [r for r in records if r["epoch"] <= epochs_done]
    if d.main and len(kept) != len(records):
        run.write_metrics(kept)
    return val_curve(kept)


def _plateau_line(rule: PlateauRule, history: list[float]) -> str:
    gain = plateau_gain(history, rule.window)
    return (
        f"stopped after epoch {len(history)}: validation mIoU has plateaued (the last {rule.window} epochs "
        f"gained {gain:+.2f} points over the best before them, below {rule.min_gain})"
    )


def _build(cfg: Mapping[str, Any], d: Dist) -> TrainSetup:
    """Datasets, model, optimizer, loader, schedule and GradScaler of a run (the net is not wrapped yet)."""
    tcfg, ecfg = cfg["train"], cfg.get("eval") or {}
    seed, epochs = int(cfg.get("seed", 0)), int(tcfg["epochs"])
    precision = tcfg.get("precision", "fp32")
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
    scaler = torch.amp.GradScaler(d.device.type, enabled=lookup(precision).grad_scaler)
    return TrainSetup(
        dist=d, model=model, net=model, loader=loader, val_set=val_set, optimizer=optimizer,
        scheduler=scheduler, scaler=scaler, precision=precision, grad_clip=tcfg.get("grad_clip"),
        channels_last=bool(tcfg.get("channels_last")), eval_precision=ecfg.get("precision") or "fp32",
        eval_batch_size=int(ecfg.get("batch_size") or tcfg["batch_size"]), num_workers=num_workers,
        ema=WeightAverage.from_config(tcfg, model),
    )  # fmt: skip


# --- one epoch -------------------------------------------------------------------------------------


def train_epoch(s: TrainSetup, state: TrainState, bar: tqdm, callback: Callback | None) -> dict[str, Any]:
    """One pass over the training loader; returns the epoch's mean loss terms, images and seconds."""
    s.net.train()
    sums: dict[str, float] = {}
    steps = images = 0
    start = time.perf_counter()
    for batch in s.loader:
        batch = to_device(batch, s.dist.device, s.channels_last)
        with autocast(s.dist.device, s.precision):
            outputs = s.net(batch)
            losses = s.model.loss(outputs, batch)
        s.optimizer.zero_grad(set_to_none=True)
        s.scaler.scale(losses["total"]).backward()
        if s.grad_clip:
            s.scaler.unscale_(s.optimizer)
            torch.nn.utils.clip_grad_norm_(s.model.parameters(), float(s.grad_clip))
        s.scaler.step(s.optimizer)
        s.scaler.update()
        if s.ema:
            s.ema.update(s.model)
        lr = s.optimizer.param_groups[0]["lr"]  # the lr this step used
        s.scheduler.step()
        values = {k: float(v.detach()) for k, v in losses.items()}
        if not math.isfinite(values["total"]):
            raise LusegError(
                f"non-finite loss at epoch {state.epoch + 1}, iteration {state.iteration}: {values}"
            )
        for key, value in values.items():
            sums[key] = sums.get(key, 0.0) + value
        steps += 1
        images += batch["label"].shape[0]
        state.iteration += 1
        bar.update(1)
        bar.set_postfix_str(
            f"ep {state.epoch + 1} " + " ".join(f"{k} {v:.4f}" for k, v in values.items()) + f" lr {lr:.2e}",
            refresh=False,
        )
        if callback is not None:
            callback({"epoch": state.epoch, "iteration": state.iteration, "losses": values, "lr": lr})
    seconds = time.perf_counter() - start
    loss = distributed.all_mean(s.dist, {k: v / max(steps, 1) for k, v in sums.items()})
    return {"loss": loss, "lr": lr, "images": images * s.dist.world, "seconds": seconds}


def end_epoch(run: Run, s: TrainSetup, state: TrainState, result: Mapping[str, Any]) -> dict[str, Any]:
    """Model selection on validation mIoU, then best.pt (if better), metrics.jsonl, last.pt."""
    d, val = s.dist, result["val"]
    state.epoch += 1
    score = val["mIoU"] if math.isfinite(val["mIoU"]) else -1.0  # no obstacle anywhere: still keep one
    improved = state.best_mIoU is None or score > state.best_mIoU
    if improved:
        state.best_mIoU, state.best_epoch = score, state.epoch
    record = {
        "epoch": state.epoch,
        "iteration": state.iteration,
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
            save_best(run, s.selected(), state, val["mIoU"])
        run.write_metrics([*run.read_metrics(), record])
    save_last(run, d, s.stateful(), state)
    distributed.barrier(d)
    return record


def _epoch_line(record: Mapping[str, Any], epochs: int) -> str:
    loss = " ".join(f"{k} {v:.4f}" for k, v in record["loss"].items())
    miou = record["val"]["mIoU"]
    shown = f"{100 * miou:.2f}%" if math.isfinite(miou) else "n/a"
    return (
        f"epoch {record['epoch']}/{epochs}  {loss}  lr {record['lr']:.2e}  val mIoU {shown}"
        f"{' (best)' if record['best'] else ''}  {record['seconds']['train']:.1f}s "
        f"{record['images_per_s']:.1f} img/s"
    )


# --- the end of a run ------------------------------------------------------------------------------


def _finish(cfg: Mapping[str, Any], run: Run, s: TrainSetup) -> None:
    """timing.json, the test evaluation of best.pt, then DONE (rank 0 writes)."""
    d = s.dist
    write_timing(run, d, cfg)
    if (cfg.get("eval") or {}).get("test_after_train", True):
        distributed.barrier(d)
        _test_best(cfg, run, s)
    if d.main:
        run.mark_done()
    distributed.barrier(d)


def _test_best(cfg: Mapping[str, Any], run: Run, s: TrainSetup) -> None:
    """eval/test.json + counts of best.pt: the run's reported numbers."""
    d = s.dist
    ckpt = load_checkpoint(run.best, map_location=d.device)
    s.model.load_state_dict(ckpt["model"])
    test_set = build_dataset(cfg["data"], "test", train=False, seed=int(cfg.get("seed", 0)))
    counts = count_split(
        s.model, test_set, batch_size=s.eval_batch_size, precision=s.eval_precision,
        num_workers=s.num_workers, dist=d, channels_last=s.channels_last, progress="test",
    )  # fmt: skip
    if not d.main:
        return
    record = write_eval(
        run,
        "test",
        counts,
        {"run_id": run_id(cfg), "model": model_label(cfg), "dataset": cfg["data"].get("dataset"),
         "profile": cfg.get("profile"), "recipe": cfg.get("recipe"), "seed": cfg.get("seed"),
         "checkpoint": "best", "checkpoint_epoch": int(ckpt["epoch"]), "selected_on": "validation",
         "precision": s.eval_precision, "device": str(d.device), "world_size": d.world},
    )  # fmt: skip
    m = record["metrics"]
    print(f"test mIoU {100 * m['mIoU']:.2f}% (best.pt, epoch {ckpt['epoch']})", file=sys.stderr)
