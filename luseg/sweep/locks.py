"""The locks of the experiment layer: the same flock as a run folder's (`luseg.runs.folder_lock`).

- **A dataset folder while it is simulated**: `.<name>.lock` beside the folder `<name>`, so the dataset
  itself holds only the files the simulator lists. `luseg simulate` takes it (a second one into the
  same folder is refused); `luseg reproduce` waits for it, then finds the dataset ready.
- **A bench file while it is measured**: `.<stem>.lock` in its sweep folder, so two sweeps never
  measure into one temporary file, and the second finds the first's file done.
- **An item's run folder** (and its unfinished teacher's) before the sweep says it trains it, so a run
  that another process holds is reported as busy, never as "training" first.

Every lock is released by the OS when its process ends in any way, so none is ever stale.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path

from luseg.runs import RunBusy, folder_lock, run_lock


def _beside(root: str | Path) -> tuple[Path, str]:
    """(parent folder, lock file name) of the lock of dataset folder `root`."""
    path = Path(root).resolve()
    return path.parent, f".{path.name}.lock"


def dataset_lock(root: str | Path, wait: bool = False) -> contextlib.AbstractContextManager[None]:
    """The lock of dataset folder `root` (module docstring); RunBusy names it "dataset folder ROOT"."""
    parent, name = _beside(root)
    return folder_lock(parent, wait, lock_file=name, label=f"dataset folder {root}")


def bench_lock(path: str | Path, wait: bool = False) -> contextlib.AbstractContextManager[None]:
    """The lock of bench file `path` (module docstring); RunBusy names it "bench file PATH"."""
    path = Path(path)
    return folder_lock(path.parent, wait, lock_file=f".{path.stem}.lock", label=f"bench file {path}")


def holder(lock: Callable[[], contextlib.AbstractContextManager[None]]) -> int | None:
    """The PID holding `lock()` now (0 when it is held but the PID is unknown), None when it is free."""
    try:
        with lock():
            return None
    except RunBusy as err:
        return err.pid or 0


@contextlib.contextmanager
def lock_or_wait(
    lock: Callable[[bool], contextlib.AbstractContextManager[None]], say: Callable[[str], None]
) -> Iterator[None]:
    """Hold `lock(wait)`; when another process holds it, say one line naming its PID, then wait."""
    stack = contextlib.ExitStack()
    try:
        stack.enter_context(lock(False))
    except RunBusy as err:
        say(f"waiting for PID {err.pid or 'unknown'}: {err.label} is in use by it")
        stack.enter_context(lock(True))
    with stack:
        yield


def wait_for(err: RunBusy) -> None:
    """Block until the lock that raised `err` is free."""
    with folder_lock(err.path, wait=True, lock_file=err.lock_file):
        pass


def claim(folders: list[Path], bench: Path | None = None) -> contextlib.ExitStack:
    """Take the locks of run `folders` (or of `bench`, a bench file) without waiting; RunBusy names
    the first one another process holds. The caller holds them with `with claim(...):`."""
    stack = contextlib.ExitStack()
    try:
        if bench is not None:
            stack.enter_context(bench_lock(bench))
        for folder in folders:  # (the first take of a run folder's lock also cleans stale temporaries)
            stack.enter_context(run_lock(folder))
    except BaseException:
        stack.close()
        raise
    return stack
