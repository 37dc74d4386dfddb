"""Training throughput: `luseg bench-train` times full optimisation steps (issue 4's numbers).

One step = forward in train mode, the model's own loss (Lovász + CDFM for Stage II, with a frozen
teacher loaded from a file as in real training), backward, optimizer step — the work the trainer does
per batch, without data loading. Random weights and inputs (labels drawn from the three classes):
speed does not depend on them. Rows carry the hardware like `luseg bench` rows.
"""

from __future__ import annotations

import argparse
import datetime
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from luseg.benchmark.bench import PeakMemory, hardware, parse_size, random_batch
from luseg.config import parse_overrides, resolve
from luseg.evaluation.evaluate import autocast
from luseg.models.registry import build_model
from luseg.runs import write_json
from luseg.training.optim import build_optimizer

PRECISIONS = ("fp32", "bf16")


def train_batch(size: tuple[int, int], batch: int, seed: int) -> dict[str, Any]:
    out = random_batch(size, batch, torch.device("cpu"), seed=seed)
    out["label"] = torch.randint(0, 3, (batch, *size), generator=torch.Generator().manual_seed(seed))
    return out


def build_for_training(cfg: dict[str, Any], tmp: Path) -> torch.nn.Module:
    """The run's model; a Stage II model gets a (random) Stage I teacher file, as the trainer gives it."""
    model_cfg = dict(cfg["model"])
    if "teacher_checkpoint" in model_cfg:
        teacher_cfg = {**resolve("luseg_rgb", cfg["profile"], cfg.get("recipe"))["model"]}
        teacher_cfg["encoder_depth"] = model_cfg.get("encoder_depth", teacher_cfg["encoder_depth"])
        path = tmp / "teacher.pt"
        torch.save(build_model(teacher_cfg).state_dict(), path)
        model_cfg["teacher_checkpoint"] = str(path)
    return build_model(model_cfg)


def time_steps(
    model, optimizer, batch, precision: str, steps: int, warmup: int, channels_last: bool
) -> list[float]:
    device = torch.device("cpu")
    if channels_last:
        model.to(memory_format=torch.channels_last)
        batch = {
            k: v.contiguous(memory_format=torch.channels_last) if v.dim() == 4 else v
            for k, v in batch.items()
        }
    model.train()
    times = []
    for i in range(warmup + steps):
        start = time.perf_counter()
        with autocast(device, precision):
            losses = model.loss(model(batch), batch)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        optimizer.step()
        if i >= warmup:
            times.append(time.perf_counter() - start)
    return times


def bench_train(args: argparse.Namespace) -> list[dict[str, Any]]:
    rows = []
    for name in args.model.split(","):
        cfg = resolve(name, args.profile, args.recipe, parse_overrides(args.overrides))
        size = parse_size(args.size) if args.size else tuple(cfg["data"]["size"])
        batch_size = args.batch or int(cfg["train"]["batch_size"])
        for precision in args.precision.split(","):
            torch.manual_seed(0)
            with tempfile.TemporaryDirectory() as tmp:
                model = build_for_training(cfg, Path(tmp))
            optimizer = build_optimizer(model, cfg["train"]["optimizer"])
            batch = train_batch(size, batch_size, seed=1)
            with PeakMemory(torch.device("cpu")) as mem:
                times = time_steps(
                    model, optimizer, batch, precision, args.steps, args.warmup, args.channels_last
                )
            median = statistics.median(times)
            row = {
                "model": name, "profile": args.profile, "recipe": cfg["recipe"], "size": list(size),
                "batch": batch_size, "threads": torch.get_num_threads(),
                "precision": precision, "channels_last": args.channels_last, "steps": args.steps,
                "median_step_s": median, "train_images_per_s": batch_size / median,
                "step_seconds": times, "peak_mem_mb": mem.peak_mb, "peak_mem_kind": mem.kind,
                "hardware": hardware(torch.device("cpu")),
                "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            }  # fmt: skip
            rows.append(row)
            print(
                f"{name} {size[0]}x{size[1]} batch {batch_size} {precision}: {median:.2f} s/step, "
                f"{row['train_images_per_s']:.2f} images/s, peak {mem.peak_mb:.0f} MB",
                flush=True,
            )
    return rows


def _cmd(args: argparse.Namespace) -> int:
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = bench_train(args)
    if args.json:
        write_json(args.json, rows)
        print(f"wrote {args.json}")
    return 0


def register(commands: Any) -> None:
    p = commands.add(
        "bench-train", _cmd, "training images/s (forward + loss + backward + step) per precision"
    )
    p.add_argument("--model", default="luseg", help="model config names, comma-separated")
    p.add_argument("--profile", default="paper")
    p.add_argument("--recipe", default=None, help="recipe (default: the profile's, else reference)")
    p.add_argument("--size", default=None, help="HxW (default: the profile's data.size)")
    p.add_argument("--batch", type=int, default=None, help="batch size (default: the recipe's)")
    p.add_argument("--precision", default="fp32,bf16", help=f"comma-separated from {', '.join(PRECISIONS)}")
    p.add_argument("--channels-last", action="store_true")
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--set", dest="overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE")
