"""Shared test setup: one intra-op thread, parameter counting, simulator frames made once per session.

Two runs of the suite:

    pytest -m "not slow"     the quick run: everything but the tests marked `slow` (those that train to
                             a result or render, more than a few seconds each); what to run while editing
    pytest                   everything, the slow tests included (CI, before a merge)

Helpers shared by several test modules live beside them: `conftest.py` (here), `dataset_files.py` (tiny
PNG datasets in both layouts) and `make_report_fixture.py` (the golden report's run folders).
"""

from __future__ import annotations

import atexit
import importlib.util
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn


def reference_fixture(name: str) -> Path:
    """A folder of the reference fixtures (published sample frames, reference state_dict keys).

    They are not part of the repository: a `shared/` folder next to the checkout, or inside it, holds
    them. Returns the path under the first `shared/` that has `fixtures/<name>`, else under the checkout's
    own `shared/` (which then does not exist, and the tests that need it skip or fail on that path)."""
    repo = Path(__file__).resolve().parents[1]
    roots = (repo.parent / "shared", repo / "shared")
    root = next((r for r in roots if (r / "fixtures" / name).is_dir()), repo / "shared")
    return root / "fixtures" / name


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread for every test: the networks here are tiny, and on a 2-core machine (CI, or
    busy with other work) two OpenMP threads spin-wait and run several times slower than one."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def experiment_script(name: str):
    """The module experiments/<name>.py (a script outside the package), freshly loaded."""
    path = Path(__file__).parents[1] / "experiments" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def param_count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


_FRAMES: dict[tuple[int, int, int], Path] = {}


def simulator_frames(n: int = 12, size: tuple[int, int] = (64, 96)) -> Path:
    """`n` frames (H, W = `size`) from the project's lunar simulator, generated once per test session into a
    temporary folder (removed at exit), with an `all` split listing every frame."""
    from data_tools.sim.simulate import simulate

    key = (n, *size)
    if key not in _FRAMES:
        base = Path(tempfile.mkdtemp(prefix="luseg-sim-frames-"))
        atexit.register(shutil.rmtree, base, ignore_errors=True)
        root = base / "sim"
        # One rough-terrain family (LR: craters and rocks in every frame), one trajectory.
        simulate(root, frames=n, size=size, scene_list="LR", frames_per_terrain=n, seed=0,
                 workers=1, progress=False)  # fmt: skip
        names = [
            x
            for split in ("train", "validation", "test")
            for x in (root / f"{split}.txt").read_text().split()
        ]
        assert len(names) == n
        (root / "all.txt").write_text("\n".join(names) + "\n")
        _FRAMES[key] = root
    return _FRAMES[key]


def synthetic_frames(n: int = 12, size: int = 64, seed: int = 0) -> dict[str, torch.Tensor]:
    """Structured lunar-like frames: noisy regolith with a depth ramp, dark craters (class 1) that dip
    in depth and bright rocks (class 2) that stick out."""
    g = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size]
    rgb = np.empty((n, 3, size, size), np.float32)
    depth = np.empty((n, 1, size, size), np.float32)
    label = np.zeros((n, size, size), np.int64)
    for i in range(n):
        grey = 0.45 + 0.08 * g.standard_normal((size, size))
        d = 0.3 + 0.7 * yy[::-1] / size
        for cls in (1, 1, 2, 2):
            cy, cx, r = g.integers(10, size - 10), g.integers(10, size - 10), g.integers(5, 10)
            disc = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
            label[i][disc] = cls
            grey[disc] += -0.3 if cls == 1 else 0.35
            d = np.where(disc, d + (0.15 if cls == 1 else -0.15), d)
        rgb[i] = np.clip(grey, 0, 1)[None]
        depth[i, 0] = d / d.max()
    return {"rgb": torch.from_numpy(rgb), "depth": torch.from_numpy(depth), "label": torch.from_numpy(label)}


def obstacle_miou(pred: torch.Tensor, label: torch.Tensor) -> float:
    ious = []
    for c in (1, 2):
        inter = ((pred == c) & (label == c)).sum().item()
        union = ((pred == c) | (label == c)).sum().item()
        ious.append(inter / union)
    return sum(ious) / 2


def overfit(model: torch.nn.Module, data: dict, steps: int, lr: float) -> float:
    """Adam on random batches of 4 of the frames; then the obstacle mIoU on those frames in eval mode,
    with BN statistics recomputed over them (after a few dozen fast-moving steps, the momentum-0.1
    running averages still lag behind the weights)."""
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    g = torch.Generator().manual_seed(0)
    n = len(data["label"])
    model.train()
    for _ in range(steps):
        idx = torch.randperm(n, generator=g)[:4]
        b = {k: v[idx] for k, v in data.items()}
        loss = model.loss(model(b), b)
        opt.zero_grad()
        loss["total"].backward()
        opt.step()
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.reset_running_stats()
            m.momentum = None  # cumulative average
    with torch.no_grad():
        for i in range(0, n, 4):
            model({k: v[i : i + 4] for k, v in data.items()})
        model.eval()
        pred = model(data)["logits"].argmax(1)
    return obstacle_miou(pred, data["label"])


class TinyRGBD(nn.Module):
    """RGB-D in, 3-class logits out: one 3x3 conv, ReLU, 1x1 head; cross-entropy. Tests register it under
    their own names (a second name for the same class is allowed) to train real runs in seconds."""

    def __init__(self, width: int = 4, num_classes: int = 3) -> None:
        super().__init__()
        self.stem = nn.Conv2d(4, width, 3, padding=1)
        self.head = nn.Conv2d(width, num_classes, 1)

    def forward(self, batch):
        return {"logits": self.head(F.relu(self.stem(torch.cat([batch["rgb"], batch["depth"]], 1))))}

    def loss(self, outputs, batch):
        ce = F.cross_entropy(outputs["logits"].float(), batch["label"], ignore_index=255)
        return {"total": ce, "ce": ce}


# A two-epoch SGD recipe for the tiny test models (sweep and reliability tests write it as recipes/tiny.yaml).
TINY_RECIPE = """
train:
  epochs: 2
  batch_size: 2
  optimizer: {name: sgd, lr: 0.05, momentum: 0.9, weight_decay: 0.0}
  schedule: {name: exponential, gamma: 0.9}
  grad_clip: null
  precision: fp32
  deterministic: true
eval: {batch_size: 2}
data: {depth_mode: max, augment: null}
seed: 0
"""


def assert_refused(capsys, base: list[str], cases: list[tuple[list[str], str]]) -> None:
    """Each `(extra arguments, message)` of `cases`: `luseg *base *extra` exits 2 with one line holding message."""
    from luseg.cli import main

    for args, message in cases:
        assert main([*base, *args]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, (args, err)


@pytest.fixture(autouse=True)
def torch_fast_form(request, monkeypatch, tmp_path_factory):
    """`fast` on a CPU measures its forms and caches the choice in the user's cache folder: tests get a
    cache file of their own, and see the torch fast path (bf16 where native, else fp32) forced, so that
    no test pays for a measurement and every CPU runs the same tests. Tests of the choice itself are
    marked `real_cpu_form`, and the ones that need another form force it themselves."""
    monkeypatch.setenv("LUSEG_FAST_CACHE", str(tmp_path_factory.mktemp("cache") / "fast_forms.json"))
    if request.node.get_closest_marker("real_cpu_form"):
        monkeypatch.delenv("LUSEG_FAST_FORM", raising=False)
        return
    from luseg.hardware import native_bf16

    monkeypatch.setenv("LUSEG_FAST_FORM", "torch_bf16_cl" if native_bf16("cpu") else "torch_fp32_cl")


def random_weight_run(tmp_path, n_train: int, n_test: int, size: tuple[int, int] = (64, 64)):
    """A finished-looking luseg_rgb run folder (random weights, calibrated BatchNorm) on a toy dataset."""
    import torch

    from luseg.atomic import atomic_torch_save
    from luseg.benchmark.synthetic import calibrate_batchnorm, random_batch
    from luseg.config import resolve
    from luseg.data.toy import write_toy_dataset
    from luseg.models import build_model
    from luseg.runs import Run

    data = write_toy_dataset(tmp_path / "toy", n_train=n_train, n_val=1, n_test=n_test, size=size)
    overrides = {"data.root": str(data), "data.size": list(size), "data.limit": None}
    cfg = resolve("luseg_rgb", "smoke", overrides=overrides)
    torch.manual_seed(3)
    model = build_model(cfg["model"])
    calibrate_batchnorm(model, [random_batch(size, 2, torch.device("cpu"), seed=s) for s in (1, 2)])
    run = Run(tmp_path / "run")
    run.write_config(cfg)
    atomic_torch_save({"model": model.state_dict(), "epoch": 1}, run.best)
    return run
