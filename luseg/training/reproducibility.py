"""What makes a resumed run bit-exact: seeds, every RNG stream, deterministic kernels, the thread count.

A checkpoint carries each rank's RNG streams (`rng_state` / `set_rng_state`, as tensors and numbers so
that it loads with `weights_only=True`); the data order and augmentation are functions of (seed, epoch)
(luseg.data.loader). Deterministic kernels and a fixed intra-op thread count do the rest: on CPU a
resumed run ends bitwise equal to an uninterrupted one (docs/reproducibility.md).
"""

from __future__ import annotations

import contextlib
import os
import random
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from luseg import distributed
from luseg.distributed import Dist
from luseg.errors import LusegError
from luseg.runs import Run, read_json


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - the legacy global stream some libraries use
    torch.manual_seed(seed)


def rng_state() -> dict[str, Any]:
    """This process's RNG streams as tensors and numbers (loads with weights_only=True)."""
    np_kind, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()  # noqa: NPY002
    py_version, py_state, py_gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": {"keys": torch.from_numpy(np_keys.astype(np.int64)), "pos": int(np_pos)}
        | {"has_gauss": int(np_has_gauss), "gauss": float(np_gauss), "kind": str(np_kind)},
        "python": {"version": int(py_version), "state": torch.tensor(py_state, dtype=torch.int64)}
        | {"gauss": py_gauss},
    }


def set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"].cpu())
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])
    n = state["numpy"]
    keys = n["keys"].numpy().astype(np.uint32)
    np.random.set_state((n["kind"], keys, n["pos"], n["has_gauss"], n["gauss"]))  # noqa: NPY002
    p = state["python"]
    random.setstate((p["version"], tuple(int(v) for v in p["state"].tolist()), p["gauss"]))


def configure_determinism(deterministic: bool, device: torch.device) -> None:
    """torch.use_deterministic_algorithms + cuDNN flags (docs/reproducibility.md).

    On CUDA a few kernels (e.g. bilinear upsampling backward) have no deterministic version, so there
    the flag warns instead of failing; on CPU it is strict. Everything is recorded in env.json.
    """
    if deterministic and device.type == "cuda":
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(deterministic, warn_only=deterministic and device.type == "cuda")
    torch.backends.cudnn.benchmark = not deterministic
    torch.backends.cudnn.deterministic = deterministic


def thread_count(cfg: Mapping[str, Any], run: Run, d: Dist) -> int:
    """The intra-op thread count of this run, always set explicitly (docs/reproducibility.md).

    `torch.set_num_threads` is also what turns MKL's dynamic thread count off: without it, MKL may
    run a GEMM on fewer threads when the machine is busy, which changes the summation order. A
    resumed run keeps the count its env.json recorded unless the config sets `threads`; a different
    count is warned about, since results are bit-exact only at the same count.
    """
    recorded = None
    if d.main and run.env.is_file():
        with contextlib.suppress(LusegError):
            recorded = read_json(run.env).get("threads")
    threads = int(cfg.get("threads") or recorded or torch.get_num_threads())
    if recorded and recorded != threads:
        print(
            f"warning: {run.path} was started with {recorded} threads and continues with {threads} "
            "(config threads): the result will not be bit-identical to an uninterrupted run",
            file=sys.stderr,
        )
    return int(distributed.broadcast_object(d, threads))
