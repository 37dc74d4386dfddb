"""Training throughput: `luseg bench-train` times full optimisation steps.

One step = forward in train mode, the model's own loss (Lovász + CDFM for Stage II, with a frozen
teacher loaded from a file as in real training), backward, optimizer step — the work the trainer does
per batch, without data loading. Random weights and inputs (labels drawn from the three classes):
speed does not depend on them. Rows carry the hardware like `luseg bench` rows.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from luseg.benchmark.bench import STRIDE, torch_threads
from luseg.benchmark.measure import PeakMemory, measured_on, timestamp
from luseg.benchmark.synthetic import random_batch
from luseg.config import parse_overrides, resolve
from luseg.data.size import SIZE_HELP, parse_size
from luseg.inference.precision import autocast, channels_last_batch, lookup, names
from luseg.models.registry import build_model
from luseg.runs import write_json
from luseg.training.optim import build_optimizer

CPU = torch.device("cpu")
PRECISIONS = names("train", device=CPU)  # the training precisions a CPU runs


def train_batch(size: tuple[int, int], batch: int, seed: int) -> dict[str, Any]:
    out = random_batch(size, batch, CPU, seed=seed)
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
    if channels_last:
        model.to(memory_format=torch.channels_last)
        batch = channels_last_batch(batch)
    model.train()
    times = []
    for i in range(warmup + steps):
        start = time.perf_counter()
        with autocast(CPU, precision):
            losses = model.loss(model(batch), batch)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        optimizer.step()
        if i >= warmup:
            times.append(time.perf_counter() - start)
    return times


def bench_train(args: argparse.Namespace) -> list[dict[str, Any]]:
    rows = []
    precisions = [
        lookup(p.strip(), "train", device=CPU, key="--precision").name for p in args.precision.split(",")
    ]
    size_flag = parse_size(args.size, multiple=STRIDE) if args.size else None
    for name in args.model.split(","):
        cfg = resolve(name, args.profile, args.recipe, parse_overrides(args.overrides))
        size = size_flag or tuple(cfg["data"]["size"])
        batch_size = args.batch or int(cfg["train"]["batch_size"])
        for precision in precisions:
            torch.manual_seed(0)
            with tempfile.TemporaryDirectory() as tmp:
                model = build_for_training(cfg, Path(tmp))
            optimizer = build_optimizer(model, cfg["train"]["optimizer"])
            batch = train_batch(size, batch_size, seed=1)
            with PeakMemory(CPU) as mem:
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
                "hardware": measured_on(CPU), "date": timestamp(),
            }  # fmt: skip
            rows.append(row)
            print(
                f"{name} {size[0]}x{size[1]} batch {batch_size} {precision}: {median:.2f} s/step, "
                f"{row['train_images_per_s']:.2f} images/s, peak {mem.peak_mb:.0f} MB",
                flush=True,
            )
    return rows


def _cmd(args: argparse.Namespace) -> int:
    with torch_threads(args.threads):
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
    p.add_argument(
        "--size", default=None, help=f"{SIZE_HELP}; multiples of {STRIDE} (default: the profile's data.size)"
    )
    p.add_argument("--batch", type=int, default=None, help="batch size (default: the recipe's)")
    p.add_argument("--precision", default="fp32,bf16", help=f"comma-separated from {', '.join(PRECISIONS)}")
    p.add_argument("--channels-last", action="store_true")
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--set", dest="overrides", nargs="+", action="extend", default=[], metavar="KEY=VALUE")
