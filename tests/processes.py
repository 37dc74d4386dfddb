"""Helpers for tests that start real processes: wait for a condition, find and end process trees."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import psutil


def gated_model_source(name: str) -> str:
    """Python source registering a tiny RGB-D model `name` for a driver script run as a subprocess: its
    forward waits while the file named by $LUSEG_TEST_GATE is missing, so a test can hold a run (and its
    folder lock) at a known point and open the gate when it is ready."""
    return f"""
import os
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from luseg.models.registry import register_model


@register_model("{name}")
class GatedTiny(nn.Module):
    def __init__(self, width: int = 4, num_classes: int = 3) -> None:
        super().__init__()
        self.stem = nn.Conv2d(4, width, 3, padding=1)
        self.head = nn.Conv2d(width, num_classes, 1)

    def forward(self, batch):
        gate = os.environ.get("LUSEG_TEST_GATE")
        while gate and not Path(gate).exists():
            time.sleep(0.02)
        x = torch.cat([batch["rgb"], batch["depth"]], dim=1)
        return {{"logits": self.head(F.relu(self.stem(x)))}}

    def loss(self, outputs, batch):
        ce = F.cross_entropy(outputs["logits"], batch["label"], ignore_index=255)
        return {{"total": ce, "ce": ce}}
"""


def wait_until(condition, procs, what: str, timeout: float = 120.0) -> None:
    """Poll `condition` until it holds; fail early when one of `procs` ends, or after `timeout` seconds."""
    deadline = time.time() + timeout
    while not condition():
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{what}: PID {p.pid} ended early ({p.returncode})")
        if time.time() > deadline:
            raise AssertionError(f"{what}: timed out")
        time.sleep(0.05)


def lock_pid(path: Path) -> int | None:
    """The PID a lock file names (read only: the test never takes the lock)."""
    try:
        value = path.read_text().strip()
    except FileNotFoundError:
        return None
    return int(value) if value.isdigit() else None


def descendants(pid: int) -> list[psutil.Process]:
    return psutil.Process(pid).children(recursive=True)


def _running(proc: psutil.Process) -> bool:
    try:
        return proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE  # a zombie has ended
    except psutil.NoSuchProcess:
        return False


def assert_all_gone(procs: list[psutil.Process], timeout: float = 30.0) -> None:
    """Every one of `procs` ends within `timeout` seconds."""
    deadline = time.time() + timeout
    alive = [p for p in procs if _running(p)]
    while alive and time.time() < deadline:
        time.sleep(0.1)
        alive = [p for p in alive if _running(p)]
    assert not alive, f"still running: {[p.pid for p in alive]}"


def stop(*procs: subprocess.Popen) -> None:
    """Kill what a failed test left running: each process and everything below it."""
    for p in procs:
        if p.poll() is None:
            for child in descendants(p.pid):
                child.kill()
            p.kill()
            p.wait()
