"""Atomic writes (luseg.atomic): the old file or the whole new one, never a torn one or a stray temp file."""

from __future__ import annotations

import os

import pytest
import torch

import luseg.atomic
from luseg.atomic import atomic_torch_save, atomic_write, write_with
from luseg.errors import LusegError
from luseg.runs import load_checkpoint


def _crash_on_replace(monkeypatch):
    def boom(src, dst):
        raise OSError("simulated crash between write and rename")

    monkeypatch.setattr(luseg.atomic.os, "replace", boom)


def test_atomic_write_replaces_and_a_crash_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "sub" / "metrics.jsonl"
    atomic_write(path, "old\n")
    atomic_write(path, b"new\n")
    assert path.read_bytes() == b"new\n"
    _crash_on_replace(monkeypatch)
    with pytest.raises(LusegError, match=f"cannot write {path}: simulated crash"):  # one line, not OSError
        atomic_write(path, "torn" * 10_000)
    assert path.read_text() == "new\n"
    assert sorted(p.name for p in path.parent.iterdir()) == ["metrics.jsonl"]  # no temporary left over


def test_atomic_torch_save_crash_and_weights_only(tmp_path, monkeypatch):
    path = tmp_path / "checkpoints" / "last.pt"
    first = {"model": {"w": torch.arange(4.0)}, "epoch": 1, "rng": [{"torch": torch.get_rng_state()}]}
    atomic_torch_save(first, path)
    _crash_on_replace(monkeypatch)
    with pytest.raises(LusegError, match="simulated crash"):
        atomic_torch_save({"model": {"w": torch.zeros(10_000)}, "epoch": 2}, path)
    back = load_checkpoint(path)
    assert back["epoch"] == 1 and torch.equal(back["model"]["w"], torch.arange(4.0))
    assert [p.name for p in path.parent.iterdir()] == ["last.pt"]


def test_atomic_write_takes_bytes_or_text_only(tmp_path):
    path = tmp_path / "sub" / "file.bin"
    atomic_write(path, b"first")
    atomic_write(path, "second")
    assert path.read_bytes() == b"second"
    with pytest.raises(TypeError):
        atomic_write(path, 123)  # type: ignore[arg-type]
    assert path.read_bytes() == b"second"
    assert os.listdir(path.parent) == ["file.bin"]


def test_a_failing_writer_leaves_the_old_file_and_no_temp(tmp_path):
    path = tmp_path / "state.pt"
    atomic_torch_save({"w": torch.ones(2)}, path)

    def half_then_fail(f):
        f.write(b"torn")
        raise KeyboardInterrupt  # e.g. Ctrl-C in the middle of a checkpoint

    with pytest.raises(KeyboardInterrupt):
        write_with(path, half_then_fail)
    assert torch.equal(torch.load(path, weights_only=True)["w"], torch.ones(2))
    assert os.listdir(tmp_path) == ["state.pt"]
