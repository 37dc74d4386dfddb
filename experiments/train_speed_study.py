"""Which cheaper training steps pay on this CPU: forms of one training step timed round-robin.

    python experiments/train_speed_study.py --model luseg,inconseg --forms eager,channels_last,batch16,compile

Every form is the same optimisation step of the run's model (forward in train mode, the model's own loss,
backward, AdamW step) on random inputs at the profile's size, one process, `--threads` threads. The forms
are built once, then timed in rounds, one step of each form per round in turn, so that a neighbour on
this shared machine slows every form alike; the figure per form is the median over rounds of images/s
and the spread is the interquartile range. `batch16` runs 16 images a step (images/s is what counts,
the learning rate is the recipe's concern); `compile` is `torch.compile` of the model (inductor), its
compilation time reported apart and excluded from the steps.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from luseg.benchmark.bench_train import build_for_training, train_batch
from luseg.benchmark.measure import measured_on, timestamp
from luseg.config import resolve
from luseg.inference.precision import channels_last_batch
from luseg.runs import write_json
from luseg.training.optim import build_optimizer

FORMS = ("eager", "channels_last", "batch16", "compile")


class Form:
    """One way of running the training step: a model, its optimizer and a batch."""

    def __init__(self, name: str, cfg: dict, size: tuple[int, int], batch: int) -> None:
        torch.manual_seed(0)
        with tempfile.TemporaryDirectory() as tmp:
            self.model = build_for_training(cfg, Path(tmp))
        self.model.train()
        self.optimizer = build_optimizer(self.model, cfg["train"]["optimizer"])
        self.name, self.images = name, (16 if name == "batch16" else batch)
        self.batch = train_batch(size, self.images, seed=1)
        self.forward = self.model
        if name == "channels_last":
            self.model.to(memory_format=torch.channels_last)
            self.batch = channels_last_batch(self.batch)
        self.compile_s = 0.0
        if name == "compile":
            self.forward = torch.compile(self.model)
            start = time.perf_counter()
            self.step()  # the first call compiles forward and backward
            self.compile_s = time.perf_counter() - start
        self.step()  # warm-up

    def step(self) -> float:
        start = time.perf_counter()
        losses = self.model.loss(self.forward(self.batch), self.batch)
        self.optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        self.optimizer.step()
        return self.images / (time.perf_counter() - start)


def study(name: str, profile: str, forms: list[str], rounds: int) -> dict:
    cfg = resolve(name, profile, None)
    size, batch = tuple(cfg["data"]["size"]), int(cfg["train"]["batch_size"])
    built = [Form(f, cfg, size, batch) for f in forms]
    speeds: dict[str, list[float]] = {f.name: [] for f in built}
    for _ in range(rounds):
        for form in built:
            speeds[form.name].append(form.step())
    out = {"model": name, "profile": profile, "recipe": cfg["recipe"], "size": list(size), "forms": {}}
    eager = statistics.median(speeds[forms[0]])
    for form in built:
        values = sorted(speeds[form.name])
        q1, q3 = values[len(values) // 4], values[(3 * len(values)) // 4]
        median = statistics.median(values)
        out["forms"][form.name] = {
            "images": form.images, "images_per_s": median, "iqr": [q1, q3],
            "vs_first": median / eager, "compile_s": form.compile_s, "samples": values,
        }  # fmt: skip
        print(
            f"{name} {form.name:>13}: {median:6.2f} img/s (IQR {q1:.2f}-{q3:.2f}) {median / eager:.2f}x"
            + (f", compiled in {form.compile_s:.0f} s" if form.compile_s else ""),
            flush=True,
        )
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="luseg_rgb,luseg,inconseg,potcrackseg,clft")
    p.add_argument("--profile", default="cpu")
    p.add_argument("--forms", default=",".join(FORMS), help=f"comma-separated from {', '.join(FORMS)}")
    p.add_argument("--rounds", type=int, default=12)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    forms = [f.strip() for f in args.forms.split(",")]
    if bad := [f for f in forms if f not in FORMS]:
        print(f"error: unknown form {bad[0]!r} (choose from {', '.join(FORMS)})", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    rows = [study(m.strip(), args.profile, forms, args.rounds) for m in args.model.split(",")]
    record = {"threads": args.threads, "hardware": measured_on(torch.device("cpu")), "date": timestamp(),
              "rows": rows}  # fmt: skip
    if args.json:
        write_json(args.json, record)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
