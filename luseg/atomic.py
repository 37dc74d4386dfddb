"""Atomic file writes: a reader sees the old file or the whole new one, never a torn one.

Every artefact of a run (config, metrics, checkpoints, evaluation counts, imported datasets) is written
through here: into a temporary file beside the target, flushed and fsynced, then renamed over it
(`os.replace` is atomic on POSIX and Windows), and the folder is fsynced so the rename survives a crash.
On any error the temporary file is removed and the old file is left as it was; one that a crash left
behind (`.<name>.<random>.tmp`) is removed by `remove_stale_temporaries` when that run starts again
(`luseg.runs.run_lock`). A write that the system refuses (a full disk, a read-only folder, a folder
where a file should go) becomes one LusegError naming the file, so every command ends with that line
instead of a traceback (`check_writable` refuses such a target before any work). `read_text` is the
reading side: UTF-8, and a missing or non-UTF-8 file is one line naming it. Files get the permissions of the process umask, like any other file it
creates (`mkstemp` alone makes them 0600). (The simulator's frame writer, `data_tools.sim.writer`, skips
the fsyncs on purpose: thousands of frames, regenerable.)
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import torch

from luseg.errors import LusegError

# The errors that mean the disk (or the user's quota) is full: the one line says so in plain words.
_FULL = (errno.ENOSPC, errno.EDQUOT)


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


def read_text(path: str | Path) -> str:
    """The UTF-8 text of `path`; a missing, unreadable or non-UTF-8 file is one LusegError naming it."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise LusegError(f"{path}: not found") from None
    except UnicodeDecodeError as err:
        raise LusegError(
            f"{path}: not UTF-8 text (byte {err.object[err.start]:#04x} at offset {err.start})"
        ) from None
    except OSError as err:
        raise LusegError(f"{path}: cannot read ({err.strerror or err})") from None


def write_error(path: str | os.PathLike[str], err: OSError) -> LusegError:
    """The one line for an OSError met while writing `path`."""
    if err.errno in _FULL:
        return LusegError(f"no space left on device while writing {path}")
    if err.errno == errno.EISDIR or Path(path).is_dir():
        return LusegError(f"cannot write {path}: it is a folder (give a file name)")
    return LusegError(f"cannot write {path}: {err.strerror or err}")


def check_writable(path: str | os.PathLike[str]) -> None:
    """Refuse, before any work, an output `path` that cannot become a file: a folder, a place under a
    file, or a folder this process may not write (a read-only mount included)."""
    path = Path(path)
    if path.is_dir():
        raise LusegError(f"cannot write {path}: it is a folder (give a file name)")
    parent = next((p for p in path.parents if p.exists()), Path("."))
    if not parent.is_dir():
        raise LusegError(f"cannot write {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise LusegError(f"cannot write {path}: {parent} is read-only for this user")


def write_with(path: str | os.PathLike[str], write: Callable[[BinaryIO], Any]) -> None:
    """Call `write(file)` on a temporary file beside `path`, fsync it, then rename it over `path`.
    The parent folder is created if needed. An OSError becomes one LusegError (`write_error`)."""
    path = Path(path)
    try:
        _write_with(path, write)
    except OSError as err:
        raise write_error(path, err) from None


def _write_with(path: Path, write: Callable[[BinaryIO], Any]) -> None:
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
    try:
        write_with(path, lambda f: torch.save(obj, f))
    except RuntimeError as err:
        # torch's zip writer reports a short write (a full disk) as "unexpected pos N vs M", not as OSError.
        if "unexpected pos" in str(err):
            raise LusegError(f"no space left on device while writing {path}") from None
        raise
