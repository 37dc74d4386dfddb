"""The run store: one folder per training run, written atomically.

```
<runs>/<sweep>/<run_id>/
  config.yaml  env.json  metrics.jsonl  checkpoints/{last,best}.pt
  eval/<split>.json  eval/<split>_counts.npz  timing.json  DONE (last)
```

`run_id = f"{model}-{config_hash(semantic_config(cfg))}"`. The hash leaves out keys that do not change
what is trained (`NON_SEMANTIC`: where the data lives, loader worker counts, the thread count, the
teacher checkpoint's *path* — an automatic Stage I teacher is determined by the Stage II config, and an
explicit `--teacher RUN` adds `teacher_run: <its run id>` — and run-control switches), so moving a
dataset or a runs folder keeps the id, and the same grid point always maps to the same folder. The
same semantic config is what a rerun must match (`Run.check_config`). One process at a time owns a
run folder (`run_lock`: an flock on `<run>/.lock`, held while the run trains or evaluates); another
writer is refused with one line ("run folder RUN is in use by PID N") before it changes anything.
Note: two datasets with the
same `data.dataset` name but different roots share ids; give them different sweep folders. Every file is written to a temporary name in the same folder, fsync'd and renamed, so
a crash at any moment leaves the old file or the new one, never a torn one.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
import yaml

from luseg.atomic import atomic_write, read_text, remove_stale_temporaries
from luseg.config import config_hash, dump_yaml
from luseg.config_schema import check_run_config
from luseg.errors import LusegError
from luseg.hardware import machine
from luseg.nn.weights import load_error

try:
    import fcntl
except ImportError:  # not POSIX: run folders are not locked
    fcntl = None

# Dotted keys dropped before hashing and before comparing a rerun's config with the stored one.
NON_SEMANTIC = (
    "data.root",
    "data.num_workers",
    "data.cache",
    "eval.num_workers",
    "model.teacher_checkpoint",
    "train.stop_after_epochs",
    "eval.test_after_train",
    "threads",
    "viz",
    "train.track",
)
"""Config keys that decide where and how fast a run is computed, not what it computes.

`threads` is here on purpose: the thread count changes only the order of float summations inside
a kernel, so two runs that differ only in it train the same model to within rounding, and one run
id stands for both (a sweep trained with 2 threads and a `reproduce` worker with 1 find each other's
run). The count a run used is recorded in its env.json and timing.json (`run_threads` reads it), so a
report can flag a table whose rows were trained with different counts.
"""

# Names that become file or folder names (model, recipe, profile and dataset configs): never paths.
NAME_RULE = "letters, digits, '_', '-' and '.', not starting with '.'"


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise LusegError(f"{path}: checkpoint not found")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # a torn, foreign or unsafe file: one line naming the file
        raise LusegError(f"{path}: {load_error(err)}") from None
    if not isinstance(ckpt, dict):
        raise LusegError(
            f"{path}: not a luseg checkpoint (it holds a {type(ckpt).__name__}, expected a dict)"
        )
    return ckpt


def _json_safe(obj: Any) -> Any:
    """NaN/inf become null so that every file is strict JSON (any reader can parse it)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy / torch scalars
        return _json_safe(obj.item())
    return obj


def write_json(path: str | Path, obj: Any) -> None:
    atomic_write(path, json.dumps(_json_safe(obj), indent=2, sort_keys=True, allow_nan=False) + "\n")


def read_json(path: str | Path) -> Any:
    path = Path(path)
    try:
        return json.loads(read_text(path))
    except json.JSONDecodeError as err:
        raise LusegError(f"{path}: invalid JSON ({err})") from None


# --- run identity ----------------------------------------------------------------------------------


def semantic_config(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """`cfg` without the NON_SEMANTIC keys: the part that decides what a run computes."""
    out = copy.deepcopy(dict(cfg))
    for dotted in NON_SEMANTIC:
        *parents, leaf = dotted.split(".")
        node: Any = out
        for p in parents:
            node = node.get(p) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(leaf, None)
    return out


def model_label(cfg: Mapping[str, Any]) -> str:
    model = cfg.get("model") or {}
    return str(cfg.get("model_config") or model.get("name") or "run")


def imported_label(cfg: Mapping[str, Any]) -> str | None:
    """The label `imported: <file>` of a run written by `luseg import-weights` (tables, viewer), else None."""
    imported = cfg.get("imported") or {}
    return f"imported: {imported['file']}" if isinstance(imported, Mapping) and imported.get("file") else None


def run_id(cfg: Mapping[str, Any]) -> str:
    """`<model>-<hash>`: the model's config name and a short hash of the semantic config."""
    return f"{check_name(model_label(cfg), 'model config')}-{config_hash(semantic_config(cfg))}"


def check_name(value: Any, what: str) -> str:
    """`value` if it is a plain name (`NAME_RULE`), else one LusegError: a config name picks a file
    inside the config folder and becomes part of run folder names, so a path there (`../x/potcrackseg`)
    would read and write outside them."""
    text = str(value)
    if not text or text.startswith(".") or not all(c.isalnum() or c in "_-." for c in text):
        raise LusegError(f"{what} {text!r}: expected a name ({NAME_RULE}), not a path")
    return text


def run_threads(path: str | Path) -> int | None:
    """The CPU thread count the run at `path` trained with: timing.json's (written at the end), else
    env.json's (at the start); None when neither records it."""
    for file in (Run(path).timing, Run(path).env):
        try:
            value = read_json(file).get("threads") if file.is_file() else None
        except (LusegError, AttributeError):  # unreadable, or not a JSON object
            value = None
        if isinstance(value, int) and not isinstance(value, bool) and value > 0:
            return value
    return None


# --- the run folder --------------------------------------------------------------------------------


class Run:
    """Paths and small readers/writers of one run folder (layout above)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r})"

    config = property(lambda self: self.path / "config.yaml")
    env = property(lambda self: self.path / "env.json")
    metrics = property(lambda self: self.path / "metrics.jsonl")
    timing = property(lambda self: self.path / "timing.json")
    done = property(lambda self: self.path / "DONE")
    checkpoints = property(lambda self: self.path / "checkpoints")
    last = property(lambda self: self.path / "checkpoints" / "last.pt")
    best = property(lambda self: self.path / "checkpoints" / "best.pt")

    def checkpoint(self, which: str) -> Path:
        if which not in ("best", "last"):
            raise LusegError(f"--checkpoint {which!r}: expected best or last")
        return self.checkpoints / f"{which}.pt"

    def eval_json(self, split: str) -> Path:
        return self.path / "eval" / f"{split}.json"

    def eval_counts(self, split: str) -> Path:
        return self.path / "eval" / f"{split}_counts.npz"

    def is_done(self) -> bool:
        return self.done.is_file()

    def mark_done(self) -> None:
        atomic_write(self.done, time.strftime("%Y-%m-%dT%H:%M:%S%z") + "\n")

    def read_config(self) -> dict[str, Any]:
        if not self.config.is_file():
            raise LusegError(f"{self.path}: not a run folder (no config.yaml)")
        try:
            cfg = yaml.safe_load(read_text(self.config))
        except yaml.YAMLError as err:
            raise LusegError(f"{self.config}: invalid YAML ({str(err).splitlines()[0]})") from None
        if not isinstance(cfg, dict):
            raise LusegError(f"{self.config}: expected a mapping")
        try:  # a cut or foreign file must not pass as a run with defaults (profile, seed = null)
            check_run_config(cfg)
        except LusegError as err:
            raise LusegError(f"{self.config}: {err}") from None
        return cfg

    def lock(self, wait: bool = False) -> contextlib.AbstractContextManager[None]:
        """This folder's exclusive lock (`run_lock`), held while the run trains or evaluates."""
        return run_lock(self.path, wait)

    def write_config(self, cfg: Mapping[str, Any]) -> None:
        atomic_write(self.config, dump_yaml(cfg))

    def check_config(self, cfg: Mapping[str, Any]) -> None:
        """Refuse to continue a run whose stored config differs (in a semantic key) from `cfg`."""
        stored = semantic_config(self.read_config())
        new = semantic_config(json.loads(json.dumps(dict(cfg), default=str)))
        if stored != new:
            diff = sorted(_diff(stored, new))
            shown = ", ".join(diff[:5]) + (" …" if len(diff) > 5 else "")
            raise LusegError(
                f"{self.config}: the run folder holds a different config ({shown}); "
                "use another --out or --force to start it again"
            )

    def read_metrics(self) -> list[dict[str, Any]]:
        if not self.metrics.is_file():
            return []
        lines = enumerate(read_text(self.metrics).splitlines(), 1)
        return [_record(self.metrics, n, line) for n, line in lines if line.strip()]

    def write_metrics(self, records: list[Mapping[str, Any]]) -> None:
        """Rewrite metrics.jsonl atomically (the file is small: one line per epoch)."""
        text = "".join(json.dumps(_json_safe(r), sort_keys=True, allow_nan=False) + "\n" for r in records)
        atomic_write(self.metrics, text)


def _record(path: Path, number: int, line: str) -> dict[str, Any]:
    """One metrics.jsonl line; a torn or edited one is a LusegError naming the file and the line."""
    try:
        return json.loads(line)
    except json.JSONDecodeError as err:
        raise LusegError(f"{path}: line {number} is not valid JSON ({err.msg})") from None


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in set(a) | set(b):
            out += _diff(a.get(key), b.get(key), f"{prefix}{key}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


# --- finding runs (the one run finder: sweeps, reports and the viewer use it) -------------------------


def finished_runs(path: str | Path) -> tuple[list[Run], int]:
    """The run folder `path` itself, or the finished (DONE) runs one or two levels below it (a sweep
    folder, or a runs root of sweeps), sorted; with the number of unfinished runs found beside them."""
    path = Path(path)
    if (path / "config.yaml").is_file():
        return [Run(path)], 0
    if not path.is_dir():
        raise LusegError(f"{path}: no such run or sweep folder")
    found = sorted({p.parent for p in [*path.glob("*/config.yaml"), *path.glob("*/*/config.yaml")]})
    done = [Run(p) for p in found if Run(p).is_done()]
    return done, len(found) - len(done)


def finished_copy(
    runs_root: str | Path,
    run_id: str,
    folders: Sequence[str] = (),
    accept: Callable[[Path], bool] | None = None,
) -> Path | None:
    """A finished run `run_id`: `<runs_root>/<folder>/<run_id>` for the first of `folders` that holds one,
    else any finished `<runs_root>/*/<run_id>` that `accept` takes (merged shards, runs shared by sweeps)."""
    runs_root = Path(runs_root)
    for folder in folders:
        if Run(runs_root / folder / run_id).is_done():
            return runs_root / folder / run_id
    for path in sorted(runs_root.glob(f"*/{run_id}")) if runs_root.is_dir() else ():
        if Run(path).is_done() and (accept is None or accept(path)):
            return path
    return None


# --- one owner per run folder ----------------------------------------------------------------------

LOCK_FILE = ".lock"
_HELD: dict[str, list[int]] = {}  # resolved lock file -> [fd, depth]: this process's locks


class RunBusy(LusegError):
    """Another process holds a folder's lock (it is training or evaluating that run, simulating that
    dataset, measuring that bench file). `label` says what the folder is; `lock_file` is the lock's name."""

    def __init__(
        self, path: Path, pid: int | None, label: str | None = None, lock_file: str = LOCK_FILE
    ) -> None:
        self.path, self.pid, self.lock_file = Path(path), pid, lock_file
        self.label = label or f"run folder {path}"
        super().__init__(f"{self.label} is in use by PID {pid if pid else 'unknown'}")


def _holder(fd: int) -> int | None:
    """The PID the lock holder wrote into the lock file (it writes it right after taking the lock)."""
    for _ in range(20):
        text = os.pread(fd, 32, 0).decode(errors="replace").strip()
        if text.isdigit():
            return int(text)
        time.sleep(0.01)
    return None


@contextlib.contextmanager
def folder_lock(
    path: str | Path, wait: bool = False, *, lock_file: str = LOCK_FILE, label: str | None = None
) -> Iterator[None]:
    """Hold the exclusive flock on `<path>/<lock_file>` (the folder is created if missing) for the block.

    The OS releases it when the process exits in any way (kill -9 included), so a lock is never stale.
    Another holder: RunBusy ("<label> is in use by PID N") and nothing is changed, or with `wait`
    block until it is free. Re-entrant within one process. The lock file stays (removing it would let
    two processes lock two different files).
    """
    folder = Path(path)
    key = str(folder.resolve() / lock_file)
    if key in _HELD or fcntl is None:
        if key in _HELD:
            _HELD[key][1] += 1
        try:
            yield
        finally:
            if key in _HELD:
                _HELD[key][1] -= 1
        return
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / lock_file, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        pid = _holder(fd)
        os.close(fd)
        raise RunBusy(folder, pid, label, lock_file) from None
    except BaseException:
        os.close(fd)
        raise
    _HELD[key] = [fd, 1]
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        del _HELD[key]
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def run_lock(path: str | Path, wait: bool = False) -> Iterator[None]:
    """Hold the exclusive lock of run folder `path` (`folder_lock` on `<run>/.lock`) for the block.

    Another holder: RunBusy ("run folder RUN is in use by PID N"), or with `wait` block until it is
    free. Re-entrant within one process (a Stage II run trains its teacher while holding its own
    folder; an evaluation inside a training). On taking the lock, the temporary files of atomic writes
    that a crash left behind are removed: only the owner writes, so none of them can be in use.
    """
    folder = Path(path)
    first = str(folder.resolve() / LOCK_FILE) not in _HELD
    with folder_lock(folder, wait):
        if first:
            for sub in (folder, folder / "checkpoints", folder / "eval"):
                remove_stale_temporaries(sub)
        yield


def wait_for_run(path: str | Path, lock_file: str = LOCK_FILE) -> None:
    """Block until no other process holds the lock of folder `path` (returns at once when it is free)."""
    with folder_lock(path, wait=True, lock_file=lock_file):
        pass


# --- environment capture ---------------------------------------------------------------------------


def _git(*args: str) -> str | None:
    repo = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def environment(device: torch.device, world_size: int = 1) -> dict[str, Any]:
    """What env.json records: code version, library versions, hardware, threads, determinism flags."""
    import numpy as np

    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain")
    hardware = machine(device)
    cuda = device.type == "cuda"
    return {
        "git_commit": commit.strip() if commit else None,
        "git_dirty": bool(status.strip()) if status is not None else None,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "torch": torch.__version__,
        "torch_cuda": torch.version.cuda,
        "cudnn": torch.backends.cudnn.version() if cuda else None,
        "numpy": np.__version__,
        "device": str(device),
        "device_name": hardware["gpu"] or hardware["cpu"],
        "threads": hardware["threads"],
        "cpu_count": hardware["cpu_cores"],
        "cpu_flags": hardware["cpu_flags"],
        "hardware": hardware,
        "world_size": world_size,
        "host": hardware["host"],
        "deterministic_algorithms": torch.are_deterministic_algorithms_enabled(),
        "deterministic_warn_only": torch.is_deterministic_algorithms_warn_only_enabled(),
        "cudnn_benchmark": torch.backends.cudnn.benchmark,
        "cudnn_deterministic": torch.backends.cudnn.deterministic,
        "env": {
            k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "CUBLAS_WORKSPACE_CONFIG", "PYTHONHASHSEED")
        },
        "argv": list(sys.argv),
        "start_time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
