"""Atomic file writes: a reader sees the old file or the whole new one, never a torn one.

Every artefact of a run (config, metrics, checkpoints, evaluation counts, imported datasets) is written
through here: into a temporary file beside the target, flushed and fsynced, then renamed over it
(`os.replace` is atomic on POSIX and Windows), and the folder is fsynced so the rename survives a crash.
On any error the temporary file is removed and the old file is left as it was; one that a crash left
behind (`.<name>.<random>.tmp`) is removed by `remove_stale_temporaries` when that run starts again
(`luseg.runs.run_lock`). Files get the permissions of the process umask, like any other file it
creates (`mkstemp` alone makes them 0600). (The simulator's frame writer, `data_tools.sim.writer`, skips
the fsyncs on purpose: thousands of frames, regenerable.)
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import torch


def _fsync_dir(folder: Path) -> None:
    try:  # makes the rename itself durable; not supported on every platform/filesystem
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _umask() -> int:
    """The process umask, read without changing it where Linux tells it (os.umask sets as it reads)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporary files `write_with` left in `folder` when a crash cut a write short. Only
    safe while no other process writes there (the run folder's owner calls it). Returns them."""
    folder = Path(folder)
    stale = [p for p in folder.glob(".*.tmp") if p.is_file()] if folder.is_dir() else []
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def write_with(path: str | os.PathLike[str], write: Callable[[BinaryIO], Any]) -> None:
    """Call `write(file)` on a temporary file beside `path`, fsync it, then rename it over `path`.
    The parent folder is created if needed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o666 & ~_umask())
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write(path: str | os.PathLike[str], data: bytes | str) -> None:
    """Write `data` (bytes, or text as UTF-8) to `path` atomically."""
    if not isinstance(data, bytes | bytearray | memoryview | str):
        raise TypeError(f"atomic_write: expected bytes or str, got {type(data).__name__}")
    payload = data.encode() if isinstance(data, str) else bytes(data)
    write_with(path, lambda f: f.write(payload))


def atomic_torch_save(obj: Any, path: str | os.PathLike[str]) -> None:
    """torch.save `obj` to `path` atomically. Store only what `torch.load(weights_only=True)` accepts."""
    write_with(path, lambda f: torch.save(obj, f))
