"""Does CDFM cost inference time? Interleaved fast-path latency of LuSeg Stage II trained with and without it.

Issue 7 asks that Stage II with CDFM (λ = 1, a frozen Stage I teacher) and without it (λ = 0) run in the
same time. `luseg bench` measures models one after the other, so on a shared CPU slow drifts of the
machine land on one row or the other. This script removes that: it builds both networks (random weights,
same seed) and a second λ = 0 instance — the noise floor between two identical networks — then times
them round-robin, rotating the order each round, and prints the inference-graph digests and the
median / min / max milliseconds of each.

    python experiments/cdfm_latency.py [--profile paper] [--size 480x640] [--runs 16] [--teacher FILE]

Without `--teacher` a random Stage I teacher of the profile's depth is written to a temporary file.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

from luseg.benchmark.bench import STRIDE
from luseg.benchmark.synthetic import random_batch
from luseg.config import resolve
from luseg.data.size import SIZE_HELP, parse_size
from luseg.inference.fast import make_fast
from luseg.inference.fold import probe_batch
from luseg.inference.trace import graph_digest
from luseg.models import build_model


def build(profile: str, weight: float, teacher: Path | None, batch: dict, seed: int):
    overrides = {"model.contrastive_weight": weight}
    if teacher is not None:
        overrides["model.teacher_checkpoint"] = str(teacher)
    torch.manual_seed(seed)
    model = build_model(resolve("luseg", profile, overrides=overrides)["model"]).eval()
    return graph_digest(model, probe_batch(batch)), make_fast(model, batch, channels_last=True)


def main(argv: list[str] | None = None) -> dict[str, dict[str, float | str]]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--profile", default="paper")
    p.add_argument("--size", default=None, help=f"{SIZE_HELP} (default: the profile's data.size)")
    p.add_argument("--runs", type=int, default=16, help="timed forwards per network")
    p.add_argument("--teacher", type=Path, help="Stage I checkpoint (default: a random one)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    cfg = resolve("luseg", args.profile)
    size = parse_size(args.size, multiple=STRIDE) if args.size else cfg["data"]["size"]
    batch = random_batch(tuple(size), 1, torch.device("cpu"), seed=args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        teacher = args.teacher
        if teacher is None:
            teacher = Path(tmp) / "stage1.pt"
            depth = cfg["model"].get("encoder_depth", 152)
            torch.save(build_model({"name": "luseg_rgb", "encoder_depth": depth}).state_dict(), teacher)
        nets = {
            "cdfm (λ=1)": build(args.profile, 1.0, teacher, batch, args.seed),
            "no cdfm (λ=0)": build(args.profile, 0.0, None, batch, args.seed),
            "no cdfm, 2nd instance": build(args.profile, 0.0, None, batch, args.seed),
        }
    times: dict[str, list[float]] = {name: [] for name in nets}
    names = list(nets)
    with torch.inference_mode():
        for name in names:  # warm-up
            nets[name][1](batch)
        for i in range(args.runs):
            for name in names[i % len(names) :] + names[: i % len(names)]:
                start = time.perf_counter()
                nets[name][1](batch)
                times[name].append(1e3 * (time.perf_counter() - start))
    out = {}
    for name, (digest, fast) in nets.items():
        t = times[name]
        out[name] = {
            "graph_sha": digest,
            "median_ms": statistics.median(t),
            "min_ms": min(t),
            "max_ms": max(t),
        }
        print(
            f"{name:24s} graph {digest}  median {statistics.median(t):7.1f} ms  min {min(t):7.1f}  "
            f"max {max(t):7.1f}  [{fast.report.summary()}]"
        )
    return out


if __name__ == "__main__":
    main()
