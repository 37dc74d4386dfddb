"""Shared test setup: one intra-op thread, parameter counting, simulator frames made once per session."""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import pytest
import torch


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread for every test: the networks here are tiny, and on a 2-core machine (CI, or
    busy with other work) two OpenMP threads spin-wait and run several times slower than one."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def param_count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


_FRAMES: dict[tuple[int, int, int], Path] = {}


def simulator_frames(n: int = 12, size: tuple[int, int] = (64, 96)) -> Path:
    """`n` frames (H, W = `size`) from the project's lunar simulator, generated once per test session into a
    temporary folder (removed at exit), with an `all` split listing every frame."""
    from data_tools.simulate import simulate

    key = (n, *size)
    if key not in _FRAMES:
        base = Path(tempfile.mkdtemp(prefix="luseg-sim-frames-"))
        atexit.register(shutil.rmtree, base, ignore_errors=True)
        root = base / "sim"
        # One rough-terrain family (LR: craters and rocks in every frame), one trajectory.
        simulate(root, frames=n, size=(size[1], size[0]), scene_list="LR", frames_per_terrain=n, seed=0,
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
